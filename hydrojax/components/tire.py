"""Tyre forces: PAC2002 / Magic Formula 5.2 pure slip and the paper's ellipse combined slip (paper eqs. 9-14).

Per tyre; every function broadcasts, so arrays of shape (4,) (LF, RF, LR, RR) work as they are.

Axes and signs (ISO / TYDEX W-axes, x forward along the wheel heading, y to the left, z up):

- ``slip(vx, vy, omega, R, v_eps) -> (kappa, alpha)``
  ``kappa = (omega*R - vx) / sqrt(vx^2 + v_eps^2)``: > 0 driving (wheel spins faster than it rolls), < 0 braking.
  ``alpha = arctan(vy / sqrt(vx^2 + v_eps^2))``: > 0 when the wheel centre slides to the LEFT of its heading.
  Both are 0 at rest and smooth (NaN-free gradients) through vx = vy = omega = 0; ``v_eps`` (m/s) sets the speed
  below which slip is regularised (at |vx| >> v_eps the relative error is v_eps^2 / (2 vx^2)). ``vx < 0``
  (reversing) is handled: the denominators use |vx|.
- ``Fx`` has the sign of ``kappa`` (traction forward for kappa > 0).
- ``Fy`` has the sign OPPOSITE to ``alpha`` (restoring): a wheel sliding left (vy > 0, alpha > 0) gets Fy < 0.
  In MF terms: cornering stiffness dFy/dalpha = -|K_y| at alpha = 0 (the ADAMS PKY1 < 0 convention, used via |PKY1|).
- ``slip_power = Fx*(omega*R - vx) - Fy*vy`` >= 0: the power the tyre dissipates by slip (the contact patch slides
  over the road at (vx - omega*R, vy); the road's force does work Fx*(vx - omega*R) + Fy*vy <= 0 on it).

Model (SPEC §3.6):

- Pure slip, camber 0, all asymmetric terms zeroed (PHX*, PVX*, PHY*, PVY*, PEY3 and PEX4, which multiplies
  sign(kappa)) so that fx(-kappa) = -fx(kappa) and fy(-alpha) = -fy(alpha). Camber-only terms (PDX3, PDY3, PEY4,
  PKY3) drop out at camber 0 and are not stored. All scale factors are 1 except LFZO (via ``fz_nominal``, the
  effective nominal load FNOMIN*LFZO) and LMUX = LMUY = ``mu_road`` / 1.0 (the data are for a mu = 1 surface).
  ``Fx0 = Dx sin(Cx atan(Bx k - Ex (Bx k - atan(Bx k))))`` with ``Dx = mux Fz``, ``Bx = Kx / (Cx Dx)``;
  Fy0 likewise with ``Ky = |PKY1| Fz0 sin(2 atan(Fz / (PKY2 Fz0)))`` (sin(2 atan t) = 2t/(1+t^2), no trig call).
  Ex, Ey are limited to <= 1 as MF requires.
- Load: ``Fz`` is clamped to >= 0 by a C1 cubic ramp (``fz_c`` = 0 for Fz <= 0, = Fz for Fz >= fz_min, cubic
  between, with fz_min = ``fz_min_frac * fz_nominal``); the force amplitude D scales with ``fz_c`` (a lifted wheel
  gives exactly 0 force), while the MF shape (B, C, E, mu) is evaluated at ``max(fz_c, fz_min)``.
  ``lifted`` = 1.0 where Fz < fz_min (equivalently fz_c < fz_min).
- Combined slip (paper eq. 13 and the corrected eq. 14, SPEC §10). With ``u = Fx0/Fxmax`` and ``v = Fy0/Fymax``
  (the MF sine terms, |u|, |v| <= 1), ``a = 1 - u^2``, ``b = 1 - v^2`` (computed as cos^2 of the MF angles, exact
  in float32 near the peaks) and ``D = 1 - u^2 v^2 = a + u^2 b``:
  ``Fx = Fx0 sqrt(b / D)``, ``Fy = Fy0 sqrt(a / D)``. Both numerator and denominator reach 0 at the double peak
  (u^2 = v^2 = 1), so the ratios are regularised as ``r_x = (1+2h)/(1+h) * (b + h) / (D + 2h)`` (``den_eps`` = h,
  exact at the pure-slip limits, <= 1, tends to 1/2 at the double peak instead of 0/0) and the root as the
  normalised guard ``(sqrt(r + e^2) - e) / (sqrt(1 + e^2) - e)`` (``root_eps`` = e; exact at r = 1, <= sqrt(r),
  finite slope at r = 0). Consequences (tested): the pure-slip limits are exact (up to rounding) and the combined
  force never leaves the friction ellipse (Fx/Fxmax)^2 + (Fy/Fymax)^2 <= 1 + h/2.
- ``dfx_dkappa`` is the analytic partial derivative of the combined Fx w.r.t. kappa (alpha, Fz fixed), for the
  semi-implicit wheel update of SPEC §8: with kappa = (omega R - vx)/sqrt(vx^2+v_eps^2),
  ``dFx/domega = dfx_dkappa * R / sqrt(vx^2 + v_eps^2)``.

Cost per call and wheel: 4 atan, 2 sin, 2 cos, 1 exp, 3 sqrt; no per-design recomputation
except the few divisions by fz_nominal.
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from ..io.tires import PURE_SLIP
from ..numerics import smooth_abs
from ..params import param, pytree_dataclass, state

__all__ = ["TireParams", "TireForces", "tire_params_from_values", "with_nominal_load", "static_wheel_load",
           "pure_fx", "pure_fy", "combined_forces", "slip", "slip_power", "SHIPPED", "FILE_FIELDS"]
_PEAK_FLOOR = 1e-9       # N: the peak force of an unloaded tyre, as a denominator (its target is 0 there)

# The shipped tyre's coefficients (io.tires.TIRE_FILE) as TireParams' defaults, written here so that the model reads
# no file (tests/test_tire.py checks them against the file).
SHIPPED = {"PCX1": 1.839, "PDX1": 1.1387, "PDX2": -0.11999, "PEX1": 0.62727, "PEX2": -0.12336, "PEX3": -0.03448,
           "PKX1": 18.886, "PKX2": -3.988, "PKX3": 0.21542, "PCY1": 1.3223, "PDY1": 1.0141, "PDY2": -0.12274,
           "PEY1": -0.63772, "PEY2": -0.050782, "PKY1": -19.797, "PKY2": 1.7999, "UNLOADED_RADIUS": 0.409}

# Coefficients kept as leaves (a file's other entries are asymmetric shifts, camber terms or not force terms).
_COEFS = PURE_SLIP
FILE_FIELDS = _COEFS + ("unloaded_radius",)   # what a tyre file sets (hydrojax.io.tires)
_ZEROED = ("PHX1", "PHX2", "PVX1", "PVX2", "PHY1", "PHY2", "PHY3", "PVY1", "PVY2", "PVY3", "PVY4", "PEY3", "PEX4")


def _c(name, lo, hi, doc):
    return param(SHIPPED[name], "-", lo, hi, f"PAC2002 {name}: {doc} (suv_pac2002.json)")


@pytree_dataclass
class TireParams:
    """PAC2002 pure-slip coefficients (camber 0, symmetric) and the tyre's scaling to the truck."""
    PCX1: float = _c("PCX1", 1.0, 2.5, "longitudinal shape factor Cx")
    PDX1: float = _c("PDX1", 0.5, 2.0, "longitudinal friction mux at nominal load")
    PDX2: float = _c("PDX2", -0.5, 0.5, "variation of mux with load")
    PEX1: float = _c("PEX1", -2.0, 1.0, "longitudinal curvature Ex at nominal load")
    PEX2: float = _c("PEX2", -2.0, 2.0, "variation of Ex with load")
    PEX3: float = _c("PEX3", -2.0, 2.0, "variation of Ex with load squared")
    PKX1: float = _c("PKX1", 5.0, 50.0, "longitudinal slip stiffness Kx/Fz at nominal load")
    PKX2: float = _c("PKX2", -20.0, 20.0, "variation of Kx/Fz with load")
    PKX3: float = _c("PKX3", -2.0, 2.0, "exponential variation of Kx/Fz with load")
    PCY1: float = _c("PCY1", 1.0, 2.0, "lateral shape factor Cy")
    PDY1: float = _c("PDY1", 0.5, 2.0, "lateral friction muy at nominal load")
    PDY2: float = _c("PDY2", -0.5, 0.5, "variation of muy with load")
    PEY1: float = _c("PEY1", -5.0, 1.0, "lateral curvature Ey at nominal load")
    PEY2: float = _c("PEY2", -2.0, 2.0, "variation of Ey with load")
    PKY1: float = _c("PKY1", -50.0, 50.0, "max cornering stiffness Ky/Fz0 (ADAMS sign, used as |PKY1|)")
    PKY2: float = _c("PKY2", 0.5, 5.0, "load (/Fz0) at which Ky peaks")
    fz_nominal: float = param(None, "N", 1000.0, 20000.0,
                              "effective nominal load FNOMIN*LFZO; default = average static wheel load m*g/4",
                              derived_from="vehicle.mass")
    mu_road: float = param(0.9, "-", 0.05, 1.2, "road friction: LMUX = LMUY = mu_road/1.0 (data for mu = 1)")
    fz_min_frac: float = param(0.05, "-", 0.005, 0.3,
                               "MF evaluated at Fz >= fz_min_frac*fz_nominal; wheel lift flagged below it")
    radius: float = param(0.39, "m", 0.3, 0.5, "rolling (effective) radius R_w")
    unloaded_radius: float = param(SHIPPED["UNLOADED_RADIUS"], "m", 0.3, 0.5, "unloaded radius (file)")
    v_eps: float = param(0.5, "m/s", 0.01, 5.0, "slip regularisation speed for slip() (estimate)")


@pytree_dataclass
class TireForces:
    """Combined-slip tyre forces in the wheel frame (ISO: x forward along the heading, y left)."""
    fx: jnp.ndarray = state("longitudinal force, sign of kappa", "N")
    fy: jnp.ndarray = state("lateral force, sign opposite to alpha", "N")
    dfx_dkappa: jnp.ndarray = state("partial derivative of the combined fx w.r.t. kappa", "N")
    fx_max: jnp.ndarray = state("peak pure longitudinal force at this load, mux*Fz", "N")
    fy_max: jnp.ndarray = state("peak pure lateral force at this load, muy*Fz", "N")
    lifted: jnp.ndarray = state("1.0 where Fz < fz_min (wheel lift), else 0.0", "-")


def tire_params_from_values(values: dict, source: str, **overrides) -> TireParams:
    """TireParams from a tyre file's values (:data:`FILE_FIELDS`, as :mod:`hydrojax.io.tires` reads them; the other
    fields keep their defaults), each checked against the parameter's physical range (docs/parameters.md):
    ValueError naming ``source`` and the entry otherwise. ``overrides`` replace fields by name."""
    rows = {f.name: f.metadata for f in dataclasses.fields(TireParams)}
    kw = {}
    for name in FILE_FIELDS:
        v = float(values[name])
        lo, hi = rows[name]["lo"], rows[name]["hi"]
        if not lo <= v <= hi:
            key = "UNLOADED_RADIUS" if name == "unloaded_radius" else name
            raise ValueError(f"{source}: {key} = {v:g} is outside the physical range [{lo:g}, {hi:g}] of "
                             f"vehicle.tire.{name}")
        kw[name] = v
    kw.update(overrides)
    return TireParams(**kw)


def static_wheel_load(mass, g=9.80665):
    """Average static wheel load m*g/4 (N): the derived default of ``fz_nominal``."""
    return mass * g / 4.0


def with_nominal_load(p: TireParams, fz0) -> TireParams:
    """``p`` with the effective nominal load FNOMIN*LFZO set to ``fz0`` (N)."""
    return p.replace(fz_nominal=fz0)


# ----------------------------------------------------------------------------------------------------------------
# internals

def _check(p):
    if p.fz_nominal is None:
        raise ValueError("TireParams.fz_nominal is None: resolve it (with_nominal_load(p, static_wheel_load(m)))")


def _load(p, fz):
    """(fz_c, fz_eval, dfz, lifted): C1-clamped load, load for the MF shape, normalised load change, lift flag."""
    fz0 = p.fz_nominal
    w = p.fz_min_frac * fz0                     # fz_min: ramp width and MF evaluation floor
    x = jnp.clip(fz, 0.0, w)
    ramp = x * x * (2.0 * w - x) / (w * w)      # C1 cubic: 0, slope 0 at 0; w, slope 1 at w; <= x
    fz_c = jnp.where(fz >= w, fz, ramp)
    fz_eval = jnp.maximum(fz_c, w)
    dfz = (fz_eval - fz0) / fz0
    lifted = jnp.where(fz < w, 1.0, 0.0).astype(fz_c.dtype)
    return fz_c, fz_eval, dfz, lifted


def _mf_x(p, kappa, dfz):
    """Longitudinal MF: (mux, u = sin term, C*theta, dphi/dkappa/(1+phi^2)*C) with Fx0 = mux*fz_c*u."""
    cx = p.PCX1
    mux = (p.PDX1 + p.PDX2 * dfz) * p.mu_road
    ex = jnp.minimum(p.PEX1 + p.PEX2 * dfz + p.PEX3 * dfz * dfz, 1.0)
    bx = (p.PKX1 + p.PKX2 * dfz) * jnp.exp(p.PKX3 * dfz) / (cx * mux)   # Kx/(Cx Dx): Fz cancels
    bk = bx * kappa
    atan_bk = jnp.arctan(bk)
    phi = bk - ex * (bk - atan_bk)
    c_theta = cx * jnp.arctan(phi)
    u = jnp.sin(c_theta)
    # d(C*atan(phi))/dkappa, for dfx_dkappa
    dct = cx * bx * (1.0 - ex + ex / (1.0 + bk * bk)) / (1.0 + phi * phi)
    return mux, u, c_theta, dct


def _mf_y(p, alpha, fz_eval, dfz):
    """Lateral MF: (muy, v = sin term, C*theta) with Fy0 = muy*fz_c*v; v has the sign of -alpha."""
    cy = p.PCY1
    muy = (p.PDY1 + p.PDY2 * dfz) * p.mu_road
    ey = jnp.minimum(p.PEY1 + p.PEY2 * dfz, 1.0)
    t = fz_eval / (p.PKY2 * p.fz_nominal)
    # By = Ky/(Cy Dy), Ky = |PKY1| Fz0 sin(2 atan t) = |PKY1| Fz0 2t/(1+t^2); Fz cancels against Dy = muy*Fz
    by = 2.0 * jnp.abs(p.PKY1) / (p.PKY2 * (1.0 + t * t) * cy * muy)
    ba = -by * alpha                            # restoring sign: Fy opposite to alpha
    phi = ba - ey * (ba - jnp.arctan(ba))
    c_theta = cy * jnp.arctan(phi)
    return muy, jnp.sin(c_theta), c_theta


def _root(r, e):
    """Normalised guarded sqrt: (sqrt(max(r,0)+e^2) - e)/(sqrt(1+e^2) - e); 0 at 0, 1 at 1, <= sqrt(r)."""
    n = math.sqrt(1.0 + e * e) - e
    return (jnp.sqrt(jnp.maximum(r, 0.0) + e * e) - e) / n


# ----------------------------------------------------------------------------------------------------------------
# public

def pure_fx(p: TireParams, kappa, fz):
    """Pure longitudinal force Fx0(kappa, Fz) (N), PAC2002 camber 0, symmetric; sign of kappa."""
    _check(p)
    fz_c, _, dfz, _ = _load(p, fz)
    mux, u, _, _ = _mf_x(p, kappa, dfz)
    return mux * fz_c * u


def pure_fy(p: TireParams, alpha, fz):
    """Pure lateral force Fy0(alpha, Fz) (N), PAC2002 camber 0, symmetric; sign opposite to alpha."""
    _check(p)
    fz_c, fz_eval, dfz, _ = _load(p, fz)
    muy, v, _ = _mf_y(p, alpha, fz_eval, dfz)
    return muy * fz_c * v


def combined_forces(p: TireParams, kappa, alpha, fz, *, root_eps=1e-3, den_eps=1e-6) -> TireForces:
    """Combined-slip forces by the paper's ellipses (eq. 13, corrected eq. 14) on PAC2002 pure slip.

    ``root_eps`` and ``den_eps`` are the guards of the square root and of the 0/0 at the double peak (module
    docstring). Broadcasts over kappa, alpha, fz (e.g. shape (4,)).
    """
    _check(p)
    fz_c, fz_eval, dfz, lifted = _load(p, fz)
    mux, u, c_theta_x, dct = _mf_x(p, kappa, dfz)
    muy, v, c_theta_y = _mf_y(p, alpha, fz_eval, dfz)
    fx_max = mux * fz_c
    fy_max = muy * fz_c
    cos_x = jnp.cos(c_theta_x)
    cos_y = jnp.cos(c_theta_y)
    # 1 - u^2 and 1 - v^2 as cos^2 of the MF angles: full relative precision near the peaks (float32), and
    # cos_x is needed for dfx_dkappa anyway
    a = cos_x * cos_x                           # lateral capacity left by the longitudinal slip (ellipse 12)
    b = cos_y * cos_y                           # longitudinal capacity left by the lateral slip (ellipse 11)
    u2 = u * u
    den = a + u2 * b + 2.0 * den_eps            # 1 - u^2 v^2, regularised
    k = (1.0 + 2.0 * den_eps) / (1.0 + den_eps)  # makes the pure-slip limits exact
    rx = k * (b + den_eps) / den
    ry = k * (a + den_eps) / den
    sx = _root(rx, root_eps)
    sy = _root(ry, root_eps)
    fx = fx_max * u * sx                        # paper eq. 13
    fy = fy_max * v * sy                        # paper eq. 14 (corrected, SPEC §10)
    # d fx/d kappa = fx_max * dtheta/dk * cos * (sx + u * dsx/drx * drx/dtheta / cos),
    # d den/d theta = -2 u cos (1 - b)  =>  drx/dtheta = 2 u cos (1 - b) rx / den
    dsx_drx = 0.5 / ((math.sqrt(1.0 + root_eps ** 2) - root_eps) * jnp.sqrt(jnp.maximum(rx, 0.0) + root_eps ** 2))
    dfx = fx_max * dct * cos_x * (sx + 2.0 * u2 * (1.0 - b) * dsx_drx * rx / den)
    return TireForces(fx=fx, fy=fy, dfx_dkappa=dfx, fx_max=fx_max, fy_max=fy_max, lifted=lifted)


def slip(vx_wheel, vy_wheel, omega, radius, v_eps=0.5):
    """Slip ratio and slip angle from the wheel-centre velocity in the wheel frame and the spin speed.

    ``kappa = (omega*R - vx)/sqrt(vx^2 + v_eps^2)``, ``alpha = arctan(vy/sqrt(vx^2 + v_eps^2))`` (ISO/TYDEX:
    alpha > 0 when the centre slides left; see the module docstring). Zero and NaN-free (values and gradients)
    at rest.
    """
    vref = smooth_abs(vx_wheel, v_eps)
    kappa = (omega * radius - vx_wheel) / vref
    alpha = jnp.arctan(vy_wheel / vref)
    return kappa, alpha


def slip_power(fx, fy, vx_wheel, vy_wheel, omega, radius):
    """Power dissipated by tyre slip (W), >= 0 for forces from combined_forces(slip(...)).

    The contact patch slides at (vx - omega*R, vy); the road's force does work Fx*(vx - omega*R) + Fy*vy on it,
    so the dissipated power is ``Fx*(omega*R - vx) - Fy*vy``.
    """
    return fx * (omega * radius - vx_wheel) - fy * vy_wheel


def steady_slip(p: TireParams, fx, fz, iterations: int = 2):
    """Slip ratio at which the pure longitudinal force is ``fx`` at load ``fz`` (the steady slip of a wheel rolling
    without spin-up, for the quasi-static model), and the force actually carried, ``fx`` clipped to 98 % of the peak
    ``mux*Fz`` (the rising branch of the curve).

    The inverse of the pure MF curve ``Fx = D sin(C atan(phi))``, ``phi = B k - E (B k - atan(B k))``: ``phi`` in
    closed form from the force, then ``B k`` from ``phi`` by ``iterations`` Newton steps from ``B k = phi`` (the
    residual is monotone for E < 1; slope floored at 0.05)."""
    _check(p)
    fz_c, _, dfz, _ = _load(p, fz)
    cx = p.PCX1
    mux = (p.PDX1 + p.PDX2 * dfz) * p.mu_road
    ex = jnp.minimum(p.PEX1 + p.PEX2 * dfz + p.PEX3 * dfz * dfz, 1.0)
    bx = (p.PKX1 + p.PKX2 * dfz) * jnp.exp(p.PKX3 * dfz) / (cx * mux)
    peak = mux * fz_c
    target = jnp.clip(fx, -0.98 * peak, 0.98 * peak)
    ratio = target / jnp.maximum(peak, _PEAK_FLOOR)
    phi = jnp.tan(jnp.arcsin(ratio) / cx)
    y = phi
    for _ in range(iterations):
        y = y - (y - ex * (y - jnp.arctan(y)) - phi) / jnp.maximum(1.0 - ex * y * y / (1.0 + y * y), 0.05)
    return y / bx, target
