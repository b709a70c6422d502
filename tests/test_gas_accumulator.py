"""Gas accumulator: Beattie-Bridgeman nitrogen against CoolProp, closed forms against autodiff and thermodynamic
identities, the adiabatic / isothermal limits, stored energy, cycle losses, energy closure, relief valve, float32,
vmap and gradients. conftest.py enables x64; float32 checks cast their inputs."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax.components import gas_accumulator as ga
from hydrojax.params import param_rows
from hydrojax.reports import components_accumulator as rep
from hydrojax.units import MPA, US_GAL
from tests.helpers import assert_vmap_equals_loop, cast, central_fd, stack

# (T, v) points spanning the operating range: 220-420 K, 0.7 MPa reservoir to 45 MPa HP.
_T = np.repeat([220.0, 298.0, 420.0], 3)
_TV = (jnp.asarray(_T), ga.specific_volume(jnp.asarray(np.tile([0.7e6, 13e6, 45e6], 3)), jnp.asarray(_T)))


@pytest.fixture(scope="module")
def stored():
    return rep.stored_energy()


@pytest.fixture(scope="module")
def cycles():
    return rep.cycle_losses()


# --------------------------------------------------------------------------------------------------------------
# Equation of state

def test_bb_pressure_vs_coolprop():
    # SPEC §3.3: BB within ~0.7 % up to 20 MPa over 220-420 K (measured max 0.73 % at 220 K / 15 MPa, hence the
    # 0.75 % bound on a 5 K x 0.5 MPa grid) and -3.4 % at 40 MPa / 300 K (bound 3.5 %).
    err = rep.bb_error_table(T_grid=np.arange(220.0, 421.0, 10.0), p_grid_mpa=np.arange(0.5, 20.01, 0.5))
    assert np.max(np.abs(err)) < 0.75
    e40 = rep.bb_error_table(T_grid=(300.0,), p_grid_mpa=(40.0,))[0, 0]
    assert -3.5 < e40 < -3.0
    # the report's table covers the grid of the brief and shows the high-pressure departure (-9 % at 220 K / 40 MPa)
    table = rep.bb_error_table()
    assert table.shape == (len(rep.T_GRID), len(rep.P_GRID_MPA))
    assert -9.5 < table[0, -1] < -8.5


def test_closed_forms_match_autodiff_and_identities():
    # float64 closed forms against autodiff: only round-off separates them, so rtol 1e-10.
    T, v = _TV

    @jax.jit
    def derivs(T, v):
        d = lambda f, i: jax.vmap(jax.grad(f, i))(T, v)
        return dict(p=ga.pressure(T, v), dpdT=ga.dp_dT_v(T, v), cv=ga.cv(T, v), ad_dpdT=d(ga.pressure, 0),
                    du_dT=d(ga.u, 0), du_dv=d(ga.u, 1), dcv_dv=d(ga.cv, 1), d2p_dT2=d(jax.grad(ga.pressure, 0), 0),
                    ds_dT=d(ga.entropy, 0), ds_dv=d(ga.entropy, 1))

    r = derivs(T, v)
    np.testing.assert_allclose(r["dpdT"], r["ad_dpdT"], rtol=1e-10)
    np.testing.assert_allclose(r["cv"], r["du_dT"], rtol=1e-10)                        # (du/dT)_v = cv
    np.testing.assert_allclose(r["du_dv"], T * r["dpdT"] - r["p"], rtol=1e-10)         # (du/dv)_T = T(dp/dT)_v - p
    # Maxwell consistency of cv with the EOS: (dcv/dv)_T = T (d2p/dT2)_v (independent of the u derivation)
    np.testing.assert_allclose(r["dcv_dv"], T * r["d2p_dT2"], rtol=1e-9)
    # entropy: (ds/dT)_v = cv/T, (ds/dv)_T = (dp/dT)_v
    np.testing.assert_allclose(r["ds_dT"], r["cv"] / T, rtol=1e-10)
    np.testing.assert_allclose(r["ds_dv"], r["dpdT"], rtol=1e-10)
    # ideal-gas limit: u -> cv0*T, cv -> cv0, p -> R T / v (v = 1e3 m^3/kg: residual terms ~1e-5 relative)
    np.testing.assert_allclose(ga.u(298.0, 1e3), ga.CV0 * 298.0, rtol=1e-6)
    np.testing.assert_allclose(ga.pressure(298.0, 1e3), ga.RU / ga.M_N2 * 298.0 / 1e3, rtol=1e-4)
    # SPEC: cv about 760 J/(kg K) at 13 MPa
    np.testing.assert_allclose(ga.cv(298.0, ga.specific_volume(13e6, 298.0)), 760.0, rtol=2e-3)


def test_specific_volume_newton():
    # Fixed Newton count converges to round-off over 0.1-45 MPa and 220-420 K (rtol 1e-12); its implicit-function
    # derivative matches central differences (rtol 1e-7: FD truncation at a 1e-4 step) and the EOS slopes.
    T, p = (jnp.asarray(a.ravel()) for a in np.meshgrid([220.0, 298.0, 420.0], [0.1e6, 0.7e6, 13e6, 40e6, 45e6]))
    v = ga.specific_volume(p, T)
    np.testing.assert_allclose(ga.pressure(T, v), p, rtol=1e-12)
    dv_dp, dv_dT = jax.jit(jax.vmap(jax.grad(ga.specific_volume, (0, 1))))(p, T)
    dp_dv = jax.jit(jax.vmap(jax.grad(ga.pressure, 1)))(T, v)
    np.testing.assert_allclose(dv_dp, 1.0 / dp_dv, rtol=1e-10)
    np.testing.assert_allclose(dv_dT, -ga.dp_dT_v(T, v) / dp_dv, rtol=1e-10)
    fd = central_fd(lambda x: ga.specific_volume(x, 298.0), 13e6)
    k = int(np.argmin(np.abs(np.asarray(p) - 13e6) + np.abs(np.asarray(T) - 298.0)))
    np.testing.assert_allclose(float(dv_dp[k]), fd, rtol=1e-7)


def test_prepare_spec_defaults():
    # SPEC §3.3: ~10.97 kg N2 at 298 K and ~46 L of oil to 40 MPa isothermally.
    c = ga.prepare(ga.GasParams())
    assert ga.GasParams().volume == pytest.approx(20 * US_GAL)
    np.testing.assert_allclose(c.mass, 10.97, rtol=1e-3)
    np.testing.assert_allclose(c.oil_max, 0.0462, rtol=2e-3)
    np.testing.assert_allclose(c.heat_rate, c.cv_ref / 60.0, rtol=1e-12)
    np.testing.assert_allclose(c.foam_heat, 0.5 * c.cv_ref, rtol=1e-12)


# --------------------------------------------------------------------------------------------------------------
# Limits and energy

def test_adiabatic_follows_coolprop_isentrope(stored):
    # No foam, tau = 1e9 s, 13 -> 40 MPa: SPEC expects BB's adiabat within ~1 % in volume of CoolProp's isentrope and
    # we ask 5 K in temperature; specific volumes are compared at equal pressure (each model from its own pre-charge).
    from CoolProp.CoolProp import PropsSI      # 3 s to import: here, not in every test worker's collection
    tr = stored["adiabatic_trace"]
    mass, V = stored["mass"], ga.GasParams().volume
    s0 = PropsSI("Smass", "P", 13e6, "T", 298.0, "Nitrogen")
    for p in np.arange(14e6, 40.01e6, 2e6):
        v_sim = (V - np.interp(p, tr["pressure"], tr["oil"])) / mass
        T_sim = np.interp(p, tr["pressure"], tr["temperature"])
        v_cp = 1.0 / PropsSI("Dmass", "P", p, "Smass", s0, "Nitrogen")
        T_cp = PropsSI("T", "P", p, "Smass", s0, "Nitrogen")
        assert abs(v_sim / v_cp - 1.0) < 0.01, (p, v_sim, v_cp)
        assert abs(T_sim - T_cp) < 5.0, (p, T_sim, T_cp)
    # and it conserves BB entropy: 4000 steps, midpoint-frozen coefficients, drift < 1e-3 J/(kg K) (~0.5 mK)
    v_end = (V - tr["oil"][-1]) / mass
    s_drift = ga.entropy(tr["temperature"][-1], v_end) - ga.entropy(298.0, ga.specific_volume(13e6, 298.0))
    assert abs(float(s_drift)) < 1e-3


def test_stored_energy(stored):
    # Isothermal (tau = 1e-6 s): the simulated work equals the BB quadrature of p dV within 0.5 % (brief; measured
    # agreement is ~1e-7, the trapezoid error at 4000 steps); the gas stays at the wall (< 1 mK) and ends at p_max.
    assert stored["isothermal_work"] == pytest.approx(stored["isothermal_reference"], rel=5e-3)
    assert stored["isothermal_reference"] == pytest.approx(0.99e6, rel=5e-3)       # SPEC ~0.99 MJ
    assert stored["isothermal_max_dtemp"] < 1e-3
    assert stored["isothermal_pressure"] == pytest.approx(40e6, rel=1e-5)
    # Adiabatic: SPEC ~34.5 L, 0.77 MJ, 415 K (rounded figures: 0.5 %, 0.5 %, 1 K)
    assert stored["adiabatic_oil"] == pytest.approx(0.0345, rel=5e-3)
    assert stored["adiabatic_work"] == pytest.approx(0.77e6, rel=5e-3)
    assert stored["adiabatic_temperature"] == pytest.approx(415.0, abs=1.0)


def test_slow_charge_default_tau_is_isothermal_and_dt_much_larger_than_tau_is_stable():
    # Default tau = 60 s charged over 2e5 s in 500 steps of 400 s (dt >> tau): the gas sits at the quasi-static excess
    # T*(dp/dT)_v*(q/m_g)/(hA/m_g) over the wall (0.1 K at 40 MPa; checked within 5 %: the exact solution lags the
    # quasi-static one by O(tau/t)), and the stored work is within 0.5 % of the isothermal quadrature.
    p = ga.GasParams()
    c = ga.prepare(p)
    n, t = 500, 2e5
    q = float(c.oil_max) / t
    out0, outs, work = rep.simulate_flow(p, np.full(n, q), t / n)
    v_end = float(outs.gas_volume[-1]) / float(c.mass)
    excess = 298.0 * float(ga.dp_dT_v(298.0, v_end)) * q / float(c.mass) / float(c.heat_rate)
    assert 0.05 < excess < 0.2
    assert float(outs.temperature[-1]) - 298.0 == pytest.approx(excess, rel=5e-2)
    assert float(outs.pressure[-1]) == pytest.approx(40e6, rel=1e-3)
    assert float(np.sum(work)) == pytest.approx(rep.stored_energy(n=500)["isothermal_reference"], rel=5e-3)


def test_tau_to_zero_relaxes_hot_gas_in_one_step_with_its_heat():
    # tau = 1e-6 s, dt = 10 ms, gas 40 K over the wall, no flow: one step brings it to the wall (exp(-1e4) = 0) and the
    # heat to the wall is the gas + foam energy it held, within 0.5 %: the step freezes cv at its start temperature and
    # cv(338 K) differs from the mean over 338 -> 298 K by ~0.3 % (in service the gas moves < 1 K per step).
    p = ga.GasParams(tau=1e-6)
    c = ga.prepare(p)
    s0 = ga.GasState(oil_volume=jnp.asarray(0.02), dtemp=jnp.asarray(40.0))
    s1, out = ga.step(p, c, s0, 0.0, 0.01)
    assert abs(float(s1.dtemp)) < 1e-9
    e0 = ga.observe(p, c, s0).internal_energy
    np.testing.assert_allclose(float(out.heat_to_wall), float(e0 - out.internal_energy), rtol=5e-3)


def test_cycle_loss_limits_peak_and_foam(cycles):
    # Loss = work in - work out over charge / hold / discharge (30 L in 10 s, 10 s hold, 10 s out).
    loss, w_in, taus = cycles["loss"], cycles["work_in"], cycles["taus"]
    rel = loss / w_in
    # both limits reversible: |loss| < 5e-6 of the work in (integrator error at dt = 20 ms; measured <= 1.7e-6)
    assert np.all(np.abs(rel[:, 0]) < 5e-6) and np.all(np.abs(rel[:, -1]) < 5e-6)
    interior = rel[:, 1:-1]
    assert np.all(interior > 1e-5)          # the smallest, foam 3 at tau = 1e4 s, is 3.4e-5
    # peak for tau near the cycle's time scale (10 s phases): between 1 and 30 s, no foam, at ~18 % of the work in
    k = np.argmax(rel[0])
    assert 1.0 <= taus[k] <= 30.0 and 0.1 < rel[0, k] < 0.3
    # unimodal in tau (rises to the peak, then falls)
    assert np.all(np.diff(rel[0, :k + 1]) > 0) and np.all(np.diff(rel[0, k:]) < 0)
    # foam lowers the loss at every interior tau (foam 0 > 0.5 > 3)
    assert np.all(interior[0] > interior[1]) and np.all(interior[1] > interior[2])
    # energy closure: d(gas + foam energy) + heat to wall = net work, to 1e-4 of the work in (O(dt^2); measured 1e-5)
    assert np.max(np.abs(cycles["closure"] / w_in)) < 1e-4


def _reference_temperature(p, c, q_profile, dt, dtemp0=0.0):
    """Eq. 6 with constant hA and C_f, solved by scipy (rtol 1e-11), sampled at the step ends."""
    from scipy.integrate import solve_ivp       # 1 s to import: here, not in every test worker's collection
    m, Tw, V = float(c.mass), p.T_wall, p.volume
    hA, Cf = m * float(c.heat_rate), m * float(c.foam_heat)

    def rhs(t, y, q):
        oil, T = y
        v = (V - oil) / m
        return [q, (hA * (Tw - T) + m * T * float(ga.dp_dT_v(T, v)) * q / m) / (m * float(ga.cv(T, v)) + Cf)]

    y, out = [0.0, Tw + dtemp0], []
    for q in q_profile:
        y = solve_ivp(rhs, (0.0, dt), y, args=(q,), rtol=1e-11, atol=1e-12, method="LSODA").y[:, -1]
        out.append(y[1])
    return np.asarray(out)


def test_integrator_matches_reference_ode_and_converges():
    # Eq. 6 (constant hA, C_f) by scipy vs the exponential integrator at dt = 0.25 s over a 3 s charge / 1 s hold /
    # 3 s discharge at tau = 3 s, foam 0.5. Temperature swings +44 / -20 K. Coefficients frozen at (T_start, v_mid)
    # are formally first order through the weak T-dependence of (dp/dT)_v/cv, but that constant is tiny: measured
    # 0.020 K at dt = 0.25 s and 0.0039 K at 0.125 s (ratio 5.1). Bounds: 0.05 K, and halving dt cuts it >= 3x.
    p = ga.GasParams(tau=3.0)
    c = ga.prepare(p)
    prof = lambda dt: np.concatenate([np.full(int(3 / dt), 0.03 / 3), np.zeros(int(1 / dt)),
                                      np.full(int(3 / dt), -0.03 / 3)])
    errs = []
    for dt in (0.25, 0.125):
        q = prof(dt)
        ref = _reference_temperature(p, c, q, dt)
        _, outs, _ = rep.simulate_flow(p, q, dt)
        errs.append(np.max(np.abs(np.asarray(outs.temperature) - ref)))
    assert errs[0] < 0.05
    assert errs[0] / errs[1] > 3.0


# --------------------------------------------------------------------------------------------------------------
# SOC, states, reservoir, relief

def test_soc_definitions_and_initial_state():
    p, pp = ga.GasParams(), ga.GasParams(soc_definition="pressure")
    c = ga.prepare(p)
    s = ga.initial_state(p, c, 0.35)
    o = ga.observe(p, c, s)
    assert float(o.soc) == pytest.approx(0.35) and float(o.soc_volume) == pytest.approx(0.35)
    # SPEC: the 30-40 % band is 16-18 MPa by volume and 21-24 MPa by pressure (isothermal at the wall)
    lo, hi = (float(ga.observe(p, c, ga.initial_state(p, c, x)).pressure) / MPA for x in (0.3, 0.4))
    assert 15.5 < lo < 16.5 and 17.5 < hi < 18.5
    assert 13 + 0.3 * 27 == pytest.approx(21.1) and 13 + 0.4 * 27 == pytest.approx(23.8)
    sp = ga.initial_state(pp, c, 0.35)
    op = ga.observe(pp, c, sp)
    assert float(op.soc) == pytest.approx(0.35, rel=1e-10) and float(op.soc_pressure) == pytest.approx(0.35, rel=1e-10)
    assert float(op.pressure) == pytest.approx(13e6 + 0.35 * 27e6, rel=1e-12)
    # empty vessel at the pre-charge: SOC 0 both ways, full at p_max: 1 both ways
    full = ga.observe(p, c, ga.state_at(p, c, 40e6))
    assert float(full.soc_volume) == pytest.approx(1.0, rel=1e-12) and float(full.soc_pressure) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        ga.initial_state(ga.GasParams(soc_definition="energy"), c, 0.3)


def test_param_table_and_conserved_oil_input():
    # every sweepable field has a unit and a range that holds its default; the static SOC choice is not a row
    rows = {r["path"]: r for r in param_rows(ga.GasParams())}
    assert set(rows) == {"volume", "p_precharge", "T_precharge", "T_wall", "tau", "foam_ratio", "p_max", "relief_tau",
                         "relief_band"}
    assert all(r["min"] <= r["default"] <= r["max"] and r["unit"] for r in rows.values())
    assert all(r["min"] <= r["default"] <= r["max"] for r in param_rows(ga.reservoir_params()))
    # a wiring passing its own conserved oil volume gets the same step as the flow-driven one (bit-identical here)
    p = ga.GasParams()
    c = ga.prepare(p)
    s = ga.GasState(oil_volume=jnp.asarray(0.02), dtemp=jnp.asarray(1.0))
    a = ga.step(p, c, s, 2e-3, 0.01)
    b = ga.step(p, c, s, 2e-3, 0.01, oil_volume_new=s.oil_volume + 2e-3 * 0.01)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(x, y)


def test_reservoir_defaults():
    # LP reservoir: 0.7 MPa at 298 K, 80 L; taking the HP's full isothermal swing (~46 L) it stays under ~2 MPa
    # (SPEC): isothermally ~1.6 MPa.
    r = ga.reservoir_params()
    assert (r.volume, r.p_precharge, r.T_precharge) == (80e-3, 0.7e6, 298.0)
    c = ga.prepare(r)
    hp_swing = float(ga.prepare(ga.GasParams()).oil_max)
    p_full = float(ga.observe(r, c, ga.GasState(oil_volume=jnp.asarray(hp_swing), dtemp=jnp.asarray(0.0))).pressure)
    assert 1.4e6 < p_full < 2.0e6


def test_relief_valve():
    p = ga.GasParams()
    c = ga.prepare(p)
    q0, w0 = ga.relief(p, c, jnp.asarray([30e6, 40e6]), 1e6)
    assert np.all(np.asarray(q0) == 0.0) and np.all(np.asarray(w0) == 0.0)
    # C1 at both ends of the band (slope 0 at p_max, relief_gain beyond the band), power = q * dP
    dq = jax.jit(jax.vmap(jax.grad(lambda x: ga.relief(p, c, x, 1e6)[0])))(jnp.asarray([40e6, 40.2e6 - 1.0, 41e6]))
    np.testing.assert_allclose(dq, [0.0, float(c.relief_gain), float(c.relief_gain)], rtol=1e-5, atol=1e-20)
    q, w = ga.relief(p, c, 41e6, 1e6)
    np.testing.assert_allclose(w, q * 40e6, rtol=1e-12)
    # Charging 5 L/s adiabatically into a full vessel at dt = 10 ms with the relief explicit in the start-of-step
    # pressure: monotone approach (no overshoot beyond 1 Pa of round-off) to p_max + band/2 + q/gain (within 0.5 %
    # of the excess: the compliance at the settled, hotter state differs a little from the reference one).
    pa = p.replace(tau=1e9, foam_ratio=0.0)
    ca = ga.prepare(pa)
    s = ga.state_at(pa, ca, 40e6)
    q_in, dt = 5e-3, 0.01
    body = lambda s, _: ga.step(pa, ca, s, q_in - ga.relief(pa, ca, ga.observe(pa, ca, s).pressure, 1e6)[0], dt)
    ps = np.asarray(jax.lax.scan(body, s, None, length=300)[1].pressure)
    target = 40e6 + 0.5 * pa.relief_band + q_in / float(ca.relief_gain)
    assert np.all(np.diff(ps) > -1.0)
    assert abs(ps[-1] - target) < 5e-3 * (target - 40e6)


# --------------------------------------------------------------------------------------------------------------
# dtype, vmap, gradients

def _run_steps(params, st, q, n=5, dt=0.01):
    consts = ga.prepare(params)

    def body(s, _):
        return ga.step(params, consts, s, q, dt)

    return jax.lax.scan(body, st, None, length=n)


def test_float32_preserved_and_close_to_float64():
    p64 = ga.GasParams(tau=3.0)
    s64 = ga.GasState(oil_volume=jnp.asarray(0.01), dtemp=jnp.asarray(2.0))
    p32, s32 = cast(p64, jnp.float32), cast(s64, jnp.float32)
    c32 = ga.prepare(p32)
    assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves(c32))
    st32, o32 = jax.jit(lambda p, s: _run_steps(p, s, jnp.float32(3e-3), n=200))(p32, s32)
    st64, o64 = jax.jit(lambda p, s: _run_steps(p, s, 3e-3, n=200))(p64, s64)
    leaves = jax.tree_util.tree_leaves((st32, o32, ga.relief(p32, c32, o32.pressure, 1e6)))
    assert all(x.dtype == jnp.float32 for x in leaves)
    # float32 vs float64 over 200 steps: pressure 1e-5 relative (measured 1e-6: ulps through the oil sum), gas
    # temperature 1 mK (measured 2e-5 K, since dtemp is stored relative to the wall), energy 1e-5 (measured 1e-6).
    np.testing.assert_allclose(o32.pressure, o64.pressure, rtol=1e-5)
    np.testing.assert_allclose(o32.temperature - 298.0, o64.temperature - 298.0, atol=1e-3)
    np.testing.assert_allclose(o32.internal_energy, o64.internal_energy, rtol=1e-5)


def test_vmap_equals_loop_float32():
    # A batch of designs (shell, pre-charge, tau, foam, wall temperature vary) and states, float32: vmap equals a
    # Python loop of the jitted function within 1e-5 (float32 round-off of differently fused code).
    designs = [ga.GasParams(volume=0.05, p_precharge=10e6, tau=5.0, foam_ratio=0.0),
               ga.GasParams(),
               ga.GasParams(volume=0.12, p_precharge=16e6, tau=300.0, foam_ratio=3.0, T_wall=310.0),
               ga.GasParams(tau=1e-6, foam_ratio=1.0)]
    states = [ga.GasState(oil_volume=jnp.asarray(x), dtemp=jnp.asarray(d)) for x, d in
              [(0.0, 0.0), (0.02, 5.0), (0.03, -3.0), (0.01, 1.0)]]
    params, st = cast(stack(designs), jnp.float32), cast(stack(states), jnp.float32)
    q = cast(jnp.asarray([2e-3, -1e-3, 4e-3, 1e-3]), jnp.float32)

    def fn(p, s, qq):
        s1, out = _run_steps(p, s, qq, n=20)
        return s1, out.pressure, out.temperature, out.soc_volume, out.soc_pressure

    assert_vmap_equals_loop(fn, (params, st, q), n=4, rtol=1e-5)


_GRAD_NAMES = ("p_precharge", "volume", "tau", "foam_ratio")


@jax.jit
def _grad_objective(x, q, dtemp0):
    """A scalar mixing every output after prepare + 10 steps, as a function of (p_precharge, volume, tau, foam)."""
    params = ga.GasParams().replace(**dict(zip(_GRAD_NAMES, x)))
    st = ga.GasState(oil_volume=jnp.asarray(0.02, x.dtype), dtemp=jnp.asarray(dtemp0, x.dtype))
    s1, out = _run_steps(params, st, q, n=10, dt=0.01)
    return out.pressure[-1] * 1e-6 + s1.dtemp * 10.0 + out.heat_to_wall.sum() * 1e-3 + out.internal_energy[-1] * 1e-5


_grad_fn = jax.jit(jax.grad(_grad_objective))


@pytest.mark.slow
@pytest.mark.parametrize("q, dtemp0", [(0.0, 0.0), (0.0, 5.0), (4e-3, 2.0)])
def test_gradients_finite_and_match_fd(q, dtemp0):
    # Through prepare + 10 steps w.r.t. pre-charge, shell volume, tau and foam, at zero flow (equilibrium and hot gas)
    # and while charging; float64 central differences at a 1e-4 relative step agree within 1e-5 relative (plus an
    # absolute 1e-9 of the output scale where a derivative is exactly zero, e.g. d/dtau at equilibrium).
    base = ga.GasParams()
    x0 = jnp.asarray([getattr(base, n) for n in _GRAD_NAMES])
    q, dtemp0 = jnp.asarray(q, jnp.float64), jnp.asarray(dtemp0, jnp.float64)   # one signature: one compile per dtype
    g = np.asarray(_grad_fn(x0, q, dtemp0))
    assert np.all(np.isfinite(g))
    f0 = abs(float(_grad_objective(x0, q, dtemp0)))
    for k, name in enumerate(_GRAD_NAMES):
        fd = central_fd(lambda xk: _grad_objective(x0.at[k].set(xk), q, dtemp0), float(x0[k]))
        np.testing.assert_allclose(g[k], fd, rtol=1e-5, atol=1e-9 * f0 / float(x0[k]), err_msg=name)
    # limits: isothermal and adiabatic, float32 too: no NaN in any gradient
    for tau in (1e-6, 1e9):
        for dtype in (jnp.float32, jnp.float64):
            xt = cast(x0.at[2].set(tau), dtype)
            assert np.all(np.isfinite(np.asarray(_grad_fn(xt, cast(q, dtype), cast(dtemp0, dtype)))))


def test_available_energy_rises_by_the_isothermal_work():
    """At wall temperature U - T_w*S is the Helmholtz energy, whose change is the isothermal work p dV: charging the
    default accumulator from empty to SOC 1 stores ~0.988 MJ (SPEC §3.3; BB quadrature in the report)."""
    import numpy as np
    from scipy.integrate import quad

    import hydrojax.components.gas_accumulator as ga

    p = ga.GasParams()
    c = ga.prepare(p)
    empty = ga.GasState(oil_volume=jnp.asarray(0.0), dtemp=jnp.asarray(0.0))
    full = ga.GasState(oil_volume=c.oil_max, dtemp=jnp.asarray(0.0))
    d_avail = float(ga.available_energy(p, c, full) - ga.available_energy(p, c, empty))
    work, _ = quad(lambda oil: float(ga.pressure(p.T_wall, (p.volume - oil) / c.mass)), 0.0, float(c.oil_max))
    assert d_avail == pytest.approx(work, rel=1e-6)      # an identity of the closed forms
    assert d_avail == pytest.approx(0.988e6, rel=5e-3)
    assert np.isfinite(float(jax.grad(lambda o: ga.available_energy(p, c, ga.GasState(o, jnp.asarray(1.0))))(0.02)))
