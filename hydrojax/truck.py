"""The one place that wires the series hydraulic hybrid truck, in the causal order of SPEC §2:

driver -> supervisory control (power management, allocation, braking blend) -> displacement and brake commands ->
wheel pump/motors, lines, engine + pump, accumulator, reservoir -> wheels -> chassis.

Hydraulic network (paper Fig. 1): one HP node (the accumulator) and one LP node (the reservoir). Every machine has
an HP and an LP line; its port pressure difference is the node difference minus both line drops in the flow's
direction, the drops taken at the previous step's flow (SPEC §2 allows it; the dt checks hold). The engine pump sits
behind a check valve, so it neither delivers nor leaks while the engine is off. Oil is conserved by construction:
one state (the HP oil volume) sets both gas volumes.

Wheels are handled as groups with a multiplicity (``Groups``): the straight-line reduction (cycles, acceleration)
runs two groups of two wheels, the full 7-DOF step four groups of one. Everything here is per design; batching is
``jax.vmap`` in :mod:`hydrojax.simulate`.

Energy audit (SPEC §8): the step returns the energy of every term over the step (J) in :class:`StepEnergy`; the
scan sums them. Fuel energy = change of stored energy (gas internal energy of both vessels by BB u(T, v), vehicle and
engine kinetic energy) + every loss; the residual is reported, not forced to zero.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from . import vehicle as veh
from .components import chassis as ch
from .components import engine as eng
from .components import tire as ty
from .components import gas_accumulator as gas
from .components import line as ln
from .components import pump_motor as pm
from .control import allocation as alloc
from .control.driver import DriverState, driver_init, driver_pedal, road_load
from .control.power_management import PMState, pm_init, pm_step
from .control import vsc as vsc_mod
from .design import Design, resolve
from .numerics import smooth_step
from .params import pytree_dataclass, state, static

__all__ = ["Groups", "STRAIGHT", "FULL", "Prepared", "TruckState", "TruckInputs", "StepEnergy", "StepLog",
           "prepare", "initial_state", "step", "stored_energy"]


@pytree_dataclass
class Groups:
    """Wheel groups: which are front wheels and how many identical wheels each group stands for."""
    is_front: tuple = static((1.0, 0.0))
    multiplicity: tuple = static((2.0, 2.0))
    straight: bool = static(True, "True: straight-line reduced vehicle step; False: full 7-DOF step")


STRAIGHT = Groups()
FULL = Groups(is_front=(1.0, 1.0, 0.0, 0.0), multiplicity=(1.0, 1.0, 1.0, 1.0), straight=False)


@pytree_dataclass
class Prepared:
    """A resolved design plus its per-design constants (computed once per simulation, inside the trace)."""
    design: Design
    vehicle: veh.PreparedVehicle
    acc: gas.GasConstants
    res: gas.GasConstants
    wheel_pm: pm.PumpMotorConst
    pump: pm.PumpMotorConst
    oil_total: jnp.ndarray = state("oil in HP accumulator + reservoir", "m^3")
    m_eff: jnp.ndarray = state("mass plus wheel inertias over R^2 (the driver's feed-forward mass)", "kg")


@pytree_dataclass
class TruckState:
    vehicle: object = state("veh.StraightState or veh.VehicleState")
    x_pm: jnp.ndarray = state("wheel P/M displacement factors per group", "-")
    x_pump: jnp.ndarray = state("engine pump displacement fraction (0..1, pumping)", "-")
    engine: eng.EngineState = state("engine speed, speed-PI and on/off latch")
    acc: gas.GasState = state("HP accumulator: oil volume (the one oil state) and gas temperature")
    res_dtemp: jnp.ndarray = state("reservoir gas temperature minus wall", "K")
    driver: DriverState = state("driver PI")
    pm: PMState = state("power-management thermostat latch")
    q_pm: jnp.ndarray = state("previous step's wheel P/M flows per group (line drops)", "m^3/s")
    q_pump: jnp.ndarray = state("previous step's engine pump flow drawn from HP (< 0 delivering)", "m^3/s")
    vsc: vsc_mod.VSCState = state("stability controller (PID) state (unused on the straight step)")


@pytree_dataclass
class TruckInputs:
    """What a scenario prescribes at one step."""
    v_ref: jnp.ndarray = state("trace speed now", "m/s")
    v_ref_ahead: jnp.ndarray = state("trace speed one preview time ahead", "m/s")
    pedal: jnp.ndarray = state("prescribed pedal in [-1, 1] (used where use_pedal = 1)", "-")
    use_pedal: jnp.ndarray = state("1: the prescribed pedal drives; 0: the driver follows the trace", "-")
    steer: jnp.ndarray = state("front road-wheel angle (full step only)", "rad")
    freeze_pedal: jnp.ndarray = dataclasses.field(default=0.0, metadata=dict(
        kind="state", unit="-", doc="1: the driver holds its last pedal (maneuvers: throttle held); default 0"))


@pytree_dataclass
class StepEnergy:
    """Energy of every audit term over one step (J), truck totals."""
    fuel: jnp.ndarray = state("fuel mass burnt", "kg")
    fuel_energy: jnp.ndarray = state("fuel energy in (LHV)", "J")
    engine_loss: jnp.ndarray = state("fuel energy not delivered at the crank (incl. start fuel, drag when off)", "J")
    accessories: jnp.ndarray = state("accessory load (crank when on, accumulator when off)", "J")
    start_loss: jnp.ndarray = state("engine start losses paid by the accumulator", "J")
    pump_loss: jnp.ndarray = state("engine pump losses", "J")
    pump_out: jnp.ndarray = state("hydraulic energy the engine pump delivers at its port", "J")
    pm_loss: jnp.ndarray = state("wheel pump/motor losses", "J")
    line_loss: jnp.ndarray = state("line pressure-drop losses", "J")
    relief_loss: jnp.ndarray = state("relief-valve losses", "J")
    gear_loss: jnp.ndarray = state("wheel gear losses", "J")
    brake: jnp.ndarray = state("friction-brake dissipation", "J")
    tyre_slip: jnp.ndarray = state("tyre slip dissipation", "J")
    rolling: jnp.ndarray = state("rolling resistance", "J")
    aero: jnp.ndarray = state("aerodynamic drag", "J")
    grade: jnp.ndarray = state("work against grade (potential energy)", "J")
    heat_wall: jnp.ndarray = state("gas-to-wall heat, both vessels", "J")
    regen: jnp.ndarray = state("energy into the accumulator from pumping wheel P/Ms (their hydraulic output)", "J")
    mismatch: jnp.ndarray = state("shaft-power timing of the explicit machine flows (mid-step vs start speed)", "J")
    driveline_loss: jnp.ndarray = state("torque converter and lock-up clutch losses (conventional baseline)", "J")
    starts: jnp.ndarray = state("engine starts this step", "-")
    engine_on_time: jnp.ndarray = state("time with the engine on", "s")
    distance: jnp.ndarray = state("distance travelled", "m")


@pytree_dataclass
class StepLog:
    """Instantaneous outputs for histories and metrics."""
    speed: jnp.ndarray = state("vehicle speed Vx", "m/s")
    soc: jnp.ndarray = state("HP accumulator SOC (design's definition)", "-")
    soc_pressure: jnp.ndarray = state("HP accumulator SOC by pressure", "-")
    p_acc: jnp.ndarray = state("HP accumulator pressure", "Pa")
    p_res: jnp.ndarray = state("reservoir pressure", "Pa")
    t_gas: jnp.ndarray = state("HP gas temperature", "K")
    engine_on: jnp.ndarray = state("engine on (0/1)", "-")
    engine_speed: jnp.ndarray = state("engine speed", "rad/s")
    engine_torque: jnp.ndarray = state("engine brake torque", "N m")
    engine_power: jnp.ndarray = state("engine brake power", "W")
    engine_power_cmd: jnp.ndarray = state("power management's engine power command", "W")
    acc_power: jnp.ndarray = state("hydraulic power into the HP accumulator (> 0 charging)", "W")
    pedal: jnp.ndarray = state("pedal in [-1, 1]", "-")
    pm_torque: jnp.ndarray = state("wheel P/M shaft torque per group", "N m")
    x_pm: jnp.ndarray = state("wheel P/M displacement factor per group", "-")
    brake_torque: jnp.ndarray = state("friction brake torque per group", "N m")
    yaw_rate: jnp.ndarray = state("yaw rate (0 on the straight step)", "rad/s")
    lateral_velocity: jnp.ndarray = state("Vy (0 on the straight step)", "m/s")
    x: jnp.ndarray = state("ground position X", "m")
    y: jnp.ndarray = state("ground position Y", "m")
    gear: jnp.ndarray = state("gear (conventional baseline; 0 for the hybrid)", "-")
    yaw_ref: jnp.ndarray = state("VSC reference yaw rate (0 on the straight step)", "rad/s")
    mz_cmd: jnp.ndarray = state("VSC corrective yaw moment command (0 when off or straight)", "N m")
    mz_wheel: jnp.ndarray = state("yaw moment of the wheel torques (gear minus friction brake) at the tyre radius, "
                                  "steer neglected: what the actuators apply", "N m")
    side_slip: jnp.ndarray = state("body side-slip angle arctan(Vy/Vx) (0 on the straight step)", "rad")
    lifted: jnp.ndarray = state("1 where a wheel of the group is lifted", "-")
    lateral_acceleration: jnp.ndarray = state("a_y = sum Fy_body/m (0 on the straight step)", "m/s^2")


def _arr(t, dtype):
    return jnp.asarray(t, dtype)


def prepare(design: Design, groups: Groups) -> Prepared:
    """Per-design constants. Derived defaults must be resolved (:func:`hydrojax.design.resolve`)."""
    d = design
    if groups.straight and tuple(groups.multiplicity) != (2.0, 2.0):
        raise ValueError("the straight-line vehicle step stands for two wheels per axle: multiplicity (2, 2)")
    pv = veh.prepare(d.vehicle)
    w = pv.params.wheel
    driven = has_pm(d, groups, jnp.result_type(pv.inertia))
    pv = pv.replace(inertia=w.wheel_inertia + w.gear_ratio ** 2 * w.pm_inertia * driven)   # free wheels: no rotor
    acc, res = gas.prepare(d.accumulator), gas.prepare(d.reservoir)
    oil_total = acc.oil_max * (1.0 + d.hydraulics.oil_margin)
    p = pv.params
    mult = jnp.asarray(groups.multiplicity, jnp.result_type(pv.inertia))
    m_eff = p.chassis.mass + jnp.sum(mult * pv.inertia) / (p.tire.radius * p.tire.radius)
    return Prepared(design=d, vehicle=pv, acc=acc, res=res, wheel_pm=pm.prepare(d.wheel_pm), pump=pm.prepare(d.pump),
                    oil_total=oil_total, m_eff=m_eff)


def has_pm(design: Design, groups: Groups, dtype):
    front = _arr(groups.is_front, dtype)
    return front * design.layout.front_driven + (1.0 - front) * design.layout.rear_driven


def initial_state(pp: Prepared, groups: Groups, soc0, v0=0.0, dtype=jnp.float32) -> TruckState:
    """At rest (or rolling straight at ``v0``), HP accumulator at ``soc0`` with the gas at wall temperature, engine
    off, every controller state zero."""
    d = pp.design
    n = len(groups.is_front)
    z = jnp.zeros((), dtype)
    if groups.straight:
        vs = veh.initial_state_straight(pp.vehicle, v0, dtype)
    else:
        vs = veh.initial_state(pp.vehicle, v0, dtype)
    acc = gas.initial_state(d.accumulator, pp.acc, soc0)
    acc = gas.GasState(oil_volume=jnp.asarray(acc.oil_volume, dtype), dtemp=z + acc.dtemp)
    return TruckState(vehicle=vs, x_pm=jnp.zeros((n,), dtype), x_pump=z, engine=eng.init_state(d.engine, dtype=dtype),
                      acc=acc, res_dtemp=z, driver=driver_init(dtype), pm=pm_init(soc0, d.power, dtype),
                      q_pm=jnp.zeros((n,), dtype), q_pump=z, vsc=vsc_mod.vsc_init(dtype))


def summary(pp: Prepared, s: TruckState):
    """(SOC, HP pressure, energy available from both vessels against the wall, HP oil fraction of SOC 1)."""
    d = pp.design
    acc = gas.observe(d.accumulator, pp.acc, s.acc)
    lp = gas.GasState(oil_volume=pp.oil_total - s.acc.oil_volume, dtemp=s.res_dtemp)
    avail = gas.available_energy(d.accumulator, pp.acc, s.acc) + gas.available_energy(d.reservoir, pp.res, lp)
    return acc.soc, acc.pressure, avail, s.acc.oil_volume / pp.acc.oil_max


def correction_efficiency(pp: Prepared):
    """Engine efficiency at the threshold power on its min-BSFC line (charge-sustaining correction)."""
    from .tables import interp
    d = pp.design
    fuel = interp(d.engine.line_fuel, d.power.p_threshold)
    return d.power.p_threshold / jnp.maximum(fuel * d.engine.lhv, 1e-9)


def default_soc(design):
    return design.power.soc_high


def stored_energy(pp: Prepared, s: TruckState, groups: Groups):
    """Energy stored in the states (J): gas + foam internal energy of both vessels, vehicle and engine kinetic."""
    d = pp.design
    acc = gas.observe(d.accumulator, pp.acc, s.acc)
    res = gas.observe(d.reservoir, pp.res, gas.GasState(oil_volume=pp.oil_total - s.acc.oil_volume,
                                                          dtemp=s.res_dtemp))
    ke = (veh.kinetic_energy_straight(pp.vehicle, s.vehicle) if groups.straight
          else veh.kinetic_energy(pp.vehicle, s.vehicle))
    return acc.internal_energy + res.internal_energy + ke + 0.5 * d.engine.j_eq * s.engine.omega ** 2


def step(pp: Prepared, s: TruckState, u: TruckInputs, dt, groups: Groups):
    """One fixed step of the whole truck. Returns ``(new_state, StepEnergy, StepLog)``."""
    d = pp.design
    dtype = s.x_pump.dtype
    front = _arr(groups.is_front, dtype)
    mult = _arr(groups.multiplicity, dtype)
    driven = has_pm(d, groups, dtype)
    p_v = pp.vehicle.params
    radius, gear, eta_g = p_v.tire.radius, p_v.wheel.gear_ratio, p_v.wheel.gear_efficiency
    mass, g = p_v.chassis.mass, p_v.chassis.g

    # --- hydraulic nodes at the start of the step
    acc = gas.observe(d.accumulator, pp.acc, s.acc)
    lp_state = gas.GasState(oil_volume=pp.oil_total - s.acc.oil_volume, dtemp=s.res_dtemp)
    res = gas.observe(d.reservoir, pp.res, lp_state)
    dp_node = acc.pressure - res.pressure
    drop_w = 2.0 * ln.pressure_drop(d.wheel_line, s.q_pm)       # HP + LP line, in the flow's direction
    drop_p = 2.0 * ln.pressure_drop(d.pump_line, s.q_pump)
    dp_w = dp_node - drop_w
    dp_p = dp_node - drop_p

    # --- driver: trace following or a prescribed pedal
    v = s.vehicle.vx
    omega_w = s.vehicle.omega
    t_pm_full = pp.wheel_pm.d * jnp.maximum(dp_w, 0.0)                        # x = 1 ideal P/M torque
    drive_fade = smooth_step(acc.soc, 0.0, d.allocation.drive_soc_fade)       # the accumulator never runs dry
    t_drive_max = jnp.sum(mult * driven * gear * eta_g * t_pm_full) * drive_fade
    t_brake_ref = mass * g * radius                                           # pedal -1: 1 g of braking
    drv_state, pedal = driver_pedal(d.driver, s.driver, v, u.v_ref, u.v_ref_ahead, u.pedal, u.use_pedal, pp.m_eff,
                                    road_load(p_v.chassis, v), t_drive_max, t_brake_ref, radius, dt,
                                    u.freeze_pedal)
    t_total = jnp.where(pedal >= 0.0, pedal * t_drive_max, pedal * t_brake_ref)

    # --- allocation and hydraulic-first braking
    weights = alloc.drive_weights(d.allocation.drive_split_front, front, driven, mult)
    t_wheel_drive = jnp.maximum(t_total, 0.0) * weights
    regen_cap = driven * gear * t_pm_full / eta_g
    availability = (smooth_step(v, 0.5 * d.allocation.regen_v_min, d.allocation.regen_v_min)
                    * (1.0 - smooth_step(acc.soc, d.allocation.regen_soc_max - 0.02, d.allocation.regen_soc_max))
                    * (1.0 - smooth_step(acc.pressure, d.accumulator.p_max - 2.0 * d.accumulator.relief_band,
                                         d.accumulator.p_max)))
    regen, friction = alloc.blend_braking(d.allocation, jnp.minimum(t_total, 0.0), regen_cap, front, mult,
                                          availability)
    omega_pm = gear * omega_w

    def pm_command(t_wheel):
        motoring = t_wheel * omega_w >= 0.0
        t_cmd = jnp.where(motoring, t_wheel / (gear * eta_g), t_wheel * eta_g / gear)
        return t_cmd, pm.x_for_torque(d.wheel_pm, t_cmd, omega_pm, dp_w, pp.wheel_pm) * driven

    t_wheel_pm = t_wheel_drive + regen
    engaged = driven
    if d.allocation.loss_minimising:
        t_wheel_pm, engaged = _loss_minimising(d, pp, t_wheel_pm, pm_command, front, mult, driven, omega_pm, dp_w)
    vsc_state, yaw_ref, mz_cmd = s.vsc, jnp.zeros_like(v), jnp.zeros_like(v)
    if not groups.straight:
        # the VSC's motoring fades out earlier than the drive's (from 3x to 1x the drive fade SOC), leaving room
        # for the actuator lag: a spinning truck's backward-turning wheels must not run the accumulator dry
        f = d.allocation.drive_soc_fade
        vsc_fade = smooth_step(acc.soc, f, 3.0 * f)
        vsc_state, yaw_ref, mz_cmd, t_wheel_pm, friction = _stability(
            d, pp, s, u, t_wheel_pm, friction, *_vsc_limits(omega_w, driven * gear * eta_g * t_pm_full * vsc_fade,
                                                            regen_cap * availability), dt)
    _, x_cmd = pm_command(t_wheel_pm)
    x_pm = pm.actuator_step(d.wheel_pm, s.x_pm, x_cmd, dt) * driven
    wpm = pm.evaluate(d.wheel_pm, x_pm, omega_pm, dp_w, pp.wheel_pm)
    q_w, t_pm, loss_w = wpm.q_hp * engaged, wpm.t_shaft * engaged, wpm.p_loss * engaged

    # --- power management and the engine + pump
    e = d.engine
    t_pump_max, omega_max = eng.pump_limits(e, d.pump.displacement, dp_p, d.pump.speed_rated)
    p_max = eng.max_power(e, t_pump_max, omega_max)
    p_demand = jnp.maximum(t_total * v / radius, 0.0) + e.accessory_power
    # kick-down only from a prescribed full pedal: the cycle driver floors the pedal at brisk launches where the
    # wheel torque is pressure-limited, and a start there buys nothing
    pm_state, request, p_cmd = pm_step(d.power, s.pm, acc.soc, pedal * u.use_pedal, p_demand, p_max)
    es, started, _ = eng.on_off_step(e, s.engine, request, dt)
    start_fuel, start_acc, start_loss = eng.start_cost(e, started, s.engine.omega)
    on = es.on
    omega_des, torque_des, _, _ = eng.operating_point(e, p_cmd, t_pump_max, omega_max)
    omega_des = jnp.where(on > 0.5, jnp.maximum(omega_des, e.omega_idle), es.omega)
    torque_brake, torque_shaft = eng.shaft_torque(e, on, es.omega, torque_des * on)
    ratio = e.pump_drive_ratio
    x_p_cmd, es = eng.speed_control(e, es, omega_des, torque_shaft, ratio * pp.pump.d * jnp.maximum(dp_p, 0.0), dt)
    x_pump = pm.actuator_step(d.pump, s.x_pump, x_p_cmd, dt) * on
    omega_p = ratio * es.omega
    pmp = pm.evaluate(d.pump, -x_pump, omega_p, dp_p, pp.pump)
    q_p = pmp.q_hp * on        # isolated while off; while on at x ~ 0 its small leakage may run back through it
    t_load = -ratio * pmp.t_shaft * on                           # pump load on the crank
    omega_e_new = eng.speed_step(e, es.omega, torque_shaft, t_load, dt)
    omega_e_mid = 0.5 * (es.omega + omega_e_new)
    es = es.replace(omega=omega_e_new)
    fuel = eng.fuel_rate(e, omega_e_mid, torque_brake, on) * dt + start_fuel

    # --- HP node balance: machines, accessories off-engine, starts, relief
    dp_safe = jnp.maximum(dp_node, 1e5)
    q_aux = (1.0 - on) * e.accessory_power / dp_safe
    q_start = start_acc / (dp_safe * dt)
    q_relief, p_relief = gas.relief(d.accumulator, pp.acc, acc.pressure, res.pressure)
    q_out = jnp.sum(mult * q_w) + q_p + q_aux + q_start + q_relief
    acc_new, acc_out = gas.step(d.accumulator, pp.acc, s.acc, -q_out, dt)
    res_new, res_out = gas.step(d.reservoir, pp.res, lp_state, q_out, dt,
                                oil_volume_new=pp.oil_total - acc_new.oil_volume)

    # --- vehicle
    if groups.straight:
        vin = veh.StraightInputs(t_pm=t_pm, brake=friction)
        vs, vo = veh.vehicle_step_straight(pp.vehicle, s.vehicle, vin, dt)
        yaw, vy, xg, yg = jnp.zeros_like(v), jnp.zeros_like(v), vs.x, jnp.zeros_like(v)
        mz_wheel, side_slip, ay = jnp.zeros_like(v), jnp.zeros_like(v), jnp.zeros_like(v)
    else:
        vin = veh.VehicleInputs(steer=u.steer, t_pm=t_pm, brake=friction)
        vs, vo = veh.vehicle_step(pp.vehicle, s.vehicle, vin, dt)
        yaw, vy, xg, yg = vs.r, vs.vy, vs.x, vs.y
        mz_wheel = jnp.sum(vsc_mod.arms(pp.vehicle.chassis.track) * (vo.t_gear - vo.t_brake)) / radius
        side_slip = jnp.arctan(vs.vy / jnp.maximum(jnp.abs(vs.vx), 0.5))
        ay = vo.ay

    # --- energy of every audit term over the step
    fuel_energy = fuel * e.lhv
    crank_work = torque_shaft * omega_e_mid * dt                 # delivered to the pump (and the shaft's KE)
    acc_crank = on * (torque_brake - torque_shaft) * omega_e_mid * dt
    line = jnp.sum(mult * q_w * drop_w) + q_p * drop_p
    # The machines' flows use start-of-step speeds, the shafts mid-step ones (exact kinetic energy): the difference is
    # a numerical term of the explicit coupling, reported (audit residual includes it), not hidden in a loss.
    pm_shaft_start = jnp.sum(mult * wpm.p_shaft * engaged)
    mismatch = ((t_load * omega_e_mid - (-pmp.p_shaft * on)) - (vo.p_pm - pm_shaft_start)) * dt
    regen_e = jnp.sum(mult * jnp.maximum(-q_w, 0.0) * dp_w) * dt
    en = StepEnergy(
        fuel=fuel, fuel_energy=fuel_energy, engine_loss=fuel_energy - crank_work - acc_crank,
        accessories=acc_crank + q_aux * dp_node * dt, start_loss=start_loss, pump_loss=pmp.p_loss * on * dt,
        pump_out=-q_p * dp_p * dt,
        pm_loss=jnp.sum(mult * loss_w) * dt, line_loss=line * dt, relief_loss=p_relief * dt,
        gear_loss=vo.p_gear_loss * dt, brake=vo.p_brake * dt, tyre_slip=vo.p_slip * dt, rolling=vo.p_rolling * dt,
        aero=vo.p_aero * dt, grade=vo.p_grade * dt, heat_wall=acc_out.heat_to_wall + res_out.heat_to_wall,
        regen=regen_e, mismatch=mismatch, starts=started, engine_on_time=on * dt, distance=vs.x - s.vehicle.x,
        driveline_loss=jnp.zeros_like(fuel))
    log = StepLog(
        speed=vs.vx, soc=acc_out.soc, soc_pressure=acc_out.soc_pressure, p_acc=acc_out.pressure,
        p_res=res_out.pressure, t_gas=acc_out.temperature, engine_on=on, engine_speed=es.omega,
        engine_torque=torque_brake, engine_power=torque_brake * omega_e_mid, engine_power_cmd=p_cmd * on,
        acc_power=-q_out * acc.pressure, pedal=pedal, pm_torque=t_pm, x_pm=x_pm, brake_torque=vo.t_brake,
        yaw_rate=yaw, lateral_velocity=vy, x=xg, y=yg, gear=jnp.zeros_like(v), yaw_ref=yaw_ref, mz_cmd=mz_cmd,
        mz_wheel=mz_wheel, side_slip=side_slip, lifted=vo.lifted, lateral_acceleration=ay)
    new = TruckState(vehicle=vs, x_pm=x_pm, x_pump=x_pump, engine=es, acc=acc_new, res_dtemp=res_new.dtemp,
                     driver=drv_state, pm=pm_state, q_pm=q_w, q_pump=q_p, vsc=vsc_state)
    return new, en, log


def _vsc_limits(omega, motor_cap, pump_cap):
    """(t_hi, t_lo): wheel-torque limits of a VSC correction. A torque along the wheel's rotation motors (drawn from
    the accumulator, so within the drive's SOC fade: it never runs dry), one against it pumps (within the
    regeneration capacity); a wheel turning backwards, as in a spin, swaps the two."""
    forward = omega >= 0.0
    return jnp.where(forward, motor_cap, pump_cap), -jnp.where(forward, pump_cap, motor_cap)


def _stability(d, pp, s, u, t_wheel, brake, t_hi, t_lo, dt):
    """Yaw-rate stability control on the full step (SPEC §4): the reference, the PID moment, then either the
    hydrostatic distribution on the wheel P/M torques (wheel torque, N m) or the brake-based ESC on the friction
    brakes, by the design's ``vsc.controller`` (0 none, 1 hydrostatic, 2 brakes; blended by exact 0/1 weights).
    Measurements are the start-of-step states; normal loads the vehicle model's from the last accelerations.
    Returns (state, r_ref, Mz_cmd, wheel torques, brake torques)."""
    p, pv, vs = d.vsc, pp.vehicle, s.vehicle
    cp, tp = pv.params.chassis, pv.params.tire
    cd = pv.chassis
    mu = tp.mu_road
    r_ref = vsc_mod.reference_yaw_rate(p, vs.vx, u.steer, cp.wheelbase, mu, cp.g)
    mode = vsc_mod.one_hot(p.controller, len(vsc_mod.CONTROLLERS), t_wheel.dtype)
    new, mz = vsc_mod.pid_step(p, s.vsc, r_ref - vs.r, vs.vx, dt)
    mz = mz * (1.0 - mode[0])
    fz = ch.normal_loads(cd, vs.ax, vs.ay)
    fy = cp.mass * vs.ay * fz / jnp.maximum(jnp.sum(fz), 1.0)
    reserve = vsc_mod.friction_reserve(p, fz, fy, mu)
    t_hyd = vsc_mod.distribute(p, mz * mode[1], t_wheel, reserve, t_lo, t_hi, cd.track, tp.radius,
                               has_pm(d, FULL, t_wheel.dtype))
    d_l, d_r = ch.steer_angles(cd, u.steer)
    ang = jnp.concatenate([jnp.stack([d_l, d_r]), jnp.zeros((2,), t_wheel.dtype)])
    vx_b, vy_b = ch.wheel_velocities(cd, vs.vx, vs.vy, vs.r)
    vx_w, vy_w = ch.to_wheel_frame(vx_b, vy_b, jnp.cos(ang), jnp.sin(ang))
    kappa, _ = ty.slip(vx_w, vy_w, vs.omega, tp.radius, tp.v_eps)
    t_esc = vsc_mod.brake_esc(p, mz, vs.r, kappa, reserve, cd.track, tp.radius) * mode[2]
    t_hyd = t_wheel + vsc_mod.slip_release(p, t_hyd - t_wheel, kappa)
    t_hyd = jnp.where(mode[1] > 0.5, t_hyd, t_wheel)
    return new, r_ref, mz, t_hyd, brake + t_esc


def _loss_minimising(d, pp, t_wheel_pm, pm_command, front, mult, driven, omega_pm, dp_w):
    """Loss-minimising allocation (SPEC §4 option): the same total P/M wheel torque on the fixed split, on the front
    machines alone or on the rear machines alone, whichever loses least power in the machines at this step (at light
    load fewer machines at higher x run more efficiently). Candidates a machine could not deliver are excluded.

    A machine given no torque is isolated (a valve on its HP port and a clutch, both assumed ideal and instant), so
    it neither leaks nor drags: without that, the x-independent losses (Coulomb friction ~ d*dP, leakage) of an idle
    but connected machine leave nothing to gain. Returns (per-wheel torque, engaged mask)."""
    total = jnp.sum(mult * t_wheel_pm)
    cands = [t_wheel_pm]
    for axle in (front, 1.0 - front):
        w = axle * driven
        n_axle = jnp.sum(mult * w)
        cands.append(total * w / jnp.maximum(n_axle, 1.0))
    losses = []
    t_full = pp.wheel_pm.d * jnp.maximum(dp_w, 0.0)
    masks = [driven, front * driven, (1.0 - front) * driven]
    for k, (cand, mask) in enumerate(zip(cands, masks)):
        t_cmd, x = pm_command(cand)
        loss = jnp.sum(mult * pm.evaluate(d.wheel_pm, x, omega_pm, dp_w, pp.wheel_pm).p_loss * mask)
        feasible = (jnp.all(jnp.abs(t_cmd) <= 0.95 * t_full + (1.0 - mask) * 1e30) & (jnp.sum(mask) > 0.0)) | (k == 0)
        losses.append(jnp.where(feasible, loss, jnp.inf))
    best = jnp.argmin(jnp.stack(losses))
    return jnp.stack(cands)[best], jnp.stack(masks)[best]


