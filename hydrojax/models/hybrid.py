"""The series hydraulic hybrid truck, wired in the causal order of SPEC §2:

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

:func:`step` is a short sequence of named stages (MJX ``forward``), each a small function of small pytrees:
hydraulic nodes -> driver -> allocation and braking -> stability (full step) -> wheel machines -> engine and pump
-> HP node balance -> vehicle -> audit and log.

Energy audit (SPEC §8): the step returns the energy of every term over the step (J) in :class:`StepEnergy`; the
scan sums them. Fuel energy = change of stored energy (gas internal energy of both vessels by BB u(T, v), vehicle and
engine kinetic energy) + every loss; the residual is reported, not forced to zero.
"""
from __future__ import annotations

import jax.numpy as jnp

from .. import vehicle as veh
from ..components import chassis as ch
from ..components import engine as eng
from ..components import gas_accumulator as gas
from ..components import line as ln
from ..components import pump_motor as pm
from ..components import tire as ty
from ..control import allocation as alloc
from ..control import engagement as eg
from ..control import vsc as vsc_mod
from ..control import driver as drv
from ..control.driver import DriverState, driver_pedal, road_load
from ..control import power_management
from ..control.power_management import ThermostatState, prescribed
from ..design import Design, stack_designs
from ..numerics import smooth_step
from ..params import pytree_dataclass, state
from ..tables import interp
from .base import (FULL, Groups, Model, StepEnergy, StepLog, StorageLimits, Summary, TruckInputs, step_energy,
                   step_log)

__all__ = ["HybridPrepared", "TruckState", "HybridModel", "HYBRID", "prepare", "initial_state", "step", "stored_energy",
           "summary", "correction_efficiency", "default_soc", "has_pm"]

_FUEL_POWER_FLOOR = 1e-9  # W: the line's fuel power at a zero threshold power, as a denominator


@pytree_dataclass
class HybridPrepared:
    """A resolved design plus its per-design constants (computed once per simulation, inside the trace)."""
    design: Design
    vehicle: veh.VehiclePrepared
    acc: gas.GasPrepared
    res: gas.GasPrepared
    wheel_pm: pm.PumpMotorPrepared
    pump: pm.PumpMotorPrepared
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
    thermostat: ThermostatState = state("power-management thermostat latch")
    q_pm: jnp.ndarray = state("previous step's wheel P/M flows per group (line drops)", "m^3/s")
    q_pump: jnp.ndarray = state("previous step's engine pump flow drawn from HP (< 0 delivering)", "m^3/s")
    vsc: vsc_mod.VSCState = state("stability controller (PID) state (unused on the straight step)")
    clutch: jnp.ndarray = state("1 where a group's machines are engaged (on the wheel and the HP rail)", "-")
    clutch_idle: jnp.ndarray = state("time each group has not been wanted engaged", "s")


# ------------------------------------------------------------------------------------------ the stages' pytrees

@pytree_dataclass
class Wheels:
    """The wheel groups as arrays of the step's dtype."""
    front: jnp.ndarray = state("1 for a front group", "-")
    mult: jnp.ndarray = state("wheels per group", "-")
    driven: jnp.ndarray = state("1 where the group has a wheel P/M", "-")


@pytree_dataclass
class Nodes:
    """The hydraulic nodes at the start of the step."""
    acc: gas.GasOutputs = state("HP accumulator")
    res: gas.GasOutputs = state("reservoir")
    lp_state: gas.GasState = state("reservoir state (oil volume from the HP one)")
    dp_node: jnp.ndarray = state("HP minus LP node pressure", "Pa")
    drop_w: jnp.ndarray = state("wheel P/M HP + LP line drops per group, in the flow's direction", "Pa")
    drop_p: jnp.ndarray = state("engine pump HP + LP line drops", "Pa")
    dp_w: jnp.ndarray = state("wheel P/M port pressure difference", "Pa")
    dp_p: jnp.ndarray = state("engine pump port pressure difference", "Pa")


@pytree_dataclass
class Drive:
    """The driver's demand."""
    driver: DriverState = state("driver PI")
    pedal: jnp.ndarray = state("pedal in [-1, 1]", "-")
    t_total: jnp.ndarray = state("total wheel torque demand (> 0 drive, < 0 brake)", "N m")
    t_pm_full: jnp.ndarray = state("ideal wheel P/M shaft torque at x = 1 per group", "N m")


@pytree_dataclass
class Commands:
    """Wheel torques after allocation, braking blend and stability control."""
    t_wheel_pm: jnp.ndarray = state("wheel torque asked of the P/Ms per group", "N m")
    friction: jnp.ndarray = state("friction brake torque per group", "N m")
    engaged: jnp.ndarray = state("1 where a group's machines are engaged (hydrojax.control.engagement)", "-")
    clutch_idle: jnp.ndarray = state("time each group has not been wanted engaged", "s")
    engaging: jnp.ndarray = state("1 where a group engages this step", "-")
    spin_up: jnp.ndarray = state("energy to spin the engaging rotors up to their wheels' speed", "J")
    regen_cap: jnp.ndarray = state("pumping wheel-torque capacity per group", "N m")
    availability: jnp.ndarray = state("regeneration availability (speed, SOC and pressure fades)", "-")
    vsc: vsc_mod.VSCState = state("stability controller state")
    yaw_ref: jnp.ndarray = state("VSC reference yaw rate", "rad/s")
    mz_cmd: jnp.ndarray = state("VSC corrective yaw moment", "N m")


@pytree_dataclass
class WheelMachines:
    x_pm: jnp.ndarray = state("displacement factor per group", "-")
    out: pm.PumpMotorOut = state("the machines at start-of-step speeds")
    q_w: jnp.ndarray = state("flow drawn from HP per group (engaged)", "m^3/s")
    t_pm: jnp.ndarray = state("shaft torque per group (engaged)", "N m")
    loss_w: jnp.ndarray = state("power loss per group (engaged)", "W")
    parts: pm.LossParts = state("the truck's wheel-machine loss power by mechanism (engaged)", "W")


@pytree_dataclass
class EnginePump:
    thermostat: ThermostatState = state("power-management latch")
    power_cmd: jnp.ndarray = state("engine power command", "W")
    engine: eng.EngineState = state("engine state at the end of the step")
    started: jnp.ndarray = state("engine started this step", "-")
    start_fuel: jnp.ndarray = state("start fuel", "kg")
    start_acc: jnp.ndarray = state("start energy drawn from the accumulator", "J")
    start_loss: jnp.ndarray = state("start losses", "J")
    on: jnp.ndarray = state("engine on (0/1)", "-")
    torque_brake: jnp.ndarray = state("engine brake torque", "N m")
    torque_shaft: jnp.ndarray = state("torque on the pump shaft side", "N m")
    x_pump: jnp.ndarray = state("pump displacement fraction", "-")
    out: pm.PumpMotorOut = state("the pump")
    q_p: jnp.ndarray = state("pump flow drawn from HP (< 0 delivering)", "m^3/s")
    t_load: jnp.ndarray = state("pump load on the crank", "N m")
    omega_mid: jnp.ndarray = state("mid-step engine speed", "rad/s")
    firing: jnp.ndarray = state("on and past the crank delay (0/1)", "-")
    fuel: jnp.ndarray = state("fuel burnt this step", "kg")


@pytree_dataclass
class HPBalance:
    acc: gas.GasState = state("HP accumulator at the end of the step")
    acc_out: gas.GasOutputs = state("its outputs")
    res: gas.GasState = state("reservoir at the end of the step")
    res_out: gas.GasOutputs = state("its outputs")
    q_out: jnp.ndarray = state("net flow out of the HP node", "m^3/s")
    q_aux: jnp.ndarray = state("accessory motor flow while the engine is off", "m^3/s")
    p_relief: jnp.ndarray = state("relief-valve loss power", "W")


@pytree_dataclass
class Motion:
    """The vehicle step and the kinematic outputs the log reads (zero on the straight step)."""
    vehicle: object = state("veh.StraightState or veh.VehicleState")
    out: veh.VehicleOutputs = state("vehicle outputs")
    yaw: jnp.ndarray = state("yaw rate", "rad/s")
    vy: jnp.ndarray = state("lateral velocity", "m/s")
    x: jnp.ndarray = state("ground X", "m")
    y: jnp.ndarray = state("ground Y", "m")
    mz_wheel: jnp.ndarray = state("yaw moment of the wheel torques", "N m")
    side_slip: jnp.ndarray = state("body side-slip", "rad")
    ay: jnp.ndarray = state("lateral acceleration", "m/s^2")


# ---------------------------------------------------------------------------------------------- the protocol

def _arr(t, dtype):
    return jnp.asarray(t, dtype)


def has_pm(design: Design, groups: Groups, dtype):
    front = _arr(groups.is_front, dtype)
    return front * design.layout.front_driven + (1.0 - front) * design.layout.rear_driven


def prepare(design: Design, groups: Groups) -> HybridPrepared:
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
    return HybridPrepared(design=d, vehicle=pv, acc=acc, res=res, wheel_pm=pm.prepare(d.wheel_pm),
                          pump=pm.prepare(d.pump), oil_total=oil_total, m_eff=m_eff)


def initial_state(pp: HybridPrepared, groups: Groups, soc0, v0=0.0, dtype=jnp.float32) -> TruckState:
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
    return TruckState(vehicle=vs, x_pm=jnp.zeros((n,), dtype), x_pump=z,
                      engine=eng.initial_state(d.engine, dtype=dtype), acc=acc, res_dtemp=z,
                      driver=drv.initial_state(dtype), thermostat=power_management.initial_state(soc0, d.power, dtype),
                      q_pm=jnp.zeros((n,), dtype), q_pump=z, vsc=vsc_mod.initial_state(dtype, n),
                      clutch=jnp.asarray(has_pm(d, groups, dtype), dtype), clutch_idle=jnp.zeros((n,), dtype))


def _lp_state(pp: HybridPrepared, s: TruckState) -> gas.GasState:
    return gas.GasState(oil_volume=pp.oil_total - s.acc.oil_volume, dtemp=s.res_dtemp)


def summary(pp: HybridPrepared, s: TruckState) -> Summary:
    """SOC, HP pressure, energy available from both vessels against the wall, HP oil fraction of SOC 1."""
    d = pp.design
    acc = gas.observe(d.accumulator, pp.acc, s.acc)
    avail = gas.available_energy(d.accumulator, pp.acc, s.acc) + gas.available_energy(d.reservoir, pp.res,
                                                                                      _lp_state(pp, s))
    return Summary(soc=acc.soc, p_acc=acc.pressure, available_energy=avail,
                   oil_fraction=s.acc.oil_volume / pp.acc.oil_max)


def correction_efficiency(pp: HybridPrepared):
    """Engine efficiency at the threshold power on its min-BSFC line (charge-sustaining correction)."""
    d = pp.design
    fuel = interp(d.engine.line_fuel, d.power.p_threshold)
    return d.power.p_threshold / jnp.maximum(fuel * d.engine.lhv, _FUEL_POWER_FLOOR)


def default_soc(design):
    return design.power.soc_high


def stored_energy(pp: HybridPrepared, s: TruckState, groups: Groups):
    """Energy stored in the states (J): gas + foam internal energy of both vessels, vehicle and engine kinetic."""
    d = pp.design
    acc = gas.observe(d.accumulator, pp.acc, s.acc)
    res = gas.observe(d.reservoir, pp.res, _lp_state(pp, s))
    ke = (veh.kinetic_energy_straight(pp.vehicle, s.vehicle) if groups.straight
          else veh.kinetic_energy(pp.vehicle, s.vehicle))
    return acc.internal_energy + res.internal_energy + ke + 0.5 * d.engine.j_eq * s.engine.omega ** 2


def step(pp: HybridPrepared, s: TruckState, u: TruckInputs, dt, groups: Groups):
    """One fixed step of the whole truck. Returns ``(new_state, StepEnergy, StepLog)``."""
    wg = Wheels(front=_arr(groups.is_front, s.x_pump.dtype), mult=_arr(groups.multiplicity, s.x_pump.dtype),
                driven=has_pm(pp.design, groups, s.x_pump.dtype))
    nodes = hydraulic_nodes(pp, s)
    drive = driver(pp, s, u, nodes, wg, dt)
    # a hydrostatic stability controller keeps every machine engaged through a maneuver
    vsc_hold = 0.0 if groups.straight else vsc_mod.one_hot(pp.design.vsc.controller, len(vsc_mod.CONTROLLERS),
                                                          s.x_pump.dtype)[1]
    cmd = allocation_and_braking(pp, s, nodes, drive, wg, vsc_hold, dt)
    if not groups.straight:
        cmd = stability(pp, s, u, nodes, drive, cmd, wg, dt)
    wheels = wheel_machines(pp, s, nodes, cmd, wg, dt)
    engine = engine_and_pump(pp, s, u, nodes, drive, dt)
    hp = hp_balance(pp, s, nodes, cmd, wheels, engine, wg, dt)
    motion = vehicle(pp, s, u, wheels, cmd, groups, dt)
    energy, log = audit(pp, s, nodes, drive, cmd, wheels, engine, hp, motion, wg, dt)
    new = TruckState(vehicle=motion.vehicle, x_pm=wheels.x_pm, x_pump=engine.x_pump, engine=engine.engine,
                     acc=hp.acc, res_dtemp=hp.res.dtemp, driver=drive.driver, thermostat=engine.thermostat,
                     q_pm=wheels.q_w, q_pump=engine.q_p, vsc=cmd.vsc, clutch=cmd.engaged, clutch_idle=cmd.clutch_idle)
    return new, energy, log


# ------------------------------------------------------------------------------------------------ the stages

def hydraulic_nodes(pp: HybridPrepared, s: TruckState) -> Nodes:
    """Both vessels at the start of the step and the machines' port pressure differences (line drops at the
    previous step's flows)."""
    d = pp.design
    lp_state = _lp_state(pp, s)
    return nodes_at(pp, gas.observe(d.accumulator, pp.acc, s.acc), gas.observe(d.reservoir, pp.res, lp_state),
                    lp_state, s.q_pm, s.q_pump)


def nodes_at(pp: HybridPrepared, acc: gas.GasOutputs, res: gas.GasOutputs, lp_state: gas.GasState, q_pm,
             q_pump) -> Nodes:
    """The nodes at the vessels' outputs ``acc`` and ``res``, the line drops at the flows ``q_pm`` (per group) and
    ``q_pump``."""
    d = pp.design
    dp_node = acc.pressure - res.pressure
    drop_w = 2.0 * ln.pressure_drop(d.wheel_line, q_pm)       # HP + LP line, in the flow's direction
    drop_p = 2.0 * ln.pressure_drop(d.pump_line, q_pump)
    return Nodes(acc=acc, res=res, lp_state=lp_state, dp_node=dp_node, drop_w=drop_w, drop_p=drop_p,
                 dp_w=dp_node - drop_w, dp_p=dp_node - drop_p)


def driver(pp: HybridPrepared, s: TruckState, u: TruckInputs, nodes: Nodes, wg: Wheels, dt) -> Drive:
    """Trace following or a prescribed pedal; the pedal scales the drive capacity (>= 0) or 1 g of braking."""
    d, p_v = pp.design, pp.vehicle.params
    radius = p_v.tire.radius
    v = s.vehicle.vx
    t_pm_full, t_drive_max, t_brake_ref = drive_capacity(pp, nodes, wg)
    drv_state, pedal = driver_pedal(d.driver, s.driver, v, u.v_ref, u.v_ref_ahead, u.pedal, u.use_pedal, pp.m_eff,
                                    road_load(p_v.chassis, v), t_drive_max, t_brake_ref, radius, dt,
                                    u.freeze_pedal)
    t_total = jnp.where(pedal >= 0.0, pedal * t_drive_max, pedal * t_brake_ref)
    return Drive(driver=drv_state, pedal=pedal, t_total=t_total, t_pm_full=t_pm_full)


def drive_capacity(pp: HybridPrepared, nodes: Nodes, wg: Wheels):
    """``(t_pm_full, t_drive_max, t_brake_ref)``: the ideal x = 1 P/M torque per group at the port pressure, the
    truck's drive capacity at the wheels (faded as the accumulator empties, so it never runs dry) and the pedal's
    braking reference (pedal -1: 1 g), N m."""
    d, p_v = pp.design, pp.vehicle.params
    gear, eta_g = p_v.wheel.gear_ratio, p_v.wheel.gear_efficiency
    t_pm_full = pp.wheel_pm.d * jnp.maximum(nodes.dp_w, 0.0)
    drive_fade = smooth_step(nodes.acc.soc, 0.0, d.allocation.drive_soc_fade)
    t_drive_max = jnp.sum(wg.mult * wg.driven * gear * eta_g * t_pm_full) * drive_fade
    return t_pm_full, t_drive_max, p_v.chassis.mass * p_v.chassis.g * p_v.tire.radius


def _pm_command(pp: HybridPrepared, s: TruckState, t_wheel, dp_w, driven):
    """(shaft torque command, displacement command) of the wheel P/Ms for wheel torques ``t_wheel``."""
    p_v = pp.vehicle.params
    gear, eta_g = p_v.wheel.gear_ratio, p_v.wheel.gear_efficiency
    omega_w = s.vehicle.omega
    motoring = t_wheel * omega_w >= 0.0
    t_cmd = jnp.where(motoring, t_wheel / (gear * eta_g), t_wheel * eta_g / gear)
    return t_cmd, pm.x_for_torque(pp.design.wheel_pm, t_cmd, gear * omega_w, dp_w, prepared=pp.wheel_pm) * driven


def _split(pp: HybridPrepared, drive: Drive, wg: Wheels, engaged, regen_cap, availability):
    """(P/M wheel torque, friction torque) per group: the drive on the fixed split among the engaged machines,
    braking hydraulic first within their regeneration capacity and its fades, friction for the rest."""
    a = pp.design.allocation
    weights = alloc.drive_weights(a.drive_split_front, wg.front, engaged, wg.mult)
    regen, friction = alloc.blend_braking(a, jnp.minimum(drive.t_total, 0.0), regen_cap * engaged, wg.front, wg.mult,
                                          availability)
    return jnp.maximum(drive.t_total, 0.0) * weights + regen, friction


def allocation_and_braking(pp: HybridPrepared, s: TruckState, nodes: Nodes, drive: Drive, wg: Wheels, vsc_hold,
                           dt) -> Commands:
    """Which machines are engaged (:mod:`hydrojax.control.engagement`), then the drive torque on the fixed split among
    them and braking hydraulic first (within their regeneration capacity and its fades), friction for the rest."""
    d, p_v = pp.design, pp.vehicle.params
    gear, eta_g = p_v.wheel.gear_ratio, p_v.wheel.gear_efficiency
    v = s.vehicle.vx
    acc = nodes.acc
    regen_cap = wg.driven * gear * drive.t_pm_full / eta_g
    availability = (smooth_step(v, 0.5 * d.allocation.regen_v_min, d.allocation.regen_v_min)
                    * (1.0 - smooth_step(acc.soc, d.allocation.regen_soc_max - 0.02, d.allocation.regen_soc_max))
                    * (1.0 - smooth_step(acc.pressure, d.accumulator.p_max - 2.0 * d.accumulator.relief_band,
                                         d.accumulator.p_max)))
    t_all, _ = _split(pp, drive, wg, wg.driven, regen_cap, availability)       # every machine engaged
    primary, _ = eg.axles(wg.front, wg.driven)
    want = eg.wanted(d.allocation, s.clutch, wg.front, wg.driven, v, jnp.maximum(drive.t_total, 0.0),
                     jnp.abs(jnp.sum(wg.mult * t_all)), jnp.sum(wg.mult * primary * gear * drive.t_pm_full),
                     _loss_minimising(pp, s, t_all, wg, nodes.dp_w))
    engaged, idle, engaging = eg.latch(d.allocation, s.clutch, s.clutch_idle, jnp.maximum(want, vsc_hold * wg.driven),
                                       wg.driven, dt)
    t_wheel_pm, friction = _split(pp, drive, wg, engaged, regen_cap, availability)
    spin_up = eg.spin_up_energy(engaging, wg.mult, p_v.wheel.pm_inertia, gear * s.vehicle.omega)
    zero = jnp.zeros_like(v)
    return Commands(t_wheel_pm=t_wheel_pm, friction=friction, engaged=engaged, clutch_idle=idle, engaging=engaging,
                    spin_up=spin_up, regen_cap=regen_cap * engaged, availability=availability, vsc=s.vsc,
                    yaw_ref=zero, mz_cmd=zero)


def _loss_minimising(pp: HybridPrepared, s: TruckState, t_wheel_pm, wg: Wheels, dp_w):
    """The loss-minimising engagement's mask: the same total P/M wheel torque on the fixed split (both axles), on the
    front machines alone or on the rear machines alone, whichever costs least at this step (at light load fewer
    machines at higher x run more efficiently); none when no P/M torque is asked. The cost of a candidate is its
    machines' loss power plus the spin-up energy of the machines it would engage spread over ``clutch_dwell``, less
    ``switch_margin`` for the candidate wanted now (hysteresis: near-equal candidates do not alternate). Candidates a
    machine could not deliver (beyond 95 % of its x = 1 torque) are excluded; both axles always qualify."""
    a = pp.design.allocation
    front, mult, driven = wg.front, wg.mult, wg.driven
    omega_pm = pp.vehicle.params.wheel.gear_ratio * s.vehicle.omega
    total = jnp.sum(mult * t_wheel_pm)
    masks = [driven, front * driven, (1.0 - front) * driven, jnp.zeros_like(driven)]
    # each group carries either its fixed-split share (both axles) or its axle's whole share (its axle alone): two
    # machine evaluations per group serve the three candidates
    n_axle = jnp.where(front > 0.5, jnp.sum(mult * masks[1]), jnp.sum(mult * masks[2]))
    t_alone = total * driven / jnp.maximum(n_axle, 1.0)
    t_full = pp.wheel_pm.d * jnp.maximum(dp_w, 0.0)
    group_loss, fits = [], []
    for t in (t_wheel_pm, t_alone):
        t_cmd, x = _pm_command(pp, s, t, dp_w, driven)
        out = pm.evaluate(pp.design.wheel_pm, x, omega_pm, dp_w, prepared=pp.wheel_pm)
        group_loss.append(mult * out.p_loss * driven)
        fits.append((jnp.abs(t_cmd) <= 0.95 * t_full) | (driven < 0.5))

    def alone(mask):
        ok = jnp.all(fits[1] | (mask < 0.5)) & (jnp.sum(mask) > 0.0)
        return jnp.where(ok, jnp.sum(group_loss[1] * mask), jnp.inf)

    losses = [jnp.sum(group_loss[0]), alone(masks[1]), alone(masks[2]),
              jnp.where(jnp.abs(total) < 1.0, 0.0, jnp.inf)]                # none engaged
    wanted_now = s.clutch * (s.clutch_idle <= 0.0)
    costs = []
    for loss, mask in zip(losses, masks):
        spin = eg.spin_up_energy(mask * (1.0 - s.clutch), mult, pp.vehicle.params.wheel.pm_inertia, omega_pm)
        same = jnp.all(mask == wanted_now)
        costs.append((loss + spin / jnp.maximum(a.clutch_dwell, 0.1)) * jnp.where(same, 1.0 - a.switch_margin, 1.0))
    return jnp.stack(masks)[jnp.argmin(jnp.stack(costs))]


def _vsc_limits(omega, motor_cap, pump_cap):
    """(t_hi, t_lo): wheel-torque limits of a VSC correction. A torque along the wheel's rotation motors (drawn from
    the accumulator, so within the drive's SOC fade: it never runs dry), one against it pumps (within the
    regeneration capacity); a wheel turning backwards, as in a spin, swaps the two."""
    forward = omega >= 0.0
    return jnp.where(forward, motor_cap, pump_cap), -jnp.where(forward, pump_cap, motor_cap)


def stability(pp: HybridPrepared, s: TruckState, u: TruckInputs, nodes: Nodes, drive: Drive, cmd: Commands, wg: Wheels,
              dt) -> Commands:
    """Yaw-rate stability control on the full step (SPEC §4): the reference, the PID moment, then either the
    hydrostatic distribution on the wheel P/M torques (wheel torque, N m) or the brake-based ESC on the friction
    brakes, by the design's ``vsc.controller`` (0 none, 1 hydrostatic, 2 brakes; blended by exact 0/1 weights).
    Measurements are the start-of-step states; normal loads the vehicle model's from the last accelerations."""
    d, pv, vs = pp.design, pp.vehicle, s.vehicle
    p, cp, tp, cd = d.vsc, pv.params.chassis, pv.params.tire, pv.chassis
    gear, eta_g = pv.params.wheel.gear_ratio, pv.params.wheel.gear_efficiency
    # the VSC's motoring fades out earlier than the drive's (from 3x to 1x the drive fade SOC), leaving room for the
    # actuator lag: a spinning truck's backward-turning wheels must not run the accumulator dry
    f = d.allocation.drive_soc_fade
    vsc_fade = smooth_step(nodes.acc.soc, f, 3.0 * f)
    t_hi, t_lo = _vsc_limits(vs.omega, wg.driven * gear * eta_g * drive.t_pm_full * vsc_fade,
                             cmd.regen_cap * cmd.availability)
    t_wheel, mu = cmd.t_wheel_pm, tp.mu_road
    r_ref = vsc_mod.reference_yaw_rate(p, vs.vx, u.steer, cp.wheelbase, mu, cp.g)
    mode = vsc_mod.one_hot(p.controller, len(vsc_mod.CONTROLLERS), t_wheel.dtype)
    new, mz = vsc_mod.pid_step(p, s.vsc, r_ref - vs.r, vs.vx, dt)
    mz = mz * (1.0 - mode[0])
    fz = ch.normal_loads(cd, vs.ax, vs.ay)
    fy = cp.mass * vs.ay * fz / jnp.maximum(jnp.sum(fz), 1.0)
    reserve = vsc_mod.friction_reserve(p, fz, fy, mu)
    t_hyd = vsc_mod.distribute(p, mz * mode[1], t_wheel, reserve, t_lo, t_hi, cd.track, tp.radius,
                               has_pm(d, FULL, t_wheel.dtype))
    ang = veh.wheel_angles(pv, vs, u.steer, dt)
    vx_b, vy_b = ch.wheel_velocities(cd, vs.vx, vs.vy, vs.r)
    vx_w, vy_w = ch.to_wheel_frame(vx_b, vy_b, jnp.cos(ang), jnp.sin(ang))
    kappa, _ = ty.slip(vx_w, vy_w, vs.omega, tp.radius, tp.v_eps)
    t_esc = vsc_mod.brake_modulator(p, s.vsc.brake, vsc_mod.brake_esc(p, mz, vs.r, kappa, reserve, cd.track,
                                                                     tp.radius) * mode[2], dt)
    new = new.replace(brake=t_esc)
    t_hyd = t_wheel + vsc_mod.slip_release(p, t_hyd - t_wheel, kappa)
    t_hyd = jnp.where(mode[1] > 0.5, t_hyd, t_wheel)
    return cmd.replace(t_wheel_pm=t_hyd, friction=cmd.friction + t_esc, vsc=new, yaw_ref=r_ref, mz_cmd=mz)


def wheel_machines(pp: HybridPrepared, s: TruckState, nodes: Nodes, cmd: Commands, wg: Wheels, dt) -> WheelMachines:
    """Displacement commands through the actuator lag; the machines at start-of-step speeds and port pressures."""
    d = pp.design
    _, x_cmd = _pm_command(pp, s, cmd.t_wheel_pm, nodes.dp_w, cmd.engaged)    # disengaged: stroke back to 0
    x_pm = pm.actuator_step(d.wheel_pm, s.x_pm, x_cmd, dt) * wg.driven
    return machines_at(pp, x_pm, pp.vehicle.params.wheel.gear_ratio * s.vehicle.omega, nodes, cmd, wg)


def machines_at(pp: HybridPrepared, x_pm, omega_pm, nodes: Nodes, cmd: Commands, wg: Wheels) -> WheelMachines:
    """The wheel machines at displacement ``x_pm`` and shaft speed ``omega_pm`` (per group), the port pressures of
    ``nodes``: flows, torques and losses of the engaged ones."""
    d = pp.design
    wpm = pm.evaluate(d.wheel_pm, x_pm, omega_pm, nodes.dp_w, prepared=pp.wheel_pm)
    parts = pm.loss_parts(d.wheel_pm, x_pm, omega_pm, nodes.dp_w, prepared=pp.wheel_pm)
    on = wg.mult * cmd.engaged
    parts = parts.replace(**{f: jnp.sum(on * getattr(parts, f)) for f in pm.LossParts.__dataclass_fields__})
    return WheelMachines(x_pm=x_pm, out=wpm, q_w=wpm.q_hp * cmd.engaged, t_pm=wpm.t_shaft * cmd.engaged,
                         loss_w=wpm.p_loss * cmd.engaged, parts=parts)


def engine_and_pump(pp: HybridPrepared, s: TruckState, u: TruckInputs, nodes: Nodes, drive: Drive, dt) -> EnginePump:
    """Power management (thermostat, kick-down), the engine's on/off latch and starts, its operating point and speed
    control through the pump displacement, the pump, and the engine speed over the step."""
    d = pp.design
    e = d.engine
    dp_p = nodes.dp_p
    t_pump_max, omega_max = eng.pump_limits(e, d.pump.displacement, dp_p, d.pump.speed_rated)
    power_max = eng.max_power(e, t_pump_max, omega_max)
    power_demand = jnp.maximum(drive.t_total * s.vehicle.vx / pp.vehicle.params.tire.radius, 0.0) + e.accessory_power
    # kick-down only from a prescribed full pedal: the cycle driver floors the pedal at brisk launches where the
    # wheel torque is pressure-limited, and a start there buys nothing
    thermostat, request, power_cmd = power_management.step(d.power, s.thermostat, nodes.acc.soc,
                                                           drive.pedal * u.use_pedal, power_demand, power_max)
    request, power_cmd = prescribed(request, power_cmd, u.engine_power, power_max)
    es, started, _ = eng.on_off_step(e, s.engine, request, dt)
    crank = eng.cranking(e, es)          # on, but no torque and no map fuel yet
    start_fuel, start_acc, start_loss = eng.start_cost(e, started, s.engine.omega)
    on = es.on
    omega_des, torque_des, _, _ = eng.operating_point(e, power_cmd, t_pump_max, omega_max, power_max)
    omega_des = jnp.where(on > 0.5, jnp.maximum(omega_des, e.omega_idle), es.omega)
    torque_brake, torque_shaft = eng.shaft_torque(e, on, es.omega, torque_des * on, crank)
    ratio = e.pump_drive_ratio
    x_p_cmd, es = eng.speed_control(e, es, omega_des, torque_shaft, ratio * pp.pump.d * jnp.maximum(dp_p, 0.0), dt,
                                    crank=crank)
    fire = on * (1.0 - crank)
    x_pump = pm.actuator_step(d.pump, s.x_pump, x_p_cmd, dt) * fire
    pmp = pm.evaluate(d.pump, -x_pump, ratio * es.omega, dp_p, prepared=pp.pump)
    q_p = pmp.q_hp * fire      # isolated while off or cranking; firing at x ~ 0 its small leakage may run back
    t_load = -ratio * pmp.t_shaft * fire                         # pump load on the crank
    omega_e_new = eng.speed_step(e, es.omega, torque_shaft, t_load, dt, crank=crank)
    omega_e_mid = 0.5 * (es.omega + omega_e_new)
    fuel = eng.fuel_rate(e, omega_e_mid, torque_brake, on, crank) * dt + start_fuel
    return EnginePump(thermostat=thermostat, power_cmd=power_cmd, engine=es.replace(omega=omega_e_new), started=started,
                      start_fuel=start_fuel, start_acc=start_acc, start_loss=start_loss, on=on,
                      torque_brake=torque_brake, torque_shaft=torque_shaft, x_pump=x_pump, out=pmp, q_p=q_p,
                      t_load=t_load, omega_mid=omega_e_mid, firing=fire, fuel=fuel)


def hp_balance(pp: HybridPrepared, s: TruckState, nodes: Nodes, cmd: Commands, wheels: WheelMachines,
               engine: EnginePump, wg: Wheels, dt) -> HPBalance:
    """The HP node's flows (machines, the accessory motor while the engine is off, engine starts and machine spin-ups,
    relief) and both vessels over the step."""
    d = pp.design
    dp_safe = jnp.maximum(nodes.dp_node, 1e5)
    q_aux = (1.0 - engine.firing) * d.engine.accessory_power / (dp_safe * d.hydraulics.accessory_motor_efficiency)
    q_start = (engine.start_acc + cmd.spin_up) / (dp_safe * dt)
    q_relief, p_relief = gas.relief(d.accumulator, pp.acc, nodes.acc.pressure, nodes.res.pressure)
    q_out = jnp.sum(wg.mult * wheels.q_w) + engine.q_p + q_aux + q_start + q_relief
    acc_new, acc_out = gas.step(d.accumulator, pp.acc, s.acc, -q_out, dt)
    res_new, res_out = gas.step(d.reservoir, pp.res, nodes.lp_state, q_out, dt,
                                oil_volume_new=pp.oil_total - acc_new.oil_volume)
    return HPBalance(acc=acc_new, acc_out=acc_out, res=res_new, res_out=res_out, q_out=q_out, q_aux=q_aux,
                     p_relief=p_relief)


def vehicle(pp: HybridPrepared, s: TruckState, u: TruckInputs, wheels: WheelMachines, cmd: Commands, groups: Groups,
            dt) -> Motion:
    """The vehicle step (straight-line reduction or full 7-DOF) under the P/M shaft and friction brake torques."""
    v = s.vehicle.vx
    zero = jnp.zeros_like(v)
    if groups.straight:
        vin = veh.StraightInputs(t_pm=wheels.t_pm, brake=cmd.friction)
        vs, vo = veh.vehicle_step_straight(pp.vehicle, s.vehicle, vin, dt)
        return Motion(vehicle=vs, out=vo, yaw=zero, vy=zero, x=vs.x, y=zero, mz_wheel=zero, side_slip=zero, ay=zero)
    vin = veh.VehicleInputs(steer=u.steer, t_pm=wheels.t_pm, brake=cmd.friction)
    vs, vo = veh.vehicle_step(pp.vehicle, s.vehicle, vin, dt)
    mz_wheel = jnp.sum(vsc_mod.arms(pp.vehicle.chassis.track) * (vo.t_gear - vo.t_brake)) / pp.vehicle.params.tire.radius
    side_slip = jnp.arctan(vs.vy / jnp.maximum(jnp.abs(vs.vx), 0.5))
    return Motion(vehicle=vs, out=vo, yaw=vs.r, vy=vs.vy, x=vs.x, y=vs.y, mz_wheel=mz_wheel, side_slip=side_slip,
                  ay=vo.ay)


def audit(pp: HybridPrepared, s: TruckState, nodes: Nodes, drive: Drive, cmd: Commands, wheels: WheelMachines,
          engine: EnginePump, hp: HPBalance, motion: Motion, wg: Wheels, dt) -> tuple[StepEnergy, StepLog]:
    """The energy of every audit term over the step, and the step's log."""
    e, mult, on, vo = pp.design.engine, wg.mult, engine.on, motion.out
    pmp, wpm = engine.out, wheels.out
    fuel = engine.fuel
    fuel_energy = fuel * e.lhv
    crank_work = engine.torque_shaft * engine.omega_mid * dt          # delivered to the pump (and the shaft's KE)
    acc_crank = engine.firing * (engine.torque_brake - engine.torque_shaft) * engine.omega_mid * dt
    # The engine's audit does not take the counted fuel: it integrates the map itself at the step's operating point
    # (interp of the fuel map, not eng.fuel_rate) while firing, plus the start fuel of the starts, so an error in the
    # fuel counting (rate, masking, start fuel) shows as its own residual, fuel - fuel_map - start_fuel.
    fuel_map = engine.firing * interp(e.fuel_map, engine.omega_mid, jnp.maximum(engine.torque_brake, 0.0)) * dt
    start_fuel = engine.started * e.start_fuel
    line = jnp.sum(mult * wheels.q_w * nodes.drop_w) + engine.q_p * nodes.drop_p
    # The machines' flows use start-of-step speeds, the shafts mid-step ones (exact kinetic energy): the difference is
    # a numerical term of the explicit coupling, reported (audit residual includes it), not hidden in a loss.
    pm_shaft_start = jnp.sum(mult * wpm.p_shaft * cmd.engaged)
    mismatch = ((engine.t_load * engine.omega_mid - (-pmp.p_shaft * engine.firing)) - (vo.p_pm - pm_shaft_start)) * dt
    regen_e = jnp.sum(mult * jnp.maximum(-wheels.q_w, 0.0) * nodes.dp_w) * dt
    en = step_energy(
        fuel=fuel, fuel_energy=fuel_energy, engine_loss=(fuel_map + start_fuel) * e.lhv - crank_work - acc_crank,
        fuel_map=fuel_map, start_fuel=start_fuel, crank_work=crank_work + acc_crank,
        accessories=acc_crank + hp.q_aux * nodes.dp_node * dt, start_loss=engine.start_loss,
        pump_loss=pmp.p_loss * engine.firing * dt, pump_out=-engine.q_p * nodes.dp_p * dt,
        pm_loss=jnp.sum(mult * wheels.loss_w) * dt, line_loss=line * dt, relief_loss=hp.p_relief * dt,
        gear_loss=vo.p_gear_loss * dt, brake=vo.p_brake * dt, tyre_slip=vo.p_slip * dt, rolling=vo.p_rolling * dt,
        aero=vo.p_aero * dt, grade=vo.p_grade * dt, heat_wall=hp.acc_out.heat_to_wall + hp.res_out.heat_to_wall,
        regen=regen_e, mismatch=mismatch, starts=engine.started, engine_on_time=on * dt,
        distance=motion.vehicle.x - s.vehicle.x, engagement_loss=cmd.spin_up,
        pm_viscous=wheels.parts.viscous * dt, pm_coulomb=wheels.parts.coulomb * dt,
        pm_churning=wheels.parts.churning * dt, pm_leakage=wheels.parts.leakage * dt,
        pm_compressibility=wheels.parts.compressibility * dt,
        pm_loss_front=jnp.sum(wg.front * mult * wheels.loss_w) * dt,
        engagements=0.5 * jnp.sum(mult * cmd.engaging),
        front_engaged_time=jnp.max(wg.front * cmd.engaged) * dt,
        rear_engaged_time=jnp.max((1.0 - wg.front) * cmd.engaged) * dt)
    acc_out = hp.acc_out
    log = step_log(
        len(wg.mult), speed=motion.vehicle.vx, soc=acc_out.soc, soc_pressure=acc_out.soc_pressure,
        p_acc=acc_out.pressure, p_res=hp.res_out.pressure, t_gas=acc_out.temperature, engine_on=on,
        engine_speed=engine.engine.omega, engine_torque=engine.torque_brake,
        engine_power=engine.torque_brake * engine.omega_mid, engine_power_cmd=engine.power_cmd * on,
        acc_power=-hp.q_out * nodes.acc.pressure, pedal=drive.pedal, pm_torque=wheels.t_pm, x_pm=wheels.x_pm,
        brake_torque=vo.t_brake, yaw_rate=motion.yaw, lateral_velocity=motion.vy, x=motion.x, y=motion.y,
        yaw_ref=cmd.yaw_ref, mz_cmd=cmd.mz_cmd, mz_wheel=motion.mz_wheel, mz_tyre=motion.out.mz_fx,
        side_slip=motion.side_slip,
        lifted=vo.lifted, lateral_acceleration=motion.ay)
    return en, log


# -------------------------------------------------------------------------------------------------- the model

class HybridModel(Model):
    """The series hydraulic hybrid (:class:`hydrojax.design.Design`)."""
    name = "hybrid"
    design_type = Design
    has_storage = True
    prepare = staticmethod(prepare)
    initial_state = staticmethod(initial_state)
    step = staticmethod(step)
    stored_energy = staticmethod(stored_energy)
    summary = staticmethod(summary)
    correction_efficiency = staticmethod(correction_efficiency)
    default_soc = staticmethod(default_soc)
    stack = staticmethod(stack_designs)

    @staticmethod
    def limits(design: Design, dtype) -> StorageLimits:
        return StorageLimits(p_max=jnp.asarray(design.accumulator.p_max, dtype),
                             p_lp_precharge=jnp.asarray(design.reservoir.p_precharge, dtype))


HYBRID = HybridModel()
