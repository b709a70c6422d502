"""The EPA drive-cycle speed tolerance as written (40 CFR 86.115-78(b)(1)-(2), paragraph not verified; 40 CFR
600.109-08(b)(2) for the HWFET), evaluated at every step: the band, the in-scan monitor and the rule on synthetic speed
and pedal sequences at dt = 0.01 s (no truck), plus one short whole-truck check (slow)."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

from hydrojax import metrics as mx
from hydrojax.metrics import (FULL_POWER_PEDAL, TRACE_TOLERANCE_MPS, initial_monitor, trace_band_at_steps,
                              trace_errors, trace_monitor_step, trace_rule_metrics, trace_tolerance_band)
from hydrojax.units import MPH

DT = 0.01
TOL = TRACE_TOLERANCE_MPS
TRACES = {"n": 0}
# the band as one compiled program per (trace_dt, dt, n_steps), as the scan uses it (op by op, each of its few dozen
# operations would compile on its own: most of these tests' time)
band_at_steps = jax.jit(trace_band_at_steps, static_argnums=(1, 2, 3))


@functools.partial(jax.jit, static_argnames=("trace_dt", "dt"))
def _monitor(trace, speed, pedal, *, trace_dt=1.0, dt=DT):
    """The run monitor after stepping through ``speed``/``pedal`` (the values at each step's end), as the scan does:
    the band precomputed from the trace, indexed by the step counter."""
    TRACES["n"] += 1
    band = trace_band_at_steps(trace, trace_dt, dt, speed.shape[0])
    mon0 = initial_monitor(jnp.zeros((1,), trace.dtype), jnp.zeros((), trace.dtype), jnp.ones((), trace.dtype), 0.0,
                        trace.dtype)

    def step(mon, x):
        k, v, p = x
        return trace_monitor_step(mon, band[k], v, p), None

    mon, _ = lax.scan(step, mon0, (jnp.arange(speed.shape[0], dtype=jnp.int32), speed, pedal))
    return mon


def _rule(trace, speed, pedal=None, dtype=jnp.float64, dt=DT, trace_dt=1.0):
    speed = np.asarray(speed, np.float64)
    pedal = np.zeros_like(speed) if pedal is None else np.broadcast_to(np.asarray(pedal, np.float64), speed.shape)
    mon = _monitor(jnp.asarray(trace, dtype), jnp.asarray(speed, dtype), jnp.asarray(pedal, dtype),
                   trace_dt=trace_dt, dt=dt)
    return trace_rule_metrics(mon, dt), mon


def _constant(v=10.0, seconds=20):
    """A constant trace (1 s samples) and the truck on it: speeds at t = (k+1) dt, k = 0 .. n-1."""
    n = int(round(seconds / DT))
    return np.full(seconds + 1, v), np.full(n, v)


def _excursion(speed, start_s, n_steps, delta):
    out = speed.copy()
    k0 = int(round(start_s / DT))
    out[k0:k0 + n_steps] += delta
    return out


def _reference(speed, pedal, lo, hi, dt):
    """The rule in plain Python: consecutive unexcused steps outside are one excursion."""
    run = longest = count = outside = 0
    worst = 0.0
    for v, p, a, b in zip(speed, pedal, lo, hi):
        excess = max(v - b, (a - v) if p < FULL_POWER_PEDAL else 0.0)
        if excess > 0.0:
            count += run == 0
            run += 1
            outside += 1
            worst = max(worst, excess)
        else:
            run = 0
        longest = max(longest, run)
    return dict(trace_ok=longest * dt < 2.0 - 1e-9, trace_longest_excursion_s=longest * dt,
                trace_excursions=count, trace_s_outside=outside * dt, trace_max_err_mph=worst / MPH)


def _assert_same(got, want, i, tol):
    for key, value in want.items():
        if key == "trace_ok":
            assert bool(got[key][i]) == value
        else:
            assert got[key][i] == pytest.approx(value, abs=tol), key


# ------------------------------------------------------------------------------------------------ the rule

@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_an_excursion_of_1_9_s_passes_and_2_1_s_fails(dtype):
    trace, speed = _constant()
    above = 3 * MPH                                            # 1 mph beyond the upper limit
    ok, _ = _rule(trace, _excursion(speed, 5.0, 190, above), dtype=dtype)
    assert bool(ok["trace_ok"]) and ok["trace_excursions"] == 1
    assert ok["trace_longest_excursion_s"] == pytest.approx(1.9) and ok["trace_s_outside"] == pytest.approx(1.9)
    assert ok["trace_max_err_mph"] == pytest.approx(1.0, abs=1e-5)  # float32: 1e-6 relative on 10 m/s
    bad, _ = _rule(trace, _excursion(speed, 5.0, 210, above), dtype=dtype)
    assert not bool(bad["trace_ok"]) and bad["trace_longest_excursion_s"] == pytest.approx(2.1)
    edge, _ = _rule(trace, _excursion(speed, 5.0, 200, above), dtype=dtype)
    assert not bool(edge["trace_ok"])                          # exactly 2 s is not "less than 2 seconds"
    below = _excursion(speed, 5.0, 199, -above)                # a shortfall at part pedal counts the same way
    assert bool(_rule(trace, below, dtype=dtype)[0]["trace_ok"])


def test_two_separate_excursions_of_1_5_s_pass_and_count_two():
    trace, speed = _constant()
    v = _excursion(_excursion(speed, 3.0, 150, 3 * MPH), 10.0, 150, -3 * MPH)
    m, _ = _rule(trace, v)
    assert bool(m["trace_ok"]) and m["trace_excursions"] == 2
    assert m["trace_longest_excursion_s"] == pytest.approx(1.5) and m["trace_s_outside"] == pytest.approx(3.0)
    # back inside for one step between two 1.5 s runs: still two occasions
    v = _excursion(_excursion(speed, 3.0, 150, 3 * MPH), 3.0 + 1.51, 150, 3 * MPH)
    m, _ = _rule(trace, v)
    assert bool(m["trace_ok"]) and m["trace_excursions"] == 2 and m["trace_s_outside"] == pytest.approx(3.0)


def test_a_shortfall_at_full_pedal_is_excused_and_at_half_pedal_fails():
    trace, speed = _constant(20.0)
    v = _excursion(speed, 5.0, 400, -4 * MPH)                  # 4 s, 2 mph under the lower limit
    k = np.arange(v.size)
    during = (k >= 500) & (k < 900)
    full, _ = _rule(trace, v, np.where(during, 1.0, 0.3))
    assert bool(full["trace_ok"]) and full["trace_s_outside"] == 0.0 and full["trace_excursions"] == 0
    assert full["trace_max_err_mph"] == 0.0 and full["trace_s_excused"] == pytest.approx(4.0)   # reported
    at_threshold, _ = _rule(trace, v, np.where(during, FULL_POWER_PEDAL, 0.3))
    assert bool(at_threshold["trace_ok"])
    half, _ = _rule(trace, v, np.where(during, 0.5, 0.3))
    assert not bool(half["trace_ok"]) and half["trace_s_outside"] == pytest.approx(4.0)
    assert half["trace_excursions"] == 1 and half["trace_max_err_mph"] == pytest.approx(2.0)
    # full pedal excuses only speeds below the band: over-speed at full pedal still counts
    over, _ = _rule(trace, _excursion(speed, 5.0, 250, 3 * MPH), 1.0)
    assert not bool(over["trace_ok"]) and over["trace_s_outside"] == pytest.approx(2.5)
    # full pedal for part of a shortfall splits it: 1.5 s + excused 1 s + 1.5 s
    pedal = np.where((k >= 650) & (k < 750), 1.0, 0.0)
    split, _ = _rule(trace, v, pedal)
    assert bool(split["trace_ok"]) and split["trace_excursions"] == 2 and split["trace_s_outside"] == pytest.approx(3.0)


def test_sub_second_excursions_are_seen_that_1_hz_samples_miss():
    trace, speed = _constant()
    v = _excursion(speed, 5.35, 30, 3 * MPH)                   # t = 5.36 .. 5.65 s
    m, _ = _rule(trace, v)
    assert bool(m["trace_ok"]) and m["trace_excursions"] == 1
    assert m["trace_longest_excursion_s"] == pytest.approx(0.3) and m["trace_s_outside"] == pytest.approx(0.3)
    per_s = v[int(round(1 / DT)) - 1::int(round(1 / DT))]      # the speed at t = 1, 2, ... s
    lo, hi = trace_tolerance_band(np.arange(1.0, 21.0), trace[1:])
    assert trace_errors(lo, hi, per_s)[0] == 0.0                # the old 1 Hz check sees nothing


# ------------------------------------------------------------------------------------------------ the band

def test_band_takes_the_extremes_within_one_second_around_a_step_in_the_trace():
    trace = np.where(np.arange(21) < 6, 0.0, 10.0)             # 0 up to t = 5 s, a 1 s ramp, 10 from t = 6 s
    band = np.asarray(band_at_steps(jnp.asarray(trace), 1.0, DT, 2000))
    t = (np.arange(2000) + 1) * DT
    at = lambda s: int(round(s / DT)) - 1                      # noqa: E731 (step index ending at t = s)
    assert band[at(6.0), 0] == pytest.approx(-TOL)             # t - 1 = 5: the old speed is still in the window
    assert band[at(6.5), 0] == pytest.approx(5.0 - TOL)        # t - 1 = 5.5 on the ramp
    assert band[at(7.0), 0] == pytest.approx(10.0 - TOL)
    assert band[at(4.0), 1] == pytest.approx(TOL)              # t + 1 = 5: not yet rising
    assert band[at(4.5), 1] == pytest.approx(5.0 + TOL)        # the ramp ahead widens the band upward
    # the truck one second behind the trace, or one second ahead, stays inside the band: no excursion at all
    lag = np.interp(t - 1.0, np.arange(21.0), trace)
    lead = np.interp(t + 1.0, np.arange(21.0), trace)
    for v in (lag, lead):
        m, _ = _rule(trace, v)
        assert bool(m["trace_ok"]) and m["trace_s_outside"] == 0.0
    # 1.6 s behind, the old speed is out of the band past t = 6 s (from 6.09 s, until the lagged speed catches up)
    late, _ = _rule(trace, np.interp(t - 1.6, np.arange(21.0), trace))
    assert late["trace_excursions"] == 1 and 0.0 < late["trace_longest_excursion_s"] < 2.0


@pytest.mark.parametrize("trace_dt, dt", [(1.0, 0.01), (0.3, 0.01), (2.5, 0.05), (1.0, 0.025)])
def test_band_matches_a_brute_force_window_and_the_per_second_band(trace_dt, dt):
    rng = np.random.default_rng(3)
    samples = np.abs(np.cumsum(rng.normal(0.0, 2.0, 60)))
    n = int(round(0.9 * (samples.size - 1) * trace_dt / dt))
    band = np.asarray(band_at_steps(jnp.asarray(samples), trace_dt, dt, n))
    g = np.arange(samples.size) * trace_dt
    t = (np.arange(n) + 1) * dt
    for k in range(0, n, 7):
        a, b = t[k] - 1.0, t[k] + 1.0
        pts = np.concatenate([[a, b], g[(g > a) & (g < b)]])
        vals = np.interp(pts, g, samples)
        assert band[k, 0] == pytest.approx(vals.min() - TOL, abs=1e-9)
        assert band[k, 1] == pytest.approx(vals.max() + TOL, abs=1e-9)
    if trace_dt == 1.0:                                        # at whole seconds: the documented per-second band
        lo, hi = trace_tolerance_band(g, samples)
        per_s = int(round(1.0 / dt))
        secs = np.arange(1, int(t[-1]) + 1)
        np.testing.assert_allclose(band[secs * per_s - 1, 0], lo[secs], atol=1e-9)
        np.testing.assert_allclose(band[secs * per_s - 1, 1], hi[secs], atol=1e-9)


# ------------------------------------------------------------------------------------------------ the monitor

def test_monitor_matches_the_plain_rule_batched_in_both_precisions_without_recompiling():
    rng = np.random.default_rng(7)
    trace = np.abs(np.cumsum(rng.normal(0.0, 1.5, 31)))
    n = 2900
    t = (np.arange(n) + 1) * DT
    ref = np.interp(t, np.arange(31.0), trace)
    speeds = np.stack([ref + np.cumsum(rng.normal(0.0, 0.08, n)) for _ in range(3)])      # wandering off the trace
    pedals = np.stack([np.clip(rng.normal(0.6, 0.5, n), -1.0, 1.0) for _ in range(3)])
    band = np.asarray(band_at_steps(jnp.asarray(trace), 1.0, DT, n))
    for dtype, tol in ((jnp.float64, 1e-12), (jnp.float32, 1e-5)):
        batched = jax.vmap(lambda v, p: _monitor(jnp.asarray(trace, dtype), v, p))(
            jnp.asarray(speeds, dtype), jnp.asarray(pedals, dtype))
        assert batched.trace_worst.dtype == dtype and batched.trace_longest.dtype == jnp.int32
        assert batched.p_acc_max.dtype == dtype
        got = trace_rule_metrics(batched, DT)
        for i in range(3):
            want = _reference(speeds[i], pedals[i], band[:, 0], band[:, 1], DT)
            assert want["trace_excursions"] > 0                # the check is not vacuous
            if dtype == jnp.float64:                           # float32 may move a step across the band's edge
                _assert_same(got, want, i, tol)
            else:
                assert got["trace_s_outside"][i] == pytest.approx(want["trace_s_outside"], abs=0.05)
                assert got["trace_max_err_mph"][i] == pytest.approx(want["trace_max_err_mph"], abs=1e-3)
    before = TRACES["n"]
    trace_, speed = _constant()
    for delta in (0.0, 3 * MPH, -3 * MPH):                     # new values, same shapes and dtype: no new trace
        _rule(trace_, _excursion(speed, 5.0, 100, delta))
    _rule(trace_ + 1.0, speed + 1.0)
    assert TRACES["n"] - before <= 1


def test_rule_metrics_are_in_the_metrics_table():
    for key in ("trace_ok", "trace_longest_excursion_s", "trace_excursions", "trace_s_outside", "trace_max_err_mph"):
        assert key in mx.METRICS
    assert mx.FLAGS["not_followed"] == 4


# ------------------------------------------------------------------------------------------------ whole truck

@pytest.mark.slow
def test_a_short_harsh_cycle_reports_the_rule_from_the_in_scan_monitor(tmp_path):
    """40 s of a user cycle the truck cannot follow, logged at every step: a launch to 22 m/s in 2 s (the truck falls
    behind at full pedal: excused) and a stop from 22 m/s in 1 s (it overruns the band while braking: one unexcused
    excursion, about 1 s). The monitor's numbers equal the rule recomputed from the step log; the old 1 Hz,
    1 %-of-seconds rule would have failed the run."""
    import hydrojax as hj
    t = np.arange(41.0)
    csv = tmp_path / "harsh.csv"
    csv.write_text("time_s,speed_mps\n" + "".join(f"{a:g},{b:.6f}\n" for a, b in
                                                   zip(t, np.interp(t, [0, 2, 4, 34, 35, 40], [0, 0, 22, 22, 0, 0]))))
    sc = hj.drive_cycle(str(csv))
    m, h = hj.simulate(sc, hj.paper_design(), log_every=DT, dtype=jnp.float64)
    speed, pedal = h["speed"][0], h["pedal"][0]
    assert speed.size == 4000
    band = np.asarray(band_at_steps(jnp.asarray(sc.trace), sc.trace_dt, DT, speed.size))
    want = _reference(speed, pedal, band[:, 0], band[:, 1], DT)
    _assert_same(m, want, 0, 1e-12)
    excused = (speed < band[:, 0]) & (pedal >= FULL_POWER_PEDAL)
    assert excused.sum() * DT > 5.0                              # the launch: seconds below the band at full pedal
    assert m["trace_s_excused"][0] == pytest.approx(excused.sum() * DT, abs=DT)
    assert m["trace_excursions"][0] == 1 and 0.3 < m["trace_longest_excursion_s"][0] < 2.0   # the stop
    assert bool(m["trace_ok"][0]) and "not_followed" not in hj.decode_flags(m["flags"][0])
    lo, hi = trace_tolerance_band(t, sc.trace)
    outside_1hz, _ = trace_errors(lo, hi, np.concatenate([[0.0], speed[99::100]]))
    assert outside_1hz > 0.01 * sc.duration_s                    # failed under the old rule
