"""Gas-charged accumulator: the HP accumulator and the LP reservoir (SPEC §3.3, paper eqs. 6-7).

A fixed mass of nitrogen, set by the pre-charge (pressure, temperature, shell volume with no oil), is compressed by the
oil that flows in (``dV_gas/dt = -q_in``). Pressure follows the Beattie-Bridgeman (BB) equation of state, the gas
temperature follows the paper's eq. 6 with an elastomeric-foam heat capacity and a thermal time constant to the wall.

Beattie-Bridgeman nitrogen
--------------------------
Molar basis, molar volume ``vbar = M*v`` (v = V_gas/m_g, m^3/kg) and molar density ``r = 1/vbar``::

    p = Ru*T*(1 - c/(vbar*T^3))*(vbar + B)/vbar^2 - A/vbar^2,   A = A0*(1 - a/vbar),  B = B0*(1 - b/vbar)
      = Ru*T*r*(1 + B0*r - B0*b*r^2)*(1 - c*r/T^3) - A0*r^2*(1 - a*r)

    (dp/dT)_v = Ru*r*(1 + B0*r - B0*b*r^2)*(1 + 2*c*r/T^3)

Internal energy (derivation). With ``u -> u0(T) = cv0*T`` as ``vbar -> infinity`` (ideal gas, cv0 constant) and the
identity ``(du/dvbar)_T = T*(dp/dT)_v - p``::

    T*(dp/dT)_v - p = 3*Ru*c*(vbar + B)/(vbar^3*T^2) + A/vbar^2
                    = 3*Ru*c/T^2*(r^2 + B0*r^3 - B0*b*r^4) + A0*(r^2 - a*r^3)

    ubar(T, vbar) = cv0*M*T - integral_{vbar}^{inf} [T*(dp/dT)_v - p] dvbar'   (int_vbar^inf r'^n dvbar' = r^(n-1)/(n-1))
                  = cv0*M*T - A0*r*(1 - a*r/2) - 3*Ru*c/T^2 * r*(1 + B0*r/2 - B0*b*r^2/3)

so ``u = ubar/M`` (J/kg) and ``cv = (du/dT)_v = cv0 + 6*Ru*c/T^3 * r*(1 + B0*r/2 - B0*b*r^2/3)/M``, which is SPEC's
cv: the cv used here is the one the equation of state implies, so energy and entropy are state functions. The same
route gives the entropy
``s = cv0*ln T + (Ru/M)*ln(vbar) - (Ru/M)*[B0*r - B0*b*r^2/2 + 2*c/T^3*r*(1 + B0*r/2 - B0*b*r^2/3)]`` (up to a
constant), used by tests and reports, never on the hot path.

Thermal model (paper eq. 6)
---------------------------
``(m_g*cv + C_f) dT/dt = hA*(T_w - T) - m_g*T*(dp/dT)_v*dv/dt``, i.e. eq. 6
``(1 + mf*cf/(mg*cv)) dT/dt = (T_w - T)/tau - (T/cv)*(dp/dT)_v*dv/dt`` with the wall conductance ``hA`` and the foam
heat capacity ``C_f = mf*cf`` held constant. The parameters ``tau = m_g*cv/(hA)`` and ``foam_ratio = C_f/(m_g*cv)`` are
quoted at the pre-charge state (cv_ref = cv(T0, v0), 759.6 J/(kg K) at 13 MPa / 298 K); as cv changes with the state the
effective time constant and foam ratio change with it, which is what a fixed wall and a fixed foam do. (Taking tau and
the foam ratio literally constant would make the foam's stored heat path-dependent and break the energy audit.)

Over one step the coefficients are frozen at (T_start, v_mid) and the linear ODE in ``theta = T - T_w``,
``dtheta/dt = -(lam + kap)*theta - kap*T_w`` (lam: wall relaxation, kap: compression), is integrated exactly
(exponential integrator with phi functions). Hence: tau -> 0 is stable and isothermal, tau -> inf with no foam is the
BB adiabat ``T1 = T0*exp(-(dp/dT)_v*dv/cv)`` (midpoint rule in v), and dt >> tau is fine. The heat to the wall over the
step is the exact integral of ``hA*theta`` along the same solution. No iterative solve runs per step; one ``expm1``.

Gas energy for the audit: ``internal_energy = m_g*(u(T, v) - cv0*T_w) + C_f*(T - T_w)`` (J), the gas plus foam energy
measured from the ideal gas at the wall temperature (a constant offset, so differences are exact and float32 keeps
them: the absolute ``m_g*u`` is ~2.4 MJ). Per step ``d(internal_energy) = -integral p dV_gas - heat_to_wall`` up to the
integrator's O(dt^2) error.

State: oil volume (m^3) and ``dtemp = T - T_wall`` (SPEC §8: float32 T near 300 K would freeze 1.4 K from the wall).

Relief valve (caller's side, #4 wiring)
---------------------------------------
:func:`relief` gives the relieved flow at pressure p (explicit, from the start-of-step pressure the machines used):
zero below ``p_max``, a C1 quadratic over ``relief_band`` and then ``relief_gain*(p - p_max - band/2)``. The gain is
``C_s/relief_tau`` with C_s the adiabatic gas compliance at (p_max, T_wall), the stiffest point the vessel reaches, so
the pressure relaxes with a time constant >= relief_tau: the explicit update is monotone for dt < relief_tau and stable
for dt < 2*relief_tau (the range keeps relief_tau >= 0.05 s = 5 dt at dt = 10 ms). The wiring subtracts the relieved
flow from the accumulator's inflow, adds it to the reservoir's inflow in the same step (oil conserved) and books
``power*dt`` as the relief loss, with ``power = q_relief*(p - p_lp)``. Charging at q into a full vessel settles at
``p_max + band/2 + q/relief_gain``; controllers should stop charging at full SOC so relief is the backstop.

SOC (SPEC §3.3): "volume" (default) ``oil/oil_max`` with ``oil_max`` the oil taken at p_max isothermally at T_wall;
"pressure" ``(p - p_precharge)/(p_max - p_precharge)``. Both are always output; ``soc`` is the chosen one. Negative oil
volume (gas beyond the shell) is not clamped: it means the vessel is empty and the caller must not draw further
(SOC < 0 flags it); the gas volume is floored at 1e-3 of the shell only to keep the equation of state finite.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ..params import param, pytree_dataclass, state, static
from ..units import MPA, US_GAL

__all__ = [
    "RU", "M_N2", "BB_A0", "BB_A", "BB_B0", "BB_B", "BB_C", "CV0",
    "GasParams", "GasPrepared", "GasState", "GasOutputs", "reservoir_params",
    "pressure", "dp_dT_v", "cv", "u", "entropy", "specific_volume",
    "prepare", "initial_state", "state_at", "observe", "available_energy", "step", "relief", "soc_volume", "soc_pressure",
]

# Beattie-Bridgeman constants for nitrogen, SI molar basis (SPEC §3.3).
RU = 8314.47          # J/(kmol K), universal gas constant
M_N2 = 28.013         # kg/kmol
BB_A0 = 136231.5      # Pa m^6/kmol^2
BB_A = 0.02617        # m^3/kmol
BB_B0 = 0.05046       # m^3/kmol
BB_B = -0.00691       # m^3/kmol
BB_C = 4.20e4         # m^3 K^3/kmol
CV0 = 743.0           # J/(kg K), ideal-gas (zero-density) cv of N2

_NEWTON_ITERS = 6     # Newton on p(r) from the ideal-gas guess reaches float64 round-off in 4 (0.1-45 MPa, 220-420 K)
_PHI_SERIES = 5e-3    # |x| below which phi1, phi2 use their Taylor series (truncation x^4/120 < 6e-12 relative)
_V_FLOOR = 1e-3       # gas volume floor as a fraction of the shell (NaN guard only)


@pytree_dataclass
class GasParams:
    """One gas accumulator (HP accumulator by default; :func:`reservoir_params` for the LP reservoir)."""
    volume: float = param(20.0 * US_GAL, "m^3", 1e-3, 0.5, "shell volume (gas volume with no oil); 20 US gal = 75.7 L")
    p_precharge: float = param(13.0 * MPA, "Pa", 0.1 * MPA, 39.0 * MPA, "pre-charge pressure (no oil)")
    T_precharge: float = param(298.0, "K", 220.0, 420.0, "gas temperature at which the pre-charge pressure is set")
    T_wall: float = param(298.0, "K", 220.0, 420.0, "wall (ambient) temperature")
    tau: float = param(60.0, "s", 1e-6, 1e9, "thermal time constant m_g*cv/(h*A_w) at the pre-charge state (estimate); "
                       "1e-6 / 1e9 stand for the isothermal / adiabatic limits")
    foam_ratio: float = param(0.5, "-", 0.0, 3.0, "foam heat capacity ratio mf*cf/(mg*cv) at the pre-charge "
                              "state (estimate)")
    p_max: float = param(40.0 * MPA, "Pa", 1.0 * MPA, 40.0 * MPA, "maximum pressure: relief cracking and SOC = 1")
    relief_tau: float = param(0.1, "s", 0.05, 10.0, "relief-valve pressure time constant at p_max; keep >= 5*dt "
                              "(explicit update monotone for dt < relief_tau)")
    relief_band: float = param(0.2 * MPA, "Pa", 1e4, 2.0 * MPA, "pressure band over which the relief valve "
                               "opens (C1 ramp)")
    soc_definition: str = static("volume", "SOC reported as `soc`: 'volume' (oil/oil_max) or 'pressure'")


def reservoir_params(**overrides) -> GasParams:
    """LP reservoir defaults: pre-charge 0.7 MPa at 298 K, 80 L (the design derives the volume from the HP oil swing),
    p_max 3 MPa only normalises its SOC (the reservoir's relief is not wired)."""
    base = dict(volume=80e-3, p_precharge=0.7 * MPA, T_precharge=298.0, T_wall=298.0, p_max=3.0 * MPA)
    base.update(overrides)
    return GasParams(**base)


@pytree_dataclass
class GasPrepared:
    """Per-design constants, computed once by :func:`prepare`."""
    mass: jnp.ndarray = state("gas mass from the pre-charge state", "kg")
    v_precharge: jnp.ndarray = state("specific volume at the pre-charge state", "m^3/kg")
    cv_ref: jnp.ndarray = state("cv at the pre-charge state (tau and foam ratio are quoted there)", "J/(kg K)")
    heat_rate: jnp.ndarray = state("wall conductance per gas mass hA/m_g = cv_ref/tau", "W/(kg K)")
    foam_heat: jnp.ndarray = state("foam heat capacity per gas mass C_f/m_g = foam_ratio*cv_ref", "J/(kg K)")
    oil_max: jnp.ndarray = state("oil volume at p_max, isothermal at T_wall (SOC = 1)", "m^3")
    relief_gain: jnp.ndarray = state("relief flow per Pa over the band, C_s(p_max)/relief_tau", "m^3/(s Pa)")


@pytree_dataclass
class GasState:
    oil_volume: jnp.ndarray = state("oil in the vessel; gas volume = shell - oil", "m^3")
    dtemp: jnp.ndarray = state("gas temperature minus wall temperature", "K")


@pytree_dataclass
class GasOutputs:
    pressure: jnp.ndarray = state("gas (= oil) pressure", "Pa")
    temperature: jnp.ndarray = state("gas temperature (T_wall + dtemp)", "K")
    gas_volume: jnp.ndarray = state("gas volume", "m^3")
    soc: jnp.ndarray = state("state of charge by params.soc_definition", "-")
    soc_volume: jnp.ndarray = state("oil / oil_max", "-")
    soc_pressure: jnp.ndarray = state("(p - p_precharge)/(p_max - p_precharge)", "-")
    internal_energy: jnp.ndarray = state("gas + foam energy from the ideal gas at T_wall, m_g*(u - cv0*T_w) + C_f*dT",
                                         "J")
    heat_to_wall: jnp.ndarray = state("heat from the gas to the wall over the step (0 from observe)", "J")


# ----------------------------------------------------------------------------------------------------------------
# Beattie-Bridgeman nitrogen (mass basis in, SI out). All closed forms share the molar density r = 1/(M*v).

def _rho(v):
    return 1.0 / (M_N2 * v)


def _p_rho(T, r):
    """BB pressure from molar density r (kmol/m^3)."""
    return (RU * T * r * (1.0 + BB_B0 * r - BB_B0 * BB_B * r * r) * (1.0 - BB_C * r / T ** 3)
            - BB_A0 * r * r * (1.0 - BB_A * r))


def _dp_drho(T, r):
    f = 1.0 + BB_B0 * r - BB_B0 * BB_B * r * r
    g = 1.0 - BB_C * r / T ** 3
    return (RU * T * (f * g + r * (BB_B0 - 2.0 * BB_B0 * BB_B * r) * g - r * f * BB_C / T ** 3)
            - BB_A0 * (2.0 * r - 3.0 * BB_A * r * r))


def _poly_u(r):
    """r*(1 + B0*r/2 - B0*b*r^2/3): the c-term density factor shared by u, cv and s."""
    return r * (1.0 + 0.5 * BB_B0 * r - BB_B0 * BB_B * r * r / 3.0)


def pressure(T, v):
    """BB pressure (Pa) at temperature T (K) and specific volume v (m^3/kg)."""
    return _p_rho(T, _rho(v))


def dp_dT_v(T, v):
    """(dp/dT)_v (Pa/K), closed form."""
    r = _rho(v)
    return RU * r * (1.0 + BB_B0 * r - BB_B0 * BB_B * r * r) * (1.0 + 2.0 * BB_C * r / T ** 3)


def cv(T, v):
    """cv (J/(kg K)) consistent with BB: cv0 + 6*Ru*c/T^3*(1/vbar + B0/(2 vbar^2) - B0*b/(3 vbar^3))/M."""
    return CV0 + 6.0 * RU * BB_C / T ** 3 * _poly_u(_rho(v)) / M_N2


def _u_residual(T, r):
    """u - cv0*T (J/kg): the departure from the ideal gas (derivation in the module docstring)."""
    return -(BB_A0 * r * (1.0 - 0.5 * BB_A * r) + 3.0 * RU * BB_C / (T * T) * _poly_u(r)) / M_N2


def u(T, v):
    """Specific internal energy (J/kg), zero for the ideal gas at T = 0; consistent with BB and :func:`cv`."""
    return CV0 * T + _u_residual(T, _rho(v))


def entropy(T, v):
    """Specific entropy (J/(kg K)) up to a constant, consistent with BB and :func:`cv` (tests and reports)."""
    r = _rho(v)
    res = BB_B0 * r - 0.5 * BB_B0 * BB_B * r * r + 2.0 * BB_C / T ** 3 * _poly_u(r)
    return CV0 * jnp.log(T) + (RU / M_N2) * (jnp.log(M_N2 * v) - res)


@jax.custom_jvp
def _rho_at(p, T):
    """Molar density at (p, T): fixed Newton steps on the BB quartic from the ideal-gas guess."""
    r0 = p / (RU * T)
    return jax.lax.fori_loop(0, _NEWTON_ITERS, lambda _, r: r - (_p_rho(T, r) - p) / _dp_drho(T, r), r0)


@_rho_at.defjvp
def _rho_at_jvp(primals, tangents):
    # implicit function theorem on p = p(T, r): exact derivative of the converged root, a small graph to differentiate
    p, T = primals
    dp, dT = tangents
    r = _rho_at(p, T)
    dp_dT_r = RU * r * (1.0 + BB_B0 * r - BB_B0 * BB_B * r * r) * (1.0 + 2.0 * BB_C * r / T ** 3)
    return r, (dp - dp_dT_r * dT) / _dp_drho(T, r)


def specific_volume(p, T):
    """Specific volume (m^3/kg) at pressure p (Pa) and temperature T (K).

    Newton on the BB quartic in molar density from the ideal-gas guess (dp/dr > 0 over 220-420 K up to 45 MPa;
    converged to round-off in 4 steps, 6 are run); its derivative comes from the implicit function theorem. For
    prepare and initial states, not the hot path."""
    return 1.0 / (M_N2 * _rho_at(p, T))


# ----------------------------------------------------------------------------------------------------------------
# Per-design constants, states and outputs.

def prepare(params: GasParams) -> GasPrepared:
    """Derived constants of one design, computed once (not per step)."""
    v0 = specific_volume(params.p_precharge, params.T_precharge)
    mass = params.volume / v0
    cv_ref = cv(params.T_precharge, v0)
    Tw = params.T_wall
    v_max = specific_volume(params.p_max, Tw)
    # adiabatic compliance at (p_max, T_wall): (dp/dv)_s = (dp/dv)_T - T*(dp/dT)_v^2/cv
    r = _rho(v_max)
    dp_dv_T = -_dp_drho(Tw, r) * M_N2 * r * r
    dp_dv_s = dp_dv_T - Tw * dp_dT_v(Tw, v_max) ** 2 / cv(Tw, v_max)
    compliance = -mass / dp_dv_s
    consts = GasPrepared(mass=mass, v_precharge=v0, cv_ref=cv_ref, heat_rate=cv_ref / params.tau,
                          foam_heat=params.foam_ratio * cv_ref, oil_max=params.volume - mass * v_max,
                          relief_gain=compliance / params.relief_tau)
    return jax.tree_util.tree_map(jnp.asarray, consts)   # arrays even from Python-float defaults (weak type kept)


def soc_volume(consts: GasPrepared, oil_volume):
    """Volume SOC: oil / oil_max (oil_max at p_max, isothermal at the wall temperature)."""
    return oil_volume / consts.oil_max


def soc_pressure(params: GasParams, p):
    """Pressure SOC: (p - p_precharge)/(p_max - p_precharge)."""
    return (p - params.p_precharge) / (params.p_max - params.p_precharge)


def state_at(params: GasParams, consts: GasPrepared, p, dtemp=0.0) -> GasState:
    """The state with gas pressure p at temperature T_wall + dtemp (Newton solve; for initial conditions)."""
    oil = params.volume - consts.mass * specific_volume(p, params.T_wall + dtemp)
    return GasState(oil_volume=oil, dtemp=jnp.zeros_like(oil) + dtemp)


def initial_state(params: GasParams, consts: GasPrepared, soc, dtemp=0.0) -> GasState:
    """The state at ``soc`` (by params.soc_definition) with the gas at T_wall + dtemp."""
    if params.soc_definition == "volume":
        oil = soc * consts.oil_max
        return GasState(oil_volume=oil, dtemp=jnp.zeros_like(oil) + dtemp)
    if params.soc_definition == "pressure":
        return state_at(params, consts, params.p_precharge + soc * (params.p_max - params.p_precharge), dtemp)
    raise ValueError(f"GasParams.soc_definition: expected 'volume' or 'pressure', got {params.soc_definition!r}")


def _gas_volume(params, oil_volume):
    return jnp.maximum(params.volume - oil_volume, _V_FLOOR * params.volume)


def _outputs(params, consts, oil_volume, dtemp, heat_to_wall):
    V = _gas_volume(params, oil_volume)
    T = params.T_wall + dtemp
    r = _rho(V / consts.mass)
    p = _p_rho(T, r)
    s_vol = soc_volume(consts, oil_volume)
    s_p = soc_pressure(params, p)
    if params.soc_definition == "volume":
        soc = s_vol
    elif params.soc_definition == "pressure":
        soc = s_p
    else:
        raise ValueError(f"GasParams.soc_definition: expected 'volume' or 'pressure', got {params.soc_definition!r}")
    energy = consts.mass * ((CV0 + consts.foam_heat) * dtemp + _u_residual(T, r))
    return GasOutputs(pressure=p, temperature=T, gas_volume=V, soc=soc, soc_volume=s_vol, soc_pressure=s_p,
                      internal_energy=energy, heat_to_wall=heat_to_wall)


def available_energy(params: GasParams, consts: GasPrepared, st: GasState):
    """Energy available from the gas (and foam) against the wall as surroundings, U - T_w*S (J, up to a constant):
    the work an ideal process could recover returning the vessel to wall temperature. Unlike U alone it rises with
    the oil stored at wall temperature (an isothermal compression sends its work to the wall as heat, so U barely
    changes). Used for the charge-sustaining correction; not on the hot path."""
    T = params.T_wall + st.dtemp
    v = _gas_volume(params, st.oil_volume) / consts.mass
    gas = consts.mass * (u(T, v) - params.T_wall * entropy(T, v))
    foam = consts.mass * consts.foam_heat * (st.dtemp - params.T_wall * jnp.log(T / params.T_wall))
    return gas + foam


def observe(params: GasParams, consts: GasPrepared, st: GasState) -> GasOutputs:
    """Pressure, temperature, SOC and energy at a state (heat_to_wall = 0); the wiring calls it before the machines."""
    return _outputs(params, consts, st.oil_volume, st.dtemp, jnp.zeros_like(st.dtemp))


def _phi12(x):
    """phi1 = (1 - e^-x)/x and phi2 = (x - 1 + e^-x)/x^2, NaN-free (series near 0, double-where)."""
    small = jnp.abs(x) < _PHI_SERIES
    xs = jnp.where(small, 1.0, x)
    em = jnp.expm1(-xs)
    phi1 = jnp.where(small, 1.0 - x / 2.0 + x * x / 6.0 - x * x * x / 24.0, -em / xs)
    phi2 = jnp.where(small, 0.5 - x / 6.0 + x * x / 24.0 - x * x * x / 120.0, (xs + em) / (xs * xs))
    return phi1, phi2


def step(params: GasParams, consts: GasPrepared, st: GasState, q_in, dt, oil_volume_new=None):
    """Advance one step with oil inflow ``q_in`` (m^3/s, > 0 charging) held over ``dt`` (s).

    Returns ``(new_state, outputs)``, outputs at the new state plus the heat to the wall over the step. A wiring that
    keeps one conserved "oil transferred" state passes the new oil volume it derives as ``oil_volume_new`` (then
    ``q_in*dt`` is only used as the volume change inside the step, and should equal it).
    """
    m = consts.mass
    Tw = params.T_wall
    d_oil = q_in * dt
    if oil_volume_new is None:
        oil_volume_new = st.oil_volume + d_oil
    v_mid = _gas_volume(params, st.oil_volume + 0.5 * d_oil) / m
    dv = -d_oil / m                                      # specific-volume change over the step, m^3/kg
    T0 = Tw + st.dtemp
    c_tot = cv(T0, v_mid) + consts.foam_heat             # (m_g*cv + C_f)/m_g
    lam_dt = consts.heat_rate * dt / c_tot               # wall relaxation over the step
    kap_dt = dp_dT_v(T0, v_mid) * dv / c_tot             # compression: d ln T = -kap_dt (paper eq. 6)
    x = jnp.maximum(lam_dt + kap_dt, -50.0)              # floor: no overflow (a 50-e-fold expansion is unphysical)
    phi1, phi2 = _phi12(x)
    kTw = kap_dt * Tw
    dtemp_new = st.dtemp * (1.0 - x * phi1) - kTw * phi1            # exact for the frozen linear ODE
    heat = m * c_tot * lam_dt * (st.dtemp * phi1 - kTw * phi2)     # integral of hA*(T - T_w) dt
    new = GasState(oil_volume=oil_volume_new, dtemp=dtemp_new)
    return new, _outputs(params, consts, oil_volume_new, dtemp_new, heat)


def relief(params: GasParams, consts: GasPrepared, p, p_lp):
    """Relief valve at p_max: relieved flow (m^3/s, HP -> LP) and its power loss q*(p - p_lp) (W).

    C1 opening: zero below p_max, quadratic over ``relief_band``, then linear with ``relief_gain``. Evaluate it at the
    start-of-step pressure; see the module docstring for how the wiring uses it.
    """
    d = p - params.p_max
    w = params.relief_band
    excess = jnp.where(d <= 0.0, 0.0, jnp.where(d < w, d * d / (2.0 * w), d - 0.5 * w))
    q = consts.relief_gain * excess
    return q, q * (p - p_lp)
