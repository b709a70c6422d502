"""Tyre model: PAC2002 pure slip, ellipse combined slip (paper eqs. 13, 14 corrected), slip kinematics, signs."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

from hydrojax.components import tire
from hydrojax.components.tire import (TireForces, TireParams, combined_forces, pure_fx, pure_fy, slip, slip_power,
                                      static_wheel_load, with_nominal_load)
from hydrojax.design import tire_from_file
from hydrojax.io import tires
from hydrojax.io.package import load_json
from tests.helpers import assert_vmap_equals_loop, cast, stack

MASS = 3629.0
FZ0 = static_wheel_load(MASS)          # ~8897 N, SPEC §6


@pytest.fixture(scope="module")
def p():
    return with_nominal_load(tire_from_file(), FZ0)


_combined = jax.jit(combined_forces)
_pure_fx = jax.jit(pure_fx)
_pure_fy = jax.jit(pure_fy)
_dfx0 = jax.jit(jax.grad(pure_fx, 1))
_dfy0 = jax.jit(jax.grad(pure_fy, 1))


# ---------------------------------------------------------------------------------------------------- parameters

def test_params_from_file_and_defaults(p):
    coef = load_json(tires.TIRE_FILE)["coefficients"]
    for name in tire._COEFS:
        assert getattr(p, name) == coef[name]
        assert getattr(TireParams(), name) == coef[name]          # class defaults are the file's values
    assert set(tire.SHIPPED) == set(tire._COEFS) | {"UNLOADED_RADIUS"}     # the defaults are written, not read
    assert TireParams().unloaded_radius == coef["UNLOADED_RADIUS"]
    assert p.unloaded_radius == coef["UNLOADED_RADIUS"] and p.radius == 0.39 and p.mu_road == 0.9
    assert abs(p.fz_nominal - 8897.08) < 0.01                      # m*g/4 at 3629 kg
    assert tire_from_file(mu_road=0.5).mu_road == 0.5
    with pytest.raises(ValueError, match="fz_nominal"):
        pure_fx(TireParams(), 0.1, 8000.0)
    # TireParams is a pytree: the coefficients and the scalings are leaves (vmap/grad-able)
    assert len(jax.tree_util.tree_leaves(p)) == len(tire._COEFS) + 6


# ---------------------------------------------------------------------------------------------------- pure slip

def _mf_peak_slip(C, B, E):
    """Closed-form MF peak condition C*atan(phi) = pi/2, phi = (1-E)x + E atan(x), solved for slip = x/B."""
    target = math.tan(math.pi / (2.0 * C))
    x = brentq(lambda x: (1.0 - E) * x + E * math.atan(x) - target, 0.0, 100.0, xtol=1e-14)
    return x / B


@pytest.mark.parametrize("load, mu", [(1.0, 0.9), (1.6, 0.9), (0.6, 0.5)])
def test_peak_friction_and_peak_slip(p, load, mu):
    q = p.replace(mu_road=mu)
    fz = load * FZ0
    dfz = load - 1.0
    # analytic MF values of the coefficient set (camber 0, shifts 0)
    mux = (q.PDX1 + q.PDX2 * dfz) * mu
    muy = (q.PDY1 + q.PDY2 * dfz) * mu
    ex = q.PEX1 + q.PEX2 * dfz + q.PEX3 * dfz ** 2
    ey = q.PEY1 + q.PEY2 * dfz
    kx = fz * (q.PKX1 + q.PKX2 * dfz) * math.exp(q.PKX3 * dfz)
    ky = abs(q.PKY1) * FZ0 * math.sin(2.0 * math.atan(fz / (q.PKY2 * FZ0)))
    kappa_pk = _mf_peak_slip(q.PCX1, kx / (q.PCX1 * mux * fz), ex)
    alpha_pk = _mf_peak_slip(q.PCY1, ky / (q.PCY1 * muy * fz), ey)
    # brute force on a grid of step 1e-6 (kappa) / 1e-6 rad (alpha)
    dk = 1e-6
    ks = jnp.arange(0.0, 0.4, dk)
    fx = np.asarray(_pure_fx(q, ks, fz))
    fy = np.asarray(_pure_fy(q, -ks, fz))                          # Fy > 0 for alpha < 0
    i, j = int(np.argmax(fx)), int(np.argmax(fy))
    # peak value = D = mu*Fz exactly (sin reaches 1 between grid points; the flat top loses < 1e-9 relative)
    np.testing.assert_allclose(fx[i] / fz, mux, rtol=1e-9)
    np.testing.assert_allclose(fy[j] / fz, muy, rtol=1e-9)
    # peak location: within one grid step (float64 rounding moves argmax of the flat top by ~1e-9 only)
    assert abs(float(ks[i]) - kappa_pk) <= dk, (float(ks[i]), kappa_pk)
    assert abs(float(ks[j]) - alpha_pk) <= dk, (float(ks[j]), alpha_pk)
    # the combined model's fx_max/fy_max are those peaks
    f = _combined(q, 0.0, 0.0, fz)
    np.testing.assert_allclose([f.fx_max, f.fy_max], [fx[i], fy[j]], rtol=1e-9)
    # slip stiffnesses at the origin: dFx0/dkappa = Kx, dFy0/dalpha = -|Ky| (restoring sign); autodiff exact
    np.testing.assert_allclose(_dfx0(q, 0.0, fz), kx, rtol=1e-12)
    np.testing.assert_allclose(_dfy0(q, 0.0, fz), -ky, rtol=1e-12)
    if load == 1.0 and mu == 0.9:
        print(f"\nnominal: mux={fx[i]/fz:.6f} (PDX1*mu={mux:.6f}) muy={fy[j]/fz:.6f} (PDY1*mu={muy:.6f}); "
              f"kappa_pk brute={float(ks[i]):.6f} closed={kappa_pk:.6f}; alpha_pk brute={float(ks[j]):.6f} "
              f"closed={alpha_pk:.6f} rad")


def test_symmetry(p):
    # shifts and PEX4/PEY3 zeroed: exactly odd in the slip (tolerance: float64 rounding of atan/sin, 1e-12 rel)
    s = jnp.linspace(0.0, 1.0, 101)
    fz = jnp.array([0.3, 1.0, 2.0])[:, None] * FZ0
    np.testing.assert_allclose(_pure_fx(p, -s, fz), -_pure_fx(p, s, fz), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(_pure_fy(p, -s, fz), -_pure_fy(p, s, fz), rtol=1e-12, atol=1e-9)
    a, b = _combined(p, s, 0.1, fz), _combined(p, -s, -0.1, fz)
    np.testing.assert_allclose(b.fx, -a.fx, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(b.fy, -a.fy, rtol=1e-12, atol=1e-9)
    c = _combined(p, s, -0.1, fz)                                  # fx even in alpha, fy odd
    np.testing.assert_allclose(c.fx, a.fx, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(c.fy, -a.fy, rtol=1e-12, atol=1e-9)


# ---------------------------------------------------------------------------------------------------- combined slip

def test_pure_slip_limits(p):
    s = jnp.linspace(-1.0, 1.0, 401)
    fz = jnp.array([0.01, 0.05, 0.3, 1.0, 2.5])[:, None] * FZ0      # lifted, at fz_min, light, nominal, heavy
    # kappa = 0: combined = pure lateral, fx = 0; alpha = 0: combined = pure longitudinal, fy = 0.
    # The guards are normalised so these limits are exact; tolerance = float64 rounding (1e-12 relative).
    f = _combined(p, 0.0, s, fz)
    np.testing.assert_allclose(f.fy, _pure_fy(p, s, fz), rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(f.fx, 0.0)
    f = _combined(p, s, 0.0, fz)
    np.testing.assert_allclose(f.fx, _pure_fx(p, s, fz), rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(f.fy, 0.0)
    err = float(jnp.max(jnp.abs(f.fx - _pure_fx(p, s, fz)) / f.fx_max))
    print(f"\npure-slip limit: max |fx - fx0|/fxmax = {err:.2e}")


def test_friction_ellipse_dense_grid(p):
    # dense grid including the peaks, the double peak and a lifted / clamped range of loads
    k = jnp.concatenate([jnp.linspace(-1.0, 1.0, 161), jnp.linspace(0.05, 0.2, 61)])
    a = jnp.concatenate([jnp.linspace(-0.6, 0.6, 121), jnp.linspace(0.05, 0.25, 61)])
    fz = jnp.array([-500.0, 0.0, 100.0, 0.05 * FZ0, 0.5 * FZ0, FZ0, 1.7 * FZ0, 2.5 * FZ0])
    K, A, F = jnp.meshgrid(k, a, fz, indexing="ij")
    f = _combined(p, K, A, F)
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.where(np.asarray(f.fx_max) > 0,
                     (np.asarray(f.fx) / np.asarray(f.fx_max)) ** 2 + (np.asarray(f.fy) / np.asarray(f.fy_max)) ** 2,
                     0.0)
    # bound: the 0/0 regularisation can exceed the ellipse by den_eps/2 = 5e-7 at the double peak; +1e-12 rounding
    assert float(e.max()) <= 1.0 + 5e-7 + 1e-12, float(e.max())
    # combined forces never exceed the pure ones
    assert bool(jnp.all(jnp.abs(f.fx) <= jnp.abs(_pure_fx(p, K, F)) * (1 + 1e-12) + 1e-9))
    assert bool(jnp.all(jnp.abs(f.fy) <= jnp.abs(_pure_fy(p, A, F)) * (1 + 1e-12) + 1e-9))
    print(f"\nfriction ellipse: max (fx/fxmax)^2+(fy/fymax)^2 = {float(e.max()):.9f} over {e.size} points")


def test_combined_is_intersection_of_ellipses(p):
    # with the guards made tiny, (fx, fy) lies on both ellipses, paper eqs. 11 and 12 (this checks eq. 13 and the
    # corrected eq. 14). Residual tolerance 1e-6: guards e^2 = 1e-18, h = 1e-12 over D >= ~1e-4 on this grid.
    k = jnp.linspace(0.01, 0.3, 30)[:, None]
    a = jnp.linspace(0.01, 0.3, 30)[None, :]
    fz = 1.2 * FZ0
    f = jax.jit(lambda *x: combined_forces(*x, root_eps=1e-9, den_eps=1e-12))(p, k, a, fz)
    fxk, fya = _pure_fx(p, k, fz), _pure_fy(p, a, fz)
    r11 = (f.fx / f.fx_max) ** 2 + (f.fy / fya) ** 2 - 1.0        # eq. 11: constant slip angle
    r12 = (f.fx / fxk) ** 2 + (f.fy / f.fy_max) ** 2 - 1.0        # eq. 12: constant slip ratio
    assert float(jnp.max(jnp.abs(r11))) < 1e-6 and float(jnp.max(jnp.abs(r12))) < 1e-6


def test_dfx_dkappa_matches_autodiff(p):
    rng = np.random.default_rng(0)
    n = 2000
    k = jnp.asarray(rng.uniform(-1.0, 1.0, n))
    a = jnp.asarray(rng.uniform(-0.6, 0.6, n))
    fz = jnp.asarray(rng.uniform(-0.1, 2.5, n) * FZ0)
    f = _combined(p, k, a, fz)
    g = jax.jit(jax.vmap(jax.grad(lambda k_, a_, z_: combined_forces(p, k_, a_, z_).fx)))(k, a, fz)
    # same expression differentiated two ways: float64 rounding, 1e-9 relative of the slip stiffness scale
    np.testing.assert_allclose(f.dfx_dkappa, g, rtol=1e-9, atol=1e-9 * FZ0)
    # at the origin it is the slip stiffness Kx = BCD = PKX1*Fz at nominal load
    np.testing.assert_allclose(_combined(p, 0.0, 0.0, FZ0).dfx_dkappa, p.PKX1 * FZ0, rtol=1e-12)


# ---------------------------------------------------------------------------------------------------- load

def test_zero_and_negative_load(p):
    fzmin = p.fz_min_frac * FZ0
    fz = jnp.array([-1e4, -1.0, 0.0, 1e-6, 1.0, 0.5 * fzmin, fzmin * (1 - 1e-9), fzmin, 2 * fzmin, FZ0])
    f = _combined(p, 0.1, 0.1, fz)
    for x in (f.fx, f.fy, f.dfx_dkappa, f.fx_max, f.fy_max):
        assert bool(jnp.all(jnp.isfinite(x)))
    np.testing.assert_array_equal(f.lifted, [1, 1, 1, 1, 1, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(f.fx[:3], 0.0)                   # Fz <= 0: exactly no force
    np.testing.assert_array_equal(f.fy[:3], 0.0)
    # Fz -> 0+: the C1 ramp gives fz_c ~ Fz^2 * 2/fz_min, so forces ~1e-15 N at 1e-6 N and < 1e-2 N at 1 N
    assert float(jnp.max(jnp.abs(f.fx[3:5]))) < 1e-2 and float(jnp.max(jnp.abs(f.fy[3:5]))) < 1e-2
    # continuous across fz_min (ramp meets the identity there): 1e-9 relative step -> ~1e-8 relative change
    np.testing.assert_allclose(f.fx[6], f.fx[7], rtol=1e-7)
    # gradients w.r.t. (kappa, alpha, fz) finite at and below zero load, and at rest with zero load
    def out(k_, a_, z_):
        r = combined_forces(p, k_, a_, z_)
        return jnp.stack([r.fx, r.fy, r.dfx_dkappa])
    # at (kappa, alpha) = (0.1, 0.1) over the loads above, and at zero slip (at rest) with zero load
    ks = jnp.concatenate([jnp.full_like(fz, 0.1), jnp.zeros(1)])
    zs = jnp.concatenate([fz, jnp.zeros(1)])
    jac = jax.jit(jax.vmap(jax.jacfwd(out, argnums=(0, 1, 2))))(ks, ks, zs)
    for j in jax.tree_util.tree_leaves(jac):
        assert bool(jnp.all(jnp.isfinite(j)))


# ---------------------------------------------------------------------------------------------------- slip

def _wheel(p, vx, vy, omega, fz):
    kappa, alpha = slip(vx, vy, omega, p.radius, p.v_eps)
    f = combined_forces(p, kappa, alpha, fz)
    return kappa, alpha, f


def test_slip_signs(p):
    R = p.radius
    vx = 20.0
    # braking: omega*R < vx -> kappa < 0 and fx < 0; driving: the opposite
    k, a, f = _wheel(p, vx, 0.0, 0.9 * vx / R, FZ0)
    assert float(k) < 0 and float(f.fx) < 0 and float(a) == 0.0 and float(f.fy) == 0.0
    k, a, f = _wheel(p, vx, 0.0, 1.1 * vx / R, FZ0)
    assert float(k) > 0 and float(f.fx) > 0
    # free rolling: no slip, no force
    k, a, f = _wheel(p, vx, 0.0, vx / R, FZ0)
    assert abs(float(k)) < 1e-15 and abs(float(f.fx)) < 1e-9
    # sliding left (vy > 0): alpha > 0, restoring fy < 0; sliding right: fy > 0
    k, a, f = _wheel(p, vx, 1.0, vx / R, FZ0)
    assert float(a) > 0 and float(f.fy) < 0
    k, a, f = _wheel(p, vx, -1.0, vx / R, FZ0)
    assert float(a) < 0 and float(f.fy) > 0
    # reversing and braking (|omega R| < |vx|, vx < 0): fx > 0 opposes the motion; sliding left still fy < 0
    k, a, f = _wheel(p, -5.0, 0.3, -0.9 * 5.0 / R, FZ0)
    assert float(k) > 0 and float(f.fx) > 0 and float(f.fy) < 0
    # magnitudes at speed: kappa = (omega R - vx)/sqrt(vx^2 + v_eps^2), rel. error v_eps^2/(2 vx^2) vs the textbook
    k, a, _ = _wheel(p, vx, 1.0, 0.9 * vx / R, FZ0)
    np.testing.assert_allclose(k, -0.1, rtol=p.v_eps ** 2 / (2 * vx ** 2) * 1.01)
    np.testing.assert_allclose(a, math.atan(1.0 / vx), rtol=p.v_eps ** 2 / (2 * vx ** 2) * 1.01)


def test_at_rest_zero_and_finite_gradients(p):
    def out(vx, vy, omega, fz):
        k, a, f = _wheel(p, vx, vy, omega, fz)
        return jnp.stack([k, a, f.fx, f.fy, f.dfx_dkappa, slip_power(f.fx, f.fy, vx, vy, omega, p.radius)])
    @jax.jit
    def everything(q, fz):
        y = out(0.0, 0.0, 0.0, fz)
        jac = jax.jacfwd(out, argnums=(0, 1, 2, 3))(0.0, 0.0, 0.0, fz)
        jp = jax.grad(lambda q_: _wheel(q_, 0.0, 0.0, 0.0, fz)[2].fx)(q)    # w.r.t. every tyre parameter
        return y, jac, jp

    y, jac, jp = jax.jit(jax.vmap(everything, in_axes=(None, 0)))(p, jnp.array([FZ0, 0.0]))   # loaded, and lifted
    np.testing.assert_array_equal(y[:, jnp.array([0, 1, 2, 3, 5])], 0.0)  # truck at rest stays at rest
    assert bool(jnp.all(jnp.isfinite(y)))
    for j in jax.tree_util.tree_leaves((jac, jp)):
        assert bool(jnp.all(jnp.isfinite(j)))


def test_slip_power_nonnegative(p):
    rng = np.random.default_rng(1)
    n = 20000
    vx = rng.uniform(-30, 30, n) * rng.choice([1.0, 1e-2, 1e-4], n)   # include crawling speeds
    vy = rng.uniform(-5, 5, n) * rng.choice([1.0, 1e-2, 0.0], n)
    omega = (vx + rng.normal(0, 3, n) * rng.choice([1.0, 1e-2, 0.0], n)) / p.radius
    fz = rng.uniform(-0.2, 2.5, n) * FZ0
    args = [jnp.asarray(x) for x in (vx, vy, omega, fz)]
    _, _, f = jax.jit(lambda *a: _wheel(p, *a))(*args)
    # each term is >= 0 (fx has the sign of omega R - vx, fy the sign of -vy), so the sum is >= 0 exactly
    lon = f.fx * (args[2] * p.radius - args[0])
    lat = -f.fy * args[1]
    assert bool(jnp.all(lon >= 0.0)) and bool(jnp.all(lat >= 0.0))
    pw = slip_power(f.fx, f.fy, args[0], args[1], args[2], p.radius)
    assert float(jnp.min(pw)) >= 0.0
    np.testing.assert_allclose(pw, lon + lat, rtol=1e-14)


# ---------------------------------------------------------------------------------------------------- batching

def test_vmap_over_params_equals_loop_float32(p):
    n = 5
    ps = [p.replace(mu_road=mu, fz_nominal=fz0)
          for mu, fz0 in zip([0.3, 0.5, 0.7, 0.9, 1.1], [6000.0, 7500.0, 8897.0, 10000.0, 12000.0])]
    pb = cast(stack(ps), jnp.float32)
    k = cast(jnp.tile(jnp.array([0.05, -0.1, 0.2, 0.0]), (n, 1)), jnp.float32)          # (n, 4) wheels
    a = cast(jnp.tile(jnp.array([0.02, 0.1, -0.05, 0.3]), (n, 1)), jnp.float32)
    fz = cast(jnp.tile(jnp.array([9000.0, 300.0, 7000.0, -50.0]), (n, 1)), jnp.float32)
    # float32: vmapped vs looped may differ by fused-op rounding, rtol 1e-5 (~100 ulp); atol for exact zeros
    assert_vmap_equals_loop(combined_forces, (pb, k, a, fz), n, rtol=1e-5, atol=1e-3)
    batched = jax.jit(jax.vmap(combined_forces))
    out = batched(pb, k, a, fz)
    assert isinstance(out, TireForces)
    assert all(x.dtype == jnp.float32 and x.shape == (n, 4) for x in jax.tree_util.tree_leaves(out))
    # float32 and float64 agree to float32 precision (1e-4 relative of the peak force scale)
    out64 = batched(stack(ps), k.astype(jnp.float64), a.astype(jnp.float64),
                                      fz.astype(jnp.float64))
    np.testing.assert_allclose(out.fx, out64.fx, rtol=1e-4, atol=1e-4 * FZ0)
    np.testing.assert_allclose(out.fy, out64.fy, rtol=1e-4, atol=1e-4 * FZ0)


POINTS = [(0.05, 0.03, 1.0), (0.15, 0.08, 1.4), (-0.3, -0.2, 0.7), (0.02, 0.25, 0.3)]
NAMES = ("mu_road", "fz_nominal", "kappa", "alpha", "fz")


def _outputs(p, x):
    """(fx, fy, dfx_dkappa) as a function of x = (mu_road, fz_nominal, kappa, alpha, fz)."""
    q = p.replace(mu_road=x[0], fz_nominal=x[1])
    r = combined_forces(q, x[2], x[3], x[4])
    return jnp.stack([r.fx, r.fy, r.dfx_dkappa])


def test_gradients_match_finite_differences(p):
    # float64 central differences, relative step 1e-4: truncation ~1e-8 relative, rounding ~1e-12; tolerance 1e-4
    # relative (as SPEC §8) of max(|fd|, 1e-6 * |output| / |x|) so an exactly-zero derivative does not demand 0/0.
    # Points avoid the kinks (the MF evaluation floor fz_min, the double peak).
    jac_fn = jax.jit(jax.vmap(jax.jacfwd(lambda x: _outputs(p, x))))
    out_fn = jax.jit(jax.vmap(lambda x: _outputs(p, x)))
    x0 = np.array([[p.mu_road, p.fz_nominal, k, a, load * FZ0] for k, a, load in POINTS])
    jac = np.asarray(jac_fn(jnp.asarray(x0)))                       # (points, outputs, inputs)
    h = 1e-4 * np.abs(x0)                                           # rel. step (as tests.helpers.central_fd)
    worst = 0.0
    for j, name in enumerate(NAMES):
        dx = np.zeros_like(x0)
        dx[:, j] = h[:, j]
        fd = (np.asarray(out_fn(jnp.asarray(x0 + dx))) - np.asarray(out_fn(jnp.asarray(x0 - dx)))) / (2 * h[:, j:j + 1])
        y0 = np.asarray(out_fn(jnp.asarray(x0)))
        scale = np.maximum(np.abs(fd), 1e-6 * np.abs(y0) / np.abs(x0[:, j:j + 1]))
        err = np.abs(jac[:, :, j] - fd) / scale
        worst = max(worst, float(err.max()))
        assert np.all(err <= 1e-4), (name, jac[:, :, j], fd)
    print(f"\ngradients vs central FD: worst relative error {worst:.2e}")


def test_steady_slip_inverts_the_pure_curve(p):
    """The quasi-static model's steady slip: the slip at which the pure longitudinal force is the one asked, on the
    rising branch, the force clipped to 98 % of the peak."""
    fz = np.array([2000.0, 6000.0, 12000.0])
    peak = np.asarray(tire.combined_forces(p, 0.0 * fz, 0.0 * fz, fz).fx_max)
    for frac in (0.0, 0.02, 0.3, 0.7, -0.5, -0.9):
        kappa, carried = tire.steady_slip(p, frac * peak, fz)
        np.testing.assert_allclose(carried, frac * peak)
        np.testing.assert_allclose(tire.pure_fx(p, kappa, fz), frac * peak, rtol=1e-6, atol=1e-6)
        assert np.all(np.sign(kappa) == np.sign(frac))
    kappa, carried = tire.steady_slip(p, 1.5 * peak, fz)               # beyond the peak: what the tyre carries
    np.testing.assert_allclose(carried, 0.98 * peak)
    np.testing.assert_allclose(tire.pure_fx(p, kappa, fz), 0.98 * peak, rtol=1e-2)
    peak_kappa = np.asarray(tire.combined_forces(p, kappa, 0.0 * fz, fz).dfx_dkappa)
    assert np.all(peak_kappa > 0.0)                                  # still on the rising branch
