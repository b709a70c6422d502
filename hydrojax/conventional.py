"""The conventional baseline truck (SPEC §6): the same vehicle, engine, accessory load and driver through a torque
converter with lock-up and a 4-speed automatic to the rear axle (the EPA test drives a 4x4 pickup in 2WD).

Wiring per step: driver -> pedal (throttle or brakes) -> shift schedule and lock-up -> engine torque (throttle
times WOT, with an idle governor) -> converter (or locked clutch) -> gearbox -> rear wheels -> vehicle. The engine
never stops (no start/stop on the stock truck); closed throttle above idle cuts the fuel (DFCO) and the engine's
friction (``engine.drag_off``) brakes. Same ``prepare / initial_state / step / stored_energy`` functions as
:mod:`hydrojax.truck`, so :func:`hydrojax.simulate` runs either.

Numerics: the converter and the locked engine are stiff against the wheels at 10 ms, so they enter the vehicle
step's implicit wheel solve as a driveline damping (the turbine torque's slope in turbine speed; locked, the engine
inertia reflected to the wheels), and the engine side of the converter is linearly implicit.

Simplifications (stated): the turbine and gearbox inertia is neglected (its ~6 kg m^2 reflected to the wheels in
1st gear is < 0.3 % of the truck's translational inertia); a lock-up engagement snaps the engine speed to the turbine
speed and books the kinetic energy difference as a clutch loss; the gearbox efficiency is one number by power
direction.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from . import vehicle as veh
from .components import engine as eng
from .components import transmission as tm
from .control.driver import DriverParams, DriverState, driver_init, driver_pedal, road_load
from .params import param, pytree_dataclass, state, static
from .truck import STRAIGHT, StepEnergy, StepLog, TruckInputs

__all__ = ["ConventionalDesign", "conventional_design", "prepare", "initial_state", "step", "stored_energy",
           "summary"]


@pytree_dataclass
class ConventionalExtras:
    brake_split_front: float = param(0.60, "-", 0.0, 1.0, "front share of the friction-brake torque (estimate)")
    idle_gain: float = param(20.0, "N m s/rad", 0.0, 200.0, "idle governor gain (torque per rad/s below idle)")
    lockup_min_gear: float = param(3.0, "-", 1.0, 4.0, "lowest gear with lock-up")


@pytree_dataclass
class ConventionalDesign:
    """The stock truck: vehicle (2WD rear on the cycle, wheel gear 1:1), engine, transmission, driver."""
    vehicle: veh.VehicleParams
    engine: eng.EngineParams
    transmission: tm.TransmissionParams = dataclasses.field(default_factory=tm.TransmissionParams)
    driver: DriverParams = dataclasses.field(default_factory=DriverParams)
    extras: ConventionalExtras = dataclasses.field(default_factory=ConventionalExtras)
    name: str = static("conventional", "label in reports")

    def get(self, path):
        from .params import get_path
        return get_path(self, path)

    def replace(self, **updates):
        from .params import replace_paths
        return replace_paths(self, **updates)


def conventional_design(mass_kg: float = 2722.0) -> ConventionalDesign:
    """The conventional baseline at ``mass_kg`` (default 2722 kg, the 6000 lb EPA test weight; use hybrid mass / 1.2
    for the like-for-like basis). Same engine, tyres, aero, rolling resistance and driver as the hybrid."""
    from .design import Design
    hybrid = Design()
    v = hybrid.vehicle
    chassis = v.chassis.replace(mass=float(mass_kg), izz=None)
    wheel = v.wheel.replace(gear_ratio=1.0, gear_efficiency=1.0, pm_inertia=0.0)
    tire = v.tire.replace(fz_nominal=None)
    vehicle = veh.resolve(v.replace(chassis=chassis, wheel=wheel, tire=tire))
    return ConventionalDesign(vehicle=vehicle, engine=hybrid.engine, driver=hybrid.driver)


@pytree_dataclass
class ConvPrepared:
    design: ConventionalDesign
    vehicle: veh.PreparedVehicle
    m_eff: jnp.ndarray = state("driver's feed-forward mass", "kg")


@pytree_dataclass
class ConvState:
    vehicle: veh.StraightState = state("vehicle")
    engine_omega: jnp.ndarray = state("engine speed", "rad/s")
    gear: jnp.ndarray = state("gear 1..4", "-")
    t_shift: jnp.ndarray = state("time since the last shift", "s")
    locked: jnp.ndarray = state("lock-up clutch engaged (0/1)", "-")
    driver: DriverState = state("driver PI")


def prepare(design: ConventionalDesign, groups=STRAIGHT) -> ConvPrepared:
    if not groups.straight:
        raise ValueError("the conventional baseline runs straight-line scenarios (cycles, acceleration) only")
    pv = veh.prepare(design.vehicle)
    p = pv.params
    return ConvPrepared(design=design, vehicle=pv,
                        m_eff=p.chassis.mass + 4.0 * pv.inertia / (p.tire.radius * p.tire.radius))


def initial_state(pp: ConvPrepared, groups, soc0, v0=0.0, dtype=jnp.float32) -> ConvState:
    z = jnp.zeros((), dtype)
    return ConvState(vehicle=veh.initial_state_straight(pp.vehicle, v0, dtype),
                     engine_omega=z + pp.design.engine.omega_idle, gear=z + 1.0, t_shift=z + 10.0,
                     locked=z, driver=driver_init(dtype))


def stored_energy(pp: ConvPrepared, s: ConvState, groups):
    return veh.kinetic_energy_straight(pp.vehicle, s.vehicle) + 0.5 * pp.design.engine.j_eq * s.engine_omega ** 2


def summary(pp: ConvPrepared, s: ConvState):
    """(SOC, accumulator pressure, available stored energy, HP oil fraction): nothing stored in a conventional."""
    z = jnp.zeros_like(s.engine_omega)
    return z, z, z, z + 0.5


def correction_efficiency(pp: ConvPrepared):
    """Nothing to correct for (no storage): any positive value."""
    return jnp.ones_like(pp.m_eff)


def default_soc(design):
    return 0.0


def step(pp: ConvPrepared, s: ConvState, u: TruckInputs, dt, groups):
    d = pp.design
    e, t = d.engine, d.transmission
    p_v = pp.vehicle.params
    radius, mass, g = p_v.tire.radius, p_v.chassis.mass, p_v.chassis.g
    v = s.vehicle.vx
    w_rear = s.vehicle.omega[1]

    # driver -> pedal: throttle as a fraction of the WOT axle torque in this gear, or brakes (pedal -1: 1 g)
    ratio = tm.ratios(t, s.gear)
    w_t = ratio * w_rear
    t_wot = eng.wot_torque(e, s.engine_omega)
    t_axle_max = jnp.maximum(t_wot * t.torque_ratio_stall * ratio * t.efficiency, 1.0)
    drv, pedal = driver_pedal(d.driver, s.driver, v, u.v_ref, u.v_ref_ahead, u.pedal, u.use_pedal, pp.m_eff,
                              road_load(p_v.chassis, v), t_axle_max, mass * g * radius, radius, dt)
    throttle = jnp.maximum(pedal, 0.0)

    # shift schedule and lock-up
    gear, t_shift = tm.shift(t, s.gear, s.t_shift, v, throttle, dt)
    ratio = tm.ratios(t, gear)
    w_t = ratio * w_rear
    lock = ((gear >= d.extras.lockup_min_gear) & (v > t.lockup_speed) & (throttle < t.lockup_pedal)
            & (t_shift > 0.5 * t.shift_min_time)).astype(v.dtype)
    engaging = lock * (1.0 - s.locked)
    w_e0 = jnp.where(lock > 0.5, w_t, s.engine_omega)
    lockup_loss = 0.5 * e.j_eq * (s.engine_omega ** 2 - w_e0 ** 2) * engaging

    # engine torque: throttle on the WOT curve, idle governor underneath
    t_idle = jnp.clip(d.extras.idle_gain * (e.omega_idle - w_e0), 0.0, eng.wot_torque(e, w_e0))
    t_brake_e = jnp.maximum(throttle * eng.wot_torque(e, w_e0), t_idle)
    # deceleration fuel cut-off: closed throttle above idle, the wheels drive the engine against its friction
    dfco = ((throttle <= 0.0) & (w_e0 > 1.3 * e.omega_idle) & (v > 3.0)).astype(v.dtype)
    t_brake_e = jnp.where(dfco > 0.5, -e.drag_off, t_brake_e)
    t_acc = e.accessory_power / jnp.maximum(w_e0, 0.5 * e.omega_idle)
    t_net = t_brake_e - t_acc
    # Converter and lock-up, both stiff against the wheels at 10 ms, so taken implicitly through the vehicle step's
    # driveline damping: unlocked, the turbine torque's slope in turbine speed; locked, the engine inertia reflected
    # to the wheels (J_e*ratio^2 per axle acts as dt*damping); the engine side of the converter is linearly implicit.
    (t_p, t_turb), (dtp_dwe, _) = jax.jvp(lambda w: tm.converter(t, w, w_t), (w_e0,), (jnp.ones_like(w_e0),))
    _, dtt_dwt = jax.jvp(lambda w: tm.converter(t, w_e0, w)[1], (w_t,), (jnp.ones_like(w_t),))
    eff = tm.gearbox_torque(t, t_turb, w_rear, 1.0) / jnp.where(t_turb == 0.0, 1.0, t_turb)
    eff = jnp.where(t_turb == 0.0, t.efficiency, eff)
    c_conv = jnp.maximum(-0.5 * ratio * ratio * eff * dtt_dwt, 0.0)
    c_lock = 0.5 * e.j_eq * ratio * ratio / dt
    locked = lock > 0.5
    t_in = jnp.where(locked, t_net, t_turb)
    t_axle = tm.gearbox_torque(t, t_in, w_rear, ratio)
    damping = jnp.where(locked, c_lock, c_conv)
    brake_total = jnp.maximum(-pedal, 0.0) * mass * g * radius            # pedal -1: 1 g
    split = d.extras.brake_split_front
    brake = brake_total * jnp.stack([split, 1.0 - split]) / 2.0          # per wheel (two per axle)
    z2 = jnp.zeros_like(t_axle)
    vin = veh.StraightInputs(t_pm=jnp.stack([z2, 0.5 * t_axle]), brake=brake, damping=jnp.stack([z2, damping]))
    vs, vo = veh.vehicle_step_straight(pp.vehicle, s.vehicle, vin, dt)

    w_rear_new = vs.omega[1]
    d_wt = ratio * (w_rear_new - w_rear)
    w_e_free = eng.speed_step(e, w_e0, t_net, t_p, dt, damping=jnp.maximum(dtp_dwe, 0.0))
    w_e_new = jnp.where(locked, ratio * w_rear_new, w_e_free)
    w_e_mid = 0.5 * (w_e0 + w_e_new)
    w_t_mid = ratio * vo.omega_mid[1]
    t_p_app = t_p + jnp.maximum(dtp_dwe, 0.0) * (w_e_new - w_e0)
    t_t_app = t_turb + jnp.minimum(dtt_dwt, 0.0) * d_wt
    fuel = eng.fuel_rate(e, w_e_mid, jnp.maximum(t_brake_e, 0.0), 1.0 - dfco) * dt
    fuel_energy = fuel * e.lhv
    engine_out = t_brake_e * w_e_mid * dt
    acc_e = t_acc * w_e_mid * dt
    # locked: the engine's net torque reaches the gearbox; its kinetic energy change is in the stored energy and the
    # reflected-inertia torque in the vehicle's applied torque, so gearbox input = engine net work - its KE change
    ke_e = 0.5 * e.j_eq * (w_e_new ** 2 - w_e0 ** 2)
    gearbox_in = jnp.where(locked, t_net * w_e_mid * dt - ke_e, t_t_app * w_t_mid * dt)
    conv_loss = jnp.where(locked, 0.0, (t_p_app * w_e_mid - t_t_app * w_t_mid) * dt)
    gear_loss = gearbox_in - vo.p_pm * dt
    z = jnp.zeros_like(v)
    en = StepEnergy(
        fuel=fuel, fuel_energy=fuel_energy, engine_loss=fuel_energy - engine_out, accessories=acc_e,
        start_loss=z, pump_loss=z, pump_out=z, pm_loss=z, line_loss=z, relief_loss=z,
        gear_loss=vo.p_gear_loss * dt + gear_loss, brake=vo.p_brake * dt, tyre_slip=vo.p_slip * dt,
        rolling=vo.p_rolling * dt, aero=vo.p_aero * dt, grade=vo.p_grade * dt, heat_wall=z, regen=z,
        mismatch=z, starts=z, engine_on_time=z + dt, distance=vs.x - s.vehicle.x,
        driveline_loss=conv_loss + lockup_loss)
    log = StepLog(
        speed=vs.vx, soc=z, soc_pressure=z, p_acc=z, p_res=z, t_gas=z, engine_on=z + 1.0, engine_speed=w_e_new,
        engine_torque=t_brake_e, engine_power=t_brake_e * w_e_mid, engine_power_cmd=t_brake_e * w_e_mid,
        acc_power=z, pedal=pedal, pm_torque=vin.t_pm, x_pm=jnp.zeros((2,), v.dtype), brake_torque=vo.t_brake,
        yaw_rate=z, lateral_velocity=z, x=vs.x, y=z, gear=gear, yaw_ref=z, mz_cmd=z, mz_wheel=z, side_slip=z,
        lifted=vo.lifted, lateral_acceleration=z)
    new = ConvState(vehicle=vs, engine_omega=w_e_new, gear=gear,
                    t_shift=t_shift, locked=lock, driver=drv)
    return new, en, log
