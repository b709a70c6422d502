import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax.components import pump_motor as pm
from hydrojax.datagen import pump_motor_tables as gen
from hydrojax.design import loss_table_from_file
from hydrojax.io.package import data_file, read_text
from hydrojax.io.pump_motor_maps import DEFAULT_TABLE
from hydrojax.units import CC, MPA, RPM
from tests.helpers import assert_vmap_equals_loop, cast, stack

SETS = ("pourmovahed_uw", "manufacturer")
# jitted once per shape/static setting: eager evaluation compiles primitive by primitive, which dominates test time
ev = jax.jit(pm.evaluate)
eff = jax.jit(pm.efficiencies)
x_for_t = jax.jit(pm.x_for_torque)
act = jax.jit(pm.actuator_step)


def _mix(D, x, w, dp, p):
    o = pm.evaluate(p.replace(displacement=D), x, w, dp)
    return o.q_hp * 1e3 + o.t_shaft * 1e-2 + 1e-5 * o.p_loss   # one scalar touching every output (finiteness checks)


def _x_for_t_of_d(D, t, w, dp, p):
    return pm.x_for_torque(p.replace(displacement=D), t, w, dp)


# gradients w.r.t. D and the inputs (not w.r.t. table values: that scatter-add only slows compilation down)
_grad_mix = jax.jit(jax.grad(_mix, argnums=(0, 1, 2, 3)))
_grad_x_for_t = jax.jit(jax.vmap(jax.grad(_x_for_t_of_d, argnums=(0, 1, 2, 3)), in_axes=(None, 0, 0, 0, None)))


def grad_mix(p, x, w, dp):
    return _grad_mix(p.displacement, x, w, dp, p)


def grad_x_for_t(p, t, w, dp):
    return _grad_x_for_t(p.displacement, t, w, dp, p)


def _finite(tree):
    return all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree_util.tree_leaves(tree))


def test_loss_sets_constructor_and_rated_speed():
    p = pm.pump_motor_params()
    assert (p.c_s, p.c_st, p.c_v, p.c_f, p.c_h) == (1.04e-9, 1.2e-5, 1.53e5, 4.8e-3, 0.0)
    q = pm.pump_motor_params("manufacturer", displacement=110 * CC)
    assert (q.c_s, q.c_st, q.c_v, q.c_f, q.c_h, q.displacement) == (4.26e-9, 0.0, 2.35e4, 0.0537, 53.6, 110 * CC)
    with pytest.raises(ValueError, match="manufacturer.*pourmovahed_uw"):
        pm.loss_set("bosch")
    with pytest.raises(ValueError, match="loss_model"):
        pm.PumpMotorParams(loss_model="spline")
    with pytest.raises(ValueError, match="needs a LossTable"):
        pm.evaluate(pm.PumpMotorParams(loss_model="table"), 0.5, 100.0, 1e7)
    # rated speed: 4500 rpm at 55 cc, ~ D^(-1/3) (SPEC: ~3400 rpm for the 125 cc engine pump); an explicit value wins
    assert float(pm.rated_speed(p)) / RPM == pytest.approx(4500.0, rel=1e-12)
    assert float(pm.rated_speed(pm.pump_motor_params(displacement=125 * CC))) / RPM == pytest.approx(
        4500.0 * (55.0 / 125.0) ** (1.0 / 3.0), rel=1e-12)
    assert pm.rated_speed(p.replace(speed_rated=300.0)) == 300.0


def test_four_quadrant_signs():
    """x*omega > 0 motors (draws HP oil, delivers shaft power); x*omega < 0 pumps (absorbs shaft power, feeds HP)."""
    w, dp = 200.0, 20 * MPA
    for name in SETS:
        p = pm.pump_motor_params(name)
        for x, omega in [(0.5, w), (-0.5, w), (0.5, -w), (-0.5, -w)]:
            o = ev(p, x, omega, dp)
            motoring = x * omega > 0
            assert np.sign(o.t_shaft) == np.sign(x)              # torque follows x (dp > 0) in all four quadrants
            assert (o.q_hp > 0) == motoring                      # drawn from HP motoring, delivered pumping
            assert (o.p_shaft > 0) == motoring and (o.p_hyd > 0) == motoring
            assert o.p_loss > 0 and o.q_loss > 0 and o.t_loss > 0
            # reversing both x and omega: same flow, opposite torque (the machine is symmetric)
            r = ev(p, -x, -omega, dp)
            np.testing.assert_allclose([r.q_hp, r.t_shaft], [o.q_hp, -o.t_shaft], rtol=1e-14)


@pytest.mark.parametrize("name", SETS)
def test_shaft_power_never_beats_hydraulic_power_dense_grid(name):
    """p_shaft <= p_hyd everywhere: motoring (p_shaft > 0) gives out no more than it takes, pumping (p_hyd < 0) takes
    at least what it delivers. Grid includes x = 0, omega = 0, dp = 0 and (off-design) dp < 0."""
    p = pm.pump_motor_params(name)
    x = np.linspace(-1, 1, 41)[:, None, None]
    w = np.linspace(-600, 600, 41)[None, :, None]
    dp = np.concatenate([[-1 * MPA, -1e3], np.linspace(0, 40 * MPA, 21)])[None, None, :]
    o = ev(p, x, w, dp)
    scale = np.abs(o.p_hyd) + np.abs(o.p_shaft) + 1e-300
    # float64 rounding of q_hp*dp - t_shaft*omega: a few ulp of the power scale; 1e-12 relative is ample
    assert np.all(o.p_hyd - o.p_shaft >= -1e-12 * scale)
    assert np.all(o.p_loss >= 0.0)
    np.testing.assert_allclose(o.p_loss, o.p_hyd - o.p_shaft, rtol=0, atol=1e-12 * scale.max())
    motoring, pumping = np.asarray(o.p_shaft > 0), np.asarray(o.p_hyd < 0)
    assert motoring.sum() > 1000 and pumping.sum() > 1000       # both regions are really exercised


def test_reference_efficiencies():
    """SPEC §3.2 oil, 55 cc/rev, 2000 rpm, 17 MPa, motoring: eta = p_shaft/(q_hp*dp). Tolerance: 1 point (brief);
    measured 93.01 / 69.42 / 40.85 % (pourmovahed_uw, x = 1 / 0.2 / 0.1) and 89.27 % (manufacturer, x = 1)."""
    w, dp = 2000 * RPM, 17 * MPA
    cases = [("pourmovahed_uw", 1.0, 0.930), ("pourmovahed_uw", 0.2, 0.694), ("pourmovahed_uw", 0.1, 0.409),
             ("manufacturer", 1.0, 0.893)]
    for name, x, expected in cases:
        p = pm.pump_motor_params(name)
        e = eff(p, x, w, dp)
        assert bool(e.defined) and bool(e.motoring)
        assert float(e.eta) == pytest.approx(expected, abs=0.01)
        assert float(e.eta) == pytest.approx(float(e.eta_v * e.eta_m), rel=1e-12)   # eta = eta_v*eta_m (identity)
        o = ev(p, x, w, dp)
        assert float(e.eta) == pytest.approx(float(o.t_shaft * w / (o.q_hp * dp)), rel=1e-12)
        ep = eff(p, -x, w, dp)                   # pumping at the same point: defined, in (0, 1)
        assert bool(ep.defined) and not bool(ep.motoring) and 0.0 < float(ep.eta) < 1.0
        assert float(ep.eta) == pytest.approx(float(ep.eta_v * ep.eta_m), rel=1e-12)
    # where losses exceed the ideal output (x = 0.02 motoring) the overall efficiency is "not defined" -> 0, no NaN
    e = eff(pm.pump_motor_params(), 0.02, w, dp)
    assert not bool(e.defined) and float(e.eta) == 0.0 and np.isfinite(float(e.eta_m))
    e0 = eff(pm.pump_motor_params(), 0.0, w, dp)
    assert float(e0.eta) == 0.0 and float(e0.eta_v) == 0.0 and float(e0.eta_m) == 0.0


def test_zero_displacement_and_zero_speed_are_finite():
    for name in SETS:
        p = pm.pump_motor_params(name)
        for w in (0.0, 200.0, -200.0):
            for dp in (0.0, 17 * MPA):
                o = ev(p, 0.0, w, dp)
                assert _finite(o)
                if w != 0.0:
                    assert float(o.t_loss) > 0.0 and np.sign(float(o.t_shaft)) == -np.sign(w)   # idle drag opposes
                if dp > 0.0:
                    assert float(o.q_loss) > 0.0 and float(o.q_hp) > 0.0       # leakage HP -> LP even at x = 0
                assert _finite(grad_mix(p, 0.0, w, dp))
        # zero speed, zero pressure, zero displacement together
        o = ev(p, 0.0, 0.0, 0.0)
        assert float(o.q_hp) == 0.0 and float(o.t_shaft) == 0.0 and float(o.p_loss) == 0.0


def _outputs(D, x, w, dp, p):
    o = pm.evaluate(p.replace(displacement=D), x, w, dp)
    return jnp.stack([o.q_hp, o.t_shaft, o.p_loss])


jac_outputs = jax.jit(jax.jacfwd(_outputs, argnums=(0, 1, 2, 3)))
outputs = jax.jit(_outputs)


def test_gradients_match_finite_differences():
    """d/d(D, x, omega, dp) of q_hp, t_shaft, p_loss (forward-mode Jacobian) vs central differences (float64,
    relative step 1e-4: truncation ~1e-8 relative, so 1e-6 is a safe tolerance). Points avoid the eps-wide
    regularisation zones."""
    pt = np.array([55 * CC, 0.6, -180.0, 17 * MPA])
    h = 1e-4 * np.abs(pt)
    for name in SETS:
        p = pm.pump_motor_params(name)
        jac = np.stack([np.asarray(j) for j in jac_outputs(*pt, p)], axis=1)       # (3 outputs, 4 inputs)
        args = np.tile(pt[:, None], (1, 8))                                       # all +-h perturbations at once
        for k in range(4):
            args[k, 2 * k] += h[k]
            args[k, 2 * k + 1] -= h[k]
        vals = np.asarray(outputs(*args, p))                                      # (3, 8)
        fd = (vals[:, 0::2] - vals[:, 1::2]) / (2.0 * h[None, :])
        np.testing.assert_allclose(jac, fd, rtol=1e-6, err_msg=name)


def _table_bound_q(p, c, h_dp):
    # trilinear error of the only non-multilinear term, k_st*sqrt(dp): at most k_st*sqrt(h)/4 (first cell, at h/4),
    # plus the analytic side's safe_sqrt offset k_st*eps_sqrt
    return float(c.k_st) * (np.sqrt(h_dp) / 4.0 + p.eps_sqrt)


def test_table_provider_matches_analytic_off_grid():
    """Shipped 55 cc table vs the analytic model at 2000 random off-grid points within the grid.
    T: the default set's t_loss is multilinear in (|x|, |omega|, dp), so only the CSV's 11 significant digits remain
    (rtol 1e-9). Q: bound above (~9e-8 m^3/s) plus CSV rounding; for dp >= 10 MPa the error is < 3e-4 of the orifice
    term, so 1e-3 of q_loss is a safe relative bound there."""
    pa, pt = pm.pump_motor_params(), pm.pump_motor_params(loss_model="table", table=loss_table_from_file())
    assert pt.table.displacement == pytest.approx(55 * CC, rel=1e-12)
    rng = np.random.default_rng(1)
    n = 2000
    x, w, dp = rng.uniform(-1, 1, n), rng.uniform(-6000 * RPM, 6000 * RPM, n), rng.uniform(0, 40 * MPA, n)
    oa, ot = ev(pa, x, w, dp), ev(pt, x, w, dp)
    h_dp = pt.table.q_loss.step[2]
    bound = _table_bound_q(pa, pm.prepare(pa), h_dp)
    err_q = np.abs(np.asarray(ot.q_loss - oa.q_loss))
    assert err_q.max() <= bound + 1e-9 * np.abs(oa.q_loss).max()
    hi = dp >= 10 * MPA
    assert np.all(err_q[hi] <= 1e-3 * np.abs(np.asarray(oa.q_loss))[hi])
    np.testing.assert_allclose(ot.t_loss, oa.t_loss, rtol=1e-9)
    np.testing.assert_allclose(ot.t_shaft, oa.t_shaft, rtol=1e-9, atol=1e-9 * float(np.abs(oa.t_shaft).max()))
    # gradients through the table are finite (w.r.t. x, omega, dp, D), also at x = 0, omega = 0, dp = 0
    for args in [(0.4, 150.0, 17 * MPA), (0.0, 0.0, 0.0)]:
        assert _finite(grad_mix(pt, *args))


def test_table_with_churning_term_and_displacement_scaling():
    """(a) A table generated in memory from the manufacturer set (churning ~ |x|*omega^2): t_loss error bounded by the
    linear-interpolation error of omega^2, k_h*h_w^2/4. (b) Scaled to 125 cc by D/D_table: exact for terms linear
    in d, off by (s - s^(2/3)) of the orifice term (s = D/D_table): documented, not hidden."""
    pa = pm.pump_motor_params("manufacturer")
    pt = pm.pump_motor_params("manufacturer", loss_model="table", table=gen.table_for(pa, "manufacturer"))
    c = pm.prepare(pa)
    h_w = pt.table.t_loss.step[1]
    rng = np.random.default_rng(2)
    x, w, dp = rng.uniform(-1, 1, 500), rng.uniform(-600, 600, 500), rng.uniform(0, 40 * MPA, 500)
    err_t = np.abs(np.asarray(ev(pt, x, w, dp).t_loss - ev(pa, x, w, dp).t_loss))
    assert err_t.max() <= float(c.k_h) * h_w ** 2 / 4.0 * 1.0001 + 1e-9
    # (b) default table at 125 cc
    D = 125 * CC
    pa = pm.pump_motor_params(displacement=D)
    pt = pm.pump_motor_params(loss_model="table", table=loss_table_from_file()).replace(displacement=D)
    oa, ot = ev(pa, x, w, dp), ev(pt, x, w, dp)
    np.testing.assert_allclose(ot.t_loss, oa.t_loss, rtol=1e-9)        # Cv, Cf terms are linear in d
    s = D / (55 * CC)
    c55 = pm.prepare(pm.pump_motor_params())
    orifice = float(c55.k_st) * np.sqrt(dp)                             # orifice term of the 55 cc table
    expected_err = (s - s ** (2.0 / 3.0)) * orifice
    extra = s * _table_bound_q(pm.pump_motor_params(), c55, pt.table.q_loss.step[2])
    assert np.all(np.abs(np.asarray(ot.q_loss - oa.q_loss) - expected_err) <= extra + 1e-9 * np.abs(oa.q_loss))


def test_x_for_torque_inverts_evaluate():
    """Round trip t -> x -> t in all four quadrants. Analytic: exact up to B*eps_x (churning * smooth-|x| offset)
    + rounding; table (default, t_loss independent of |x|): exact up to rounding."""
    rng = np.random.default_rng(3)
    w = rng.choice([-1, 1], 400) * rng.uniform(20, 450, 400)
    dp = rng.uniform(5, 40, 400) * MPA
    x_true = rng.uniform(-1, 1, 400)
    for p in (pm.pump_motor_params(), pm.pump_motor_params("manufacturer"),
              pm.pump_motor_params(loss_model="table", table=loss_table_from_file())):
        c = pm.prepare(p)
        t = ev(p, x_true, w, dp).t_shaft
        x = x_for_t(p, t, w, dp)
        t_back = ev(p, x, w, dp).t_shaft
        tol = float(c.k_h) * w ** 2 * p.eps_x + 1e-9 * np.abs(np.asarray(t)).max()
        assert np.all(np.abs(np.asarray(t_back - t)) <= tol)
        # infeasible demands saturate at |x| = 1; dp -> 0 and omega = 0 stay finite with finite gradients
        t_s = np.array([1e5, -1e5, 50.0, 50.0, 0.0])
        w_s = np.array([100.0, 100.0, 100.0, 0.0, 0.0])
        dp_s = np.array([17 * MPA, 17 * MPA, 0.0, 17 * MPA, 0.0])
        xs = np.asarray(x_for_t(p, t_s, w_s, dp_s))
        assert xs[0] == 1.0 and xs[1] == -1.0 and np.all(np.isfinite(xs))
        assert _finite(grad_x_for_t(p, t_s, w_s, dp_s))


def test_actuator_lag_and_rate_limit():
    p = pm.pump_motor_params()
    dt = 1e-3
    # small step (never rate-limited): exact exponential at every step, and two half steps == one step
    x, x_cmd = 0.2, 0.3
    xs = [x]
    for _ in range(200):
        xs.append(float(act(p, xs[-1], x_cmd, dt)))
    t = dt * np.arange(201)
    np.testing.assert_allclose(xs, x_cmd + (x - x_cmd) * np.exp(-t / p.tau_actuator), rtol=1e-12)
    two_half = act(p, act(p, x, x_cmd, dt / 2), x_cmd, dt / 2)
    assert float(two_half) == pytest.approx(float(act(p, x, x_cmd, dt)), rel=1e-13)
    # over-center reversal -1 -> +1: the rate limit binds (lag alone would start at 2/tau = 25 /s > 10 /s)
    xs = [-1.0]
    for _ in range(400):
        xs.append(float(act(p, xs[-1], 1.0, dt)))
    rate = np.diff(xs) / dt
    assert rate.max() <= p.rate_max * (1 + 1e-12) and rate[0] == pytest.approx(p.rate_max, rel=1e-12)
    assert max(np.abs(xs)) <= 1.0
    # 120 rate-limited steps of 0.01 reach x = 0.2, where the lag's own step (0.8*(1 - exp(-dt/tau)) < 0.01) takes
    # over: 280 exact exponential steps follow
    assert xs[120] == pytest.approx(0.2, abs=1e-12)
    assert xs[-1] == pytest.approx(1.0 - 0.8 * np.exp(-0.28 / p.tau_actuator), rel=1e-12)
    # commands beyond |x| = 1 are clipped; gradients finite
    assert float(act(p, 0.5, 5.0, 0.1)) == pytest.approx(1.0 - 0.5 * np.exp(-0.1 / p.tau_actuator))
    g = jax.jit(jax.grad(lambda xc, tau: pm.actuator_step(p.replace(tau_actuator=tau), 0.1, xc, dt),
                         argnums=(0, 1)))(0.2, 0.08)
    assert all(np.isfinite(float(v)) for v in g) and float(g[0]) > 0


def test_vmap_over_designs_equals_loop_float32():
    """Batch of 8 designs (D, loss coefficients, oil) and inputs, float32: vmap == loop of jit within rtol 1e-5
    (a few float32 ulp from different fusion); inputs avoid cancellations (|x| >= 0.3, dp >= 5 MPa)."""
    rng = np.random.default_rng(4)
    n = 8
    designs = []
    for i in range(n):
        base = pm.pump_motor_params(SETS[i % 2])
        designs.append(base.replace(displacement=float(rng.uniform(28, 180)) * CC, rho=float(rng.uniform(840, 890)),
                                    nu=float(rng.uniform(20, 46)) * 1e-6, c_f=base.c_f * float(rng.uniform(0.8, 1.2))))
    P = cast(stack(designs), jnp.float32)
    x = cast(rng.choice([-1, 1], n) * rng.uniform(0.3, 1.0, n), jnp.float32)
    w = cast(rng.choice([-1, 1], n) * rng.uniform(50, 400, n), jnp.float32)
    dp = cast(rng.uniform(5, 35, n) * MPA, jnp.float32)
    assert ev(jax.tree_util.tree_map(lambda a: a[0], P), x[0], w[0], dp[0]).q_hp.dtype == jnp.float32

    def step(p, x, w, dp):
        o = pm.evaluate(p, x, w, dp)
        return o, pm.x_for_torque(p, o.t_shaft, w, dp), act(p, x, -x, 1e-3)
    # jit around the vmapped function (eager vmap compiles primitive by primitive; same result)
    assert_vmap_equals_loop(jax.jit(step), (P, x, w, dp), n, rtol=1e-5)
    # table model: batched designs sharing the (stacked) shipped table
    table = loss_table_from_file()
    Pt = cast(stack([pm.pump_motor_params(loss_model="table", table=table).replace(displacement=d.displacement)
                     for d in designs]), jnp.float32)
    assert_vmap_equals_loop(ev, (Pt, x, w, dp), n, rtol=1e-5)
    # gradient w.r.t. the batched displacement is finite in float32
    g = jax.jit(jax.vmap(jax.grad(lambda p, x, w, dp: pm.evaluate(p, x, w, dp).t_shaft)))(P, x, w, dp)
    assert np.all(np.isfinite(np.asarray(g.displacement)))


def test_generator_is_deterministic_and_file_is_packaged():
    """Regenerating gives byte-identical text here (same numpy/libm); on another platform allow rtol 1e-9 per value
    (pow() may differ by an ulp, printed at 11 significant digits)."""
    assert data_file(DEFAULT_TABLE).is_file()                  # found through importlib.resources
    shipped = read_text(DEFAULT_TABLE)
    assert gen.render(gen.generate()) == shipped
    assert len(shipped.encode()) < 1_000_000
    t = loss_table_from_file()
    assert t.q_loss.shape == (11, 13, 21) and t.t_loss.shape == (11, 13, 21)
    np.testing.assert_allclose(t.q_loss.values, gen.table_from_frame(gen.generate()).q_loss.values, rtol=1e-10)
