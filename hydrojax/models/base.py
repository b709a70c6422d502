"""The model protocol, written once: what :mod:`hydrojax.simulate` needs from a truck model, and the types every
model shares (wheel groups, per-step inputs, the energy audit terms, the logged outputs, the storage summary).

A model is an object with ``prepare / initial_state / step / stored_energy / summary`` (jax-md's ``init_fn`` /
``apply_fn``, brax's ``pipeline``), plus the few facts the scan and the metrics read (its design type, the default
start SOC, the charge-sustaining efficiency, its storage bounds). Every function is pure and per design; batching is
``jax.vmap`` in :mod:`hydrojax.simulate`, which dispatches on nothing: a third model is a new file implementing
:class:`Model`, registered in :mod:`hydrojax.models`.

One step returns ``(new_state, StepEnergy, StepLog)``. A model fills the audit terms and log fields it has; the
others are zero (:func:`step_energy`, :func:`step_log` do the filling, so a model names only what it computes).
"""
from __future__ import annotations

import abc
import dataclasses

import jax.numpy as jnp

from ..params import pytree_dataclass, state, static

__all__ = ["Groups", "STRAIGHT", "FULL", "TruckInputs", "StepEnergy", "StepLog", "Summary", "StorageLimits", "Model",
           "step_energy", "step_log", "PER_GROUP_LOG"]


@pytree_dataclass
class Groups:
    """Wheel groups: which are front wheels and how many identical wheels each group stands for."""
    is_front: tuple = static((1.0, 0.0))
    multiplicity: tuple = static((2.0, 2.0))
    straight: bool = static(True, "True: straight-line reduced vehicle step; False: full 7-DOF step")


STRAIGHT = Groups()
FULL = Groups(is_front=(1.0, 1.0, 0.0, 0.0), multiplicity=(1.0, 1.0, 1.0, 1.0), straight=False)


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
    engine_power: jnp.ndarray = dataclasses.field(default=float("nan"), metadata=dict(
        kind="state", unit="W", doc="prescribed engine brake power (0: off) in place of the power management's; "
                                    "NaN (default): the power management decides (hydrojax.optimal.replay)"))


@pytree_dataclass
class StepEnergy:
    """Energy of every audit term over one step (J), truck totals."""
    fuel: jnp.ndarray = state("fuel mass burnt", "kg")
    fuel_energy: jnp.ndarray = state("fuel energy in (LHV)", "J")
    engine_loss: jnp.ndarray = state("energy of the fuel map integrated at the operating points, plus the start fuel, "
                                     "not delivered at the crank (drag when off included)", "J")
    fuel_map: jnp.ndarray = state("fuel by the map, integrated independently of the fuel counting", "kg")
    start_fuel: jnp.ndarray = state("fuel of the engine starts", "kg")
    crank_work: jnp.ndarray = state("work at the crank: to the pump and the accessories", "J")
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
    engagement_loss: jnp.ndarray = state("spin-up energy of engaging wheel machines, from the accumulator", "J")
    pm_viscous: jnp.ndarray = state("of pm_loss: viscous drag", "J")
    pm_coulomb: jnp.ndarray = state("of pm_loss: Coulomb friction", "J")
    pm_churning: jnp.ndarray = state("of pm_loss: hydrodynamic churning", "J")
    pm_leakage: jnp.ndarray = state("of pm_loss: laminar and orifice leakage", "J")
    pm_compressibility: jnp.ndarray = state("of pm_loss: oil compressibility", "J")
    pm_loss_front: jnp.ndarray = state("of pm_loss: the front machines'", "J")
    engagements: jnp.ndarray = state("axle engagements (clutch or valve closures) this step", "-")
    front_engaged_time: jnp.ndarray = state("time with the front machines engaged", "s")
    rear_engaged_time: jnp.ndarray = state("time with the rear machines engaged", "s")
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
    mz_wheel: jnp.ndarray = state("actuator yaw moment: the wheel torques (gear minus friction brake) over the tyre "
                                  "radius, steer neglected (wheel-spin inertia torque included)", "N m")
    mz_tyre: jnp.ndarray = state("yaw moment the longitudinal tyre forces put on the body (through the wheel "
                                 "angles; 0 on the straight step)", "N m")
    side_slip: jnp.ndarray = state("body side-slip angle arctan(Vy/Vx) (0 on the straight step)", "rad")
    lifted: jnp.ndarray = state("1 where a wheel of the group is lifted", "-")
    lateral_acceleration: jnp.ndarray = state("a_y = sum Fy_body/m (0 on the straight step)", "m/s^2")


PER_GROUP_LOG = ("pm_torque", "x_pm", "brake_torque", "lifted")       # one value per wheel group; the rest scalars


def step_energy(**terms) -> StepEnergy:
    """A :class:`StepEnergy` with the given terms (``fuel`` among them) and every other term zero."""
    z = jnp.zeros_like(terms["fuel"])
    return StepEnergy(**{f: terms.get(f, z) for f in StepEnergy.__dataclass_fields__})


def step_log(n_groups: int, **fields) -> StepLog:
    """A :class:`StepLog` with the given fields (``speed`` among them) and every other field zero (per-group fields
    of length ``n_groups``)."""
    speed = fields["speed"]
    z, zg = jnp.zeros_like(speed), jnp.zeros((n_groups,), speed.dtype)
    return StepLog(**{f: fields.get(f, zg if f in PER_GROUP_LOG else z) for f in StepLog.__dataclass_fields__})


@pytree_dataclass
class Summary:
    """The storage seen from outside (all zero, oil fraction 0.5, for a model without storage)."""
    soc: jnp.ndarray = state("HP accumulator SOC (design's definition)", "-")
    p_acc: jnp.ndarray = state("HP accumulator pressure", "Pa")
    available_energy: jnp.ndarray = state("energy available from both vessels against the wall, U - T_w S", "J")
    oil_fraction: jnp.ndarray = state("HP oil volume over that at SOC 1 (< 0: the accumulator ran dry)", "-")


@pytree_dataclass
class StorageLimits:
    """Bounds of the storage that mark a run out of bounds (``flags`` bit 2)."""
    p_max: jnp.ndarray = state("HP accumulator rated pressure (inf: no storage)", "Pa")
    p_lp_precharge: jnp.ndarray = state("reservoir pre-charge (0: no storage)", "Pa")


class Model(abc.ABC):
    """A truck model, as :func:`hydrojax.simulate.simulate` runs it. Subclasses set the class attributes and
    implement the methods; instances are stateless singletons (hashable: part of the compiled program's key)."""
    name: str = ""
    design_type: type = object          # the design class this model steps
    has_storage: bool = False           # hydraulic storage: the storage bounds are checked

    @abc.abstractmethod
    def prepare(self, design, groups: Groups):
        """Per-design constants (computed once per simulation, inside the trace)."""

    @abc.abstractmethod
    def initial_state(self, pp, groups: Groups, soc0, v0=0.0, dtype=jnp.float32):
        """The state at the start of a run (at rest, or rolling straight at ``v0``; storage at ``soc0``)."""

    @abc.abstractmethod
    def step(self, pp, s, u: TruckInputs, dt, groups: Groups):
        """One fixed step: ``(new_state, StepEnergy, StepLog)``."""

    @abc.abstractmethod
    def stored_energy(self, pp, s, groups: Groups):
        """Energy held in the states (J): the audit's stored term."""

    @abc.abstractmethod
    def summary(self, pp, s) -> Summary:
        """The storage summary of a state."""

    @abc.abstractmethod
    def correction_efficiency(self, pp):
        """The engine's efficiency at which a change of available stored energy is bought back (charge-sustaining
        correction)."""

    @abc.abstractmethod
    def default_soc(self, design):
        """The start SOC when the scenario leaves it NaN."""

    @abc.abstractmethod
    def limits(self, design, dtype) -> StorageLimits:
        """The storage bounds of the out-of-bounds flag."""

    @abc.abstractmethod
    def stack(self, designs: list):
        """A list of this model's designs stacked into one batch (leading axis)."""

    def vehicle_state(self, s):
        """The vehicle part of a state (speed, position, yaw: what the monitors sample)."""
        return s.vehicle

    def __repr__(self):
        return f"<model {self.name}>"
