"""The conventional baseline truck (SPEC §6): the same vehicle, engine, accessory load and driver through a torque
converter with lock-up and a 4-speed automatic to the rear axle (the EPA test drives a 4x4 pickup in 2WD).

Wiring per step (:func:`step`, a short sequence of named stages): driver -> pedal (throttle or brakes) -> shift
schedule and lock-up -> engine torque (throttle times WOT, with an idle governor) -> converter (or locked clutch) ->
gearbox -> rear wheels -> vehicle -> engine speed and audit. The engine never stops (no start/stop on the stock
truck); closed throttle above idle cuts the fuel (DFCO) and the engine's friction (``engine.drag_off``) brakes. It
implements the :class:`hydrojax.models.base.Model` protocol, so :func:`hydrojax.simulate` runs it like the hybrid.

Numerics: the converter and the locked engine are stiff against the wheels at 10 ms, so they enter the vehicle
step's implicit wheel solve as a driveline damping (the turbine torque's slope in turbine speed; locked, the engine
inertia reflected to the wheels), and the engine side of the converter is linearly implicit.

Transmission losses (:mod:`hydrojax.components.transmission`): the automatic's pump loads the engine at engine speed
(``tm.pump_torque``, in the engine's net torque, locked or not); the gearbox input (turbine) carries the spin drag;
the per-gear mesh efficiency and the hypoid axle efficiency act by power direction (``tm.axle_torque``). Audit: the
pump's work is booked in ``driveline_loss`` (with the converter and the lock-up clutch); spin drag, gear mesh and
axle in ``gear_loss`` (the gearbox input work minus the work delivered to the wheels, so the books close exactly).

Simplifications (stated): the turbine and gearbox inertia is neglected (its ~6 kg m^2 reflected to the wheels in
1st gear is < 0.3 % of the truck's translational inertia); a lock-up engagement snaps the engine speed to the turbine
speed and books the kinetic energy difference as a clutch loss; the pump and spin torques are taken at the
start-of-step speeds (explicit; their slopes, < 0.02 N m s/rad at the crank, are negligible against J/dt).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .. import vehicle as veh
from ..components import engine as eng
from ..components import transmission as tm
from ..control import driver as drv
from ..control.driver import DriverParams, DriverState, driver_pedal, road_load
from ..design import Design
from ..params import get_path, param, pytree_dataclass, replace_paths, state, static
from ..tables import interp
from .base import STRAIGHT, Model, StepEnergy, StepLog, StorageLimits, Summary, TruckInputs, step_energy, step_log

__all__ = ["ConventionalDesign", "conventional_design", "ConventionalModel", "CONVENTIONAL", "prepare",
           "initial_state", "step", "stored_energy", "summary", "correction_efficiency", "default_soc"]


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
        return get_path(self, path)

    def replace(self, **updates):
        return replace_paths(self, **updates)


def conventional_design(mass_kg: float = 2722.0) -> ConventionalDesign:
    """The conventional baseline at ``mass_kg`` (default 2722 kg, the 6000 lb EPA test weight; use hybrid mass / 1.2
    for the like-for-like basis). Same engine, tyres, aero, rolling resistance and driver as the hybrid."""
    hybrid = Design()
    v = hybrid.vehicle
    chassis = v.chassis.replace(mass=float(mass_kg), maneuver_mass=None, izz=None)
    wheel = v.wheel.replace(gear_ratio=1.0, gear_efficiency=1.0, pm_inertia=0.0)
    tire = v.tire.replace(fz_nominal=None)
    vehicle = veh.resolve(v.replace(chassis=chassis, wheel=wheel, tire=tire))
    return ConventionalDesign(vehicle=vehicle, engine=hybrid.engine, driver=hybrid.driver)


@pytree_dataclass
class ConventionalPrepared:
    design: ConventionalDesign
    vehicle: veh.VehiclePrepared
    m_eff: jnp.ndarray = state("driver's feed-forward mass", "kg")


@pytree_dataclass
class ConvState:
    vehicle: veh.StraightState = state("vehicle")
    engine_omega: jnp.ndarray = state("engine speed", "rad/s")
    gear: jnp.ndarray = state("gear 1..4", "-")
    t_shift: jnp.ndarray = state("time since the last shift", "s")
    locked: jnp.ndarray = state("lock-up clutch engaged (0/1)", "-")
    driver: DriverState = state("driver PI")


@pytree_dataclass
class Gearing:
    """The shift schedule's and the lock-up's decision at this step."""
    gear: jnp.ndarray = state("gear 1..4", "-")
    t_shift: jnp.ndarray = state("time since the last shift", "s")
    ratio: jnp.ndarray = state("gearbox ratio times the final drive", "-")
    w_t: jnp.ndarray = state("turbine speed", "rad/s")
    lock: jnp.ndarray = state("lock-up engaged (0/1)", "-")
    w_e0: jnp.ndarray = state("engine speed at the start of the step (snapped to the turbine on engagement)",
                              "rad/s")
    lockup_loss: jnp.ndarray = state("clutch loss of an engagement", "J")


@pytree_dataclass
class EngineTorque:
    t_brake: jnp.ndarray = state("engine brake torque (< 0: DFCO drag)", "N m")
    dfco: jnp.ndarray = state("deceleration fuel cut-off (0/1)", "-")
    t_acc: jnp.ndarray = state("accessory torque", "N m")
    t_pump: jnp.ndarray = state("transmission pump torque on the engine", "N m")
    t_net: jnp.ndarray = state("brake minus accessory and transmission pump torques", "N m")


@pytree_dataclass
class Driveline:
    """Converter (or locked clutch), gearbox and the vehicle step."""
    t_p: jnp.ndarray = state("converter pump torque at the start-of-step speeds", "N m")
    dtp_dwe: jnp.ndarray = state("its slope in engine speed", "N m s")
    t_turb: jnp.ndarray = state("turbine torque", "N m")
    dtt_dwt: jnp.ndarray = state("its slope in turbine speed", "N m s")
    locked: jnp.ndarray = state("lock-up engaged (bool)", "-")
    axle: tm.AxleTorque = state("gearbox and axle: axle torque, spin drag, loss powers")
    damping: jnp.ndarray = state("driveline damping in the implicit wheel solve", "N m s")
    vin: veh.StraightInputs = state("vehicle inputs")
    vehicle: veh.StraightState = state("vehicle at the end of the step")
    out: veh.VehicleOutputs = state("vehicle outputs")


def prepare(design: ConventionalDesign, groups=STRAIGHT) -> ConventionalPrepared:
    if not groups.straight:
        raise ValueError("the conventional baseline runs straight-line scenarios (cycles, acceleration) only")
    pv = veh.prepare(design.vehicle)
    p = pv.params
    return ConventionalPrepared(design=design, vehicle=pv,
                                m_eff=p.chassis.mass + 4.0 * pv.inertia / (p.tire.radius * p.tire.radius))


def initial_state(pp: ConventionalPrepared, groups, soc0, v0=0.0, dtype=jnp.float32) -> ConvState:
    z = jnp.zeros((), dtype)
    return ConvState(vehicle=veh.initial_state_straight(pp.vehicle, v0, dtype),
                     engine_omega=z + pp.design.engine.omega_idle, gear=z + 1.0, t_shift=z + 10.0,
                     locked=z, driver=drv.initial_state(dtype))


def stored_energy(pp: ConventionalPrepared, s: ConvState, groups):
    return veh.kinetic_energy_straight(pp.vehicle, s.vehicle) + 0.5 * pp.design.engine.j_eq * s.engine_omega ** 2


def summary(pp: ConventionalPrepared, s: ConvState) -> Summary:
    """Nothing stored in a conventional: zeros, and an HP oil fraction of 0.5 (never out of bounds)."""
    z = jnp.zeros_like(s.engine_omega)
    return Summary(soc=z, p_acc=z, available_energy=z, oil_fraction=z + 0.5)


def correction_efficiency(pp: ConventionalPrepared):
    """Nothing to correct for (no storage): any positive value."""
    return jnp.ones_like(pp.m_eff)


def default_soc(design):
    return 0.0


def step(pp: ConventionalPrepared, s: ConvState, u: TruckInputs, dt, groups):
    """One fixed step of the conventional truck. Returns ``(new_state, StepEnergy, StepLog)``."""
    drv, pedal = driver(pp, s, u, dt)
    throttle = jnp.maximum(pedal, 0.0)
    gearing = shift_and_lockup(pp, s, throttle, dt)
    torque = engine_torque(pp, s, gearing, throttle)
    line = driveline(pp, s, gearing, torque, pedal, dt)
    energy, log, w_e_new = engine_speed_and_audit(pp, s, gearing, torque, line, pedal, dt)
    new = ConvState(vehicle=line.vehicle, engine_omega=w_e_new, gear=gearing.gear, t_shift=gearing.t_shift,
                    locked=gearing.lock, driver=drv)
    return new, energy, log


def driver(pp: ConventionalPrepared, s: ConvState, u: TruckInputs, dt):
    """(driver state, pedal): throttle as a fraction of the WOT axle torque in this gear, or brakes (pedal -1: 1 g)."""
    d = pp.design
    e, t = d.engine, d.transmission
    p_v = pp.vehicle.params
    radius, mass, g = p_v.tire.radius, p_v.chassis.mass, p_v.chassis.g
    v = s.vehicle.vx
    ratio = tm.ratios(t, s.gear)
    t_wot = eng.wot_torque(e, s.engine_omega)
    eta = tm.gear_efficiency(t, s.gear) * t.axle_efficiency
    t_axle_max = jnp.maximum(t_wot * t.torque_ratio_stall * ratio * eta, 1.0)
    return driver_pedal(d.driver, s.driver, v, u.v_ref, u.v_ref_ahead, u.pedal, u.use_pedal, pp.m_eff,
                        road_load(p_v.chassis, v), t_axle_max, mass * g * radius, radius, dt)


def shift_and_lockup(pp: ConventionalPrepared, s: ConvState, throttle, dt) -> Gearing:
    """The shift schedule, then lock-up (from ``lockup_min_gear``, above the lock-up speed, light throttle, settled
    after a shift); an engagement snaps the engine to the turbine speed."""
    d = pp.design
    e, t = d.engine, d.transmission
    v = s.vehicle.vx
    gear, t_shift = tm.shift(t, s.gear, s.t_shift, v, throttle, dt)
    ratio = tm.ratios(t, gear)
    w_t = ratio * s.vehicle.omega[1]
    lock = ((gear >= d.extras.lockup_min_gear) & (v > t.lockup_speed) & (throttle < t.lockup_pedal)
            & (t_shift > 0.5 * t.shift_min_time)).astype(v.dtype)
    engaging = lock * (1.0 - s.locked)
    w_e0 = jnp.where(lock > 0.5, w_t, s.engine_omega)
    lockup_loss = 0.5 * e.j_eq * (s.engine_omega ** 2 - w_e0 ** 2) * engaging
    return Gearing(gear=gear, t_shift=t_shift, ratio=ratio, w_t=w_t, lock=lock, w_e0=w_e0, lockup_loss=lockup_loss)


def engine_torque(pp: ConventionalPrepared, s: ConvState, gearing: Gearing, throttle) -> EngineTorque:
    """Throttle on the WOT curve, the idle governor underneath, DFCO on closed throttle above idle; the net torque
    is less the accessories and the transmission pump."""
    d = pp.design
    e = d.engine
    v, w_e0 = s.vehicle.vx, gearing.w_e0
    t_idle = jnp.clip(d.extras.idle_gain * (e.omega_idle - w_e0), 0.0, eng.wot_torque(e, w_e0))
    t_brake_e = jnp.maximum(throttle * eng.wot_torque(e, w_e0), t_idle)
    # deceleration fuel cut-off: closed throttle above idle, the wheels drive the engine against its friction
    dfco = ((throttle <= 0.0) & (w_e0 > 1.3 * e.omega_idle) & (v > 3.0)).astype(v.dtype)
    t_brake_e = jnp.where(dfco > 0.5, -e.drag_off, t_brake_e)
    t_acc = e.accessory_power / jnp.maximum(w_e0, 0.5 * e.omega_idle)
    t_pump = tm.pump_torque(d.transmission, w_e0)
    return EngineTorque(t_brake=t_brake_e, dfco=dfco, t_acc=t_acc, t_pump=t_pump, t_net=t_brake_e - t_acc - t_pump)


def driveline(pp: ConventionalPrepared, s: ConvState, gearing: Gearing, torque: EngineTorque, pedal, dt) -> Driveline:
    """Converter or lock-up, gearbox (spin drag, per-gear mesh) and axle, brakes and the vehicle step."""
    d = pp.design
    e, t = d.engine, d.transmission
    p_v = pp.vehicle.params
    radius, mass, g = p_v.tire.radius, p_v.chassis.mass, p_v.chassis.g
    w_rear, ratio, w_e0, w_t = s.vehicle.omega[1], gearing.ratio, gearing.w_e0, gearing.w_t
    # Converter and lock-up, both stiff against the wheels at 10 ms, so taken implicitly through the vehicle step's
    # driveline damping: unlocked, the turbine torque's slope in turbine speed; locked, the engine inertia reflected
    # to the wheels (J_e*ratio^2 per axle acts as dt*damping); the engine side of the converter is linearly implicit.
    (t_p, t_turb), (dtp_dwe, _) = jax.jvp(lambda w: tm.converter(t, w, w_t), (w_e0,), (jnp.ones_like(w_e0),))
    _, dtt_dwt = jax.jvp(lambda w: tm.converter(t, w_e0, w)[1], (w_t,), (jnp.ones_like(w_t),))
    # d(axle torque)/d(turbine torque) = ratio * mesh x axle efficiency in the power direction of the turbine torque
    eff = tm.efficiency_factor(t, gearing.gear, t_turb - tm.spin_torque(t, w_t), w_rear)
    c_conv = jnp.maximum(-0.5 * ratio * ratio * eff * dtt_dwt, 0.0)
    c_lock = 0.5 * e.j_eq * ratio * ratio / dt
    locked = gearing.lock > 0.5
    t_in = jnp.where(locked, torque.t_net, t_turb)
    axle = tm.axle_torque(t, gearing.gear, t_in, w_t, w_rear)
    t_axle = axle.t_axle
    damping = jnp.where(locked, c_lock, c_conv)
    brake_total = jnp.maximum(-pedal, 0.0) * mass * g * radius            # pedal -1: 1 g
    split = d.extras.brake_split_front
    brake = brake_total * jnp.stack([split, 1.0 - split]) / 2.0          # per wheel (two per axle)
    z2 = jnp.zeros_like(t_axle)
    vin = veh.StraightInputs(t_pm=jnp.stack([z2, 0.5 * t_axle]), brake=brake, damping=jnp.stack([z2, damping]))
    vs, vo = veh.vehicle_step_straight(pp.vehicle, s.vehicle, vin, dt)
    return Driveline(t_p=t_p, dtp_dwe=dtp_dwe, t_turb=t_turb, dtt_dwt=dtt_dwt, locked=locked, axle=axle,
                     damping=damping, vin=vin, vehicle=vs, out=vo)


def engine_speed_and_audit(pp: ConventionalPrepared, s: ConvState, gearing: Gearing, torque: EngineTorque,
                           line: Driveline, pedal, dt) -> tuple[StepEnergy, StepLog, jnp.ndarray]:
    """The engine speed over the step (locked: the turbine's), fuel, every audit term and the log."""
    e = pp.design.engine
    vs, vo, ratio, w_e0 = line.vehicle, line.out, gearing.ratio, gearing.w_e0
    locked, t_brake_e, t_net = line.locked, torque.t_brake, torque.t_net
    w_rear_new = vs.omega[1]
    d_wt = ratio * (w_rear_new - s.vehicle.omega[1])
    w_e_free = eng.speed_step(e, w_e0, t_net, line.t_p, dt, damping=jnp.maximum(line.dtp_dwe, 0.0))
    w_e_new = jnp.where(locked, ratio * w_rear_new, w_e_free)
    w_e_mid = 0.5 * (w_e0 + w_e_new)
    w_t_mid = ratio * vo.omega_mid[1]
    t_p_app = line.t_p + jnp.maximum(line.dtp_dwe, 0.0) * (w_e_new - w_e0)
    t_t_app = line.t_turb + jnp.minimum(line.dtt_dwt, 0.0) * d_wt
    fuel = eng.fuel_rate(e, w_e_mid, jnp.maximum(t_brake_e, 0.0), 1.0 - torque.dfco) * dt
    fuel_energy = fuel * e.lhv
    engine_out = t_brake_e * w_e_mid * dt
    acc_e = torque.t_acc * w_e_mid * dt
    # locked: the engine's net torque reaches the gearbox; its kinetic energy change is in the stored energy and the
    # reflected-inertia torque in the vehicle's applied torque, so gearbox input = engine net work - its KE change
    ke_e = 0.5 * e.j_eq * (w_e_new ** 2 - w_e0 ** 2)
    gearbox_in = jnp.where(locked, t_net * w_e_mid * dt - ke_e, t_t_app * w_t_mid * dt)
    conv_loss = jnp.where(locked, 0.0, (t_p_app * w_e_mid - t_t_app * w_t_mid) * dt)
    pump_loss = torque.t_pump * w_e_mid * dt          # transmission pump: in t_net, so out of the engine's net work
    gear_loss = gearbox_in - vo.p_pm * dt             # spin drag + gear mesh + axle (remainder: exact)
    # the engine's audit integrates the map itself (not eng.fuel_rate): a counting error shows as its own residual
    fuel_map = (1.0 - torque.dfco) * interp(e.fuel_map, w_e_mid, jnp.maximum(t_brake_e, 0.0)) * dt
    en = step_energy(
        fuel=fuel, fuel_energy=fuel_energy, engine_loss=fuel_map * e.lhv - engine_out, accessories=acc_e,
        fuel_map=fuel_map, crank_work=engine_out,
        gear_loss=vo.p_gear_loss * dt + gear_loss, brake=vo.p_brake * dt, tyre_slip=vo.p_slip * dt,
        rolling=vo.p_rolling * dt, aero=vo.p_aero * dt, grade=vo.p_grade * dt,
        engine_on_time=jnp.zeros_like(fuel) + dt, distance=vs.x - s.vehicle.x,
        driveline_loss=conv_loss + gearing.lockup_loss + pump_loss)
    log = step_log(
        2, speed=vs.vx, engine_on=jnp.ones_like(vs.vx), engine_speed=w_e_new, engine_torque=t_brake_e,
        engine_power=t_brake_e * w_e_mid, engine_power_cmd=t_brake_e * w_e_mid, pedal=pedal,
        pm_torque=line.vin.t_pm, brake_torque=vo.t_brake, x=vs.x, gear=gearing.gear, lifted=vo.lifted)
    return en, log, w_e_new


class ConventionalModel(Model):
    """The conventional baseline (:class:`ConventionalDesign`): no storage, straight-line scenarios only."""
    name = "conventional"
    design_type = ConventionalDesign
    has_storage = False
    prepare = staticmethod(prepare)
    initial_state = staticmethod(initial_state)
    step = staticmethod(step)
    stored_energy = staticmethod(stored_energy)
    summary = staticmethod(summary)
    correction_efficiency = staticmethod(correction_efficiency)
    default_soc = staticmethod(default_soc)

    @staticmethod
    def limits(design, dtype) -> StorageLimits:
        return StorageLimits(p_max=jnp.asarray(jnp.inf, dtype), p_lp_precharge=jnp.asarray(0.0, dtype))

    @staticmethod
    def stack(designs):
        return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *designs)


CONVENTIONAL = ConventionalModel()
