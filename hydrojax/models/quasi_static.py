"""The series hydraulic hybrid, quasi-static: drive cycles and acceleration runs at steps of 0.1-1 s (docs/model.md
section 25).

Forward-facing like FASTSim: each step the driver asks for the wheel torque that puts the truck on the trace at the
step's end (or the prescribed pedal's share of the drive capacity); what the machines, the pressure and the tyres can
give limits it, and the speed falls behind the trace where it is limited (the EPA trace rule then flags the run).
Everything else is the dynamic model's own stages and component functions (:mod:`.hybrid`): the hydraulic nodes
with their line drops, allocation, engagement and braking blend, the wheel machines (``pump_motor.evaluate``),
power management and the engine's on/off latch, start costs, crank delay and min-BSFC operating point, the HP node
balance with both vessels' exact thermal relaxation (``gas_accumulator.step``), and the energy audit. Where the
dynamic model integrates a fast state, this one takes its steady value and books its energy:

- wheel spin: the wheels roll at the predicted mid-step speed with the steady slip of their tyre force
  (:func:`hydrojax.vehicle.steady_wheel_speed`), the slip power booked as ``tyre_slip``;
- displacement actuators: at their commands (no lag);
- engine speed: on the speed controller's reference (its PI's steady state), the pump taking the torque the shaft
  does not need to follow it;
- the machines see the predicted mid-step speed; the difference between the shaft power at the predicted and at the
  achieved speed is the audit's ``mismatch`` (zero wherever the truck is on the trace).

Straight road only (cycles, acceleration); maneuvers need the dynamic model. Batching, scan and metrics are
:mod:`hydrojax.simulate`'s: run it with ``model=QUASI_STATIC`` and a long ``dt``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import vehicle as veh
from ..components import engine as eng
from ..components import pump_motor as pm
from ..control.driver import road_load
from ..control import power_management
from ..control.power_management import prescribed
from ..numerics import lag_step
from ..params import pytree_dataclass, state
from . import hybrid as hy
from .base import Groups, TruckInputs

__all__ = ["QuasiStaticModel", "QUASI_STATIC", "DT", "DEFAULT_DT_QS", "default_dt", "step"]

# s, per scenario kind: the steps of the agreement evidence (reports/fidelity.md: over 256 sweep designs, 0.25 s keeps
# 97 % of the combined label MPGs within 1 % of the dynamic model's, 0.5 s 85 %). Acceleration runs are short and
# their launch (engine spin-up, pressure build-up) needs the finer step for 0-60 within 2 %.
DT = {"cycle": 0.25, "acceleration": 0.1}
DEFAULT_DT_QS = DT["cycle"]


def default_dt(scenario) -> float:
    """The quasi-static step for ``scenario`` (:data:`DT` by its kind)."""
    if scenario.kind not in DT:
        raise ValueError(f"the quasi-static model runs cycles and acceleration runs, not {scenario.kind!r}")
    return DT[scenario.kind]


def demand(pp: hy.HybridPrepared, s: hy.TruckState, u: TruckInputs, nodes: hy.Nodes, wg: hy.Wheels, dt):
    """``(Drive, v_end)``: the wheel torque that reaches the trace at the step's end against the road load at the
    mid-step speed (or the prescribed pedal's share), as a pedal of the drive capacity or of 1 g of braking; and the
    end speed it predicts (the trace where the pedal is within its stops)."""
    p_v = pp.vehicle.params
    radius, v = p_v.tire.radius, s.vehicle.vx
    t_pm_full, t_drive_max, t_brake_ref = hy.drive_capacity(pp, nodes, wg)
    v_ref = jnp.maximum(u.v_ref, 0.0)
    t_dem = (pp.m_eff * (v_ref - v) / dt + road_load(p_v.chassis, 0.5 * (v + v_ref))) * radius
    raw = jnp.where(t_dem >= 0.0, t_dem / jnp.maximum(t_drive_max, 1.0), t_dem / t_brake_ref)
    prescribed = u.use_pedal > 0.5
    pedal = jnp.where(prescribed, u.pedal, jnp.clip(raw, -1.0, 1.0))
    t_total = jnp.where(pedal >= 0.0, pedal * t_drive_max, pedal * t_brake_ref)
    limited = prescribed | (jnp.abs(raw) > 1.0)
    v_lim = v + dt * (t_total / radius - road_load(p_v.chassis, v)) / pp.m_eff
    v_end = jnp.maximum(jnp.where(limited, v_lim, v_ref), 0.0)
    drv = s.driver.replace(pedal=pedal)
    return hy.Drive(driver=drv, pedal=pedal, t_total=t_total, t_pm_full=t_pm_full), v_end


def engine(pp: hy.HybridPrepared, s: hy.TruckState, u: TruckInputs, nodes: hy.Nodes, drive: hy.Drive, v_mid,
           dt) -> hy.EnginePump:
    """The engine over the step, its pump not yet placed (see :func:`pump_at`). Power management, the on/off latch,
    starts and crank delay as the dynamic model. The speed follows the operating point's through the speed
    controller's reference filter (``tau_ref``, exact first-order step; the dynamic model's PI holds the speed on that
    reference), spins down under ``drag_off`` when off and is held while cranking. Torques at the mid-step speed, so
    the shaft's kinetic energy balances exactly."""
    d = pp.design
    e = d.engine
    t_pump_max, omega_max = eng.pump_limits(e, d.pump.displacement, nodes.dp_p, d.pump.speed_rated)
    power_max = eng.max_power(e, t_pump_max, omega_max)
    power_demand = jnp.maximum(drive.t_total * v_mid / pp.vehicle.params.tire.radius, 0.0) + e.accessory_power
    thermostat, request, power_cmd = power_management.step(d.power, s.thermostat, nodes.acc.soc,
                                                           drive.pedal * u.use_pedal, power_demand, power_max)
    request, power_cmd = prescribed(request, power_cmd, u.engine_power, power_max)
    es, started, _ = eng.on_off_step(e, s.engine, request, dt)
    crank = eng.cranking(e, es)
    start_fuel, start_acc, start_loss = eng.start_cost(e, started, s.engine.omega)
    on = es.on
    fire = on * (1.0 - crank)
    omega_des, torque_des, _, _ = eng.operating_point(e, power_cmd, t_pump_max, omega_max, power_max)
    w0 = es.omega                                           # after a start's spin-up to idle
    # on the reference, but no faster than the engine's own shaft torque can spin the shaft up (with the pump at
    # zero displacement: a small engine pump at low pressure asks for high speeds the shaft reaches only slowly)
    _, t_free = eng.shaft_torque(e, on, w0, torque_des * on, crank)
    w_fire = jnp.minimum(lag_step(w0, jnp.maximum(omega_des, e.omega_idle), e.tau_ref, dt, jnp.inf),
                         w0 + dt * jnp.maximum(t_free, 0.0) / e.j_eq)
    w_off = eng.speed_step(e, w0, -e.drag_off, 0.0, dt)
    w_pred = jnp.where(fire > 0.5, w_fire, jnp.where(on > 0.5, w0, w_off))
    w_mid = 0.5 * (w0 + w_pred)
    torque_brake, torque_shaft = eng.shaft_torque(e, on, w_mid, torque_des * on, crank)
    spin = e.j_eq * (w_pred - w0) / dt                      # the torque that spins the shaft as predicted
    torque_shaft = jnp.where(on > 0.5, torque_shaft, spin)  # off: the drag that stops it, exactly
    fuel = eng.fuel_rate(e, w_mid, torque_brake, on, crank) * dt + start_fuel
    zero = jnp.zeros_like(w0)
    return hy.EnginePump(thermostat=thermostat, power_cmd=power_cmd, engine=es.replace(omega=w_pred, omega_ref=w_pred),
                         started=started, start_fuel=start_fuel, start_acc=start_acc, start_loss=start_loss, on=on,
                         torque_brake=torque_brake, torque_shaft=torque_shaft, x_pump=zero,
                         out=pm.evaluate(d.pump, zero, zero, zero, prepared=pp.pump), q_p=zero, t_load=zero,
                         omega_mid=w_mid, firing=fire, fuel=fuel)


def pump_at(pp: hy.HybridPrepared, ep: hy.EnginePump, nodes: hy.Nodes, dt) -> hy.EnginePump:
    """The engine pump at the port pressure of ``nodes``: it takes what the shaft gives beyond the spin-up torque
    ``J dw/dt`` (displacement by :func:`hydrojax.components.pump_motor.x_for_torque`); where it cannot (displacement
    at a stop) the shaft speeds up by the balance instead, the difference the audit's ``mismatch``."""
    d = pp.design
    e = d.engine
    ratio, fire, w_mid = e.pump_drive_ratio, ep.firing, ep.omega_mid
    w0 = 2.0 * w_mid - ep.engine.omega
    spin = e.j_eq * (ep.engine.omega - w0) / dt
    t_pump = -(ep.torque_shaft - spin) / ratio
    x_pump = -pm.x_for_torque(d.pump, t_pump, ratio * w_mid, nodes.dp_p, prepared=pp.pump)
    x_pump = jnp.clip(x_pump, 0.0, 1.0) * fire
    pmp = pm.evaluate(d.pump, -x_pump, ratio * w_mid, nodes.dp_p, prepared=pp.pump)
    t_load = -ratio * pmp.t_shaft * fire
    w_new = jnp.where(fire > 0.5, eng.speed_step(e, w0, ep.torque_shaft, t_load, dt), ep.engine.omega)
    return ep.replace(engine=ep.engine.replace(omega=w_new, omega_ref=w_new), x_pump=x_pump, out=pmp,
                      q_p=pmp.q_hp * fire, t_load=t_load)


@pytree_dataclass
class Controls:
    """What the controllers decide at the start of the step (at its start pressures)."""
    drive: hy.Drive = state("the driver's demand")
    v_mid: jnp.ndarray = state("predicted mid-step speed", "m/s")
    omega_w: jnp.ndarray = state("wheel spin speed per group at the predicted speed, steady slip", "rad/s")
    cmd: hy.Commands = state("allocation, engagement and braking")
    engine: hy.EnginePump = state("the engine over the step, its pump not yet placed")


def controls(pp: hy.HybridPrepared, s: hy.TruckState, u: TruckInputs, nodes: hy.Nodes, wg: hy.Wheels, dt) -> Controls:
    """The driver's demand and the speed it predicts, allocation and braking at the predicted mid-step speed, the
    wheels' steady slip, and the engine."""
    radius = pp.vehicle.params.tire.radius
    drive, v_end = demand(pp, s, u, nodes, wg, dt)
    v = s.vehicle.vx
    v_mid = 0.5 * (v + v_end)
    rolling = s.vehicle.replace(vx=v_mid, omega=jnp.zeros_like(s.vehicle.omega) + v_mid / radius)
    cmd = hy.allocation_and_braking(pp, s.replace(vehicle=rolling), nodes, drive, wg, 0.0, dt)
    omega_w, _, _, _ = veh.steady_wheel_speed(pp.vehicle, v_mid, (cmd.t_wheel_pm - cmd.friction) / radius,
                                              (v_end - v) / dt)
    return Controls(drive=drive, v_mid=v_mid, omega_w=omega_w, cmd=cmd,
                    engine=engine(pp, s, u, nodes, drive, v_mid, dt))


def hydraulics(pp: hy.HybridPrepared, s: hy.TruckState, c: Controls, nodes: hy.Nodes, wg: hy.Wheels, v_mid, omega_w,
               dt):
    """``(wheels, engine, hp, vehicle state, vehicle outputs)``: the machines placed for the controls' torques at the
    pressures of ``nodes`` and the mid-step speeds ``v_mid``, ``omega_w``, the HP node balance, and the vehicle over
    the step under those torques."""
    at_speed = s.replace(vehicle=s.vehicle.replace(vx=v_mid, omega=omega_w))
    _, x_pm = hy._pm_command(pp, at_speed, c.cmd.t_wheel_pm, nodes.dp_w, c.cmd.engaged)
    wheels = hy.machines_at(pp, x_pm * wg.driven, pp.vehicle.params.wheel.gear_ratio * omega_w, nodes, c.cmd, wg)
    ep = pump_at(pp, c.engine, nodes, dt)
    hp = hy.hp_balance(pp, s, nodes, c.cmd, wheels, ep, wg, dt)
    vs, steady = veh.vehicle_step_steady(pp.vehicle, s.vehicle, veh.StraightInputs(t_pm=wheels.t_pm,
                                                                                    brake=c.cmd.friction),
                                         omega_w, v_mid, dt)
    return wheels, ep, hp, vs, steady


def step(pp: hy.HybridPrepared, s: hy.TruckState, u: TruckInputs, dt, groups: Groups):
    """One quasi-static step of the straight truck: ``(new_state, StepEnergy, StepLog)``.

    The controllers decide at the start-of-step pressures (as the dynamic model's sample them); the hydraulics and
    the vehicle run twice (predictor-corrector): at the start pressures and the driver's predicted speed, then at
    the mid-step pressures, the line drops at the first flows and the speed the first pass achieved, so the machines'
    port work matches the gas work to second order in dt (at the start pressures alone the audit misses 0.4 % of the
    fuel energy on UDDS at 0.5 s) and the shaft powers match the body's."""
    if not groups.straight:
        raise ValueError("the quasi-static model runs the straight-line truck only (cycles, acceleration); "
                         "maneuvers need the dynamic model")
    dtype = s.x_pump.dtype
    wg = hy.Wheels(front=hy._arr(groups.is_front, dtype), mult=hy._arr(groups.multiplicity, dtype),
                   driven=hy.has_pm(pp.design, groups, dtype))
    start = hy.hydraulic_nodes(pp, s)
    c = controls(pp, s, u, start, wg, dt)
    wheels, ep, hp, vs, _ = hydraulics(pp, s, c, start, wg, c.v_mid, c.omega_w, dt)
    mid = lambda a, b: jax.tree_util.tree_map(lambda x, y: 0.5 * (x + y), a, b)
    nodes = hy.nodes_at(pp, mid(start.acc, hp.acc_out), mid(start.res, hp.res_out), start.lp_state, wheels.q_w,
                        ep.q_p)
    # the corrector also runs at the mid-step speed the predictor achieved (where the drive is limited, the torques
    # the machines give fall short of the ideal capacity the driver's prediction assumed), the slip kept
    v_mid = 0.5 * (s.vehicle.vx + vs.vx)
    wheels, ep, hp, vs, steady = hydraulics(pp, s, c, nodes, wg, v_mid, c.omega_w + (v_mid - c.v_mid) /
                                            pp.vehicle.params.tire.radius, dt)
    zero = jnp.zeros_like(s.vehicle.vx)
    motion = hy.Motion(vehicle=vs, out=steady.out, yaw=zero, vy=zero, x=vs.x, y=zero, mz_wheel=zero,
                       side_slip=zero, ay=zero)
    energy, log = hy.audit(pp, s, nodes, c.drive, c.cmd, wheels, ep, hp, motion, wg, dt)
    w0, w1 = jnp.maximum(s.engine.omega, ep.started * pp.design.engine.omega_idle), ep.engine.omega
    shaft = ((ep.torque_shaft - ep.t_load) * ep.omega_mid * dt
             - 0.5 * pp.design.engine.j_eq * (w1 * w1 - w0 * w0))           # booked minus the shaft's energy change
    energy = energy.replace(mismatch=energy.mismatch + steady.p_prediction * dt + shaft)
    new = hy.TruckState(vehicle=vs, x_pm=wheels.x_pm, x_pump=ep.x_pump, engine=ep.engine, acc=hp.acc,
                        res_dtemp=hp.res.dtemp, driver=c.drive.driver, thermostat=ep.thermostat, q_pm=wheels.q_w,
                        q_pump=ep.q_p, vsc=s.vsc, clutch=c.cmd.engaged, clutch_idle=c.cmd.clutch_idle)
    return new, energy, log


class QuasiStaticModel(hy.HybridModel):
    """The series hydraulic hybrid on long steps (:class:`hydrojax.design.Design`; straight road only)."""
    name = "quasi_static"
    step = staticmethod(step)


QUASI_STATIC = QuasiStaticModel()
