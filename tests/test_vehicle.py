"""Vehicle step (tyre + wheels + 7-DOF chassis): analytic coast-down, energy, symmetry, the exact straight-line
reduction, steady-state cornering against the bicycle model, standstill and stops, dt-convergence, vmap, gradients.

Runs in float64 (tests/conftest.py) unless a test casts to float32. Every simulation is one jitted lax.scan.
"""
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax import vehicle as V
from hydrojax.components import chassis as ch
from hydrojax.components import tire as ty
from hydrojax.components import wheel as wh
from hydrojax.units import DEG, KMH
from tests.helpers import assert_vmap_equals_loop, cast, central_fd, stack

DT = V.DEFAULT_DT
Z4 = jnp.zeros(4)


@pytest.fixture(scope="module")
def pv():
    return V.prepare(V.vehicle_params())


@functools.partial(jax.jit, static_argnames=("dt",))
def simulate(pv, s0, inputs, dt=DT):
    """Scan the full step over an input pytree with a leading time axis; returns (final, states, outputs)."""
    def body(s, u):
        s2, o = V.vehicle_step(pv, s, u, dt)
        return s2, (s2, o)
    final, (states, outs) = jax.lax.scan(body, s0, inputs)
    return final, states, outs


@functools.partial(jax.jit, static_argnames=("dt",))
def simulate_straight(pv, s0, inputs, dt=DT):
    def body(s, u):
        s2, o = V.vehicle_step_straight(pv, s, u, dt)
        return s2, (s2, o)
    final, (states, outs) = jax.lax.scan(body, s0, inputs)
    return final, states, outs


def inputs(n, steer=0.0, t_pm=0.0, brake=0.0):
    """Constant or per-step inputs: scalars / (4,) / (n,) / (n, 4) broadcast to a (n,)-long input sequence."""
    steer = jnp.broadcast_to(jnp.asarray(steer, float), (n,))
    t_pm = jnp.asarray(t_pm, float)
    brake = jnp.asarray(brake, float)
    t_pm = jnp.broadcast_to(t_pm[:, None] if t_pm.ndim == 1 and t_pm.shape[0] == n else t_pm, (n, 4))
    brake = jnp.broadcast_to(brake[:, None] if brake.ndim == 1 and brake.shape[0] == n else brake, (n, 4))
    return V.VehicleInputs(steer=steer, t_pm=t_pm, brake=brake)


def step_steer(n, dt, amp, t0=0.5, ramp=0.15):
    """Road-wheel ramp to ``amp`` over ``ramp`` s from ``t0``, sampled at mid-step (second-order input sampling)."""
    t = (jnp.arange(n) + 0.5) * dt
    return amp * jnp.clip((t - t0) / ramp, 0.0, 1.0)


# ---------------------------------------------------------------------------------------------------- coast-down

@pytest.mark.slow
def test_coast_down_analytic_energy_and_slip(pv):
    """100 km/h to rest with no torque against m_eff dv/dt = -(0.5 rho CdA v^2 + f_rr m g), closed form."""
    p = pv.params
    m, g, big_r = p.chassis.mass, p.chassis.g, p.tire.radius
    n = int(round(200.0 / DT))
    v0 = 100.0 * KMH
    s0 = V.initial_state(pv, v0)
    final, s, o = simulate(pv, s0, inputs(n))
    v = np.asarray(s.vx)
    m_eff = m + 4.0 * float(pv.inertia) / big_r ** 2
    a = p.chassis.rolling_resistance * m * g
    k = 0.5 * p.chassis.rho_air * p.chassis.cda
    t = DT * np.arange(1, n + 1)
    phase = math.atan(v0 * math.sqrt(k / a)) - t * math.sqrt(a * k) / m_eff
    v_ref = np.where(phase > 0.0, math.sqrt(a / k) * np.tan(np.maximum(phase, 0.0)), 0.0)
    each_s = np.arange(int(round(1.0 / DT)) - 1, n, int(round(1.0 / DT)))
    moving = each_s[v_ref[each_s] > 1.0]
    rel = np.abs(v[moving] - v_ref[moving]) / v_ref[moving]
    # 1 %: SPEC target. The model's extra physics (tyre slip ~5e-4, the rolling-resistance moment acting through the
    # tyre) and the first-order time stepping stay ~10x below it (measured max 0.06 % at 10 ms).
    assert rel.max() < 0.01, rel.max()
    # below 1 m/s the relative error is meaningless; absolute within 1 % of v0 to the end, and the truck ends at rest
    assert np.abs(v[each_s] - v_ref[each_s]).max() < 0.01 * v0
    t_stop = math.atan(v0 * math.sqrt(k / a)) * m_eff / math.sqrt(a * k)
    assert abs(t[np.argmax(v < 1e-6)] - t_stop) < 0.5            # ~195 s
    assert float(final.vx) < 1e-9 and np.all(np.abs(np.asarray(final.omega)) < 1e-9)

    # energy: kinetic + rotational lost = integrated aero + rolling + slip dissipation, within 0.5 % (SPEC-level
    # target; the mid-step power evaluation makes the discrete balance exact, measured ~1e-14)
    lost = float(V.kinetic_energy(pv, s0) - V.kinetic_energy(pv, final))
    diss = DT * float(np.sum(np.asarray(o.p_aero) + np.asarray(o.p_rolling) + np.asarray(o.p_slip)))
    assert abs(lost - diss) < 0.005 * lost, (lost, diss)
    assert abs(lost - diss) < 1e-9 * lost
    # no torque, no brake: nothing else moves energy
    for name in ("p_pm", "p_gear_loss", "p_brake", "p_grade"):
        assert np.all(np.asarray(getattr(o, name)) == 0.0), name
    # tyre slip dissipation is non-negative at every step (1e-9 W absorbs roundoff) and over the run
    p_slip = np.asarray(o.p_slip)
    assert p_slip.min() >= -1e-9 and p_slip.sum() > 0.0
    # straight and symmetric: exactly no lateral motion
    assert np.all(np.asarray(s.vy) == 0.0) and np.all(np.asarray(s.r) == 0.0) and np.all(np.asarray(s.y) == 0.0)


# ---------------------------------------------------------------------------------------------------- straight line

def _straight_program(n):
    """Drive, coast, brake hard to rest, hold, creep torque against the brakes: front/rear torques differ."""
    t = np.arange(n) * DT
    tf = np.where(t < 4.0, 180.0, np.where(t < 6.0, 0.0, np.where(t > 9.0, 30.0, 0.0)))
    tr = np.where(t < 4.0, 120.0, np.where(t < 6.0, -60.0, np.where(t > 9.0, 30.0, 0.0)))
    bf = np.where((t >= 6.0), 2500.0, 0.0)
    br = np.where((t >= 6.0), 1500.0, 0.0)
    return np.stack([tf, tr], 1), np.stack([bf, br], 1)


@pytest.mark.slow
def test_straight_runs_are_symmetric_and_reduction_is_exact(pv):
    n = int(round(11.0 / DT))
    t_axle, b_axle = _straight_program(n)
    full_in = V.VehicleInputs(steer=jnp.zeros(n), t_pm=jnp.repeat(jnp.asarray(t_axle), 2, axis=1),
                              brake=jnp.repeat(jnp.asarray(b_axle), 2, axis=1))
    s0 = V.initial_state(pv, 5.0)
    final, s, o = simulate(pv, s0, full_in)
    # symmetric: exactly no lateral drift, no yaw, left == right (bitwise)
    for name in ("vy", "r", "psi", "y", "ay"):
        assert np.all(np.asarray(getattr(s, name)) == 0.0), name
    om = np.asarray(s.omega)
    assert np.array_equal(om[:, 0], om[:, 1]) and np.array_equal(om[:, 2], om[:, 3])
    assert np.all(np.asarray(o.fy) == 0.0) and np.all(np.asarray(o.alpha) == 0.0)
    # the program really exercises traction, coasting, braking to rest and the held creep phase
    v = np.asarray(s.vx)
    assert v.max() > 10.0 and v[-1] == pytest.approx(0.0, abs=1e-6) and np.asarray(o.p_brake).max() > 1e5

    # the reduced step gives the same numbers: rtol 1e-10 (float64 roundoff differs only in summation order)
    st_in = V.StraightInputs(t_pm=jnp.asarray(t_axle), brake=jnp.asarray(b_axle))
    final_s, ss, os_ = simulate_straight(pv, V.to_straight(s0), st_in)
    np.testing.assert_allclose(np.asarray(ss.vx), v, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ss.x), np.asarray(s.x), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ss.omega), om[:, ::2], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ss.ax), np.asarray(s.ax), rtol=1e-10, atol=1e-10)
    for name in ("fx", "fz", "kappa", "t_gear", "t_brake", "t_rr", "omega_mid"):
        np.testing.assert_allclose(np.asarray(getattr(os_, name)), np.asarray(getattr(o, name))[:, ::2],
                                   rtol=1e-10, atol=1e-9, err_msg=name)
    for name in ("p_pm", "p_gear_loss", "p_brake", "p_rolling", "p_slip", "p_aero", "p_grade", "ax"):
        np.testing.assert_allclose(np.asarray(getattr(os_, name)), np.asarray(getattr(o, name)),
                                   rtol=1e-10, atol=1e-7, err_msg=name)
    # state conversions round-trip
    back = V.from_straight(final_s)
    np.testing.assert_allclose(np.asarray(back.omega), np.asarray(final.omega), rtol=1e-10, atol=1e-12)
    # the discrete energy balance closes over the whole program (incl. brake, gear loss, P/M power)
    ke_s = jax.jit(jax.vmap(lambda st: V.kinetic_energy_straight(pv, st)))(ss)
    ke0 = float(V.kinetic_energy_straight(pv, V.to_straight(s0)))
    d_ke = np.diff(np.concatenate([[ke0], np.asarray(ke_s)]))
    np.testing.assert_allclose(d_ke, DT * np.asarray(V.net_power(os_)), rtol=0, atol=1e-8 * ke0)


def test_energy_balance_closes_in_a_maneuver(pv):
    """Steer + uneven torques (one wheel pumping) + a braked wheel: dKE = sum(net power)*dt at every step."""
    n = 300
    steer = step_steer(n, DT, 2.0 * DEG)
    t_pm = jnp.broadcast_to(jnp.array([60.0, -40.0, 80.0, 20.0]), (n, 4))
    brake = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 800.0]), (n, 4))
    s0 = V.initial_state(pv, 70.0 * KMH)
    final, s, o = simulate(pv, s0, V.VehicleInputs(steer=steer, t_pm=t_pm, brake=brake))
    ke = np.asarray(jax.jit(jax.vmap(lambda st: V.kinetic_energy(pv, st)))(s))
    ke0 = float(V.kinetic_energy(pv, s0))
    d_ke = np.diff(np.concatenate([[ke0], ke]))
    # exact to roundoff: 1e-9 of the kinetic energy per step
    np.testing.assert_allclose(d_ke, DT * np.asarray(V.net_power(o)), rtol=0, atol=1e-9 * ke0)
    assert np.asarray(o.p_gear_loss).min() >= 0.0 and np.asarray(o.p_brake).min() >= 0.0
    assert np.asarray(o.p_slip).sum() > 0.0 and abs(float(final.r)) > 0.1


# ---------------------------------------------------------------------------------------------------- cornering

def _steady_turn(pv, delta, v0, n):
    """Constant road-wheel angle, P speed hold on all four P/Ms; returns steady (r, ay, vx, yaw-rate drift)."""
    def body(s, _):
        t_pm = 20.0 + 200.0 * (v0 - s.vx)
        s2, o = V.vehicle_step(pv, s, V.VehicleInputs(steer=delta, t_pm=jnp.full(4, t_pm), brake=Z4), DT)
        return s2, (s2.r, o.ay)
    final, (r, ay) = jax.lax.scan(body, V.initial_state(pv, v0), None, length=n)
    return final.r, ay[-1], final.vx, jnp.max(jnp.abs(r[-50:] - final.r))


_steady = jax.jit(jax.vmap(jax.vmap(_steady_turn, in_axes=(None, 0, None, None)), in_axes=(0, None, None, None)),
                  static_argnums=(3,))


def test_steady_cornering_bicycle_gain_and_understeer_gradient():
    v0 = 80.0 * KMH
    shares = (0.3, 0.5, 0.7)
    pvs = stack([V.prepare(V.vehicle_params(roll_stiffness_front=sh)) for sh in shares])
    deltas = jnp.array([0.1, 0.5, 0.75, 1.0, 1.25, 1.5, 1.7]) * DEG
    r, ay, vx, drift = (np.asarray(x) for x in _steady(pvs, deltas, v0, 600))
    assert np.all(np.isfinite(r)) and drift.max() < 1e-4 * np.abs(r).max()      # a steady state was reached

    # low lateral acceleration (0.1 deg, ~0.02 g): yaw-rate gain vs the linear bicycle model built from the model's
    # own axle cornering stiffnesses at its static loads, r/delta = V / (L + K_us V^2), within 5 %
    pv0 = V.prepare(V.vehicle_params(roll_stiffness_front=0.5))
    cd, p = pv0.chassis, pv0.params
    fz = np.asarray(pv0.chassis.fz0)                       # per wheel (front, rear)
    c_alpha = [-float(jax.grad(ty.pure_fy, argnums=1)(p.tire, 0.0, f)) for f in fz]
    c_f, c_r = 2.0 * c_alpha[0], 2.0 * c_alpha[1]
    m, L = p.chassis.mass, p.chassis.wheelbase
    k_us = m / L * (float(cd.l_r) / c_f - float(cd.l_f) / c_r)   # rad per m/s^2
    for i in range(len(shares)):
        gain = r[i, 0] / float(deltas[0])
        bicycle = vx[i, 0] / (L + k_us * vx[i, 0] ** 2)
        assert abs(gain / bicycle - 1.0) < 0.05, (shares[i], gain, bicycle)

    # understeer gradient (slope of delta - L r / V against a_y over 0.1-0.375 g) moves towards oversteer as the
    # roll-stiffness share moves rearward (front share 0.7 -> 0.5 -> 0.3); margins 0.05 deg/g are >100x the
    # numerical noise of the steady states
    grads = []
    for i in range(len(shares)):
        sel = (ay[i] >= 0.1 * 9.80665) & (ay[i] <= 0.375 * 9.80665)
        assert sel.sum() >= 3
        y = np.asarray(deltas)[sel] - L * r[i, sel] / vx[i, sel]
        grads.append(np.polyfit(ay[i, sel], y, 1)[0] * 9.80665 / DEG)           # deg/g
    assert grads[0] < grads[1] - 0.05 and grads[1] < grads[2] - 0.05, grads


def test_compliance_and_roll_steer_move_the_understeer_gradient_as_documented():
    """Steady turns: the understeer gradient each compliance / roll steer coefficient adds equals the chassis' own
    g*(e_rear - e_front) (chassis.steer_understeer) within 5 %; rear compliance steer into the turn (> 0) moves the
    truck towards understeer. Same compiled program as the bicycle test (3 designs x 7 angles)."""
    v0 = 80.0 * KMH
    variants = ({}, {"compliance_steer_rear": 3e-6}, {"compliance_steer_front": 2e-6, "roll_steer_rear": 0.1})
    pvs = stack([V.prepare(V.vehicle_params(roll_stiffness_front=0.5, **kw)) for kw in variants])
    deltas = jnp.array([0.1, 0.5, 0.75, 1.0, 1.25, 1.5, 1.7]) * DEG
    r, ay, vx, drift = (np.asarray(x) for x in _steady(pvs, deltas, v0, 600))
    assert np.all(np.isfinite(r)) and drift.max() < 1e-4 * np.abs(r).max()
    L = 3.67
    grads = []
    for i in range(len(variants)):
        sel = (ay[i] >= 0.05 * 9.80665) & (ay[i] <= 0.3 * 9.80665)
        assert sel.sum() >= 3
        y = np.asarray(deltas)[sel] - L * r[i, sel] / vx[i, sel]
        grads.append(np.polyfit(ay[i, sel], y, 1)[0] * 9.80665)               # rad/g
    for i in (1, 2):
        pv_i = V.prepare(V.vehicle_params(roll_stiffness_front=0.5, **variants[i]))
        expected = float(ch.steer_understeer(pv_i.chassis, 9.80665))
        assert grads[i] - grads[0] == pytest.approx(expected, rel=0.05), (variants[i], grads, expected)
    assert grads[1] > grads[0] + 1e-3                                           # rear compliance: understeer


def test_tyre_yaw_moment_balances_the_body_in_a_steady_turn(pv):
    """A steady left turn with more drive on the right wheels: the yaw moment of the longitudinal tyre forces
    (``mz_fx``, the actuators' moment on the body) is what the lateral forces balance (sum = Izz dr/dt ~ 0), it
    equals the hand sum over the wheels, and without the torque difference it is only the steer component."""
    n = 500
    diff = jnp.array([100.0, 300.0, 100.0, 300.0])                              # P/M torque, left < right
    def run(t_pm):
        def body(s, _):
            s2, o = V.vehicle_step(pv, s, V.VehicleInputs(steer=0.5 * DEG, t_pm=t_pm + 250.0 * (22.0 - s.vx),
                                                          brake=Z4), DT)
            return s2, (s, s2, o)
        _, (s0, s1, o) = jax.lax.scan(body, V.initial_state(pv, 22.0), None, length=n)
        return s0, s1, o
    s0, s1, o = jax.jit(run)(diff)
    izz = float(pv.chassis.izz)
    np.testing.assert_allclose(np.asarray(o.mz), izz * np.asarray(s1.r - s0.r) / DT, rtol=1e-9,
                               atol=1e-9 * float(np.abs(o.mz_fx).max()))
    last = -1
    mz_fx, mz = float(o.mz_fx[last]), float(o.mz[last])
    assert mz_fx > 500.0 and abs(mz) < 1e-3 * mz_fx                            # drive moment, balanced by Fy
    ang = np.asarray(ch.wheel_angles(pv.chassis, 0.5 * DEG, float(s0.ay[last])))
    fx = np.asarray(o.fx[last])
    xw, yw = np.asarray(pv.chassis.x), np.asarray(pv.chassis.y)
    hand = np.sum(xw * fx * np.sin(ang) - yw * fx * np.cos(ang))
    assert mz_fx == pytest.approx(hand, rel=1e-6)


# ---------------------------------------------------------------------------------------------------- rest and stops

@pytest.mark.slow
def test_standstill_holds_and_gradients_are_finite(pv):
    n = int(round(60.0 / DT))
    s0 = V.initial_state(pv, 0.0)
    final, s, o = simulate(pv, s0, inputs(n))
    # at rest with zero torque: nothing moves at all
    assert float(final.x) == 0.0 and np.all(np.asarray(s.vx) == 0.0) and np.all(np.asarray(s.omega) == 0.0)

    # brakes applied (1500 N m per wheel) and a small drive torque (25 N m at each P/M = 97 N m at each wheel)
    final2, s2, o2 = simulate(pv, final, inputs(n, t_pm=25.0, brake=1500.0))
    assert abs(float(final2.x)) < 0.01                           # creep below 1 cm over 60 s
    for leaf in jax.tree_util.tree_leaves((s2, o2)):
        assert np.all(np.isfinite(np.asarray(leaf)))
    assert np.all(np.asarray(s2.omega) == 0.0)                   # the brake stick holds every wheel exactly

    # gradients of the final position w.r.t. mass, drive torque and brake torque are finite (zero: it is held),
    # with brakes and without (rolling-resistance stick only)
    for args in ((3629.0, 25.0, 1500.0), (3629.0, 0.0, 0.0)):
        grads = _rest_grad(*args)
        assert all(np.isfinite(float(g_)) for g_ in grads), args


@jax.jit
@functools.partial(jax.grad, argnums=(0, 1, 2))
def _rest_grad(mass, t_pm, brake):
    q = V.prepare(V.vehicle_params(mass=mass))
    f, _, _ = simulate(q, V.initial_state(q, 0.0), inputs(200, t_pm=t_pm, brake=brake))
    return f.x + f.vx


def test_hard_stop_from_50_kmh_ends_at_rest(pv):
    n = int(round(6.0 / DT))
    brake = jnp.array([4000.0, 4000.0, 2500.0, 2500.0])
    final, s, o = simulate(pv, V.initial_state(pv, 50.0 * KMH), inputs(n, brake=brake))
    v = np.asarray(s.vx)
    k_stop = int(np.argmax(v < 1e-3))
    assert 0 < k_stop < n - 100                                   # stopped, with >= 1 s at rest after
    assert np.all(np.abs(v[k_stop:]) < 1e-3) and float(final.vx) == pytest.approx(0.0, abs=1e-9)
    assert np.all(np.asarray(final.omega) == 0.0)
    # no reversing, stopping distance between the 0.9 g tyre limit and a 0.5 g floor
    d = float(final.x)
    v0 = 50.0 * KMH
    assert v.min() > -1e-6 and v0 ** 2 / (2 * 0.95 * 9.81) < d < v0 ** 2 / (2 * 0.5 * 9.81), d
    # the brakes dissipated the kinetic energy (minus aero/rolling/slip), brake torque never exceeds the command
    assert np.all(np.abs(np.asarray(o.t_brake)) <= np.asarray(brake) * (1 + 1e-12))
    assert DT * np.asarray(o.p_brake).sum() > 0.5 * float(V.kinetic_energy(pv, V.initial_state(pv, v0)))


# ---------------------------------------------------------------------------------------------------- convergence

def sine_with_dwell(n, dt, amp, t0=0.5):
    """FMVSS 126 road-wheel profile (0.7 Hz, dwell 0.5 s) from t0, sampled at mid-step."""
    t = (jnp.arange(n) + 0.5) * dt - t0
    w = 2.0 * math.pi * 0.7
    return jnp.where(t < 0.0, 0.0, jnp.where(t < 1.0714, amp * jnp.sin(w * t), jnp.where(
        t < 1.5714, -amp, jnp.where(t < 1.9286, amp * jnp.sin(w * (t - 0.5)), 0.0))))


@pytest.mark.slow
@pytest.mark.parametrize("case", ["step_1.5deg_cruise", "swd_3.3deg_coast"])
def test_dt_convergence(pv, case):
    """5 s at 80 km/h: a step steer (1.5 deg road wheel, ~0.45 g) under a cruise torque, and a sine with dwell
    (3.3 deg, ~3A, peak ~0.8 g, coasting). Halving dt, and a 4x smaller reference, change yaw rate and side-slip by
    < 1 % of their peaks (SPEC §8). Measured at 10 ms vs the reference: 0.06 % / 0.26 % (step), 0.19 % / 0.49 % (SWD);
    at 20 ms the SWD side-slip moves 1.1 %, which is why DEFAULT_DT is 10 ms."""
    def run(dt):
        n = int(round(5.0 / dt))
        if case.startswith("step"):
            u = inputs(n, steer=step_steer(n, dt, 1.5 * DEG), t_pm=20.0)
        else:
            u = inputs(n, steer=sine_with_dwell(n, dt, 3.3 * DEG))
        _, s, _ = simulate(pv, V.initial_state(pv, 80.0 * KMH), u, dt=dt)
        k = int(round(DT / dt))                                   # compare on the coarse grid
        return np.asarray(s.r)[k - 1::k], np.asarray(s.vy / s.vx)[k - 1::k]
    coarse, half, ref = run(DT), run(DT / 2), run(DT / 4)
    for i, name in enumerate(("yaw rate", "side-slip")):
        peak = np.abs(ref[i]).max()
        assert np.abs(coarse[i] - half[i]).max() < 0.01 * peak, name
        assert np.abs(coarse[i] - ref[i]).max() < 0.01 * peak, name
    assert np.abs(ref[0]).max() > 0.15                            # it really turned (0.16 / 0.43 rad/s)


# ---------------------------------------------------------------------------------------------------- batching, grads

def _short_step_steer(pv, n=150):
    u = inputs(n, steer=step_steer(n, DT, 1.5 * DEG, t0=0.1), t_pm=20.0)
    final, _, _ = simulate(pv, V.initial_state(pv, 80.0 * KMH), u)
    return final


@pytest.mark.slow
def test_vmap_over_designs_equals_loop():
    designs = [V.vehicle_params(mass=m_, izz=izz) for m_, izz in ((3629.0, 10650.0), (3000.0, 9000.0),
                                                                  (4200.0, 13000.0))]
    designs[2] = designs[2].replace(tire=designs[2].tire.replace(mu_road=0.5))
    batch = stack([V.prepare(d) for d in designs])
    assert_vmap_equals_loop(lambda q: _short_step_steer(q, 100), (batch,), 3, rtol=1e-10, atol=1e-12)


def _final_yaw_rate(mass, izz, mu_road):
    p = V.vehicle_params(mass=mass, izz=izz)
    p = p.replace(tire=p.tire.replace(mu_road=mu_road, fz_nominal=ty.static_wheel_load(3629.0)))
    return _short_step_steer(V.prepare(p)).r


_final_r = jax.jit(_final_yaw_rate)
_final_r_grad = jax.jit(jax.grad(_final_yaw_rate, argnums=(0, 1, 2)))


@pytest.mark.slow
def test_gradients_match_finite_differences():
    """d(final yaw rate of a 1.5 s step steer)/d(mass, Izz, mu_road): finite, = central FD (rel. step 1e-4) within
    1e-4 relative (float64; nothing switches in this run, so the discrete map is smooth)."""
    x0 = (3629.0, 10645.77, 0.9)
    grads = _final_r_grad(*x0)
    for i, name in enumerate(("mass", "izz", "mu_road")):
        def f(x):
            args = list(x0)
            args[i] = x
            return _final_r(*args)
        g = float(grads[i])
        fd = central_fd(f, x0[i], rel_step=1e-4)
        assert np.isfinite(g) and g != 0.0, name
        assert abs(g - fd) <= 1e-4 * abs(fd), (name, g, fd)


@pytest.mark.slow
def test_float32_runs_agree_with_float64(pv):
    """float32 (the default dtype of sweeps): no NaN, step steer and coast within 0.5 % of float64."""
    n = 300
    u = inputs(n, steer=step_steer(n, DT, 1.5 * DEG, t0=0.1), t_pm=20.0)
    s0 = V.initial_state(pv, 80.0 * KMH)
    f64, s64, _ = simulate(pv, s0, u)
    f32, s32, o32 = simulate(cast(pv, jnp.float32), cast(s0, jnp.float32), cast(u, jnp.float32))
    assert s32.r.dtype == jnp.float32
    for leaf in jax.tree_util.tree_leaves((s32, o32)):
        assert np.all(np.isfinite(np.asarray(leaf)))
    peak = np.abs(np.asarray(s64.r)).max()
    assert np.abs(np.asarray(s32.r) - np.asarray(s64.r)).max() < 0.005 * peak
    assert abs(float(f32.vx) / float(f64.vx) - 1.0) < 0.005
    # and at rest in float32: stays exactly at rest, held against a drive torque
    z, _, _ = simulate(cast(pv, jnp.float32), cast(V.initial_state(pv, 0.0), jnp.float32),
                       cast(inputs(200, t_pm=25.0, brake=1500.0), jnp.float32))
    assert float(z.x) == 0.0 and np.all(np.asarray(z.omega) == 0.0)


# ---------------------------------------------------------------------------------------------------- wheel parts

def test_slip_linearisation_matches_tyre_slip():
    """The step's dkappa/domega and dkappa/dvx (module docstring) are the derivatives of tire.slip."""
    vx = jnp.array([0.0, 0.3, 5.0, 30.0, -2.0])
    om = jnp.array([0.0, 2.0, 12.0, 80.0, -4.0])
    r_w, v_eps = 0.39, 0.5
    kappa = ty.slip(vx, 0.1, om, r_w, v_eps)[0]
    v_ref = jnp.sqrt(vx * vx + v_eps ** 2)
    dk_dw = jax.jvp(lambda w: ty.slip(vx, 0.1, w, r_w, v_eps)[0], (om,), (jnp.ones_like(om),))[1]
    dk_dv = jax.jvp(lambda v: ty.slip(v, 0.1, om, r_w, v_eps)[0], (vx,), (jnp.ones_like(vx),))[1]
    np.testing.assert_allclose(dk_dw, r_w / v_ref, rtol=1e-14)
    np.testing.assert_allclose(dk_dv, -(1.0 + kappa * vx / v_ref) / v_ref, rtol=1e-12)


def test_gear_never_creates_energy_and_brake_split():
    wp = wh.WheelParams()
    t_pm = jnp.linspace(-300.0, 300.0, 121)[:, None]
    om = jnp.linspace(-60.0, 60.0, 121)[None, :]
    tg = wh.gear_torque(wp, t_pm, om)
    loss = (wp.gear_ratio * t_pm - tg) * om
    assert float(loss.min()) >= 0.0                                    # pumping never creates energy
    # limits: eta_g when motoring, 1/eta_g when pumping (away from the 1 N m / 1 rad/s blend)
    np.testing.assert_allclose(wh.gear_torque(wp, 200.0, 50.0), 4.0 * 200.0 * 0.97, rtol=2e-4)
    np.testing.assert_allclose(wh.gear_torque(wp, -200.0, 50.0), -4.0 * 200.0 / 0.97, rtol=2e-4)
    assert float(wh.gear_torque(wp, 200.0, 0.0)) == 800.0                   # no power, no loss
    assert float(wh.wheel_inertia(wp)) == pytest.approx(2.0 + 16.0 * 0.0042)
    # brake torque is exactly zero unless commanded; no NaN (value or gradient) at zero capacity
    tb, trr = wh.split_resistive(30.0, 0.0, 35.0)
    assert float(tb) == 0.0 and float(trr) == 30.0
    g = jax.grad(lambda c: sum(wh.split_resistive(0.0, c, 0.0)))(0.0)
    assert np.isfinite(float(g))
    assert float(wh.brake_capacity(wp, 1e9)) == wp.brake_torque_max and float(wh.brake_capacity(wp, -5.0)) == 0.0
