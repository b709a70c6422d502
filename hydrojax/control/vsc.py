"""Yaw-rate stability control (paper §3.2, SPEC §4): reference model, PID yaw-moment controller, the four
hydrostatic torque distributions and the brake-based ESC it is compared with.

Signs (ISO 8855): yaw rate and yaw moment > 0 counter-clockwise from above; wheels ``(LF, RF, LR, RR)``; a forward
force increment ``dF`` at a wheel on the left (y = +T/2) yaws the truck clockwise, ``dMz = -T/2 dF``, on the right
counter-clockwise. Steer-angle terms of the wheel forces' moment are neglected by the distribution (they are a few
per cent at the road-wheel angles of the maneuvers; the vehicle model keeps them).

Everything a gain touches is smooth (the dead band, the integrator bound, the moment saturation, the side choice of
the one-sided strategies and the limits), so :mod:`hydrojax.tune` can differentiate the responses with respect to
the gains. The controller and the strategy are batched choices (``controller``, ``strategy`` are float leaves):
every branch is evaluated and blended by exact 0/1 weights, so one compiled program runs them all.

What is assumed: the controller knows the road friction ``mu_road`` (an estimator would supply it), and the
vehicle speed, yaw rate, lateral acceleration and wheel speeds (standard ESC sensors). Normal loads for the limits
are the vehicle model's quasi-static ones from the previous step's accelerations; the lateral force per wheel is
estimated as the load share of ``m a_y``.
"""
import jax
import jax.numpy as jnp

from ..numerics import lag_step, safe_sqrt, smooth_clip, smooth_step
from ..params import param, pytree_dataclass, state

__all__ = ["VSCParams", "VSCState", "CONTROLLERS", "STRATEGIES", "initial_state", "reference_yaw_rate", "pid_step",
           "distribute", "slip_release", "brake_esc", "brake_modulator", "arms", "friction_reserve", "one_hot"]
_DEAD_BAND_FLOOR = 1e-6  # rad/s: the dead band's tanh width; at 0 the law is e - 1e-6 tanh(e/1e-6), no band

CONTROLLERS = ("none", "vsc", "brake_esc")
STRATEGIES = ("reduce_one_side", "add_opposite", "equal_opposite", "load_weighted")


@pytree_dataclass
class VSCParams:
    """Default gains (the method; :mod:`hydrojax.tune` improves on them): ``kp = Izz/tau_c`` with a yaw-error time
    constant tau_c = 0.15 s (about the truck's open-loop yaw-mode time constant at 80 km/h; Izz 10,650 kg m^2);
    ``kd = kp*T_d`` with T_d = 0.1 s, a lead of about the displacement actuator's lag (80 ms) plus the derivative
    filter; ``ki = kp/T_i`` with T_i = 2 s, slower than the maneuver's half period so the integral trims a steady
    error without winding up over the dwell. Dead band 0.035 rad/s (2 deg/s, an estimate of a production ESC threshold).
    Measured on the sine-with-dwell series (left, mu 0.9 and 0.5): T_d = 0.1 s against 0.01 s passes 1-5 more runs
    per controller on mu 0.5 and one more on mu 0.9; T_i = 2 s against 0.5 s passes up to 3 more on mu 0.5."""
    controller: float = param(1.0, "-", 0.0, 2.0,
                              "0 none, 1 hydrostatic VSC (wheel pump/motors), 2 brake-based ESC (friction brakes)")
    strategy: float = param(0.0, "-", 0.0, 3.0, "hydrostatic torque distribution: 0 reduce_one_side (paper), "
                                                "1 add_opposite, 2 equal_opposite, 3 load_weighted")
    kp: float = param(71000.0, "N m s/rad", 0.0, 1e6, "proportional gain: yaw moment per yaw-rate error")
    ki: float = param(35500.0, "N m/rad", 0.0, 1e7, "integral gain: yaw moment per integrated yaw-rate error")
    kd: float = param(7100.0, "N m s^2/rad", 0.0, 1e5, "derivative gain on the filtered yaw-rate error rate")
    dead_band: float = param(0.035, "rad/s", 0.0, 0.5, "soft dead band on the yaw-rate error")
    derivative_tau: float = param(0.02, "s", 0.001, 1.0, "first-order filter of the error rate")
    integral_limit: float = param(0.05, "rad", 0.001, 1.0, "smooth bound on the integrated error (anti-windup)")
    integral_reset_s: float = param(0.3, "s", 0.01, 100.0, "time constant of the integrator reset inside the dead band")
    mz_max: float = param(12000.0, "N m", 100.0, 1e5, "smooth saturation of the commanded corrective yaw moment")
    k_us: float = param(0.0014, "rad/g", -0.1, 0.1,
                        "understeer gradient of the reference model (identified from the paper truck's own slowly-"
                        "increasing-steer run at its FMVSS 126 load, hydrojax.handling.identify: 1.42 mrad/g; "
                        "clamped at k_us_min; the pickup chassis identifies 69 mrad/g)")
    k_us_min: float = param(0.0005, "rad/g", 1e-4, 0.05, "lower clamp of K_us (the reference never goes unstable)")
    friction_factor: float = param(0.85, "-", 0.1, 1.0, "reference limit r <= friction_factor*mu*g/max(Vx, v_min)")
    v_min: float = param(5.0, "m/s", 0.5, 20.0, "speed regularising the reference; VSC fades in from v_min to 2 v_min")
    friction_margin: float = param(0.95, "-", 0.3, 1.0, "share of the tyre friction circle a correction may use")
    brake_slip_limit: float = param(0.10, "-", 0.02, 0.5,
                                    "slip limit of a correction (ESC brakes, VSC pumping or motoring): it fades "
                                    "from |kappa| = limit to 2 limit")
    eps_moment: float = param(50.0, "N m", 1.0, 1000.0, "smoothing width of the side choice and the limits")
    esc_tau: float = param(0.060, "s", 0.005, 1.0, "brake ESC modulator: first-order lag of the wheel brake "
                                                   "pressure (a full-size pickup's hydraulic brake lag; docs/model.md)")
    esc_build_rate: float = param(15000.0, "N m/s", 1000.0, 1e6,
                                  "brake ESC: rate limit of the active brake-torque build-up, ~300 bar/s of pump "
                                  "pressure gradient x 50 N m/bar (estimate; docs/model.md)")
    esc_release_rate: float = param(30000.0, "N m/s", 1000.0, 1e6,
                                    "brake ESC: rate limit of the brake-torque release through the outlet valves "
                                    "(assumed twice the build-up)")


@pytree_dataclass
class VSCState:
    integral: jnp.ndarray = state("integrated (dead-banded) yaw-rate error", "rad")
    error: jnp.ndarray = state("previous dead-banded error", "rad/s")
    rate: jnp.ndarray = state("filtered error rate", "rad/s^2")
    brake: jnp.ndarray = state("brake ESC torque per wheel (the modulator's state; 0 unless controller 2)", "N m")


def initial_state(dtype=jnp.float32, n: int = 4) -> VSCState:
    z = jnp.zeros((), dtype)
    return VSCState(integral=z, error=z, rate=z, brake=jnp.zeros((n,), dtype))


def reference_yaw_rate(p: VSCParams, vx, steer, wheelbase, mu, g):
    """Steady-state 2-DOF yaw rate ``Vx delta/(L + K_us Vx^2/g)``, K_us clamped at ``k_us_min`` (rad/g), bounded by
    ``friction_factor mu g/max(Vx, v_min)`` (hard bound: the reference does not depend on a gain)."""
    k_us = jnp.maximum(p.k_us, p.k_us_min)
    r_lin = vx * steer / (wheelbase + k_us * vx * vx / g)
    r_max = p.friction_factor * mu * g / jnp.maximum(vx, p.v_min)
    return jnp.clip(r_lin, -r_max, r_max)


def pid_step(p: VSCParams, s: VSCState, error, vx, dt):
    """PID on the yaw-rate error with a soft dead band; returns ``(state, Mz_cmd)``.

    Dead band: ``e - db tanh(e/db)`` (zero slope at 0, slope 1 and offset db far out). Integrator: bounded by a
    smooth rate law at ``integral_limit``, reset inside the dead band. Derivative: first-order filtered difference (exact filter discretisation). Output: ``mz_max tanh(u/mz_max)``, faded in above ``v_min``."""
    db = jnp.maximum(p.dead_band, _DEAD_BAND_FLOOR)
    e = error - db * jnp.tanh(error / db)
    # bounded integrator as an ODE, dI/dt = e (1 - w (I/lim)^2), w -> 1 only while e drives |I| further up: the
    # bound is a rate law, so it does not depend on dt (a per-step tanh would leak more the more steps it takes)
    lim = p.integral_limit
    ratio = s.integral / lim
    w = jax.nn.sigmoid(e * s.integral / (0.01 * lim * db))
    # ... and it resets (time constant integral_reset_s) while the error is inside the dead band, so no correction
    # lingers once the truck tracks its reference again
    inside = jnp.exp(-(error / db) ** 2)
    integral = s.integral + dt * (e * (1.0 - w * ratio * ratio) - inside * s.integral / p.integral_reset_s)
    a = -jnp.expm1(-dt / p.derivative_tau)                         # exact first-order hold of the filter
    rate = s.rate + a * ((e - s.error) / dt - s.rate)
    u = p.kp * e + p.ki * integral + p.kd * rate
    mz = p.mz_max * jnp.tanh(u / p.mz_max) * smooth_step(vx, p.v_min, 2.0 * p.v_min)
    return s.replace(integral=integral, error=e, rate=rate), mz


def arms(track):
    """Yaw-moment arm of a forward force increment per wheel, ``-y_i``: (-T_f/2, T_f/2, -T_r/2, T_r/2)."""
    half = 0.5 * jnp.repeat(track, 2)
    return half * jnp.array([-1.0, 1.0, -1.0, 1.0], half.dtype)


def _relu(x, eps):
    """C1 ramp ``x^2/(x + eps)`` for x > 0, exactly 0 for x <= 0 (no offset at 0, unlike the sqrt form)."""
    xp = jnp.maximum(x, 0.0)
    return xp * xp / (xp + eps)


def friction_reserve(p: VSCParams, fz, fy, mu):
    """Longitudinal force a wheel can still take (N): ``sqrt((margin mu Fz)^2 - Fy^2)``, 0 when lifted or full."""
    cap = p.friction_margin * mu * jnp.maximum(fz, 0.0)
    return safe_sqrt(cap * cap - fy * fy, 1.0)


def distribute(p: VSCParams, mz, t_base, reserve, t_lo, t_hi, track, radius, driven):
    """Per-wheel wheel torques (N m) giving the corrective yaw moment ``mz`` on top of ``t_base``, by the design's
    strategy, within the P/M limits ``[t_lo, t_hi]`` (wheel torque; t_lo < 0 pumping) and the tyre's remaining
    friction ``reserve`` (N). A torque that goes negative makes the P/M pump into the accumulator.

    (0) reduce_one_side (paper): lower both wheels on one side, ``dF = -|Mz|/((T_f + T_r)/2)`` each;
    (1) add_opposite: raise both wheels on the other side by as much;
    (2) equal_opposite: ``-+Mz/(T_f + T_r)`` per wheel, left/right (SPEC's ``dFx = Mz/(T_f/2 + T_r/2)`` per side,
        shared by the axles): net longitudinal force unchanged;
    (3) load_weighted: ``dF_i = lambda sign(arm_i) reserve_i``, ``lambda = Mz/sum(|arm_i| reserve_i)``.
    A wheel without a P/M (``driven`` 0) takes no change; what it would have carried is not moved elsewhere.
    """
    a = arms(track)
    left = (a < 0.0).astype(t_base.dtype)
    right = 1.0 - left
    t_mean = 0.5 * (track[0] + track[1])                           # the arm of one side's two wheels together
    pos, neg = _relu(mz, p.eps_moment), _relu(-mz, p.eps_moment)
    reduce = -(pos * left + neg * right) / t_mean
    add = (pos * right + neg * left) / t_mean
    equal = mz * jnp.sign(a) / (2.0 * t_mean)
    w = reserve + 1.0
    lam = mz / jnp.sum(jnp.abs(a) * w)
    weighted = lam * jnp.sign(a) * w
    d_force = one_hot(p.strategy, len(STRATEGIES), t_base.dtype) @ jnp.stack([reduce, add, equal, weighted])
    t_cmd = t_base + d_force * radius * driven
    f_lim = reserve * radius
    lo = jnp.minimum(jnp.maximum(t_lo, -f_lim), t_base)            # never make the base demand worse
    hi = jnp.maximum(jnp.minimum(t_hi, f_lim), t_base)
    eps = p.eps_moment * 0.1
    return jnp.where(driven > 0.5, smooth_clip(t_cmd, lo, hi, eps), t_base)


def slip_release(p: VSCParams, d_torque, kappa):
    """ABS / traction-control-like release of a hydrostatic correction: a braking (pumping) change fades out as the
    wheel's slip falls from -limit to -2 limit, a driving one as it rises from +limit to +2 limit, so a pumping P/M
    cannot lock its wheel (and then motor it backwards) nor a motoring one spin it up."""
    lim = p.brake_slip_limit
    brake_ok = smooth_step(kappa, -2.0 * lim, -lim)
    drive_ok = smooth_step(-kappa, -2.0 * lim, -lim)
    return d_torque * jnp.where(d_torque < 0.0, brake_ok, drive_ok)


def brake_esc(p: VSCParams, mz, yaw_rate, kappa, reserve, track, radius):
    """Brake-based ESC: per-wheel brake torque *commands* (N m, >= 0) for the corrective moment ``mz``: the outer
    front wheel against oversteer (the correction opposes the yaw rate), the inner rear against understeer,
    ``F = |Mz|/(T/2)``, within the tyre's remaining friction, released by an ABS-like slip limit
    (``brake_slip_limit``). The wheel brakes follow them through :func:`brake_modulator`."""
    a = arms(track)
    left = (a < 0.0).astype(kappa.dtype)
    front = jnp.array([1.0, 1.0, 0.0, 0.0], kappa.dtype)
    over = jax.nn.sigmoid(-yaw_rate * mz / (0.02 * p.eps_moment))   # 1: the moment opposes the yaw (oversteer)
    side = _relu(mz, p.eps_moment) * left + _relu(-mz, p.eps_moment) * (1.0 - left)
    axle = front * over + (1.0 - front) * (1.0 - over)
    force = side * axle / jnp.abs(a)
    force = force - _relu(force - reserve, p.eps_moment * 0.1)     # smooth min(force, reserve)
    abs_release = smooth_step(kappa, -2.0 * p.brake_slip_limit, -p.brake_slip_limit)
    return force * radius * abs_release


def brake_modulator(p: VSCParams, t_brake, t_cmd, dt):
    """The ESC's hydraulic modulator: the wheel brake torques follow the commands through a first-order lag
    (``esc_tau``) with separate build-up and release rate limits (``esc_build_rate``, ``esc_release_rate``), as the
    wheel P/Ms' displacement follows theirs (:func:`hydrojax.components.pump_motor.actuator_step`)."""
    return jnp.maximum(lag_step(t_brake, t_cmd, p.esc_tau, dt, p.esc_build_rate, p.esc_release_rate), 0.0)


def one_hot(choice, n, dtype):
    """Exact 0/1 weights of a batched integer-valued choice (every branch is computed; no lax.switch)."""
    c = jnp.round(choice)
    return jnp.stack([c == k for k in range(n)]).astype(dtype)

