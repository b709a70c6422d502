"""Engine: generated map, min-BSFC line, pump-limited operating point, speed PI, start/stop latch, batching, gradients.

Brute-force references use ``hydrojax.tables.interp`` on fine grids (x64), independent of the construction-time numpy
search and of the run-time clipping logic they check.
"""
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax.components import engine as E
from hydrojax.components.engine_map import engine_params, iso_power_defect, min_bsfc
from hydrojax.datagen import engine_map
from hydrojax.design import engine_from_files
from hydrojax.io import engine_maps
from hydrojax.io import package as datafiles
from hydrojax.tables import interp, make_table
from hydrojax.units import CC, MPA, RPM

from tests.helpers import cast, central_fd, stack

PUMP_D = 125.0 * CC                                   # engine pump, m^3/rev (paper §4.1)
PUMP_RATED = 4500.0 * RPM * (55.0 / 125.0) ** (1 / 3)  # SPEC §3.2 D^(-1/3) scaling: ~3423 rpm
PRESSURES = (13.0 * MPA, 17.0 * MPA, 25.0 * MPA, 40.0 * MPA)
operating_point = jax.jit(E.operating_point)          # compiled once, called many times below
max_power = jax.jit(E.max_power)
table_interp = jax.jit(interp)


@pytest.fixture(scope="module")
def p():
    return engine_from_files()


def _fine_speeds(p, top=None, step_rpm=0.25):
    top = float(p.wot.axis(0)[-1]) if top is None else min(top, float(p.wot.axis(0)[-1]))
    return np.append(np.arange(float(p.omega_idle), top, step_rpm * RPM), top)     # the cap itself included


def _brute(p, power, t_pump_max, omega_max, step_rpm=0.25):
    """Least fuel over feasible speeds on a fine grid: (fuel kg/s, omega) or (None, None) if infeasible; and the
    maximum feasible power on that grid."""
    w = _fine_speeds(p, omega_max, step_rpm)
    t_lim = np.minimum(np.asarray(table_interp(p.wot, w)), t_pump_max)
    p_max = float(np.max(w * t_lim))
    t = power / w
    ok = t <= t_lim
    if not ok.any():
        return None, None, p_max
    f = np.where(ok, np.asarray(table_interp(p.fuel_map, w, np.minimum(t, t_lim))), np.inf)
    i = int(np.argmin(f))
    return float(f[i]), float(w[i]), p_max


# ---------------------------------------------------------------------------------------------------------------
# Data: generator, shipped files, loaders
# ---------------------------------------------------------------------------------------------------------------

def test_generator_is_deterministic_and_matches_shipped_files(tmp_path):
    files = engine_map.generate(tmp_path)
    for name, text in files.items():
        shipped = datafiles.read_text(f"engine/{name}")          # found through importlib.resources
        assert text == shipped, f"{name}: regenerated text differs from the shipped file"
        assert (tmp_path / name).read_bytes() == datafiles.data_file(f"engine/{name}").read_bytes()
    assert engine_map.generate() == files                         # same bytes on a second call
    assert "CO2MPAS" in datafiles.read_text("engine/README.md")


def test_map_reproduces_the_willans_model(p):
    rng = np.random.default_rng(0)
    n, t = rng.uniform(600.0, 5000.0, 5000), rng.uniform(0.0, 400.0, 5000)
    rel = np.asarray(interp(p.fuel_map, n * RPM, t)) * 1e3 / engine_map.willans_fuel_rate(n, t) - 1.0
    # Bilinear interpolation of a smooth function on a 50 rpm x 5 N m grid: error ~ h^2*f''/8, measured 7.8e-5.
    assert np.max(np.abs(rel)) < 2e-4


def test_min_bsfc_and_line_points_match_spec(p):
    bsfc, w, t = min_bsfc(p)
    # SPEC §3.1: "near 246 g/kWh" (we get 247.1 at LHV 42.9 MJ/kg; the SPEC's LHV range alone moves it +-0.7 %).
    assert 244.0 < bsfc * 3.6e9 < 249.0
    for power, rpm_spec, nm_spec in ((45e3, 1575.0, 273.0), (100e3, 2850.0, 335.0)):
        omega = float(E.interp(p.line_speed, power))
        torque = float(E.interp(p.line_torque, power))
        # The iso-power valley is flat: +-100 rpm around the optimum costs < 1e-4 in fuel (measured 2e-5 between the
        # SPEC's speed and ours), so the SPEC's figures are only defined to about that.
        assert abs(omega / RPM - rpm_spec) < 100.0 and abs(torque - nm_spec) < 15.0


def test_loaders_accept_shipped_files_and_reject_bad_ones(tmp_path, p):
    m = engine_maps.load_map_csv(datafiles.data_file(engine_maps.DEFAULT_MAP))
    np.testing.assert_array_equal(np.asarray(m.values), np.asarray(p.fuel_map.values))
    good = datafiles.read_text(engine_maps.DEFAULT_MAP).splitlines()

    def write(lines, name="m.csv"):
        f = tmp_path / name
        f.write_text("\n".join(lines) + "\n")
        return f

    cases = {
        "missing column": (["speed_rpm,torque_Nm,fuel"] + good[1:], "missing column"),
        "non-finite": (good[:10] + ["100.0,5.0,nan"] + good[11:], "non-finite"),
        "negative": (good[:10] + [good[10].rsplit(",", 1)[0] + ",-1.0"] + good[11:], "negative fuel"),
        "incomplete": (good[:10] + good[11:], "incomplete grid"),
        "duplicate": (good + [good[10]], "duplicate"),
        "uneven": ([good[0]] + [r for r in good[1:] if not r.startswith("50.0,")], "not evenly spaced"),
    }
    for label, (lines, message) in cases.items():
        with pytest.raises(ValueError, match=message):
            engine_maps.load_map_csv(write(lines, f"{label}.csv"))
    with pytest.raises(ValueError, match="torque must be > 0"):
        engine_maps.load_wot_csv(write(["speed_rpm,torque_Nm", "500,100", "750,0", "1000,50"], "wot.csv"))
    # A user map passed by path gives the same engine as the shipped one.
    user = engine_from_files(write(good, "user.csv"))
    np.testing.assert_allclose(np.asarray(user.line_speed.values), np.asarray(p.line_speed.values), rtol=1e-12)
    assert user.name == "user"


# ---------------------------------------------------------------------------------------------------------------
# Min-BSFC line and operating point
# ---------------------------------------------------------------------------------------------------------------

def test_min_bsfc_line_is_minimal(p):
    for power in (10e3, 20e3, 30e3, 45e3, 60e3, 80e3, 100e3, 120e3, 150e3, 165e3, 170e3):
        omega, torque, delivered, fuel = (float(v) for v in operating_point(p, power, 1e4, 1e4))
        best, _, _ = _brute(p, power, 1e4, 1e4)
        # Line nodes are 1 kW apart and found on a 1 rpm grid; between nodes the line is interpolated, and where the
        # valley is flat the node argmins jump by ~10 rpm, so the interpolated point may sit slightly off the
        # optimum. Measured excess <= 5.1e-5 (0.013 g/kWh); bound 1e-4.
        assert fuel <= best * (1.0 + 1e-4), (power, fuel, best)
        assert delivered == pytest.approx(power, rel=1e-9) and torque <= float(E.wot_torque(p, omega)) + 1e-9


def test_fuel_is_unimodal_along_iso_power_curves(p):
    # The operating point's clipping is exact only for unimodal iso-power fuel. Bilinear interpolation of the convex
    # Willans surface leaves ripples of measured relative size 3.5e-6; a real second valley would be >~1e-3.
    assert iso_power_defect(p) < 1e-4
    # ... and the check can fail: a 5 % fuel bump in the valley at 45 kW makes it bimodal, and construction warns.
    W, T = np.meshgrid(p.fuel_map.axis(0), p.fuel_map.axis(1), indexing="ij")
    bump = 1.0 + 0.05 * np.exp(-(((W - 1900 * RPM) / (60 * RPM)) ** 2) - ((T * W - 45e3) / 4e3) ** 2)
    bumpy = make_table([p.fuel_map.axis(0), p.fuel_map.axis(1)], np.asarray(p.fuel_map.values) * bump)
    with pytest.warns(UserWarning, match="not unimodal"):
        engine_params(bumpy, p.wot)


@pytest.mark.parametrize("dp", PRESSURES)
def test_pump_limited_operating_point_is_feasible_and_least_fuel(p, dp):
    tp, wmax = (float(v) for v in E.pump_limits(p, PUMP_D, dp, PUMP_RATED))
    assert tp == pytest.approx(0.95 * PUMP_D / (2 * math.pi) * dp)
    for power in (5e3, 20e3, 45e3, 80e3, 100e3, 120e3, 150e3, 200e3):
        omega, torque, delivered, fuel = (float(v) for v in operating_point(p, power, tp, wmax))
        assert torque <= tp * (1 + 1e-12) and omega <= wmax * (1 + 1e-12)
        assert torque <= float(E.wot_torque(p, omega)) * (1 + 1e-12) and omega >= float(p.omega_idle) * (1 - 1e-12)
        assert delivered == pytest.approx(omega * torque, rel=1e-12)
        best, _, p_max = _brute(p, power, tp, wmax)
        if best is not None:      # feasible: the commanded power, with no feasible point on the fine grid cheaper
            assert delivered == pytest.approx(power, rel=1e-9)
            assert fuel <= best * (1.0 + 1e-4), (dp, power, fuel, best)   # same line tolerance as above
        else:                     # infeasible: the maximum feasible power (exact; the grid max is below it by
            assert p_max * (1 - 1e-9) <= delivered <= p_max * (1 + 1e-5)   # < 0.25 rpm / 3400 rpm relative
            assert delivered < power


def test_max_power_matches_brute_force_on_every_wot_branch(p):
    # Drive ratios 0.6-1.5 move the speed cap across rated (4750 rpm), and pump torques across the WOT curve, so the
    # maximum lies at the cap, at rated, or at the crossing WOT = t_pump_max on either side of the torque peak.
    for ratio in (0.6, 0.8, 1.0, 1.5):
        for tp in (50.0, 250.0, 330.0, 350.0, 398.0, 500.0):
            wmax = PUMP_RATED / ratio
            got = float(max_power(p, tp, wmax))
            _, _, ref = _brute(p, 1e9, tp, wmax, step_rpm=0.1)
            assert ref * (1 - 1e-12) <= got <= ref * (1 + 1e-5), (ratio, tp, got, ref)   # exact vs 0.1 rpm grid


# ---------------------------------------------------------------------------------------------------------------
# Speed control and dynamics
# ---------------------------------------------------------------------------------------------------------------

@functools.partial(jax.jit, static_argnames=("t_end", "dt", "t_step"))
def _simulate_jit(p, dp, powers, t_end, dt=2e-3, tau_act=0.0, t_loss=0.0, t_step=0.5):
    """Closed loop with a stand-in pump IN THIS TEST: load = x_act*d*dp + t_loss (t_loss unknown to the PI),
    x_act following x_pump with a first-order lag tau_act. Starts in equilibrium at powers[0]; powers[1] at t_step."""
    d = PUMP_D / (2 * math.pi)
    tpx = d * dp
    tp, wmax = E.pump_limits(p, PUMP_D, dp, PUMP_RATED)
    w0, t0, _, _ = E.operating_point(p, powers[0], tp, wmax)
    s0 = E.initial_state(p, on=1.0, omega=w0, dtype=jnp.float64)
    x0 = (t0 - p.accessory_power / w0 - t_loss) / tpx

    def body(carry, k):
        s, x_act = carry
        power = jnp.where(k * dt < t_step, powers[0], powers[1])
        w_des, t_des, _, _ = E.operating_point(p, power, tp, wmax)
        t_brake, t_shaft = E.shaft_torque(p, s.on, s.omega, t_des)
        x, s = E.speed_control(p, s, w_des, t_shaft, tpx, dt)
        x_act = x_act + (x - x_act) * (dt / (tau_act + dt))
        omega = E.speed_step(p, s.omega, t_shaft, x_act * tpx + t_loss, dt)
        return (s.replace(omega=omega), x_act), (omega, w_des, x, s.pi_integ, E.fuel_rate(p, omega, t_brake, s.on))

    n = int(round(t_end / dt))
    _, out = jax.lax.scan(body, (s0, x0), jnp.arange(n))
    return out


def _simulate(p, dp, powers, t_end, dt=2e-3, tau_act=0.0, t_loss=0.0, t_step=0.5):
    out = _simulate_jit(p, dp, jnp.asarray(powers, jnp.float64), t_end, dt, tau_act, t_loss, t_step)
    return [np.asarray(a) for a in out]


def _step_metrics(w, w_des, dt=2e-3, t_step=0.5):
    k = int(round(t_step / dt))
    w0, w1 = w_des[0], w_des[-1]
    sign = np.sign(w1 - w0)
    overshoot = np.max((w[k:] - w1) * sign) / abs(w1 - w0)
    outside = np.nonzero(np.abs(w - w1) > 0.02 * abs(w1 - w0))[0]
    settle = (outside[-1] + 1) * dt - t_step if len(outside) else 0.0
    return overshoot, settle


@pytest.mark.parametrize("tau_act", [0.0, 0.08])
def test_speed_loop_settles_on_power_steps_without_windup(p, tau_act):
    dt = 2e-3
    # 20 -> 60 kW at 17 MPa: the speed reference rises 734 -> 1976 rpm. 60 -> 20 kW at 13 MPa: the pump is too weak to
    # brake the engine at the reference's pace, x_pump sits at 1 for > 1 s (saturation case).
    for dp, powers in ((17 * MPA, (20e3, 60e3)), (13 * MPA, (60e3, 20e3))):
        w, w_des, x, integ, _ = _simulate(p, dp, powers, 5.0, dt, tau_act=tau_act)
        overshoot, settle = _step_metrics(w, w_des, dt)
        # With the reference filter the loop has no overshoot (measured <= 0.2 % of the step, with the 80 ms
        # actuator lag too); bound 2 %. The same PI without the filter overshoots the 20 -> 60 kW step by 13-23 %.
        assert overshoot < 0.02, (dp, powers, overshoot)
        # Settling to the 2 % band: ~4 reference time constants (1.2 s), plus, when the pump saturates, the physical
        # minimum: braking at x_pump = 1, J*|dw|/(d*dp - T_shaft) (1.6 s at 13 MPa, where the pump's full torque
        # exceeds the engine's by only ~25 N m). Bound 1.8 s + that; measured 1.2-1.4 s unsaturated, 3.0-3.1 s
        # saturated.
        t_phys = 0.0
        if powers[0] > powers[1]:
            t_des = float(operating_point(p, powers[1], *E.pump_limits(p, PUMP_D, dp, PUMP_RATED))[1])
            t_shaft_end = t_des - p.accessory_power / w_des[-1]
            t_phys = p.j_eq * (w_des[0] - w_des[-1]) / (PUMP_D / (2 * math.pi) * dp - t_shaft_end)
        assert settle < 1.5 * (4 * p.tau_ref) + t_phys, (dp, powers, settle, t_phys)
        if powers[0] > powers[1]:
            assert np.sum(x >= 1.0 - 1e-9) * dt > 1.0              # the pump saturated (measured 1.5-1.6 s)
            # The integral is held near the saturation boundary by the tracking (measured max 136-143 N m) instead
            # of integrating the error (263-289 N m without anti-windup).
            assert np.max(np.abs(integ)) < 200.0
    # The same saturated step without anti-windup (tracking time 1e9 s) winds up: the wound-up integral keeps x_pump
    # at 1 past the target and stalls the engine (undershoot 50 % of the step = down to 0 rpm). The test can fail.
    w, w_des, x, integ, _ = _simulate(p.replace(aw_time=1e9), 13 * MPA, (60e3, 20e3), 5.0, dt, tau_act=tau_act)
    assert _step_metrics(w, w_des, dt)[0] > 0.1


def test_integral_removes_unmodelled_pump_loss(p):
    # 12 N m of pump loss torque the PI is not told about: proportional action alone would leave 12/kp = 8 rad/s.
    w, w_des, _, integ, _ = _simulate(p, 17 * MPA, (45e3, 45e3), 6.0, t_loss=12.0)
    assert abs(w[-1] - w_des[-1]) < 0.05 and integ[-1] == pytest.approx(-12.0, abs=0.1)


def test_speed_step_never_goes_below_zero_and_is_exact_for_constant_torque(p):
    assert float(E.speed_step(p, 1.0, -100.0, 500.0, 0.01)) == 0.0
    assert float(E.speed_step(p, 100.0, 50.0, 25.0, 0.01)) == pytest.approx(100.0 + 0.01 * 25.0 / 0.25)


# ---------------------------------------------------------------------------------------------------------------
# Start/stop
# ---------------------------------------------------------------------------------------------------------------

def test_on_off_latch_respects_minimum_times_and_costs_starts(p):
    dt = 0.01
    n = 600
    t = np.arange(n) * dt
    request = ((t >= 0.5) & (t < 1.0)) | (t >= 2.7)     # on, off after 0.5 s, on again 0.2 s after the stop

    @jax.jit
    def step(s, request_on):
        omega_before = s.omega
        s, started, stopped = E.on_off_step(p, s, request_on, dt)
        cost = E.start_cost(p, started, omega_before)
        t_brake, t_shaft = E.shaft_torque(p, s.on, s.omega, 200.0)
        s = s.replace(omega=E.speed_step(p, s.omega, t_shaft, t_shaft * s.on, dt))   # balanced load when on
        return s, started, stopped, cost, E.fuel_rate(p, s.omega, t_brake, s.on), omega_before

    s = E.initial_state(p, dtype=jnp.float64)
    ons, starts, stops, omegas, fuels = [], [], [], [], []
    for k in range(n):
        s, started, stopped, (fuel_kg, e_acc, e_loss), fuel, omega_before = step(s, float(request[k]))
        ons.append(float(s.on)); starts.append(float(started)); stops.append(float(stopped))
        omegas.append(float(s.omega)); fuels.append(float(fuel))
        if started:
            assert float(fuel_kg) == pytest.approx(p.start_fuel)
            ke = 0.5 * p.j_eq * (p.omega_idle ** 2 - float(omega_before) ** 2)
            assert float(e_acc) == pytest.approx(ke + p.start_loss) and float(e_loss) == pytest.approx(p.start_loss)
    ons, starts, stops = np.array(ons), np.array(starts), np.array(stops)
    t_start, t_stop = t[starts > 0], t[stops > 0]
    # First start at once (timers start saturated); the stop waits for min_on_time (2 s) after it; the restart waits
    # for min_off_time (1 s) after the stop. Times are multiples of dt, compared to half a step.
    np.testing.assert_allclose(t_start, [0.5, t_stop[0] + p.min_off_time], atol=dt / 2)
    np.testing.assert_allclose(t_stop, [0.5 + p.min_on_time], atol=dt / 2)
    fuels, omegas = np.array(fuels), np.array(omegas)
    assert np.all(fuels[ons == 0] == 0.0) and np.all(fuels[ons == 1] > 0.0)
    assert np.all(omegas >= 0.0)
    off = (t > t_stop[0] + 0.5) & (t < t_start[1])     # spun down by drag_off in J*omega/drag ~ 0.2 s, held at rest
    assert np.all(omegas[off] == 0.0)
    # Off: no fuel, no PI action (x = 0), no torque but the drag.
    s_off = E.initial_state(p, dtype=jnp.float64).replace(omega=jnp.asarray(100.0))
    x, _ = E.speed_control(p, s_off, 150.0, -p.drag_off, 300.0, dt)
    assert float(x) == 0.0 and float(E.shaft_torque(p, 0.0, 100.0, 200.0)[0]) == 0.0


def _start_stop_step(p, s, request_on, torque_cmd, dt):
    """One step of the engine as a caller with the crank delay wires it: latch, start cost, crank flag, torques, fuel,
    speed (a load balancing the shaft torque while firing, so the speed only moves by the start and the spin-down)."""
    omega_before = s.omega
    s, started, stopped = E.on_off_step(p, s, request_on, dt)
    start_fuel, _, _ = E.start_cost(p, started, omega_before)
    crank = E.cranking(p, s)
    t_brake, t_shaft = E.shaft_torque(p, s.on, s.omega, torque_cmd, crank)
    fuel = E.fuel_rate(p, s.omega, t_brake, s.on, crank)
    omega = E.speed_step(p, s.omega, t_shaft, t_shaft * E.firing(p, s), dt, crank=crank)
    return s.replace(omega=omega), dict(started=started, stopped=stopped, start_fuel=start_fuel, crank=crank,
                                        t_brake=t_brake, t_shaft=t_shaft, fuel=fuel, on=s.on, omega=s.omega)


@functools.partial(jax.jit, static_argnames=("dt",))
def _scan_start_stop(p, s, request, torque_cmd, dt):
    return jax.lax.scan(lambda s, r: _start_stop_step(p, s, r, torque_cmd, dt), s, request)


def _run_start_stop(p, request, dt, torque_cmd=200.0, dtype=jnp.float64, s=None):
    s = E.initial_state(p, dtype=dtype) if s is None else s
    s, h = _scan_start_stop(cast(p, dtype), s, jnp.asarray(request, dtype), jnp.asarray(torque_cmd, dtype), dt)
    return s, {k: np.asarray(v, np.float64) for k, v in h.items()}


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
@pytest.mark.parametrize("dt,crank_time", [(0.01, 0.35), (0.03, 0.35), (0.01, 0.0), (0.01, 3.0)])
def test_crank_delay_gives_no_torque_and_no_map_fuel_then_the_command(p, dt, crank_time, dtype):
    # crank_time 3 s exceeds both minimum times: the timer must saturate past it, or the crank would never end
    q = p.replace(crank_time=crank_time)
    n = int(round(5.0 / dt))
    _, h = _run_start_stop(q, np.ones(n), dt, dtype=dtype)
    assert h["started"][0] == 1.0 and h["started"][1:].sum() == 0.0           # starts at once (timers saturated)
    assert np.all(h["on"] == 1.0)
    cranking = h["crank"] > 0.5
    n_crank = int(cranking.sum())
    assert np.all(cranking[:n_crank]) and not cranking[n_crank:].any()      # one contiguous crank from the start
    # Zero torque for crank_time to within one step (floor(crank_time/dt) steps), then the command (200 N m < WOT).
    assert crank_time - dt < n_crank * dt <= crank_time + 1e-9
    assert np.all(h["t_brake"][cranking] == 0.0) and np.all(h["t_shaft"][cranking] == 0.0)
    np.testing.assert_allclose(h["t_brake"][~cranking], 200.0, rtol=1e-6)
    # No map fuel while cranking (the start fuel, booked once, covers it); map fuel as soon as it fires.
    assert np.all(h["fuel"][cranking] == 0.0) and np.all(h["fuel"][~cranking] > 0.0)
    assert h["start_fuel"][0] == pytest.approx(q.start_fuel, rel=1e-6) and h["start_fuel"][1:].sum() == 0.0
    # The starting machine holds the speed at idle while cranking (spin-up is instantaneous).
    np.testing.assert_allclose(h["omega"][cranking], float(q.omega_idle), rtol=1e-6)
    # Without the new argument the old behaviour is unchanged: torque and fuel from the first step.
    tb, _ = E.shaft_torque(q, 1.0, float(q.omega_idle), 200.0)
    assert float(tb) == 200.0 and float(E.fuel_rate(q, float(q.omega_idle), 200.0, 1.0)) > 0.0


def test_cranking_and_firing_flags(p):
    s = E.initial_state(p, on=1.0, dtype=jnp.float64)                        # on at idle, timer saturated: firing
    assert float(E.cranking(p, s)) == 0.0 and float(E.firing(p, s)) == 1.0
    off = E.initial_state(p, dtype=jnp.float64)
    assert float(E.cranking(p, off)) == 0.0 and float(E.firing(p, off)) == 0.0
    s1, started, _ = E.on_off_step(p, off, 1.0, 0.01)
    assert float(started) == 1.0 and float(E.cranking(p, s1)) == 1.0 and float(E.firing(p, s1)) == 0.0
    # The speed PI is held off while cranking: no pump displacement, integral reset, reference = speed.
    x, s2 = E.speed_control(p, s1.replace(pi_integ=jnp.asarray(5.0)), 150.0, 0.0, 300.0, 0.01,
                            crank=E.cranking(p, s1))
    assert float(x) == 0.0 and float(s2.pi_integ) == 0.0 and float(s2.omega_ref) == float(s1.omega)


def test_start_within_min_off_time_of_a_stop_is_refused(p):
    dt = 0.01
    t = np.arange(int(round(4.0 / dt))) * dt
    # On and firing at t = 0; off requested at 0.2 s (stops at once: timers saturated), on again 0.3 s later.
    request = (t < 0.2) | (t >= 0.5)
    _, h = _run_start_stop(p, request, dt, s=E.initial_state(p, on=1.0, dtype=jnp.float64))
    t_stop = t[h["stopped"] > 0]
    t_start = t[h["started"] > 0]
    np.testing.assert_allclose(t_stop, [0.2], atol=dt / 2)
    # Refused until min_off_time after the stop, then granted at once (the request is still there).
    np.testing.assert_allclose(t_start, [0.2 + p.min_off_time], atol=dt / 2)
    assert np.all(h["on"][(t >= 0.2 - dt / 2) & (t < 0.2 + p.min_off_time - dt / 2)] == 0.0)
    assert np.all(h["fuel"][h["on"] == 0.0] == 0.0)


def test_min_on_time_holds_through_the_crank(p):
    dt = 0.01
    t = np.arange(int(round(6.0 / dt))) * dt
    request = t < 0.1                                  # a start, then off requested during the crank
    _, h = _run_start_stop(p, request, dt)
    t_start, t_stop = t[h["started"] > 0], t[h["stopped"] > 0]
    np.testing.assert_allclose(t_start, [0.0], atol=dt / 2)
    np.testing.assert_allclose(t_stop, [p.min_on_time], atol=dt / 2)       # held on for min_on_time
    on = h["on"] > 0.5
    assert on[:int(round(p.min_on_time / dt))].all() and not on[int(round(p.min_on_time / dt)):].any()
    # A minimum on time shorter than the crank delay lets it stop while still cranking (no torque was ever made).
    q = p.replace(min_on_time=0.1)
    _, h = _run_start_stop(q, request, dt)
    np.testing.assert_allclose(t[h["stopped"] > 0], [0.1], atol=dt / 2)
    assert np.all(h["t_brake"] == 0.0) and np.all(h["fuel"] == 0.0) and h["start_fuel"].sum() > 0.0


def test_start_fuel_is_booked_once_per_start(p):
    dt = 0.01
    rng = np.random.default_rng(3)
    # A request toggling every 0.1-3 s for 60 s: many requests are refused by the minimum times.
    durations = rng.uniform(0.1, 3.0, 60)
    edges = np.cumsum(durations)
    t = np.arange(int(round(60.0 / dt))) * dt
    request = (np.searchsorted(edges, t) % 2) == 1
    for start_fuel in (0.5e-3, 1.0e-3, 3.0e-3):                     # the sensitivity values
        q = p.replace(start_fuel=start_fuel)
        _, h = _run_start_stop(q, request, dt)
        on = np.concatenate([[0.0], h["on"]])
        n_starts = int(np.sum(np.diff(on) > 0.5))                  # off -> on transitions of the latch
        assert n_starts >= 5 and h["started"].sum() == n_starts
        np.testing.assert_allclose(h["start_fuel"].sum(), n_starts * start_fuel, rtol=1e-9)
        assert np.all(h["start_fuel"][h["started"] == 0.0] == 0.0)
        # every start cranks for crank_time (to within a step) and burns no map fuel meanwhile
        assert np.all(h["fuel"][h["crank"] > 0.5] == 0.0)
        crank_steps = h["crank"].sum() / n_starts
        assert abs(crank_steps * dt - q.crank_time) < dt + 1e-9


# ---------------------------------------------------------------------------------------------------------------
# Batching and gradients
# ---------------------------------------------------------------------------------------------------------------

def _episode(p, power, dp, dt=2e-3, n=250):
    """Operating point plus 0.5 s of the closed speed loop from idle: final speed, PI state, fuel, max x."""
    tp, wmax = E.pump_limits(p, PUMP_D, dp, PUMP_RATED)
    tpx = PUMP_D / (2 * math.pi) * dp
    s0 = E.initial_state(p, on=1.0, dtype=power.dtype)

    def body(s, _):
        w_des, t_des, _, _ = E.operating_point(p, power, tp, wmax)
        t_brake, t_shaft = E.shaft_torque(p, s.on, s.omega, t_des)
        x, s = E.speed_control(p, s, w_des, t_shaft, tpx, dt)
        s = s.replace(omega=E.speed_step(p, s.omega, t_shaft, x * tpx, dt))
        return s, (E.fuel_rate(p, s.omega, t_brake, s.on), x)

    s, (fuel, x) = jax.lax.scan(body, s0, None, length=n)
    return s.omega, s.omega_ref, s.pi_integ, jnp.sum(fuel) * dt, jnp.max(x), E.max_power(p, tp, wmax)


def test_vmap_over_parameter_sets_equals_loop_float32(p):
    variants = [dict(j_eq=0.25, kp=1.5, ki=2.0), dict(j_eq=0.4, kp=2.5, ki=1.0, tau_ref=0.2),
                dict(j_eq=0.15, kp=1.0, ki=3.0, accessory_power=2e3), dict(j_eq=0.3, pump_torque_fraction=0.9)]
    params = cast(stack([p.replace(**v) for v in variants]), jnp.float32)
    power = jnp.asarray([30e3, 60e3, 100e3, 45e3], jnp.float32)
    dp = jnp.asarray([17e6, 13e6, 25e6, 40e6], jnp.float32)
    out = jax.jit(jax.vmap(_episode))(params, power, dp)
    assert all(o.dtype == jnp.float32 for o in out)          # float32 in, float32 out: no silent promotion
    one = jax.jit(_episode)
    loop = stack([one(*[jax.tree_util.tree_map(lambda x: x[i], a) for a in (params, power, dp)]) for i in range(4)])
    names = ("omega", "omega_ref", "pi_integ", "fuel", "x_max", "p_max")
    for name, v, ref in zip(names, out, loop):
        # Same float32 arithmetic either way; rtol 1e-5 leaves room for XLA fusing/reassociating the batched ops
        # differently. The PI integral is a small difference of ~300 N m torques (feed-forward, pump load), so it
        # also gets an absolute 1e-4 N m (float32 eps 1.2e-7 x 300 N m x a few operations).
        atol = 1e-4 if name == "pi_integ" else 0.0
        np.testing.assert_allclose(np.asarray(v), np.asarray(ref), rtol=1e-5, atol=atol, err_msg=name)


@pytest.mark.slow
def test_gradients_are_finite_and_match_finite_differences(p):
    tp, wmax = (float(v) for v in E.pump_limits(p, PUMP_D, 17 * MPA, PUMP_RATED))
    fuel_of_power = jax.jit(lambda q: E.operating_point(p, q, tp, wmax)[3])
    fuel_of_tp = jax.jit(lambda t: E.operating_point(p, 100e3, t, wmax)[3])    # pump-limited at 100 kW, 17 MPa
    power_of_tp = jax.jit(lambda t: E.operating_point(p, 200e3, t, wmax)[2])   # infeasible: max power
    for f, x0 in ((fuel_of_power, 52.3e3), (fuel_of_tp, tp), (power_of_tp, tp)):
        g = float(jax.jit(jax.grad(f))(x0))
        # Away from table nodes everything is linear/rational in the input: measured agreement <= 6e-9; 1e-4
        # leaves room for a table node inside the FD interval.
        assert np.isfinite(g) and g == pytest.approx(central_fd(f, x0), rel=1e-4)
    grad_all = jax.jit(jax.grad(lambda t: sum(E.operating_point(p, 30e3, t, wmax))))
    for t0 in (0.0, 1e-6):                                                 # zero pressure: no NaN
        assert np.isfinite(grad_all(t0))

    # Speed dynamics: a small unsaturated step (40 -> 45 kW), loss = mean squared speed error.
    @jax.jit
    def loss(kp, ki, j_eq):
        q = p.replace(kp=kp, ki=ki, j_eq=j_eq)
        w, w_des = _simulate_traced(q, 17 * MPA, (40e3, 45e3), 1.0)
        return jnp.mean((w - w_des) ** 2)

    args = (1.5, 2.0, 0.25)
    grads = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))(*args)
    for i, g in enumerate(grads):
        fd = central_fd(lambda v: loss(*[v if j == i else a for j, a in enumerate(args)]), args[i])
        # Smooth in the gains and J (no clip active, torque below WOT): measured agreement 6e-8; bound 1e-4.
        assert np.isfinite(float(g)) and float(g) == pytest.approx(fd, rel=1e-4)


def _simulate_traced(p, dp, powers, t_end, dt=2e-3, t_step=0.2):
    """Traceable twin of _simulate (ideal pump, no lag) returning jnp arrays."""
    tpx = PUMP_D / (2 * math.pi) * dp
    tp, wmax = E.pump_limits(p, PUMP_D, dp, PUMP_RATED)
    w0, t0, _, _ = E.operating_point(p, powers[0], tp, wmax)
    s0 = E.initial_state(p, on=1.0, omega=w0, dtype=jnp.float64)

    def body(s, k):
        w_des, t_des, _, _ = E.operating_point(p, jnp.where(k * dt < t_step, powers[0], powers[1]), tp, wmax)
        _, t_shaft = E.shaft_torque(p, s.on, s.omega, t_des)
        x, s = E.speed_control(p, s, w_des, t_shaft, tpx, dt)
        s = s.replace(omega=E.speed_step(p, s.omega, t_shaft, x * tpx, dt))
        return s, (s.omega, w_des)

    _, (w, w_des) = jax.lax.scan(body, s0, jnp.arange(int(round(t_end / dt))))
    return w, w_des
