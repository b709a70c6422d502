"""Variable over-center bent-axis pump/motor characterised by its loss flow and loss torque (SPEC §3.2).

Sign convention (four quadrants). Inputs: displacement factor ``x`` in [-1, 1], shaft speed ``omega`` (rad/s, either
sign), pressure difference ``dp = p_HP - p_LP`` (Pa, normally > 0). Outputs:

- ``q_hp``: flow drawn from the HP port (m^3/s); the same flow returns to the LP port (leakage ends up there too).
  ``q_hp > 0``: the machine draws oil from the HP rail; ``q_hp < 0``: it delivers oil into the HP rail.
- ``t_shaft``: torque the machine exerts on its shaft, positive in the direction of positive ``omega`` (N m).

Ideal flow ``x*d*omega`` and ideal torque ``x*d*dp`` (paper eqs. 2, 4; d = D/(2*pi) m^3/rad). With ``x*omega > 0``
the machine **motors** (draws HP oil, delivers shaft power ``t_shaft*omega > 0``); with ``x*omega < 0`` it **pumps**
(absorbs shaft power, delivers oil into HP). So for ``omega > 0``: x > 0 motoring, x < 0 pumping; for ``omega < 0``
it is the other way round. Losses enter as

    q_hp    = x*d*omega + q_loss(|x|, |omega|, dp)            (leakage always HP -> LP)
    t_shaft = x*d*dp    - smooth_sign(omega)*t_loss(|x|, |omega|, dp)   (losses oppose rotation)

and the power lost in the machine, ``p_loss = q_hp*dp - t_shaft*omega = q_loss*dp + smooth_sign(omega)*omega*t_loss``,
is >= 0 in every quadrant (for dp < 0, a state the truck should not reach, q_loss is extended oddly in dp and t_loss
uses |dp|, so the inequality still holds).

Loss models (static ``loss_model``):

- ``"analytic"`` (default): Wilson / McCandlish-Dorey, evaluated in the graph from D (differentiable w.r.t. D):
  ``q_loss = Cs*d*dp/mu + |x|*|omega|*d*dp/beta + Cst*d^(2/3)*sqrt(2*dp/rho)``,
  ``t_loss = Cv*d*mu*|omega| + Cf*d*|dp| + Ch*|x|*rho*d^(5/3)*omega^2/2``.
  |x| and |omega| are ``smooth_abs`` (offsets ``eps_x``, ``eps_omega``), the sqrt is ``safe_sqrt``, so x = 0,
  omega = 0 and dp = 0 give finite values and gradients (a spinning unit at x = 0 still has drag and leakage).
- ``"table"``: trilinear interpolation of measured-style 3-D grids of q_loss and t_loss over (|x|, |omega|, |dp|) for
  one displacement D_table (:class:`LossTable`). At another D both losses are scaled by D/D_table. That is exact for the
  terms linear in d (Cs, compressibility, Cv, Cf) but not for the Cst term (~ d^(2/3)) nor the Ch term (~ d^(5/3)):
  one normalised table does not serve every displacement exactly (see the component report for the size of it).

Hot path: :func:`prepare` computes the per-design constants (d, d^(2/3), d^(5/3), mu, the lumped coefficients) once;
pass its result as ``c=`` to :func:`evaluate`, :func:`losses` and :func:`x_for_torque` inside a scan. Per call the
analytic model costs three square roots and one division.
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from ..numerics import lag_step, safe_mask, safe_sqrt, smooth_abs
from ..params import param, pytree_dataclass, state, static
from ..tables import RegularTable, interp, make_table
from ..units import CC, MPA, RPM

__all__ = ["LOSS_SETS", "LOSS_MODELS", "PumpMotorParams", "LossTable", "PumpMotorPrepared", "PumpMotorOut",
           "LossParts", "Efficiencies", "loss_set", "pump_motor_params", "rated_speed", "rated_speed_for", "prepare",
           "losses", "evaluate", "loss_parts", "x_for_torque", "actuator_step", "efficiencies",
           "loss_table_from_arrays"]

# Wilson / McCandlish-Dorey loss coefficients (dimensionless), SPEC §3.2.
LOSS_SETS = {
    # 107 cc/rev variable axial-piston unit, University of Wisconsin-Madison fit credited to Pourmovahed et al. 1992b
    # (secondary source: public research code, docs/model.md section 4): peak ~95 %, collapsing below x = 0.2.
    "pourmovahed_uw": dict(c_s=1.04e-9, c_st=1.2e-5, c_v=1.53e5, c_f=4.8e-3, c_h=0.0),
    # The same unit's manufacturer-data fit, same secondary source: peak ~90 %.
    "manufacturer": dict(c_s=4.26e-9, c_st=0.0, c_v=2.35e4, c_f=0.0537, c_h=53.6),
}
LOSS_MODELS = ("analytic", "table")


def loss_set(name: str) -> dict:
    """The loss coefficients of a named set as a dict of :class:`PumpMotorParams` field names -> values."""
    if name not in LOSS_SETS:
        raise ValueError(f"unknown pump/motor loss set {name!r}; valid: {', '.join(sorted(LOSS_SETS))}")
    return dict(LOSS_SETS[name])


@pytree_dataclass
class LossTable:
    """Loss flow and loss torque on one regular grid over (|x|, |omega| rad/s, |dp| Pa), for displacement D_table."""
    q_loss: RegularTable           # m^3/s
    t_loss: RegularTable           # N m
    displacement: float = param(55.0 * CC, "m^3/rev", 1e-6, 1e-3, "displacement the table was measured at")


@pytree_dataclass
class PumpMotorParams:
    """One pump/motor: size, loss model, oil, limits and displacement actuator."""
    displacement: float = param(55.0 * CC, "m^3/rev", 5.0 * CC, 500.0 * CC, "maximum displacement D")
    c_s: float = param(LOSS_SETS["pourmovahed_uw"]["c_s"], "-", 0.0, 1e-7, "laminar leakage coefficient Cs")
    c_st: float = param(LOSS_SETS["pourmovahed_uw"]["c_st"], "-", 0.0, 1e-3, "turbulent (orifice) leakage Cst")
    c_v: float = param(LOSS_SETS["pourmovahed_uw"]["c_v"], "-", 0.0, 1e7, "viscous drag coefficient Cv")
    c_f: float = param(LOSS_SETS["pourmovahed_uw"]["c_f"], "-", 0.0, 0.5, "Coulomb friction coefficient Cf")
    c_h: float = param(LOSS_SETS["pourmovahed_uw"]["c_h"], "-", 0.0, 1e3, "hydrodynamic (churning) coefficient Ch")
    rho: float = param(870.0, "kg/m^3", 700.0, 1000.0, "oil density")
    nu: float = param(32.0e-6, "m^2/s", 5.0e-6, 300.0e-6, "oil kinematic viscosity (32 cSt)")
    beta: float = param(1.7e9, "Pa", 0.3e9, 2.5e9, "oil bulk modulus (compressibility loss)")
    speed_rated: float | None = param(None, "rad/s", 50.0, 2000.0, "rated (maximum) shaft speed",
                                      derived_from="displacement, speed_rated_ref, displacement_rated_ref")
    speed_rated_ref: float = param(4500.0 * RPM, "rad/s", 50.0, 2000.0, "rated speed at displacement_rated_ref")
    displacement_rated_ref: float = param(55.0 * CC, "m^3/rev", 1e-6, 1e-3,
                                          "displacement at which speed_rated_ref holds (rated speed ~ D^(-1/3))")
    p_max: float = param(40.0 * MPA, "Pa", 1.0 * MPA, 60.0 * MPA, "maximum pressure rating")
    tau_actuator: float = param(0.080, "s", 0.005, 1.0,
                                "displacement actuator time constant (estimate; over-center stroking 50-150 ms)")
    rate_max: float = param(10.0, "1/s", 0.5, 200.0,
                            "displacement rate limit |dx/dt| (estimate: 0 -> 1 in 0.1 s, -1 -> 1 in 0.2 s)")
    table: LossTable | None = dataclasses.field(default=None, metadata=dict(
        kind="data", doc="loss table used when loss_model == 'table'"))
    loss_model: str = static("analytic", "'analytic' (Wilson model from D) or 'table' (trilinear LossTable)")
    eps_x: float = static(1e-3, "smooth |x| offset (-)")
    eps_omega: float = static(0.1, "smooth |omega| / sign(omega) width (rad/s; ~1 rpm)")
    eps_sqrt: float = static(1.0, "safe_sqrt offset of sqrt(|dp|) (sqrt(Pa)); error < 3e-4 of the term at 10 MPa")
    dp_min_inverse: float = static(1.0e5, "dp floor (Pa) in x_for_torque's division")

    def __post_init__(self):
        if self.loss_model not in LOSS_MODELS:
            raise ValueError(f"loss_model {self.loss_model!r} not one of {LOSS_MODELS}")


def pump_motor_params(loss_set_name: str = "pourmovahed_uw", loss_model: str = "analytic",
                      **overrides) -> PumpMotorParams:
    """Parameters with a named loss set; ``loss_model="table"`` attaches ``table=`` (a :class:`LossTable`: the
    shipped 55 cc/rev table of the default set and oil, ``hydrojax.design.loss_table_from_file()``; for other sets
    or oils ``hydrojax.datagen.pump_motor_tables.table_for(params)`` generates one in memory)."""
    coeffs = loss_set(loss_set_name)
    p = PumpMotorParams(**{**coeffs, **overrides})
    if loss_model == "table":
        table = overrides.get("table")
        if table is None:
            raise ValueError("loss_model='table' needs table=: the shipped table (pourmovahed_uw, the default oil) is "
                             "hydrojax.design.loss_table_from_file(), a supplier's map loss_table_from_file(path); "
                             "hydrojax.datagen.pump_motor_tables.table_for(params) generates one for other sets")
        p = p.replace(table=table, loss_model="table")
    elif loss_model != "analytic":
        raise ValueError(f"loss_model {loss_model!r} not one of {LOSS_MODELS}")
    return p


def rated_speed_for(displacement, speed_ref=4500.0 * RPM, displacement_ref=55.0 * CC):
    """Rated speed (rad/s) scaled as D^(-1/3) from a reference unit (4500 rpm at 55 cc/rev: 125 cc -> ~3420 rpm)."""
    return speed_ref * jnp.cbrt(displacement_ref / displacement)


def rated_speed(p: PumpMotorParams):
    """``p.speed_rated`` if set, else the D^(-1/3) scaling of ``speed_rated_ref``."""
    if p.speed_rated is not None:
        return p.speed_rated
    return rated_speed_for(p.displacement, p.speed_rated_ref, p.displacement_rated_ref)


@pytree_dataclass
class PumpMotorPrepared:
    """Per-design constants of the loss model (computed once by :func:`prepare`)."""
    d: jnp.ndarray = state("displacement per radian D/(2 pi)", "m^3/rad")
    k_cs: jnp.ndarray = state("Cs*d/mu: laminar leakage per Pa", "m^3/(s Pa)")
    k_comp: jnp.ndarray = state("d/beta: compressibility flow per (rad/s * Pa) at |x| = 1", "m^3/(rad Pa)")
    k_st: jnp.ndarray = state("Cst*d^(2/3)*sqrt(2/rho): orifice leakage per sqrt(Pa)", "m^3/(s sqrt(Pa))")
    k_v: jnp.ndarray = state("Cv*d*mu: viscous drag per rad/s", "N m s")
    k_f: jnp.ndarray = state("Cf*d: Coulomb friction per Pa", "N m/Pa")
    k_h: jnp.ndarray = state("Ch*rho*d^(5/3)/2: churning torque per (rad/s)^2 at |x| = 1", "N m s^2")
    table_scale: jnp.ndarray = state("D/D_table (1 for the analytic model)", "-")


def prepare(p: PumpMotorParams) -> PumpMotorPrepared:
    """Per-design constants (one cube root, no per-step pow)."""
    d = p.displacement * (1.0 / (2.0 * math.pi))
    d13 = jnp.cbrt(d)
    d23 = d13 * d13
    mu = p.rho * p.nu
    scale = 1.0 if p.table is None else p.displacement / p.table.displacement
    return PumpMotorPrepared(d=d, k_cs=p.c_s * d / mu, k_comp=d / p.beta,
                             k_st=p.c_st * d23 * jnp.sqrt(2.0 / p.rho), k_v=p.c_v * d * mu, k_f=p.c_f * d,
                             k_h=0.5 * p.c_h * p.rho * d * d23,
                             table_scale=jnp.asarray(scale, jnp.result_type(d)))


def _smooth_parts(p, x, omega):
    """smooth |x|, smooth |omega| and smooth_sign(omega) sharing one sqrt for omega."""
    aw = smooth_abs(omega, p.eps_omega)
    return smooth_abs(x, p.eps_x), aw, omega / aw


def _losses_from_parts(p, c, ax, aw, omega, dp):
    adp = jnp.abs(dp)
    if p.loss_model == "table":
        if p.table is None:
            raise ValueError("PumpMotorParams.loss_model == 'table' needs a LossTable in .table "
                             "(use pump_motor_params(loss_model='table', table=hydrojax.design.loss_table_from_file()))")
        q_loss = jnp.sign(dp) * interp(p.table.q_loss, ax, aw, adp) * c.table_scale
        t_loss = interp(p.table.t_loss, ax, aw, adp) * c.table_scale
        return q_loss, t_loss
    # Wilson / McCandlish-Dorey: laminar leakage + compressibility (|x*d*omega|*dp/beta) + orifice leakage
    q_loss = c.k_cs * dp + c.k_comp * (ax * aw) * dp + c.k_st * jnp.sign(dp) * safe_sqrt(adp, p.eps_sqrt)
    # viscous drag + Coulomb friction + churning (~|x|*omega^2)
    t_loss = c.k_v * aw + c.k_f * adp + c.k_h * ax * (omega * omega)
    return q_loss, t_loss


def losses(p: PumpMotorParams, x, omega, dp, *, prepared: PumpMotorPrepared | None = None):
    """(q_loss m^3/s, t_loss N m): loss flow (HP -> LP, sign of dp) and loss torque (>= 0)."""
    c = prepare(p) if prepared is None else prepared
    ax, aw, _ = _smooth_parts(p, x, omega)
    return _losses_from_parts(p, c, ax, aw, omega, dp)


@pytree_dataclass
class PumpMotorOut:
    q_hp: jnp.ndarray = state("flow drawn from the HP port (< 0: delivered into HP)", "m^3/s")
    t_shaft: jnp.ndarray = state("torque on the shaft, positive along +omega", "N m")
    q_loss: jnp.ndarray = state("loss flow HP -> LP", "m^3/s")
    t_loss: jnp.ndarray = state("loss torque magnitude (opposes rotation)", "N m")
    p_hyd: jnp.ndarray = state("hydraulic power taken from the HP/LP pair, q_hp*dp", "W")
    p_shaft: jnp.ndarray = state("shaft power delivered, t_shaft*omega", "W")
    p_loss: jnp.ndarray = state("power lost in the machine, p_hyd - p_shaft (>= 0)", "W")


def evaluate(p: PumpMotorParams, x, omega, dp, *, prepared: PumpMotorPrepared | None = None) -> PumpMotorOut:
    """Flow, torque, powers of the machine at displacement factor x, speed omega (rad/s) and dp = p_HP - p_LP (Pa)."""
    c = prepare(p) if prepared is None else prepared
    ax, aw, sgn_w = _smooth_parts(p, x, omega)
    q_loss, t_loss = _losses_from_parts(p, c, ax, aw, omega, dp)
    xd = x * c.d
    q_hp = xd * omega + q_loss                 # paper eq. 2 plus loss flow
    t_shaft = xd * dp - sgn_w * t_loss         # paper eq. 4 minus loss torque
    p_loss = q_loss * dp + (sgn_w * omega) * t_loss   # = q_hp*dp - t_shaft*omega, each term >= 0
    return PumpMotorOut(q_hp=q_hp, t_shaft=t_shaft, q_loss=q_loss, t_loss=t_loss, p_hyd=q_hp * dp,
                        p_shaft=t_shaft * omega, p_loss=p_loss)


@pytree_dataclass
class LossParts:
    """The power lost in the machine by mechanism (W, each >= 0 for dp >= 0); they sum to ``PumpMotorOut.p_loss``.
    Analytic model only: the table model's losses carry no mechanism, so every part is zero there."""
    viscous: jnp.ndarray = state("viscous drag Cv*d*mu*|omega| times |omega|", "W")
    coulomb: jnp.ndarray = state("Coulomb friction Cf*d*|dp| times |omega|", "W")
    churning: jnp.ndarray = state("hydrodynamic churning Ch*|x|*rho*d^(5/3)*omega^2/2 times |omega|", "W")
    leakage: jnp.ndarray = state("laminar (Cs*d*dp/mu) plus orifice (Cst*d^(2/3)*sqrt(2 dp/rho)) leakage times dp",
                                 "W")
    compressibility: jnp.ndarray = state("compressibility flow |x*d*omega|*dp/beta times dp", "W")


def loss_parts(p: PumpMotorParams, x, omega, dp, *, prepared: PumpMotorPrepared | None = None) -> LossParts:
    """:func:`evaluate`'s ``p_loss`` split by mechanism, term by term of the same expressions (an audit: the parts
    sum to ``p_loss`` to rounding, tested)."""
    c = prepare(p) if prepared is None else prepared
    ax, aw, sgn_w = _smooth_parts(p, x, omega)
    if p.loss_model == "table":
        z = jnp.zeros_like(ax * aw * dp)
        return LossParts(viscous=z, coulomb=z, churning=z, leakage=z, compressibility=z)
    w = sgn_w * omega                                   # smooth |omega| as the power factor of evaluate()
    adp = jnp.abs(dp)
    leak = (c.k_cs * dp + c.k_st * jnp.sign(dp) * safe_sqrt(adp, p.eps_sqrt)) * dp
    return LossParts(viscous=c.k_v * aw * w, coulomb=c.k_f * adp * w, churning=c.k_h * ax * (omega * omega) * w,
                     leakage=leak, compressibility=c.k_comp * (ax * aw) * dp * dp)


def x_for_torque(p: PumpMotorParams, t_shaft, omega, dp, *, prepared: PumpMotorPrepared | None = None):
    """Displacement factor giving shaft torque ``t_shaft`` at (omega, dp): the explicit inverse of :func:`evaluate`,
    ``x = (t_shaft + smooth_sign(omega)*t_loss)/(d*dp)``, clipped to |x| <= 1.

    t_loss depends on |x| only through the churning term. Analytic model: t_loss is affine in |x|,
    ``t_loss = A + B*|x|``, so the inverse is solved exactly, ``x = R/(d*dp - s*B*sign(R))`` with
    ``R = t_shaft + s*A`` (s = smooth_sign(omega)); the denominator is kept >= d*dp/2 (churning cannot exceed half the
    ideal torque slope; beyond that the demand is infeasible and x saturates). Residual vs :func:`evaluate`: at most
    B*eps_x from the smooth |x| (zero for Ch = 0). Table model: one fixed-point step, t_loss evaluated at the ideal
    ``x0 = t_shaft/(d*dp)`` (exact for tables independent of |x|, as the shipped one). dp is floored at
    ``dp_min_inverse`` in the division; the final clip is hard (zero gradient while saturated).
    """
    c = prepare(p) if prepared is None else prepared
    aw = smooth_abs(omega, p.eps_omega)
    sgn_w = omega / aw                                  # smooth_sign(omega), sharing aw's sqrt
    k = c.d * jnp.maximum(dp, p.dp_min_inverse)          # ideal torque per unit x, floored
    if p.loss_model == "table":
        x0 = jnp.clip(t_shaft / k, -1.0, 1.0)
        ax0 = smooth_abs(x0, p.eps_x)
        _, t_loss = _losses_from_parts(p, c, ax0, aw, omega, dp)
        x = (t_shaft + sgn_w * t_loss) / k
    else:
        a = c.k_v * aw + c.k_f * jnp.abs(dp)               # t_loss at |x| = 0
        b = c.k_h * (omega * omega)                       # d t_loss / d|x|
        r = t_shaft + sgn_w * a
        den = jnp.maximum(k - sgn_w * b * jnp.sign(r), 0.5 * k)
        x = r / den
    return jnp.clip(x, -1.0, 1.0)


def actuator_step(p: PumpMotorParams, x, x_cmd, dt):
    """Displacement actuator: first-order lag towards clip(x_cmd, -1, 1), discretised exactly (zero-order hold:
    ``x + (x_cmd - x)*(1 - exp(-dt/tau))``), then the step is clipped to ``rate_max*dt`` (hard clip: exact
    saturation, finite gradients, zero w.r.t. x_cmd while rate-limited) and the result to |x| <= 1."""
    return jnp.clip(lag_step(x, jnp.clip(x_cmd, -1.0, 1.0), p.tau_actuator, dt, p.rate_max), -1.0, 1.0)


@pytree_dataclass
class Efficiencies:
    eta_v: jnp.ndarray = state("volumetric efficiency (eq. 3): q_i/q_hp motoring, q_hp/q_i pumping; 0 if q_i = 0")
    eta_m: jnp.ndarray = state("mechanical efficiency (eq. 5): t/t_i motoring, t_i/t pumping; 0 if t_i = 0")
    eta: jnp.ndarray = state("overall: p_shaft/p_hyd motoring, p_hyd/p_shaft pumping; 0 where not defined")
    motoring: jnp.ndarray = state("x*omega > 0 (ideal flow drawn from HP)")
    defined: jnp.ndarray = state("output and input power both > 0")


def efficiencies(p: PumpMotorParams, x, omega, dp, *, prepared: PumpMotorPrepared | None = None) -> Efficiencies:
    """Derived efficiencies for reports (NaN-free; eta = eta_v*eta_m where defined). Not for the hot path."""
    c = prepare(p) if prepared is None else prepared
    out = evaluate(p, x, omega, dp, prepared=c)
    q_i, t_i = x * c.d * omega, x * c.d * dp
    motoring = x * omega > 0.0

    def ratio(num, den):
        return safe_mask(den != 0.0, lambda den: num / den, den, 0.0)

    eta_v = jnp.where(motoring, ratio(q_i, out.q_hp), ratio(out.q_hp, q_i))
    eta_m = jnp.where(motoring, ratio(out.t_shaft, t_i), ratio(t_i, out.t_shaft))
    p_in = jnp.where(motoring, out.p_hyd, -out.p_shaft)
    p_out = jnp.where(motoring, out.p_shaft, -out.p_hyd)
    defined = (p_in > 0.0) & (p_out > 0.0)
    eta = jnp.where(defined, ratio(p_out, p_in), 0.0)
    return Efficiencies(eta_v=eta_v, eta_m=eta_m, eta=eta, motoring=motoring, defined=defined)


# ---- loss tables -------------------------------------------------------------------------------------------------

def loss_table_from_arrays(abs_x, abs_omega, dp, q_loss, t_loss, displacement) -> LossTable:
    """A :class:`LossTable` from axis vectors (evenly spaced, increasing) and value grids of shape (nx, nw, np)."""
    return LossTable(q_loss=make_table([abs_x, abs_omega, dp], q_loss),
                     t_loss=make_table([abs_x, abs_omega, dp], t_loss), displacement=float(displacement))
