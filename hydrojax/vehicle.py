"""The vehicle step: tyres + wheels + 7-DOF chassis (SPEC §3.5-3.7, §8), and its exact straight-line reduction.

``vehicle_step(params, state, inputs, dt) -> (state, outputs)`` advances one design by one fixed step ``dt`` (s).
``vehicle_step_straight`` is the same step for a straight road and a left/right-symmetric truck (Vy = r = 0, one
wheel speed per axle); a test shows it equals the full step there to float64 roundoff.

Signs and units (ISO 8855, SI): x forward, y left, r > 0 counter-clockwise from above; wheels ``(LF, RF, LR, RR)``;
``steer`` is the mean front road-wheel angle (rad, > 0 steers left; handwheel angle = steering_ratio * steer, see
:func:`road_wheel_angle`); ``t_pm`` are the P/M shaft torques (N m, > 0 drives the wheel forward, i.e. motors when
the wheel rolls forward); ``brake`` are friction-brake torque commands (N m, >= 0, clipped to the capacity). Tyre
forces are reported in the wheel frame (Fx > 0 traction, Fy > 0 to the left of the wheel heading).

Integration (SPEC §8), one tyre evaluation per step:

1. Normal loads from the accelerations of the two previous steps, linearly extrapolated to this one
   (``a + e (a - a_prev)``, ``e = load_extrapolation`` = 1, the increment capped at ``load_jerk_max * dt``; e = 0 is
   SPEC §2's "previous step's value"). The one-step lag of e = 0 is a first-order error that shows near the limit:
   in a 3.3 deg (~0.8 g) sine with dwell at 10 ms the side-slip error against a 4x finer step is 0.96 % of its
   peak with e = 0 and 0.49 % with e = 1.
2. Slip and combined forces at the start of the step.
3. Lateral and yaw, linearly implicit theta-method on (Vy, r): each tyre's Fy is linearised in its wheel-frame
   lateral speed with the secant cornering stiffness Fy/alpha (>= the tangent, so never under-damped), together
   with the Coriolis coupling -Vx r. theta = 1/2 (trapezoidal, second order) while dt * trace(J) < 2; above that
   (low speed, where the lateral tyre link is stiff, ``~ C_alpha/(m v_ref)``) theta = 1 - 1/z puts the stiff mode on
   its equilibrium in one step. The Coriolis terms are applied as an exact-norm (Cayley) rotation of (Vx, Vy) at the
   theta-point yaw rate, so they do no work.
4. Longitudinal, linearly implicit (backward Euler on a linearised tyre): ``Fx* = Fx + dFx/domega d_omega +
   dFx/dVx d_Vx`` with ``dFx/domega = dFx/dkappa R/v_ref`` and ``dFx/dVx = dFx/dkappa dkappa/dvx cos(delta)``, from the
   tyre's slip ``kappa = (omega R - vx)/v_ref``, ``v_ref = sqrt(vx^2 + v_eps^2)``: ``dkappa/domega = R/v_ref``,
   ``dkappa/dvx = -(1 + kappa vx/v_ref)/v_ref``. A free wheel updates as ``I_w d_omega = dt (T_gear - R Fx* - T_res)``,
   which for a fixed body is SPEC §8's ``omega+ = omega + dt f / (I_w + dt R^2 dFx/dkappa / v_ref)``; the body's
   ``m d_Vx = dt (sum Fx_body* - F_aero - F_grade)`` closes the star-shaped linear system (one scalar unknown). The
   slope is the tangent ``dFx/dkappa`` clipped at >= 0 (past the peak only its stabilising part), raised towards the
   secant ``Fx/kappa`` below ~``secant_speed`` so a sliding tyre's force goes to zero, instead of overshooting, when a
   stop makes its slip cross zero within one step.
   Brakes and rolling resistance are one Coulomb-like resistive torque with an implicit stick: a wheel whose
   torque-to-stop this step lies within the resistive capacity is held (omega+ = 0 exactly) and the body solve sees
   it held; the others get the full capacity against their motion. The body residual is piecewise linear and
   monotone in d_Vx, so the stick/slip set is found exactly (no iteration that could cycle).
   Why implicit in Vx too: a braked wheel at rest turns the tyre into a stiff viscous link to the ground
   (``dFx/dVx ~ K_x / v_eps ~ 3e5 N s/m`` per wheel, a 3 ms time constant); explicit body steps make the truck chatter
   and creep at rest.
5. Body update with the applied forces (Fx*, Fy*); heading and position by the trapezoidal rule.

Step size: ``DEFAULT_DT`` = 10 ms. Against a 4x finer step, at 80 km/h: a 1.5 deg (0.45 g) step steer under cruise
torque moves by 0.06 % / 0.26 % of the peak yaw rate / side-slip, a 3.3 deg (~0.8 g) sine with dwell by
0.19 % / 0.49 % (its FMVSS yaw-rate ratios by 0.03 points, lateral displacement by 0.01 %); coast-down, stops and
standstill are insensitive (tests/test_vehicle.py). At 20 ms the same sine with dwell moves 1.1 % in side-slip and a
near-limit step steer under throttle (1.75 deg, 60 N m per P/M) 3.5 %, past SPEC §8's 1 %, so 10 ms it is.
The first-order terms left are the combined-slip coupling (Fy evaluated at the start-of-step kappa) and the longitudinal
backward Euler; they grow with throttle near the limit (1.5 % side-slip in that hard-throttle case at 10 ms).
Prescribed input traces (steering) are best sampled at mid-step, t = (k + 1/2) dt: that keeps the input sampling
second order as well (sampling at k dt costs ~1 % of the peak yaw rate in a fast step steer at 10 ms).

Energy (SPEC §8): every power term is evaluated with mid-step velocities (omega_mid = (omega + omega+)/2, the body's
and the contact points' likewise), which makes the discrete balance exact to roundoff:
``d(KE_body + KE_yaw + KE_wheels)/dt = p_pm - p_gear_loss - p_brake - p_rolling - p_slip - p_aero - p_grade``
(``p_pm`` is the P/M shaft power entering the gears, > 0 motoring).
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
from jax import lax

from .components import chassis as ch
from .components import tire as ty
from .components import wheel as wh
from .numerics import safe_mask, smooth_abs
from .params import pytree_dataclass, state, static

__all__ = ["DEFAULT_DT", "VehicleParams", "VehiclePrepared", "VehicleState", "VehicleInputs", "VehicleOutputs",
           "StraightState", "StraightInputs", "vehicle_params", "at_maneuver_mass", "resolve", "check", "prepare",
           "vehicle_step", "vehicle_step_straight", "initial_state", "initial_state_straight", "to_straight",
           "from_straight", "road_wheel_angle", "wheel_angles", "kinetic_energy", "kinetic_energy_straight", "pm_speed",
           "net_power"]

THETA = 0.5        # lateral theta-method weight in the non-stiff range (trapezoidal: second order)
DEFAULT_DT = 0.01   # s, the project's default step (module docstring: why it is safe)
_CAPACITY_FLOOR = 1e-9   # N m: the resistive capacity as a denominator at rest with no brake or rolling torque
_SPEED_FLOOR = 1e-6      # m/s: the quasi-static step's reported slip at a standstill (an output, not a force)


@pytree_dataclass
class VehicleParams:
    """Chassis + wheel ends + tyre (one design)."""
    chassis: ch.ChassisParams = dataclasses.field(default_factory=ch.ChassisParams)
    wheel: wh.WheelParams = dataclasses.field(default_factory=wh.WheelParams)
    tire: ty.TireParams = dataclasses.field(default_factory=ty.TireParams)     # the shipped tyre (io.tires)
    secant_speed: float = static(1.0, "m/s: below about this wheel speed the longitudinal tyre linearisation "
                                      "blends from the tangent to the secant slope (clean stops at any dt)")
    load_extrapolation: float = static(1.0, "normal loads from a + e*(a - a_prev): 0 = previous step's "
                                            "accelerations, 1 = linear extrapolation to this step (default)")
    load_jerk_max: float = static(100.0, "m/s^3: limit of the extrapolated increment (a - a_prev)/dt; steering "
                                         "and throttle stay below it (SWD peaks ~60), jumps are not extrapolated")


@pytree_dataclass
class VehiclePrepared:
    """Parameters plus the per-design constants the step needs (built once per design by :func:`prepare`)."""
    params: VehicleParams
    chassis: ch.ChassisPrepared
    inertia: jnp.ndarray = state("wheel spin inertia incl. the reflected P/M rotor (scalar, or one per wheel entry "
                                 "where some wheels carry no P/M)", "kg m^2")


@pytree_dataclass
class VehicleState:
    vx: jnp.ndarray = state("body longitudinal velocity at the CG (body axes)", "m/s")
    vy: jnp.ndarray = state("body lateral velocity at the CG (body axes, > 0 left)", "m/s")
    r: jnp.ndarray = state("yaw rate (> 0 counter-clockwise)", "rad/s")
    psi: jnp.ndarray = state("heading from the ground X axis", "rad")
    x: jnp.ndarray = state("ground position X of the CG", "m")
    y: jnp.ndarray = state("ground position Y of the CG", "m")
    omega: jnp.ndarray = state("wheel spin speeds (4,), LF RF LR RR", "rad/s")
    ax: jnp.ndarray = state("previous step's longitudinal acceleration dVx/dt - Vy r (for the loads)", "m/s^2")
    ay: jnp.ndarray = state("previous step's lateral acceleration sum Fy_body/m (for the loads)", "m/s^2")
    ax_prev: jnp.ndarray = state("the step before's ax (load extrapolation)", "m/s^2")
    ay_prev: jnp.ndarray = state("the step before's ay (load extrapolation)", "m/s^2")


@pytree_dataclass
class VehicleInputs:
    steer: jnp.ndarray = state("mean front road-wheel angle (> 0 left)", "rad")
    t_pm: jnp.ndarray = state("P/M shaft torques (4,), > 0 driving forward", "N m")
    brake: jnp.ndarray = state("friction brake torque commands (4,), >= 0", "N m")


@pytree_dataclass
class VehicleOutputs:
    """Per-wheel arrays have shape (4,) (full step) or (2,) = (front, rear) wheel of each axle (straight step)."""
    fx: jnp.ndarray = state("applied longitudinal tyre force, wheel frame", "N")
    fy: jnp.ndarray = state("lateral tyre force, wheel frame (> 0 left)", "N")
    fz: jnp.ndarray = state("normal load (<= 0: lifted)", "N")
    kappa: jnp.ndarray = state("slip ratio at the start of the step", "-")
    alpha: jnp.ndarray = state("slip angle at the start of the step", "rad")
    lifted: jnp.ndarray = state("1.0 where the wheel is lifted", "-")
    t_gear: jnp.ndarray = state("gear torque on the wheel", "N m")
    t_brake: jnp.ndarray = state("applied friction brake torque (sign of the rotation it opposes)", "N m")
    t_rr: jnp.ndarray = state("applied rolling-resistance moment (sign of the rotation it opposes)", "N m")
    omega_mid: jnp.ndarray = state("mid-step wheel speed (the one the powers use)", "rad/s")
    p_pm: jnp.ndarray = state("P/M shaft power entering the gears, all wheels (> 0 motoring)", "W")
    p_gear_loss: jnp.ndarray = state("gear loss, all wheels (>= 0)", "W")
    p_brake: jnp.ndarray = state("friction brake dissipation (>= 0)", "W")
    p_rolling: jnp.ndarray = state("rolling-resistance dissipation", "W")
    p_slip: jnp.ndarray = state("tyre slip dissipation, longitudinal + lateral", "W")
    p_aero: jnp.ndarray = state("aerodynamic drag power", "W")
    p_grade: jnp.ndarray = state("power into potential energy (grade)", "W")
    ax: jnp.ndarray = state("longitudinal acceleration dVx/dt - Vy r", "m/s^2")
    ay: jnp.ndarray = state("lateral acceleration sum Fy_body / m", "m/s^2")
    roll: jnp.ndarray = state("body roll angle (roll-axis form)", "rad")
    mz: jnp.ndarray = state("yaw moment of all tyre forces on the body, sum (x_i Fy_body,i - y_i Fx_body,i) "
                            "(= Izz dr/dt)", "N m")
    mz_fx: jnp.ndarray = state("its share from the longitudinal tyre forces (through the wheel angles): the yaw "
                               "moment drive, brakes and P/Ms put on the body", "N m")


@pytree_dataclass
class StraightState:
    vx: jnp.ndarray = state("body speed", "m/s")
    x: jnp.ndarray = state("distance travelled", "m")
    omega: jnp.ndarray = state("wheel spin speeds (2,): front, rear (left = right)", "rad/s")
    ax: jnp.ndarray = state("previous step's longitudinal acceleration", "m/s^2")
    ax_prev: jnp.ndarray = state("the step before's ax", "m/s^2")


@pytree_dataclass
class StraightInputs:
    t_pm: jnp.ndarray = state("P/M shaft torque per wheel (2,): front, rear", "N m")
    brake: jnp.ndarray = state("brake torque command per wheel (2,): front, rear", "N m")
    damping: jnp.ndarray = dataclasses.field(default=None, metadata=dict(
        kind="state", unit="N m s/rad", doc="optional -d(wheel torque)/d(omega) of the driveline per wheel (2,), "
        "taken implicitly; the applied torque is t_gear - damping*d_omega (stiff drivelines, e.g. a converter)"))


# ---------------------------------------------------------------------------------------------------- parameters

def resolve(p: VehicleParams) -> VehicleParams:
    """``p`` with derived defaults filled in: chassis Izz, tyre nominal load m*g/4 (SPEC §3.6)."""
    c = ch.resolve(p.chassis)
    t = p.tire
    if t.fz_nominal is None:
        t = ty.with_nominal_load(t, ty.static_wheel_load(c.mass, c.g))
    return p.replace(chassis=c, tire=t)


def at_maneuver_mass(p: VehicleParams) -> VehicleParams:
    """``p`` (resolved) at its handling test mass: ``chassis.mass`` replaced by ``chassis.maneuver_mass`` (the yaw
    inertia's default already follows the maneuver mass). :func:`hydrojax.simulate.simulate` applies it to maneuvers."""
    return p.replace(chassis=p.chassis.replace(mass=p.chassis.maneuver_mass))


def vehicle_params(**chassis_overrides) -> VehicleParams:
    """The SPEC §6 truck with derived defaults resolved; keyword arguments override chassis fields."""
    return resolve(VehicleParams(chassis=ch.ChassisParams(**chassis_overrides)))


def check(p: VehicleParams) -> list[str]:
    """Cross-parameter rules of the vehicle (messages; empty when valid)."""
    return ch.check(p.chassis) + wh.check(p.wheel)


def prepare(p: VehicleParams) -> VehiclePrepared:
    """Per-design constants, computed once (derived defaults resolved first)."""
    p = resolve(p)
    return VehiclePrepared(params=p, chassis=ch.prepare(p.chassis), inertia=wh.wheel_inertia(p.wheel))


def _prepared(p) -> VehiclePrepared:
    return p if isinstance(p, VehiclePrepared) else prepare(p)


def wheel_angles(p, state: VehicleState, steer, dt):
    """The four road-wheel angles (rad) :func:`vehicle_step` uses this step: the steering's plus the compliance and
    roll steer at the (extrapolated) lateral acceleration of the normal loads."""
    pv = _prepared(p)
    return ch.wheel_angles(pv.chassis, steer, _load_acc(pv.params, state.ay, state.ay_prev, dt))


def road_wheel_angle(p: VehicleParams | VehiclePrepared, handwheel):
    """Mean front road-wheel angle (rad) from the handwheel angle (rad) through the steering ratio."""
    params = p.params if isinstance(p, VehiclePrepared) else p
    return handwheel / params.chassis.steering_ratio


# ---------------------------------------------------------------------------------------------------- states

def initial_state(p, vx=0.0, dtype=None) -> VehicleState:
    """Straight running at ``vx`` (m/s) with free-rolling wheels (omega = vx/R), zero accelerations."""
    pv = _prepared(p)
    z = jnp.zeros((), dtype=dtype if dtype is not None else jnp.result_type(float))
    v = z + vx
    return VehicleState(vx=v, vy=z, r=z, psi=z, x=z, y=z, omega=jnp.zeros((4,), z.dtype) + v / pv.params.tire.radius,
                        ax=z, ay=z, ax_prev=z, ay_prev=z)


def initial_state_straight(p, vx=0.0, dtype=None) -> StraightState:
    return to_straight(initial_state(p, vx, dtype))


def to_straight(s: VehicleState) -> StraightState:
    """The straight-line state of a symmetric full state (takes the left wheels)."""
    return StraightState(vx=s.vx, x=s.x, omega=s.omega[::2], ax=s.ax, ax_prev=s.ax_prev)


def from_straight(s: StraightState) -> VehicleState:
    """The full state of a straight-line state (heading 0, Y 0)."""
    z = jnp.zeros_like(s.vx)
    return VehicleState(vx=s.vx, vy=z, r=z, psi=z, x=s.x, y=z, omega=jnp.repeat(s.omega, 2), ax=s.ax, ay=z,
                        ax_prev=s.ax_prev, ay_prev=z)


def kinetic_energy(p, s: VehicleState):
    """Translational + yaw + wheel-spin kinetic energy (J)."""
    pv = _prepared(p)
    m = pv.params.chassis.mass
    return (0.5 * m * (s.vx * s.vx + s.vy * s.vy) + 0.5 * pv.chassis.izz * s.r * s.r
            + 0.5 * jnp.sum(pv.inertia * s.omega * s.omega))


def kinetic_energy_straight(p, s: StraightState):
    pv = _prepared(p)
    return 0.5 * pv.params.chassis.mass * s.vx * s.vx + jnp.sum(pv.inertia * s.omega * s.omega)


def pm_speed(p, omega):
    """P/M shaft speeds (rad/s) from wheel speeds: G * omega."""
    params = p.params if isinstance(p, VehiclePrepared) else p
    return params.wheel.gear_ratio * omega


def net_power(out: VehicleOutputs):
    """d(kinetic energy)/dt implied by the outputs: p_pm minus every loss and the grade power (W)."""
    return (out.p_pm - out.p_gear_loss - out.p_brake - out.p_rolling - out.p_slip - out.p_aero - out.p_grade)


# ---------------------------------------------------------------------------------------------------- the step

def _load_acc(p: VehicleParams, a, a_prev, dt):
    """Acceleration for the normal loads: the last one extrapolated by e*(a - a_prev), the increment limited to
    ``load_jerk_max * dt`` so a genuine jump (a wheel locking, the truck coming to rest) is not projected onward."""
    lim = p.load_jerk_max * dt
    return a + p.load_extrapolation * jnp.clip(a - a_prev, -lim, lim)


def _lateral(dt, m, izz, cd, vx, r, alpha, vy_w, v_ref, fy_t, cos_d, sin_d, fy_sum, mz):
    """Linearly implicit (theta-method) estimate of (dVy, dr) over the step (module docstring, step 3).

    Jacobian: each tyre's dFy/dvy_wheel from its secant cornering stiffness Fy/alpha (>= the tangent, so the
    implicit step is never under-damped), mapped to the body by the wheel positions, plus the Coriolis -Vx in
    dVy/dt. theta = 1/2 (second order) while dt times the trace of the Jacobian stays below 2; above it (low speed)
    theta = 1 - 1/z drives the stiff mode to its equilibrium in one step instead of ringing.
    Returns (dVy, dr, theta, theta*dFy/dvy_wheel, the lever of dr on each wheel's vy).
    """
    c_sec = safe_mask(alpha != 0.0, lambda a: fy_t / a, alpha, 0.0)     # dFy/dalpha estimate (<= 0)
    dd = jnp.minimum(c_sec, 0.0) * v_ref / (v_ref * v_ref + vy_w * vy_w)  # dFy/dvy_wheel: alpha = atan(vy/v_ref)
    q = cos_d * cd.x + sin_d * cd.y                                      # d vy_wheel / dr
    j11 = jnp.sum(cos_d * cos_d * dd) / m
    j12 = jnp.sum(cos_d * q * dd) / m - vx
    j21 = jnp.sum(q * cos_d * dd) / izz
    j22 = jnp.sum(q * q * dd) / izz
    z = -dt * (j11 + j22)
    theta = jnp.maximum(THETA, 1.0 - 1.0 / jnp.maximum(z, 1.0))
    td = theta * dt
    a11, a12, a21, a22 = 1.0 - td * j11, -td * j12, -td * j21, 1.0 - td * j22
    b1 = dt * (fy_sum / m - vx * r)
    b2 = dt * mz / izz
    inv_det = 1.0 / (a11 * a22 - a12 * a21)
    return (a22 * b1 - a12 * b2) * inv_det, (a11 * b2 - a21 * b1) * inv_det, theta, theta * dd, q


def _longitudinal(pv: VehiclePrepared, dt, omega, vx_w, v_ref, cos_d, fx_t, dfx_dkappa, kappa, t_gear, cap, drot,
                  f_other, mult, damping=0.0):
    """Linearly implicit wheel + body-x solve with the implicit stick (module docstring, step 4).

    Unknown: the body speed change u = dVx. Given u every wheel resolves on its own: its torque-to-stop
    ``t_need(u) = f0 + I_eff omega/dt + beta u`` (beta = -R dFx/dVx >= 0) is applied if within +-T_cap (wheel held,
    omega+ = 0), else +-T_cap against it. The body residual
    ``F(u) = m (u - drot) - dt (f_other + sum cos(delta) Fx*(u))`` is then continuous, piecewise linear and
    strictly increasing (slope >= m), with kinks where some wheel sticks or slips (2 per wheel). So its root is
    found exactly: evaluate F at the kinks, bracket the sign change, and solve the linear piece (a Newton
    iteration on this S-shaped residual can cycle, and a truck coming to rest then chatters).

    Per-wheel arrays (n,); ``mult`` = number of wheels each entry stands for (1 for the full step, 2 for the
    straight one). Returns (dVx, d_omega, Fx*, T_res).
    """
    p = pv.params
    m, big_r, jw = p.chassis.mass, p.tire.radius, pv.inertia
    # slope used for the linearisation: the tangent (exact for a sliding, flat-topped tyre), raised towards the secant
    # Fx/kappa at low speed, where a sliding tyre's force must vanish as the slip crosses zero within one step
    secant = safe_mask(kappa != 0.0, lambda k: fx_t / k, kappa, dfx_dkappa)
    w = p.secant_speed ** 2 / (vx_w * vx_w + p.secant_speed ** 2)
    k = jnp.maximum(jnp.maximum(dfx_dkappa, 0.0), w * secant)
    a = k * big_r / v_ref                                   # dFx/domega >= 0
    b = k * jnp.minimum(-(1.0 + kappa * vx_w / v_ref) / v_ref, 0.0) * cos_d   # dFx/dVx <= 0
    beta = -big_r * b                                       # d t_need / du >= 0
    j_eff = jw + dt * big_r * a + dt * damping             # damping: the driveline's -dT_gear/domega, implicit
    f0 = t_gear - big_r * fx_t                              # wheel torque before the resistive torque
    t0 = f0 + j_eff * omega / dt                            # torque that stops the wheel this step at u = 0
    free_gain = jw / j_eff                                  # dFx*/dVx of a free wheel is b * I_w / I_eff

    # bracket the root among the kinks u = (+-cap - t0)/beta (no gradient flows through the choice of the piece).
    # F(u) = P + Q u - sum_i w_i (t_i(u) - clip(t_i(u), -cap_i, cap_i)), t_i(u) = t0_i + beta_i u
    sg = lax.stop_gradient
    bt, c0, cp = sg(beta), sg(t0), sg(cap)
    ca = sg(mult * cos_d * a)
    q_lin = m - dt * jnp.sum(sg(mult * cos_d * b))
    p_lin = -m * sg(drot) - dt * sg(f_other) - dt * jnp.sum(sg(mult * cos_d * fx_t) - ca * sg(omega))
    w_k = dt * dt * ca / sg(j_eff)
    pos = bt > 0.0
    inv_bt = 1.0 / jnp.where(pos, bt, 1.0)
    u0 = -p_lin / q_lin                                     # placeholder kink for wheels whose stick ignores u
    kinks = jnp.concatenate([jnp.where(pos, (-cp - c0) * inv_bt, u0), jnp.where(pos, (cp - c0) * inv_bt, u0)])
    tk = c0 + bt * kinks[:, None]
    resid = p_lin + q_lin * kinks - jnp.sum(w_k * (tk - jnp.clip(tk, -cp, cp)), axis=1)
    neg = resid < 0.0
    big = jnp.finfo(kinks.dtype).max
    lo = jnp.max(jnp.where(neg, kinks, -big))
    hi = jnp.min(jnp.where(neg, big, kinks))
    u_piece = jnp.where(jnp.any(neg), jnp.where(jnp.all(neg), lo + 1.0, 0.5 * (lo + hi)), hi - 1.0)

    # the linear piece: wheels held or slipping as at u_piece; solve F(u) = 0 on it
    t_piece = c0 + bt * u_piece
    stuck = jnp.abs(t_piece) <= cp
    t_free = cap * jnp.sign(t_piece)
    g = jnp.where(stuck, -a * omega, a * dt * (f0 - t_free) / j_eff)     # constant part of a*d_omega
    h = jnp.where(stuck, b, b * free_gain)                               # d(a*d_omega + b*u)/du
    num = m * drot + dt * (f_other + mult * jnp.sum(cos_d * (fx_t + g)))
    den = m - dt * mult * jnp.sum(cos_d * h)
    u = num / den
    t_res = jnp.where(stuck, t0 + beta * u, t_free)
    d_omega = jnp.where(stuck, -omega, dt * (f0 - t_free + beta * u) / j_eff)
    fx = fx_t + a * d_omega + b * u
    return u, d_omega, fx, t_res


def vehicle_step(params, state: VehicleState, inputs: VehicleInputs, dt):
    """One fixed step of the 7-DOF vehicle (module docstring). ``params``: VehicleParams or VehiclePrepared."""
    pv = _prepared(params)
    p, cd = pv.params, pv.chassis
    tp, wp = p.tire, p.wheel
    m, izz, big_r = p.chassis.mass, cd.izz, tp.radius
    vx, vy, r, omega = state.vx, state.vy, state.r, state.omega

    # 1. loads, wheel angles (steering + compliance and roll steer), slip, tyre forces at the start of the step
    ax_l, ay_l = _load_acc(p, state.ax, state.ax_prev, dt), _load_acc(p, state.ay, state.ay_prev, dt)
    ang = ch.wheel_angles(cd, inputs.steer, ay_l)
    cos_d, sin_d = jnp.cos(ang), jnp.sin(ang)
    fz = ch.normal_loads(cd, ax_l, ay_l)
    vx_b, vy_b = ch.wheel_velocities(cd, vx, vy, r)
    vx_w, vy_w = ch.to_wheel_frame(vx_b, vy_b, cos_d, sin_d)
    kappa, alpha = ty.slip(vx_w, vy_w, omega, big_r, tp.v_eps)
    tf = ty.combined_forces(tp, kappa, alpha, fz)

    # 2. lateral / yaw: linearly implicit theta-method (secant cornering stiffness + the -Vx r coupling)
    fx_b0, fy_b0 = ch.to_body_frame(tf.fx, tf.fy, cos_d, sin_d)
    v_ref = smooth_abs(vx_w, tp.v_eps)
    d_vy, d_r, theta, dfy_dvy, q = _lateral(dt, m, izz, cd, vx, r, alpha, vy_w, v_ref, tf.fy, cos_d, sin_d,
                                     jnp.sum(fy_b0), ch.yaw_moment(cd, fx_b0, fy_b0))
    fy = tf.fy + dfy_dvy * (cos_d * d_vy + q * d_r)          # theta already in dfy_dvy

    # 3. Coriolis terms as an exact-norm (Cayley) rotation of (Vx, Vy) at the theta-point yaw rate
    h = 0.5 * dt * (r + theta * d_r)
    inv = 1.0 / (1.0 + h * h)
    cr, sr = (1.0 - h * h) * inv, 2.0 * h * inv
    vx1, vy1 = cr * vx + sr * vy, cr * vy - sr * vx

    # 4. wheels + body x, linearly implicit, with the brake / rolling-resistance stick
    t_gear = wh.gear_torque(wp, inputs.t_pm, omega)
    cap_b = wh.brake_capacity(wp, inputs.brake)
    cap_rr = wh.rolling_moment(p.chassis.rolling_resistance, fz, big_r)
    f_aero = ch.aero_drag(cd, vx)
    f_grade = ch.grade_force(cd)
    f_other = -jnp.sum(sin_d * fy) - f_aero - f_grade
    du, d_omega, fx, t_res = _longitudinal(pv, dt, omega, vx_w, v_ref, cos_d, tf.fx, tf.dfx_dkappa, kappa, t_gear,
                                           cap_b + cap_rr, vx1 - vx, f_other, 1.0)

    # 5. body update with the applied forces (Fx*, Fy*)
    fx_b, fy_b = ch.to_body_frame(fx, fy, cos_d, sin_d)
    sum_fx = jnp.sum(fx_b) - f_aero - f_grade
    sum_fy = jnp.sum(fy_b)
    mz = ch.yaw_moment(cd, fx_b, fy_b)
    mz_fx = ch.yaw_moment(cd, cos_d * fx, sin_d * fx)        # the longitudinal forces' share (drive, brakes, P/Ms)
    vx_n = vx + du
    vy_n = vy1 + dt * sum_fy / m
    r_n = r + dt * mz / izz
    omega_n = omega + d_omega
    vxm, vym, rm = 0.5 * (vx1 + vx_n), 0.5 * (vy1 + vy_n), 0.5 * (r + r_n)
    psi_n = state.psi + dt * rm
    c_psi, s_psi = jnp.cos(psi_n), jnp.sin(psi_n)
    x_n = state.x + dt * (vxm * c_psi - vym * s_psi)
    y_n = state.y + dt * (vxm * s_psi + vym * c_psi)
    ax, ay = sum_fx / m, sum_fy / m

    # 6. powers at mid-step velocities (exact discrete energy balance)
    om = omega + 0.5 * d_omega
    vxm_b, vym_b = ch.wheel_velocities(cd, vxm, vym, rm)
    vxm_w, vym_w = ch.to_wheel_frame(vxm_b, vym_b, cos_d, sin_d)
    t_brake, t_rr = wh.split_resistive(t_res, cap_b, cap_rr)
    g_tpm = wp.gear_ratio * inputs.t_pm
    out = VehicleOutputs(
        fx=fx, fy=fy, fz=fz, kappa=kappa, alpha=alpha, lifted=tf.lifted, t_gear=t_gear, t_brake=t_brake,
        t_rr=t_rr, omega_mid=om,
        p_pm=jnp.sum(g_tpm * om), p_gear_loss=jnp.sum((g_tpm - t_gear) * om), p_brake=jnp.sum(t_brake * om),
        p_rolling=jnp.sum(t_rr * om), p_slip=jnp.sum(ty.slip_power(fx, fy, vxm_w, vym_w, om, big_r)),
        p_aero=f_aero * vxm, p_grade=f_grade * vxm, ax=ax, ay=ay, roll=ch.roll_angle(cd, ay), mz=mz, mz_fx=mz_fx)
    new = VehicleState(vx=vx_n, vy=vy_n, r=r_n, psi=psi_n, x=x_n, y=y_n, omega=omega_n, ax=ax, ay=ay,
                       ax_prev=state.ax, ay_prev=state.ay)
    return new, out


def vehicle_step_straight(params, state: StraightState, inputs: StraightInputs, dt):
    """The exact reduction of :func:`vehicle_step` to a straight road and a symmetric truck (2 wheel speeds).

    Same arithmetic as the full step with Vy = r = psi = 0, steer 0 and left = right; outputs per axle wheel,
    power terms for the whole truck.
    """
    pv = _prepared(params)
    p, cd = pv.params, pv.chassis
    tp, wp = p.tire, p.wheel
    big_r = tp.radius
    vx, omega = state.vx, state.omega

    fz = cd.fz0 + cd.kx * _load_acc(p, state.ax, state.ax_prev, dt)     # = normal_loads at a_y = 0
    vx_w = vx + jnp.zeros_like(omega)
    zero = jnp.zeros_like(vx_w)
    kappa, alpha = ty.slip(vx_w, zero, omega, big_r, tp.v_eps)
    tf = ty.combined_forces(tp, kappa, alpha, fz)

    t_gear = wh.gear_torque(wp, inputs.t_pm, omega)
    cap_b = wh.brake_capacity(wp, inputs.brake)
    cap_rr = wh.rolling_moment(p.chassis.rolling_resistance, fz, big_r)
    f_aero = ch.aero_drag(cd, vx)
    f_grade = ch.grade_force(cd)
    one = jnp.ones_like(vx_w)
    v_ref = smooth_abs(vx_w, tp.v_eps)
    damp = 0.0 if inputs.damping is None else inputs.damping
    du, d_omega, fx, t_res = _longitudinal(pv, dt, omega, vx_w, v_ref, one, tf.fx, tf.dfx_dkappa, kappa, t_gear,
                                           cap_b + cap_rr, 0.0, -f_aero - f_grade, 2.0, damp)
    t_gear = t_gear - damp * d_omega
    sum_fx = 2.0 * jnp.sum(fx) - f_aero - f_grade
    vx_n = vx + du
    vxm = 0.5 * (vx + vx_n)
    om = omega + 0.5 * d_omega
    t_brake, t_rr = wh.split_resistive(t_res, cap_b, cap_rr)
    g_tpm = wp.gear_ratio * inputs.t_pm - damp * d_omega
    ax = sum_fx / p.chassis.mass
    z = jnp.zeros_like(vx)
    out = VehicleOutputs(
        fx=fx, fy=tf.fy, fz=fz, kappa=kappa, alpha=alpha, lifted=tf.lifted, t_gear=t_gear, t_brake=t_brake,
        t_rr=t_rr, omega_mid=om,
        p_pm=2.0 * jnp.sum(g_tpm * om), p_gear_loss=2.0 * jnp.sum((g_tpm - t_gear) * om),
        p_brake=2.0 * jnp.sum(t_brake * om), p_rolling=2.0 * jnp.sum(t_rr * om),
        p_slip=2.0 * jnp.sum(ty.slip_power(fx, tf.fy, vxm + zero, zero, om, big_r)),
        p_aero=f_aero * vxm, p_grade=f_grade * vxm, ax=ax, ay=z, roll=z, mz=z, mz_fx=z)
    new = StraightState(vx=vx_n, x=state.x + dt * vxm, omega=omega + d_omega, ax=ax, ax_prev=state.ax)
    return new, out


# ------------------------------------------------------------------------------------ the quasi-static step

@pytree_dataclass
class SteadyOutputs:
    """What :func:`vehicle_step_steady` returns beside the state."""
    out: VehicleOutputs = state("the vehicle outputs, powers at the step's speeds")
    p_prediction: jnp.ndarray = state("shaft power booked at the predicted mid-step speed minus that at the achieved "
                                      "one (the quasi-static model's timing term, audit 'mismatch')", "W")


def steady_wheel_speed(params, v_mid, fx, ax):
    """``(omega, kappa, fz, fx)`` per axle wheel (2,): the spin speed of a wheel rolling at ``v_mid`` (m/s) with the
    steady slip of its tyre force ``fx`` (N, clipped to the tyre's peak) at the normal loads of the acceleration
    ``ax``."""
    pv = _prepared(params)
    fz = pv.chassis.fz0 + pv.chassis.kx * ax
    kappa, fx = ty.steady_slip(pv.params.tire, fx, fz)
    return v_mid * (1.0 + kappa) / pv.params.tire.radius, kappa, fz, fx


def vehicle_step_steady(params, state: StraightState, inputs: StraightInputs, omega_mid, v_mid_pred, dt):
    """The straight-line vehicle over one long step without wheel dynamics (the quasi-static model).

    The wheels roll at ``omega_mid`` (per axle wheel: the predicted mid-step speed with the steady tyre slip,
    :func:`steady_wheel_speed`), so their spin energy is ``(m_eff - m) v^2/2``. The body speed follows
    ``m_eff dV = dt (sum T_gear/R - F_aero - F_grade - F_res)``: aero drag at the predicted mid-step speed, the
    brakes and rolling resistance one Coulomb-like resistive force (as in :func:`vehicle_step_straight`) that holds
    the truck at rest and never reverses it. Powers: shaft, gear, brake and rolling at ``omega_mid``; aero and grade at
    the achieved mid-step speed; the tyre slip ``T_net (omega_mid R - v_pred)/R``; the difference between the
    predicted and achieved mid-step speed ``T_net (v_pred - v_mid)/R`` is reported apart (``p_prediction``), so
    ``d(KE)/dt = p_pm - losses - p_prediction`` holds to roundoff.
    """
    pv = _prepared(params)
    p, cd = pv.params, pv.chassis
    big_r, wp = p.tire.radius, p.wheel
    m_eff = p.chassis.mass + 2.0 * jnp.sum(pv.inertia) / (big_r * big_r)
    vx = state.vx
    t_gear = wh.gear_torque(wp, inputs.t_pm, omega_mid)
    fz = cd.fz0 + cd.kx * state.ax
    cap_b = wh.brake_capacity(wp, inputs.brake)
    cap_rr = wh.rolling_moment(p.chassis.rolling_resistance, fz, big_r)
    f_aero = ch.aero_drag(cd, v_mid_pred)
    f_grade = ch.grade_force(cd)
    v_free = vx + dt * (2.0 * jnp.sum(t_gear) / big_r - f_aero - f_grade) / m_eff
    dv_cap = dt * 2.0 * jnp.sum(cap_b + cap_rr) / (big_r * m_eff)
    dv_res = jnp.clip(v_free, -dv_cap, dv_cap)                   # the resistive force stops the truck, no further
    vx_n = v_free - dv_res
    share = (cap_b + cap_rr) / jnp.maximum(jnp.sum(cap_b + cap_rr), _CAPACITY_FLOOR)
    t_res = 0.5 * dv_res * m_eff * big_r / dt * share            # per wheel (two per axle), along the motion
    t_brake, t_rr = wh.split_resistive(t_res, cap_b, cap_rr)
    vxm = 0.5 * (vx + vx_n)
    t_net = t_gear - t_res
    g_tpm = wp.gear_ratio * inputs.t_pm
    ax = (vx_n - vx) / dt
    kappa = omega_mid * big_r / jnp.maximum(jnp.abs(v_mid_pred), _SPEED_FLOOR) - 1.0
    z = jnp.zeros_like(vx)
    out = VehicleOutputs(
        fx=t_net / big_r, fy=jnp.zeros_like(t_net), fz=fz, kappa=kappa, alpha=jnp.zeros_like(t_net),
        lifted=jnp.where(fz <= 0.0, 1.0, 0.0).astype(vx.dtype), t_gear=t_gear, t_brake=t_brake, t_rr=t_rr,
        omega_mid=omega_mid, p_pm=2.0 * jnp.sum(g_tpm * omega_mid),
        p_gear_loss=2.0 * jnp.sum((g_tpm - t_gear) * omega_mid), p_brake=2.0 * jnp.sum(t_brake * omega_mid),
        p_rolling=2.0 * jnp.sum(t_rr * omega_mid), p_slip=2.0 * jnp.sum(t_net * (omega_mid - v_mid_pred / big_r)),
        p_aero=f_aero * vxm, p_grade=f_grade * vxm, ax=ax, ay=z, roll=z, mz=z, mz_fx=z)
    p_prediction = 2.0 * jnp.sum(t_net) * (v_mid_pred - vxm) / big_r
    new = StraightState(vx=vx_n, x=state.x + dt * vxm, omega=jnp.zeros_like(state.omega) + vx_n / big_r, ax=ax,
                        ax_prev=state.ax)
    return new, SteadyOutputs(out=out, p_prediction=p_prediction)
