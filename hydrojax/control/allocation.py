"""Torque allocation among wheel pump/motors and the hydraulic-first braking blend (SPEC §4).

Wheels are handled as *groups* with a multiplicity: the full 7-DOF model has four groups (LF, RF, LR, RR) of one
wheel each; the straight-line reduction has two groups (front axle, rear axle) of two identical wheels each. Torques
here are per wheel (N m at the wheel), totals are per truck.
"""
import jax.numpy as jnp

from ..params import param, pytree_dataclass

__all__ = ["AllocationParams", "drive_weights", "split_drive", "blend_braking"]

_CAPACITY_FLOOR = 1e-9   # N m: the total regenerative capacity as a denominator (regen_total is 0 when it is)


@pytree_dataclass
class AllocationParams:
    drive_split_front: float = param(0.55, "-", 0.0, 1.0, "front share of the drive torque (paper 55/45)")
    brake_split_front: float = param(0.60, "-", 0.0, 1.0, "front share of the friction-brake torque (estimate)")
    regen_v_min: float = param(1.0, "m/s", 0.0, 5.0, "speed below which pumping is faded out and brakes take over")
    regen_soc_max: float = param(0.98, "-", 0.5, 1.0, "accumulator SOC above which regeneration is faded out")
    engagement: float = param(0.0, "-", 0.0, 3.0,
                              "wheel machine engagement (batched choice, hydrojax.control.engagement): 0 always "
                              "(paper), 1 isolate_at_rest, 2 declutch, 3 loss_minimising")
    rest_speed: float = param(0.3, "m/s", 0.0, 3.0,
                              "below this speed, with no drive demand, the truck is at rest: idle machines may be "
                              "valved off (isolate_at_rest and every mode built on it)")
    declutch_on: float = param(0.6, "-", 0.05, 1.0,
                               "declutch: the secondary axle clutches in when the P/M wheel-torque demand exceeds "
                               "this share of the primary axle's x = 1 capacity (estimate: leaves the primary "
                               "machines room to control speed)")
    declutch_off: float = param(0.35, "-", 0.0, 1.0,
                                "declutch: the secondary axle may open below this share (hysteresis, < declutch_on)")
    switch_margin: float = param(0.05, "-", 0.0, 0.5,
                                 "loss_minimising: the choice wanted now is kept unless another costs this share "
                                 "less (hysteresis against alternating between near-equal choices)")
    clutch_dwell: float = param(2.0, "s", 0.0, 30.0,
                                "an axle opens only after it has not been wanted for this long (off-delay: at most "
                                "one disengagement per dwell; estimate, against clutch wear and chatter)")
    drive_soc_fade: float = param(0.05, "-", 0.005, 0.3,
                                  "propulsion torque fades to zero as SOC falls from this value to 0, so the "
                                  "accumulator never runs dry (the engine pump then sets the drive power: CVT mode)")


def drive_weights(split_front, is_front, driven, multiplicity):
    """Per-wheel share of the total drive torque: axle split among driven wheels; an axle with no driven wheel
    passes its share to the other axle. Sum over wheels (times multiplicity) is 1."""
    n_front = jnp.sum(driven * is_front * multiplicity)
    n_rear = jnp.sum(driven * (1.0 - is_front) * multiplicity)
    share_f = jnp.where(n_rear > 0.0, jnp.where(n_front > 0.0, split_front, 0.0), 1.0)
    per_f = share_f / jnp.maximum(n_front, 1.0)
    per_r = (1.0 - share_f) / jnp.maximum(n_rear, 1.0)
    return driven * jnp.where(is_front > 0.5, per_f, per_r)


def split_drive(total_torque, weights):
    """Per-wheel torque demand from the truck's total wheel torque demand."""
    return total_torque * weights


def blend_braking(p: AllocationParams, total_brake_torque, regen_capacity, is_front, multiplicity, availability):
    """Hydraulic-first braking.

    ``total_brake_torque`` <= 0 is the truck's total braking wheel torque demand; ``regen_capacity`` >= 0 the
    per-wheel torque each P/M can absorb now (0 where no P/M); ``availability`` in [0, 1] fades regeneration out at
    low speed and near a full accumulator. Returns per-wheel ``(regen_torque <= 0, friction_torque >= 0)``:
    regeneration shared in proportion to capacity, the rest on the friction brakes by the brake split.
    """
    demand = -jnp.minimum(total_brake_torque, 0.0)
    cap = regen_capacity * availability
    cap_total = jnp.sum(cap * multiplicity)
    regen_total = jnp.minimum(demand, cap_total)
    regen = -regen_total * cap / jnp.maximum(cap_total, _CAPACITY_FLOOR)
    rest = demand - regen_total
    n_front = jnp.sum(is_front * multiplicity)
    n_rear = jnp.sum((1.0 - is_front) * multiplicity)
    per_wheel = jnp.where(is_front > 0.5, p.brake_split_front / jnp.maximum(n_front, 1.0),
                          (1.0 - p.brake_split_front) / jnp.maximum(n_rear, 1.0))
    return regen, rest * per_wheel
