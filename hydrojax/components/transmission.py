"""Conventional driveline: torque converter with lock-up clutch and a 4-speed automatic gearbox (SPEC §6 baseline).

Torque converter (a standard two-parameter characterisation; the curve shape is an estimate, the numbers are
parameters): speed ratio ``SR = omega_turbine/omega_engine``; impeller torque ``T_p = (omega_e/K0)^2 * f(SR)`` with
``f = 1`` below the coupling point ``SR_c`` and falling linearly to 0 at ``SR = 1`` (a converter transmits nothing at
synchronous speed); torque ratio ``TR = TR0 - (TR0 - 1)*SR/SR_c`` below ``SR_c``, 1 above (coupling). Turbine torque
``T_t = TR*T_p``. In overrun (SR > 1) it acts as a fluid coupling with the same capacity, torque reversed. Loss
``T_p*omega_e - T_t*omega_t >= 0`` (TR*SR <= 1 by construction).

Gearbox: ratios 2.84/1.55/1.00/0.70 and final drive 3.55; one mechanical efficiency for gearbox + axle, applied by
power direction (eta driving, 1/eta in overrun). Shift schedule (documented estimate of a 2009-10 4R75E-class
automatic, by vehicle speed and pedal): upshift 1-2 at 10 + 32*pedal^2 mph, 2-3 at 18 + 54*pedal^2 mph, 3-4 at
32 + 58*pedal^2 mph (full pedal shifts near 5000 rpm); downshift 4 mph below the upshift speed of the gear below (hysteresis), and at most one shift
per ``shift_min_time``. Lock-up engages in 3rd and 4th above ``lockup_speed`` with the pedal below ``lockup_pedal``.
"""
from __future__ import annotations

import jax.numpy as jnp

from ..numerics import smooth_sign
from ..params import param, pytree_dataclass
from ..units import MPH

__all__ = ["TransmissionParams", "ratios", "converter", "gearbox_torque", "shift"]


@pytree_dataclass
class TransmissionParams:
    ratio_1: float = param(2.84, "-", 1.0, 6.0, "1st gear ratio (SPEC §6)")
    ratio_2: float = param(1.55, "-", 0.8, 4.0, "2nd gear ratio")
    ratio_3: float = param(1.00, "-", 0.5, 2.0, "3rd gear ratio")
    ratio_4: float = param(0.70, "-", 0.4, 1.5, "4th gear ratio")
    final_drive: float = param(3.55, "-", 2.0, 6.0, "final drive (axle) ratio")
    efficiency: float = param(0.95, "-", 0.8, 1.0, "gearbox + axle mechanical efficiency (estimate)")
    k_capacity: float = param(10.5, "rad/s/sqrt(N m)", 5.0, 30.0,
                              "converter capacity factor K0 at stall (estimate: ~2000 rpm stall at 400 N m)")
    torque_ratio_stall: float = param(2.0, "-", 1.0, 3.0, "converter torque ratio at stall TR0 (estimate)")
    coupling_sr: float = param(0.85, "-", 0.6, 0.95, "coupling-point speed ratio SR_c (estimate)")
    lockup_speed: float = param(45.0 / 3.6, "m/s", 5.0, 40.0, "vehicle speed above which lock-up engages (3rd, 4th)")
    lockup_pedal: float = param(0.8, "-", 0.1, 1.0, "pedal above which lock-up releases")
    upshift_base_mph: tuple = param((10.0, 18.0, 32.0), "mph", 0.0, 80.0, "upshift speeds 1-2, 2-3, 3-4 at zero pedal")
    upshift_pedal_mph: tuple = param((32.0, 54.0, 58.0), "mph", 0.0, 90.0,
                                     "added to the upshift speeds at full pedal, times pedal^2 (full pedal shifts "
                                     "near 5000 rpm)")
    downshift_hysteresis_mph: float = param(4.0, "mph", 0.5, 20.0, "downshift this far below the upshift speed")
    shift_min_time: float = param(1.0, "s", 0.1, 5.0, "minimum time between shifts")
    turbine_inertia: float = param(0.06, "kg m^2", 0.0, 0.5, "turbine + gearbox input inertia (estimate; see the note "
                                   "in hydrojax/conventional.py on how it enters)")


def ratios(p: TransmissionParams, gear):
    """Overall ratio (gearbox * final drive) of gear 1..4 (float gear index)."""
    g = jnp.asarray([p.ratio_1, p.ratio_2, p.ratio_3, p.ratio_4])
    idx = jnp.clip(gear.astype(jnp.int32) - 1, 0, 3)
    return g[idx] * p.final_drive


def converter(p: TransmissionParams, omega_e, omega_t):
    """(impeller torque on the engine, turbine torque on the gearbox input), N m."""
    w_e = jnp.maximum(omega_e, 1e-3)
    sr = omega_t / w_e
    sr_c = p.coupling_sr
    below = sr < sr_c
    f = jnp.where(below, 1.0, jnp.clip((1.0 - sr) / (1.0 - sr_c), -1.0, 1.0))   # < 0 in overrun
    t_p = (w_e / p.k_capacity) ** 2 * f
    tr = jnp.where(below, p.torque_ratio_stall - (p.torque_ratio_stall - 1.0) * sr / sr_c, 1.0)
    return t_p, tr * t_p


def gearbox_torque(p: TransmissionParams, t_in, omega_out, ratio):
    """Axle torque (N m, both driven wheels together) from the gearbox input torque, by power direction."""
    s = smooth_sign(t_in, 1.0) * smooth_sign(omega_out, 0.5)
    a = (1.0 - p.efficiency) / (1.0 + p.efficiency)
    return ratio * t_in * (1.0 - a * s) / (1.0 + a * s)


def shift(p: TransmissionParams, gear, t_since_shift, v, pedal, dt):
    """Next gear (1..4, float) and time since the last shift from the speed schedule with hysteresis."""
    base = jnp.asarray(p.upshift_base_mph) * MPH
    slope = jnp.asarray(p.upshift_pedal_mph) * MPH
    up_speed = base + slope * jnp.clip(pedal, 0.0, 1.0) ** 2       # (3,): 1-2, 2-3, 3-4
    idx = jnp.clip(gear.astype(jnp.int32) - 1, 0, 3)
    up = (idx < 3) & (v > up_speed[jnp.minimum(idx, 2)])
    down = (idx > 0) & (v < up_speed[jnp.maximum(idx - 1, 0)] - p.downshift_hysteresis_mph * MPH)
    may = t_since_shift >= p.shift_min_time
    new = gear + jnp.where(may & up, 1.0, 0.0) - jnp.where(may & down & ~up, 1.0, 0.0)
    shifted = new != gear
    return new, jnp.where(shifted, 0.0, t_since_shift + dt)
