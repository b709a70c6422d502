"""Chassis: the 7-DOF body of SPEC §3.7 (paper appendix, corrected): parameters, normal loads, kinematics, forces.

Axes ISO 8855: x forward, y left, z up; yaw rate r > 0 counter-clockwise seen from above. Wheels are ordered
``(LF, RF, LR, RR)`` (paper eq. 8); wheel i sits at ``(x_i, y_i) = (+l_f | -l_r, +T/2 | -T/2)`` from the CG, left
wheels at y = +T/2.

Equations of motion (SPEC §3.7; the paper's eq. A1/A2 duplicate and the A3 rear sign are corrected, SPEC §10):

    m (dVx/dt - Vy r) = sum Fx_body - F_aero - F_grade
    m (dVy/dt + Vx r) = sum Fy_body
    Izz dr/dt        = sum (x_i Fy_body,i - y_i Fx_body,i)

with each wheel's forces rotated by its road-wheel angle delta_i (``Fx_body = Fx cos(delta) - Fy sin(delta)``,
``Fy_body = Fx sin(delta) + Fy cos(delta)``): the steering's at the front, plus each axle's compliance and roll steer
(:func:`wheel_angles`; zero on the paper chassis, so the rear wheels run straight there). Wheel-centre velocities
come from rigid-body kinematics, ``v_i = V + r x p_i`` (so ``vx_i = Vx - y_i r``: the left wheels' x speed is
``Vx - (T/2) r``, SPEC §10 on eq. 10), then rotated into the wheel frame.

Normal loads (SPEC §3.7): static split, longitudinal transfer ``m (a_x + g sin(grade)) h_cg / L`` (the grade's weight
component acts at the CG like an inertial force), lateral transfer by the roll-axis form (default) or the paper's eq.
A4 (option ``load_transfer="paper_a4"``; per-axle roll arms, it shifts the handling balance). Both are linear in
(a_x, a_y), so :func:`prepare` precomputes per-axle coefficients once per design and :func:`normal_loads` costs
~20 flops. When an inner wheel would carry a negative load it lifts (load exactly 0) and its axle's surplus roll
moment moves to the other axle, so the four loads always sum to m g cos(grade) (an addition to SPEC §3.7's linear
form, which would leave a negative load on the lifted wheel). The accelerations come from the vehicle step (the
algebraic loop of SPEC §2); a_y is the lateral specific force ``sum Fy_body / m``, a_x the kinematic
``dVx/dt - Vy r``.

Aerodynamic drag ``0.5 rho CdA Vx |Vx|`` (smooth through Vx = 0: C1, odd). Air density 1.2 kg/m^3 is the ISO/SAE
standard near-sea-level value (~20 C, 101 kPa). Aero lift and pitch are neglected; aero drag is taken to act at
ground level for the load transfer (its effect at 100 km/h is < 1 % of a static wheel load).
"""
from __future__ import annotations

import jax.numpy as jnp

from ..params import param, pytree_dataclass, static, state

__all__ = ["ChassisParams", "ChassisPrepared", "PRESETS", "preset", "resolve", "check", "yaw_inertia_default",
           "prepare", "axle_loads", "normal_loads", "roll_angle", "aero_drag", "grade_force", "steer_angles",
           "wheel_angles", "steer_understeer", "lift_lateral_acceleration", "wheel_velocities",
           "to_wheel_frame", "to_body_frame", "yaw_moment", "LOAD_TRANSFER_MODES"]
_TRANSFER_FLOOR = 1e-9   # kg: load transfer per unit a_y of an axle with none (no lift: a huge, finite a_y)

LOAD_TRANSFER_MODES = ("roll_axis", "paper_a4")
_YAW_INDEX = 0.88     # Izz = 0.88 m l_f l_r: dynamic index of the NHTSA-measured 1998 F-150 (SPEC §6)


@pytree_dataclass
class ChassisParams:
    """Body parameters (SPEC §6 defaults). Front/rear splits are fractions of the total carried by the front."""
    mass: float = param(3629.0, "kg", 1500.0, 8000.0, "vehicle mass (8000 lb GVW; paper §4.1)")
    maneuver_mass: float = param(None, "kg", 1500.0, 8000.0,
                                 "test mass of the handling maneuvers (chassis.mass is the drive cycles'); default "
                                 "chassis.mass", derived_from="chassis.mass")
    gvwr: float = param(3629.0, "kg", 1000.0, 10000.0, "gross vehicle weight rating (FMVSS 126 displacement criterion: "
                                                     "1.83 m up to 3500 kg, 1.52 m above)")
    weight_front: float = param(0.55, "-", 0.3, 0.7, "static weight fraction on the front axle (paper §4.3)")
    wheelbase: float = param(3.67, "m", 2.5, 4.5, "wheelbase L (2009 F-150)")
    track_front: float = param(1.70, "m", 1.3, 2.1, "front track T_f (approximate)")
    track_rear: float = param(1.70, "m", 1.3, 2.1, "rear track T_r (approximate)")
    h_cg: float = param(0.75, "m", 0.4, 1.2, "CG height (estimate, body-on-frame pickup)")
    h_rc_front: float = param(0.10, "m", -0.1, 0.8, "front roll-centre height (estimate)")
    h_rc_rear: float = param(0.50, "m", -0.1, 0.8, "rear roll-centre height (estimate)")
    roll_stiffness: float = param(165.0e3, "N m/rad", 30.0e3, 600.0e3,
                                  "total roll stiffness K_phi (estimate; roll gradient ~6 deg/g)")
    roll_stiffness_front: float = param(0.30, "-", 0.05, 0.95, "front share of the roll stiffness (paper §4.3)")
    izz: float = param(None, "kg m^2", 2000.0, 30000.0, "yaw inertia; default 0.88*m*l_f*l_r at the maneuver mass "
                       "(it only acts in maneuvers)",
                       derived_from="chassis.maneuver_mass, chassis.weight_front, chassis.wheelbase")
    cda: float = param(1.5, "m^2", 0.5, 3.0, "drag area Cd*A (estimate)")
    rho_air: float = param(1.2, "kg/m^3", 0.9, 1.3, "air density (standard near-sea-level value)")
    rolling_resistance: float = param(0.010, "-", 0.004, 0.03,
                                      "rolling resistance coefficient f_rr (moment f_rr*Fz*R_w per wheel; estimate)")
    grade: float = param(0.0, "rad", -0.3, 0.3, "road grade angle, > 0 uphill")
    steering_ratio: float = param(20.0, "-", 10.0, 30.0, "handwheel to road-wheel angle ratio (estimate)")
    ackermann: float = param(0.0, "-", 0.0, 1.0,
                             "Ackermann fraction: 0 parallel steer, 1 full (second-order) Ackermann geometry")
    compliance_steer_front: float = param(0.0, "rad/N", -2e-5, 2e-5,
                                          "lateral-force compliance steer of the front wheels per newton of front "
                                          "axle lateral force, > 0 steering out of the turn (understeer)")
    compliance_steer_rear: float = param(0.0, "rad/N", -2e-5, 2e-5,
                                         "lateral-force compliance steer of the rear wheels per newton of rear axle "
                                         "lateral force, > 0 steering into the turn (understeer)")
    roll_steer_front: float = param(0.0, "rad/rad", -0.5, 0.5,
                                    "roll steer of the front wheels per radian of body roll, > 0 steering out of "
                                    "the turn (understeer)")
    roll_steer_rear: float = param(0.0, "rad/rad", -0.5, 0.5,
                                   "roll steer of the rear axle per radian of body roll, > 0 steering into the "
                                   "turn (understeer)")
    g: float = param(9.80665, "m/s^2", 9.78, 9.84, "gravitational acceleration")
    load_transfer: str = static("roll_axis", "lateral load transfer: 'roll_axis' (SPEC §3.7) or 'paper_a4'")


@pytree_dataclass
class ChassisPrepared:
    """Per-design constants of the body (computed once by :func:`prepare`, shape (4,) per wheel, LF RF LR RR)."""
    x: jnp.ndarray = state("wheel x position from the CG", "m")
    y: jnp.ndarray = state("wheel y position from the CG (left > 0)", "m")
    fz0: jnp.ndarray = state("normal load per wheel of each axle (front, rear) at a_x = a_y = 0 (grade incl.)", "N")
    kx: jnp.ndarray = state("d Fz / d a_x per wheel of each axle (front, rear)", "kg")
    ky: jnp.ndarray = state("lateral transfer d Fz_right / d a_y of each axle (front, rear), before lift", "kg")
    track: jnp.ndarray = state("tracks (front, rear)", "m")
    roll_gain: jnp.ndarray = state("d phi / d a_y (roll-axis form)", "rad s^2/m")
    l_f: jnp.ndarray = state("CG to front axle", "m")
    l_r: jnp.ndarray = state("CG to rear axle", "m")
    izz: jnp.ndarray = state("yaw inertia (resolved)", "kg m^2")
    ack: jnp.ndarray = state("Ackermann coefficient ackermann*T_f/(2L)", "1/rad")
    steer_ay: jnp.ndarray = state("compliance + roll steer of each axle (front, rear) per unit a_y, > 0 left",
                                  "rad s^2/m")
    k_aero: jnp.ndarray = state("0.5*rho*CdA", "kg/m")
    f_grade: jnp.ndarray = state("m g sin(grade)", "N")


# Body presets: overrides of the ChassisParams defaults (which are the paper's values, SPEC §6). Sources of every
# value: docs/model.md, "Chassis presets". Only leaves: a batch may mix presets in one compiled program.
PRESETS = {
    "paper": {},
    "pickup": {
        "h_cg": 0.72,                        # NCAP-measured 2015 F-150, 0.719 m
        "roll_stiffness_front": 0.60,        # IFS with anti-roll bar over a leaf-spring axle: 55-70 % front
        "compliance_steer_front": 2.6e-6,    # 0.15 deg/kN of front axle force, out of the turn
        "compliance_steer_rear": 1.0e-7,     # 0.0056 deg/kN: a leaf-spring axle's small lateral-force steer
        "roll_steer_front": 0.05,            # SLA bump steer, outer wheel toe-out: understeer
        "roll_steer_rear": 0.15,             # Hotchkiss axle roll understeer
    },
}


def preset(name: str, base: ChassisParams | None = None) -> ChassisParams:
    """``base`` (default: the parameter defaults, the paper's body) with the body preset ``name`` of
    :data:`PRESETS` applied; ValueError naming the presets otherwise."""
    if name not in PRESETS:
        raise ValueError(f"chassis preset {name!r}: expected one of {', '.join(PRESETS)}")
    base = ChassisParams() if base is None else base
    return base.replace(**PRESETS[name]) if PRESETS[name] else base


def yaw_inertia_default(p: ChassisParams):
    """0.88 * m * l_f * l_r (SPEC §6) at the maneuver mass (the mass when that is unset): the default of ``izz``."""
    l_f = p.wheelbase * (1.0 - p.weight_front)
    l_r = p.wheelbase * p.weight_front
    m = p.mass if p.maneuver_mass is None else p.maneuver_mass
    return _YAW_INDEX * m * l_f * l_r


def resolve(p: ChassisParams) -> ChassisParams:
    """``p`` with its derived defaults filled in (``maneuver_mass``, then ``izz``, unless set)."""
    if p.maneuver_mass is None:
        p = p.replace(maneuver_mass=p.mass)
    if p.izz is None:
        p = p.replace(izz=yaw_inertia_default(p))
    return p


def _roll_arm(p: ChassisParams):
    """(h_ra, h_cg - h_ra): roll-axis height under the CG and the roll arm (SPEC §3.7)."""
    l_f = p.wheelbase * (1.0 - p.weight_front)
    h_ra = p.h_rc_front + (p.h_rc_rear - p.h_rc_front) * l_f / p.wheelbase
    return h_ra, p.h_cg - h_ra


def check(p: ChassisParams) -> list[str]:
    """Cross-parameter rules (SPEC §3.7, §9) on concrete values: a list of messages, empty when valid."""
    msgs = []
    if p.load_transfer not in LOAD_TRANSFER_MODES:
        msgs.append(f"chassis.load_transfer = {p.load_transfer!r}: expected one of {LOAD_TRANSFER_MODES}")
    for name in ("mass", "wheelbase", "track_front", "track_rear", "roll_stiffness", "steering_ratio"):
        v = float(getattr(p, name))
        if not v > 0.0:
            msgs.append(f"chassis.{name} = {v}: must be > 0")
    for name in ("weight_front", "roll_stiffness_front"):
        v = float(getattr(p, name))
        if not 0.0 < v < 1.0:
            msgs.append(f"chassis.{name} = {v}: must lie in (0, 1)")
    if p.izz is not None and not float(p.izz) > 0.0:
        msgs.append(f"chassis.izz = {float(p.izz)}: must be > 0")
    _, arm = _roll_arm(p)
    need = float(p.mass) * float(p.g) * float(arm)
    if not float(p.roll_stiffness) > need:
        msgs.append(f"chassis.roll_stiffness = {float(p.roll_stiffness):.6g} N m/rad: must exceed "
                    f"m*g*(h_cg - h_ra) = {need:.6g} N m/rad (else the body rolls over statically)")
    if p.load_transfer == "paper_a4":
        for h, axle in ((p.h_rc_front, "front"), (p.h_rc_rear, "rear")):
            need_a = float(p.mass) * float(p.g) * (float(p.h_cg) - float(h))
            if not float(p.roll_stiffness) > need_a:
                msgs.append(f"chassis.roll_stiffness = {float(p.roll_stiffness):.6g} N m/rad: eq. A4 needs > "
                            f"m*g*(h_cg - h_rc_{axle}) = {need_a:.6g} N m/rad")
    return msgs


def _safe_roll_den(p, arm_h):
    """K_phi - m g arm, kept >= 1 % of K_phi so an invalid design (flagged by :func:`check`) stays finite."""
    den = p.roll_stiffness - p.mass * p.g * arm_h
    return jnp.maximum(den, 0.01 * p.roll_stiffness)


def prepare(p: ChassisParams) -> ChassisPrepared:
    """Per-design constants: wheel positions, load-transfer coefficients, resolved Izz (once per design)."""
    p = resolve(p)
    m, g, L = p.mass, p.g, p.wheelbase
    l_f = L * (1.0 - p.weight_front)
    l_r = L * p.weight_front
    tf, tr = p.track_front, p.track_rear
    ones = jnp.ones((4,), dtype=jnp.result_type(m, L, tf))
    x = jnp.stack([l_f, l_f, -l_r, -l_r]) * ones
    y = jnp.stack([0.5 * tf, -0.5 * tf, 0.5 * tr, -0.5 * tr]) * ones
    cos_g, sin_g = jnp.cos(p.grade), jnp.sin(p.grade)
    wf = m * g * cos_g * l_r / L          # front axle static load
    wr = m * g * cos_g * l_f / L
    kxa = 0.5 * m * p.h_cg / L            # wheel load change per unit a_x (front loses, rear gains)
    kx = jnp.stack([-kxa, kxa])
    fz0 = jnp.stack([0.5 * wf, 0.5 * wr]) + kx * (g * sin_g)
    kphi_f = p.roll_stiffness_front * p.roll_stiffness
    kphi_r = p.roll_stiffness - kphi_f
    m_f, m_r = m * l_r / L, m * l_f / L  # static axle mass shares
    _, arm = _roll_arm(p)
    roll_gain = m * arm / _safe_roll_den(p, arm)                # phi per unit a_y
    if p.load_transfer == "paper_a4":
        # paper eq. A4: per-axle roll arms (h_cg - h_rc,axle) in place of the roll-axis arm
        ky_f = (m_f * p.h_rc_front + m * (p.h_cg - p.h_rc_front) * kphi_f
                / _safe_roll_den(p, p.h_cg - p.h_rc_front)) / tf
        ky_r = (m_r * p.h_rc_rear + m * (p.h_cg - p.h_rc_rear) * kphi_r
                / _safe_roll_den(p, p.h_cg - p.h_rc_rear)) / tr
    else:
        # SPEC §3.7 roll-axis form: dFz_axle = (m_axle a_y h_rc,axle + K_phi,axle phi) / T_axle
        ky_f = (m_f * p.h_rc_front + kphi_f * roll_gain) / tf
        ky_r = (m_r * p.h_rc_rear + kphi_r * roll_gain) / tr
    two = ones[:2]
    # compliance and roll steer, quasi-static like the loads: the axle's lateral force m_axle a_y, the roll angle
    # roll_gain a_y; understeer-positive parameters, so the front steers right (< 0) and the rear left in a left turn
    steer_ay = jnp.stack([-(p.compliance_steer_front * m_f + p.roll_steer_front * roll_gain),
                          p.compliance_steer_rear * m_r + p.roll_steer_rear * roll_gain])
    return ChassisPrepared(x=x, y=y, fz0=fz0 * two, kx=kx * two, ky=jnp.stack([ky_f, ky_r]) * two,
                           track=jnp.stack([tf, tr]) * two, roll_gain=roll_gain,
                           l_f=l_f, l_r=l_r, izz=p.izz, ack=p.ackermann * tf / (2.0 * L), steer_ay=steer_ay * two,
                           k_aero=0.5 * p.rho_air * p.cda, f_grade=m * g * sin_g)


def axle_loads(d: ChassisPrepared, ax, ay):
    """(half axle load, lateral transfer) per axle, shape (2,) each (front, rear), wheel lift included.

    The transfer is the SPEC §3.7 linear one until an inner wheel would go below zero load; past that the axle
    cannot carry more roll moment, so the excess moment moves to the other axle (which keeps the total load and the
    roll-moment balance; only when both inner wheels are off the ground, the truck tipping, is moment lost).
    """
    half = d.fz0 + d.kx * ax                    # per wheel, after the longitudinal transfer
    t = d.ky * ay                               # load moved from the left to the right wheel of each axle
    cap = jnp.maximum(half, 0.0)
    excess = jnp.sign(t) * jnp.maximum(jnp.abs(t) - cap, 0.0)
    moved = excess * d.track                    # roll moment (N m) the lifted axle cannot carry
    t = t - excess + moved[::-1] / d.track
    t = jnp.clip(t, -cap, cap)
    return half, t


def normal_loads(d: ChassisPrepared, ax, ay):
    """Wheel normal loads (N, shape (4,): LF RF LR RR) from the accelerations a_x, a_y (m/s^2).

    Linear in (a_x, a_y) (static split, longitudinal and lateral transfer of SPEC §3.7) while all four wheels are on
    the ground; a lifted inner wheel gets exactly 0 and its axle's surplus roll moment goes to the other axle
    (:func:`axle_loads`). A positive a_y (turning left) unloads the left wheels.
    """
    half, t = axle_loads(d, ax, ay)
    return jnp.stack([half[0] - t[0], half[0] + t[0], half[1] - t[1], half[1] + t[1]])


def roll_angle(d: ChassisPrepared, ay):
    """Body roll angle phi (rad, > 0 rolling to the right/outside of a left turn) from a_y (roll-axis form)."""
    return d.roll_gain * ay


def aero_drag(d: ChassisPrepared, vx):
    """Aerodynamic drag 0.5 rho CdA Vx |Vx| (N, opposing Vx; smooth and odd through 0)."""
    return d.k_aero * vx * jnp.abs(vx)


def grade_force(d: ChassisPrepared):
    """Weight component along the road, m g sin(grade) (N, > 0 uphill: it opposes forward motion)."""
    return d.f_grade


def steer_angles(d: ChassisPrepared, delta):
    """Front road-wheel angles (delta_L, delta_R) from the mean road-wheel angle ``delta`` (rad).

    Parallel steer by default; ``ackermann`` > 0 adds the second-order Ackermann split (the inner wheel, the left one in
    a left turn, steers more): ``delta_L,R = delta +- ack * delta |delta|`` with ack = ackermann*T_f/(2L).
    """
    split = d.ack * delta * jnp.abs(delta)
    return delta + split, delta - split


def wheel_angles(d: ChassisPrepared, delta, ay):
    """Road-wheel angles of all four wheels (rad, LF RF LR RR, > 0 left): the steering's (:func:`steer_angles`) plus
    each axle's compliance and roll steer at the lateral acceleration ``ay``."""
    d_l, d_r = steer_angles(d, delta)
    extra = d.steer_ay * ay
    return jnp.stack([d_l + extra[0], d_r + extra[0], extra[1], extra[1]])


def steer_understeer(d: ChassisPrepared, g):
    """The understeer gradient (rad/g) the compliance and roll steer add: ``g (e_rear - e_front)`` of ``steer_ay``
    (steady state: the driver's angle must make up the front's steer out of the turn and the rear's into it)."""
    return g * (d.steer_ay[1] - d.steer_ay[0])


def lift_lateral_acceleration(d: ChassisPrepared):
    """The lateral acceleration (m/s^2) at which the first inner wheel lifts, at a_x = 0 (quasi-static, linear
    transfer): min over the axles of half axle load / transfer per unit a_y."""
    return jnp.min(d.fz0 / jnp.maximum(d.ky, _TRANSFER_FLOOR))


def wheel_velocities(d: ChassisPrepared, vx, vy, r):
    """Wheel-centre velocities in body axes by rigid-body kinematics, v_i = V + r x p_i (shape (4,) each)."""
    return vx - d.y * r, vy + d.x * r


def to_wheel_frame(vx_b, vy_b, cos_d, sin_d):
    """Rotate body-axis vectors into the wheel frames (heading at delta_i from the body x axis)."""
    return cos_d * vx_b + sin_d * vy_b, -sin_d * vx_b + cos_d * vy_b


def to_body_frame(fx, fy, cos_d, sin_d):
    """Rotate wheel-frame forces into body axes: Fx_body = Fx cos - Fy sin, Fy_body = Fx sin + Fy cos (SPEC §3.7)."""
    return cos_d * fx - sin_d * fy, sin_d * fx + cos_d * fy


def yaw_moment(d: ChassisPrepared, fx_b, fy_b):
    """sum (x_i Fy_body,i - y_i Fx_body,i) (N m), written per axle so a symmetric state gives exactly 0."""
    front = d.x[0] * (fy_b[0] + fy_b[1]) + d.y[0] * (fx_b[1] - fx_b[0])
    rear = d.x[2] * (fy_b[2] + fy_b[3]) + d.y[2] * (fx_b[3] - fx_b[2])
    return front + rear
