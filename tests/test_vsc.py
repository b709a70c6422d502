"""Stability control (issue #6): reference model, PID, the four distributions, brake ESC, and the integrated maneuvers
(FMVSS metrics in the scan against the numpy definitions, all strategies in one program, Fig. 8 behaviour, dt
convergence, finite gradients w.r.t. the gains)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hydrojax as hj
from hydrojax import fmvss126 as fm
from hydrojax import handling
from hydrojax.simulate import TRACE_COUNT
from hydrojax.control import vsc
from hydrojax.scenarios import sine_with_dwell, slowly_increasing_steer
from hydrojax.simulate import trajectory

P = vsc.VSCParams()
TRACK = jnp.array([1.7, 1.7])
A_REF = 27.9                      # the paper truck's SIS angle at its FMVSS 126 load (test_identify checks it)


# ------------------------------------------------------------------------------------------------ units

def test_reference_yaw_rate_linear_limit_friction_bound_and_clamp():
    L, g, v = 3.67, 9.80665, 22.0
    small = float(vsc.reference_yaw_rate(P, v, 0.005, L, 0.9, g))
    assert small == pytest.approx(v * 0.005 / (L + P.k_us * v * v / g), rel=1e-6)
    big = float(vsc.reference_yaw_rate(P, v, 0.2, L, 0.9, g))
    assert big == pytest.approx(0.85 * 0.9 * g / v, rel=1e-6)                      # friction bound
    neg = P.replace(k_us=-0.05)                                                       # oversteer: clamped
    assert float(vsc.reference_yaw_rate(neg, 60.0, 0.001, L, 0.9, g)) == pytest.approx(
        60.0 * 0.001 / (L + P.k_us_min * 3600.0 / g), rel=1e-6)
    assert float(vsc.reference_yaw_rate(P, 0.0, 0.3, L, 0.9, g)) == 0.0            # at rest, no NaN


def test_pid_dead_band_sign_saturation_and_gradients():
    s = vsc.initial_state(jnp.float64)
    _, mz_in = vsc.pid_step(P, s, 0.2 * P.dead_band, 20.0, 0.01)
    _, mz_out = vsc.pid_step(P, s, 0.3, 20.0, 0.01)
    _, mz_neg = vsc.pid_step(P, s, -0.3, 20.0, 0.01)
    assert abs(float(mz_in)) < 0.01 * abs(float(mz_out))                            # soft dead band
    assert float(mz_out) > 0.0 and float(mz_neg) == pytest.approx(-float(mz_out))
    _, mz_big = vsc.pid_step(P, s, 50.0, 20.0, 0.01)
    assert float(mz_big) <= P.mz_max                                                  # smooth saturation
    _, mz_slow = vsc.pid_step(P, s, 0.3, 0.5 * P.v_min, 0.01)
    assert float(mz_slow) == 0.0                                                      # faded out at low speed

    def f(gains, e):
        p = P.replace(kp=gains[0], ki=gains[1], kd=gains[2])
        st = s
        out = 0.0
        for _ in range(3):
            st, mz = vsc.pid_step(p, st, e, 20.0, 0.01)
            out = out + mz
        return out
    for e in (0.0, 0.01, 0.3):
        grad = jax.grad(f)(jnp.array([P.kp, P.ki, P.kd], jnp.float64), e)
        assert np.all(np.isfinite(np.asarray(grad)))


def _distribute(strategy, mz, t_base=None, reserve=None, lo=-2000.0, hi=2000.0, driven=None):
    p = P.replace(strategy=float(vsc.STRATEGIES.index(strategy)))
    t_base = jnp.full((4,), 100.0) if t_base is None else t_base
    reserve = jnp.full((4,), 1e4) if reserve is None else reserve
    driven = jnp.ones((4,)) if driven is None else driven
    return vsc.distribute(p, mz, t_base, reserve, jnp.full((4,), lo), jnp.full((4,), hi), TRACK, 0.39, driven)


@pytest.mark.parametrize("strategy", vsc.STRATEGIES)
def test_each_distribution_delivers_the_moment_when_unconstrained(strategy):
    for mz in (3000.0, -3000.0):
        t = _distribute(strategy, mz)
        delivered = float(jnp.sum(vsc.arms(TRACK) * (t - 100.0)) / 0.39)
        assert delivered == pytest.approx(mz, rel=0.03)                              # smooth ramp offset ~eps
    t = _distribute(strategy, 3000.0)                                                 # counter-clockwise moment
    d = np.asarray(t) - 100.0
    if strategy == "reduce_one_side":
        assert np.all(d[[0, 2]] < 0) and np.allclose(d[[1, 3]], 0.0, atol=0.5)      # left side only, lowered
    if strategy == "add_opposite":
        assert np.all(d[[1, 3]] > 0) and np.allclose(d[[0, 2]], 0.0, atol=0.5)      # right side only, raised
    if strategy == "equal_opposite":
        assert abs(d.sum()) < 1e-5 * np.abs(d).sum()                                  # net force unchanged


def test_distribution_limits_and_undriven_wheels():
    t = _distribute("reduce_one_side", 20000.0, lo=-300.0)
    assert float(t.min()) >= -300.0 - 1.0                                             # P/M pumping limit
    reserve = jnp.array([200.0, 1e4, 200.0, 1e4])                                     # left tyres nearly saturated
    t = _distribute("reduce_one_side", 3000.0, reserve=reserve)
    assert np.all(np.asarray(t)[[0, 2]] >= -200.0 * 0.39 - 1.0)
    w = _distribute("load_weighted", 3000.0, reserve=reserve)
    d = np.asarray(w) - 100.0
    assert abs(d[1]) > 10 * abs(d[0])                                                 # the reserve takes it
    t = _distribute("equal_opposite", 3000.0, driven=jnp.array([1.0, 1.0, 0.0, 0.0]))
    assert np.allclose(np.asarray(t)[2:], 100.0)                                      # no P/M: untouched


def test_brake_esc_wheel_choice_and_abs_release():
    kappa = jnp.zeros((4,))
    res = jnp.full((4,), 1e4)
    over = vsc.brake_esc(P, 3000.0, -0.5, kappa, res, TRACK, 0.39)    # turning right, CCW needed: oversteer
    assert int(np.argmax(np.asarray(over))) == 0                        # left (outer) front
    under = vsc.brake_esc(P, 3000.0, 0.5, kappa, res, TRACK, 0.39)     # turning left, CCW needed: understeer
    assert int(np.argmax(np.asarray(under))) == 2                       # left (inner) rear
    assert float(over[0]) == pytest.approx(3000.0 / 0.85 * 0.39, rel=0.03)
    locked = vsc.brake_esc(P, 3000.0, -0.5, jnp.full((4,), -0.3), res, TRACK, 0.39)
    assert float(locked.max()) == 0.0                                   # slip past 2x the limit: released
    assert float(vsc.brake_esc(P, 0.0, 0.3, kappa, res, TRACK, 0.39).max()) == 0.0


def test_brake_modulator_lag_and_rate_limits():
    """The ESC's wheel brakes follow their command as a first-order lag (esc_tau) within the build-up and release
    rate limits: a small step is the exact exponential, a large one ramps at the build rate, a release at the
    release rate, and the torque never goes negative."""
    dt, n = 0.001, 400
    step = jax.jit(lambda t, c: vsc.brake_modulator(P, t, c, dt))
    small = 0.2 * P.esc_build_rate * P.esc_tau                       # slope at the start = small/tau < the rate
    t, xs = jnp.zeros(()), []
    for _ in range(n):
        t = step(t, small)
        xs.append(float(t))
    time = dt * np.arange(1, n + 1)
    np.testing.assert_allclose(xs, small * (1.0 - np.exp(-time / P.esc_tau)), rtol=1e-9, atol=1e-9 * small)
    big = 20.0 * P.esc_build_rate * P.esc_tau
    t1 = step(jnp.zeros(()), big)
    assert float(t1) == pytest.approx(P.esc_build_rate * dt, rel=1e-12)     # rate-limited build-up
    t_dn = step(jnp.asarray(big), 0.0)
    assert float(t_dn) == pytest.approx(big - P.esc_release_rate * dt, rel=1e-12)
    assert P.esc_release_rate > P.esc_build_rate                      # outlet valves release faster than the pump builds
    assert 0.0 <= float(step(jnp.asarray(1.0), -5.0)) < 1.0            # a negative command releases, never below 0
    g = jax.grad(lambda c: vsc.brake_modulator(P, 100.0, c, 0.01))(150.0)
    assert float(g) == pytest.approx(-np.expm1(-0.01 / P.esc_tau), rel=1e-9)


# ------------------------------------------------------------------------------------------------ integrated

@pytest.mark.slow
def test_identify_reference_angle_and_understeer_gradient():
    ident = handling.identify([hj.paper_design(), hj.paper_design(chassis="pickup")])
    a, k = float(ident["a_ref_deg"][0]), float(ident["k_us_rad_per_g"][0])
    assert 25.0 <= a <= 32.0                                           # SPEC §5: near 25-30 deg at 20:1
    assert a == pytest.approx(A_REF, abs=0.3)
    assert k == pytest.approx(float(vsc.VSCParams().k_us), abs=3e-4)   # the shipped default is the identified one
    # the pickup chassis understeers inside the light-truck range docs/model.md states (3-7 deg/g road-wheel), its
    # A is larger, and its first wheel lift comes later than the paper chassis' (which lifts in the SIS itself)
    k_pick = np.degrees(float(ident["k_us_rad_per_g"][1]))
    assert 3.0 <= k_pick <= 7.0, k_pick
    assert float(ident["a_ref_deg"][1]) > a + 10.0
    assert 0.55 <= float(ident["lift_g"][0]) <= float(ident["lift_g_static"][0]) + 0.05
    assert float(ident["lift_g_static"][1]) > float(ident["lift_g_static"][0]) + 0.2
    with pytest.raises(ValueError, match="rate_deg_s"):
        slowly_increasing_steer(rate_deg_s=0.0)
    with pytest.raises(ValueError, match="driver"):
        sine_with_dwell(driver="floor it")


CONFIGS = [(0, 0), (1, 0), (1, 1), (1, 2), (1, 3), (2, 0)]


@pytest.fixture(scope="module")
def series_4a():
    """All six controller/strategy settings in one batch at 4A, left first, with histories; a seventh run on the
    pickup chassis (hydrostatic VSC, reduce_one_side): both body presets in the same program."""
    d = hj.paper_design()
    ds = [d.replace(**{"vsc.controller": float(c), "vsc.strategy": float(s)}) for c, s in CONFIGS]
    ds.append(hj.paper_design(chassis="pickup"))
    sc = sine_with_dwell(4.0 * A_REF, 1.0, reference_deg=A_REF, after_cos_s=2.0)
    n0 = TRACE_COUNT["n"]
    m, h = hj.simulate(sc, ds, log_every=0.01)
    return sc, ds, m, h, TRACE_COUNT["n"] - n0


@pytest.mark.slow
def test_all_strategies_in_one_program_and_no_recompile(series_4a):
    sc, ds, m, _, traces = series_4a
    assert traces == 1 and len(ds) == len(CONFIGS) + 1                # both chassis presets in one trace
    n0 = TRACE_COUNT["n"]
    swapped = [d.replace(**{"vsc.strategy": float((i + 1) % 4), "vsc.kp": 50000.0}) for i, d in enumerate(ds)]
    hj.simulate(sc, swapped, log_every=0.01)
    assert TRACE_COUNT["n"] == n0                              # new values, same program
    assert np.all(m["flags"] == 0) and np.all(np.abs(m["audit_residual_pct"]) < 1.0)


@pytest.mark.slow
def test_in_scan_fmvss_metrics_equal_the_numpy_definitions(series_4a):
    sc, _, m, h, _ = series_4a
    t = h["time_s"]
    for i in range(len(CONFIGS)):
        peak, r1, r175 = fm.yaw_ratios(t, h["yaw_rate"][i], 1.0, t_steer0=sc.steer_start_s)
        bos = fm.beginning_of_steer(t - 0.005, 4.0 * A_REF * fm.handwheel_deg(t - 0.005 - sc.steer_start_s, 1.0))
        disp = fm.lateral_displacement_at(t, h["y"][i], bos, 1.0)
        assert m["yaw_peak_rad_s"][i] == pytest.approx(peak, rel=1e-6)
        assert m["yaw_ratio_1s"][i] == pytest.approx(r1, abs=1e-4)
        assert m["yaw_ratio_175s"][i] == pytest.approx(r175, abs=1e-4)
        assert m["lateral_disp_m"][i] == pytest.approx(disp, rel=2e-3)
        # the tyre yaw-moment peak: the logged moment through the 6 Hz first-order filter (exact hold, every step)
        a = -np.expm1(-2.0 * np.pi * fm.MZ_FILTER_HZ * 0.01)
        filt, peak_mz = 0.0, 0.0
        for v in h["mz_tyre"][i]:
            filt += a * (v - filt)
            peak_mz = max(peak_mz, abs(filt))
        assert m["mz_tyre_peak_knm"][i] == pytest.approx(peak_mz / 1e3, rel=1e-4)


@pytest.mark.slow
def test_hydrostatic_vsc_stabilises_and_recovers_energy_like_fig8(series_4a):
    sc, _, m, h, _ = series_4a
    none, vsc1, esc = 0, 1, 5
    assert not m["yaw_stable"][none]                                   # the uncontrolled truck spins at 4A
    assert m["yaw_stable"][vsc1] and m["pass"][vsc1] and m["yaw_stable"][esc]
    # Fig. 8: engine off through the maneuver, no friction brake, SOC rising while a P/M pumps
    assert m["engine_starts"][vsc1] == 0 and m["audit_brake_kj"][vsc1] == pytest.approx(0.0, abs=1e-6)
    k0 = int(round(sc.steer_start_s / 0.01))
    assert h["soc"][vsc1][k0:].max() > h["soc"][vsc1][k0] + 0.02
    assert m["regen_kj"][vsc1] > 50.0
    assert np.any(h["pm_torque"][vsc1] < -50.0)                        # a wheel P/M pumps
    # brake ESC: friction-brake heat and no recovery
    assert m["brake_kj"][esc] > 50.0 and m["regen_kj"][esc] == pytest.approx(0.0, abs=1e-3)


@pytest.mark.slow
def test_left_and_right_mirror_with_vsc():
    d = hj.paper_design()
    sc = sine_with_dwell(100.0, 1.0, reference_deg=A_REF, after_cos_s=1.0)
    sc = sc.replace(steer_amplitude=np.radians([100.0, -100.0]))
    m, h = hj.simulate(sc, [d, d], log_every=0.01)
    np.testing.assert_allclose(h["yaw_rate"][0], -h["yaw_rate"][1], atol=2e-4)
    assert m["yaw_ratio_1s"][0] == pytest.approx(m["yaw_ratio_1s"][1], abs=1e-3)


@pytest.mark.slow
def test_metrics_converge_in_dt():
    """SPEC §8: halving dt (and a 4x smaller reference) moves yaw-rate ratios < 1 point, displacement < 2 %. Logged
    at 10 ms like this file's other maneuvers, so the 10 ms run is their program (the logs are not read)."""
    d = hj.paper_design()
    sc = sine_with_dwell(3.5 * A_REF, 1.0, reference_deg=A_REF, after_cos_s=2.0)
    res = {dt: hj.simulate(sc, [d], dt=dt, log_every=0.01)[0] for dt in (0.01, 0.005, 0.0025)}
    ref = res[0.0025]
    for dt in (0.01, 0.005):
        for key in ("yaw_ratio_1s", "yaw_ratio_175s"):
            assert abs(res[dt][key][0] - ref[key][0]) < 0.01, (dt, key)
        assert res[dt]["lateral_disp_m"][0] == pytest.approx(ref["lateral_disp_m"][0], rel=0.02)


@pytest.mark.slow
def test_gradients_wrt_gains_are_finite():
    d = hj.paper_design()
    sc = sine_with_dwell(4.0 * A_REF, 1.0, reference_deg=A_REF, lead_s=0.2, after_cos_s=0.5)

    def loss(g):
        out, _ = trajectory(sc, d.replace(**{"vsc.kp": g[0], "vsc.ki": g[1], "vsc.kd": g[2],
                                             "vsc.dead_band": g[3]}))
        mm = out.maneuver
        return mm.err2 + mm.beta2 + 1e-10 * mm.mz2 + mm.speed_loss
    g = jax.jit(jax.grad(loss))(jnp.array([P.kp, P.ki, P.kd, P.dead_band], jnp.float32))
    assert np.all(np.isfinite(np.asarray(g))) and np.any(np.asarray(g) != 0.0)


def test_amplitude_series_padded_to_a_static_maximum_and_masked():
    amps, mask = handling.amplitude_table([A_REF, 60.0])
    assert amps.shape[0] == 2 and mask[0].all() and not mask[1].all()       # the larger A has the shorter series
    assert list(amps[1][mask[1]]) == fm.amplitudes_deg(60.0)
    assert np.all(amps[1][~mask[1]] == amps[1][mask[1]][-1])                 # padding repeats a valid run


@pytest.mark.slow
def test_hold_keeps_the_entry_throttle_and_coast_releases_it(series_4a):
    d = hj.paper_design().replace(**{"vsc.controller": 0.0})
    k0 = 100                                                                  # steer starts at 1.0 s
    sc = sine_with_dwell(1.5 * A_REF, 1.0, reference_deg=A_REF, after_cos_s=0.5, driver="hold")
    m, h = hj.simulate(sc, [d], log_every=0.01)
    pedal = h["pedal"][0]
    assert pedal[k0 - 5] > 0.05 and np.allclose(pedal[k0:], pedal[k0], atol=1e-6)
    assert abs(h["speed"][0][k0] - sc.v0) < 0.05                             # it held 80 km/h to the steer
    # coast, the default driver (the uncontrolled run of the 4A batch): no pedal, no regeneration, slowing down
    sc4, _, m4, h4, _ = series_4a
    assert sc4.driver == "coast" and CONFIGS[0] == (0, 0)
    assert np.all(h4["pedal"][0] == 0.0) and m4["regen_kj"][0] < 1.0
    assert h4["speed"][0][-1] < h4["speed"][0][0] - 0.3
