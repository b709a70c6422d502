"""Conventional driveline: torque converter with lock-up clutch and a 4-speed automatic gearbox (SPEC §6 baseline).

Torque converter (a standard two-parameter characterisation; the curve shape is an estimate, the numbers are
parameters): speed ratio ``SR = omega_turbine/omega_engine``; impeller torque ``T_p = (omega_e/K0)^2 * f(SR)`` with
``f = 1`` below the coupling point ``SR_c`` and falling linearly to 0 at ``SR = 1`` (a converter transmits nothing at
synchronous speed); torque ratio ``TR = TR0 - (TR0 - 1)*SR/SR_c`` below ``SR_c``, 1 above (coupling). Turbine torque
``T_t = TR*T_p``. In overrun (SR > 1) it acts as a fluid coupling with the same capacity, torque reversed. Loss
``T_p*omega_e - T_t*omega_t >= 0`` (TR*SR <= 1 by construction).

Gearbox: ratios 2.84/1.55/1.00/0.70 and final drive 3.55. Losses (:func:`axle_torque`, :func:`pump_torque`), after
the light-duty automatic-gearbox loss model of CO2MPAS (EU JRC; hot automatic: torque loss at the input
``1.968 + 0.0054*T_max,engine`` N m plus ``0.0012`` N m/rpm times input speed, then efficiency 0.965, and no
mesh loss in a 1:1 gear), split by where each loss sits:

- **Pump** (:func:`pump_torque`): the fixed-displacement pump, driven by the converter housing at engine speed against
  regulated line pressure, loads the engine with ``pump_torque + pump_torque_slope*omega_e`` whenever the engine
  turns (locked or not). Default 4.13 N m constant (CO2MPAS's constant for T_max = 400 N m), no speed term.
- **Spin/drag** at the gearbox input (turbine) speed: ``spin_drag*omega_t`` (clutch-pack drag, churning, seals),
  0.0012 N m/rpm = 0.0115 N m s/rad (CO2MPAS). Pump plus spin: 6.5 N m at 2000 rpm.
- **Gear mesh**, per gear, by power direction (eta driving, 1/eta in overrun): ``efficiency`` (0.965, CO2MPAS) in
  the planetary gears 1, 2 and 4, ``direct_gear_efficiency`` (1.0: all members locked, no mesh) in the direct 3rd.
- **Axle** (hypoid final drive), by power direction: ``axle_efficiency`` 0.96 (hypoid axles 0.95-0.97).

Shift schedule (documented estimate of a 2009-10 4R75E-class automatic, by vehicle speed and pedal): upshift 1-2 at
10 + 32*pedal^2 mph, 2-3 at 18 + 54*pedal^2 mph, 3-4 at 32 + 58*pedal^2 mph (full pedal shifts near 5000 rpm);
downshift 4 mph below the upshift speed of the gear below (hysteresis), and at most one shift per ``shift_min_time``.
Lock-up engages in 3rd and 4th above ``lockup_speed`` with the pedal below ``lockup_pedal``.
"""
from __future__ import annotations

import jax.numpy as jnp

from ..numerics import smooth_sign
from ..params import param, pytree_dataclass, state
from ..units import MPH

__all__ = ["TransmissionParams", "ratios", "converter", "gearbox_torque", "shift", "gear_efficiency", "pump_torque",
           "spin_torque", "efficiency_factor", "axle_torque", "AxleTorque"]

_OMEGA_FLOOR = 1e-3     # rad/s: the speed ratio's denominator at a stalled engine (the ratio is clipped anyway)


@pytree_dataclass
class TransmissionParams:
    ratio_1: float = param(2.84, "-", 1.0, 6.0, "1st gear ratio (SPEC §6)")
    ratio_2: float = param(1.55, "-", 0.8, 4.0, "2nd gear ratio")
    ratio_3: float = param(1.00, "-", 0.5, 2.0, "3rd gear ratio")
    ratio_4: float = param(0.70, "-", 0.4, 1.5, "4th gear ratio")
    final_drive: float = param(3.55, "-", 2.0, 6.0, "final drive (axle) ratio")
    efficiency: float = param(0.965, "-", 0.8, 1.0,
                              "gear-mesh efficiency of the planetary gears 1, 2, 4, by power direction (CO2MPAS hot "
                              "automatic gearbox 0.965; EU 2017/2400 fallback 0.96; was one gearbox + axle value 0.95)")
    direct_gear_efficiency: float = param(1.0, "-", 0.9, 1.0,
                                          "mesh efficiency of the direct 3rd gear (1:1, all members locked: no mesh "
                                          "loss; CO2MPAS takes no loss in a 1:1 gear; EU fallback 0.99)")
    axle_efficiency: float = param(0.96, "-", 0.85, 1.0,
                                   "hypoid final-drive (axle) efficiency by power direction (hypoid axles "
                                   "0.95-0.97)")
    pump_torque: float = param(1.9682 + 0.0054 * 400.0, "N m", 0.0, 30.0,
                               "transmission pump torque on the engine, constant part (CO2MPAS hot automatic: "
                               "1.968 + 0.0054*T_max = 4.13 N m at this engine's T_max = 400 N m)")
    pump_torque_slope: float = param(0.0, "N m s/rad", 0.0, 0.2,
                                     "transmission pump torque per engine speed (0: the speed term is in spin_drag)")
    spin_drag: float = param(0.0012 * 30.0 / 3.141592653589793, "N m s/rad", 0.0, 0.2,
                             "gearbox spin/drag torque per input (turbine) speed (CO2MPAS hot automatic: "
                             "0.0012 N m/rpm)")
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
    w_e = jnp.maximum(omega_e, _OMEGA_FLOOR)
    sr = omega_t / w_e
    sr_c = p.coupling_sr
    below = sr < sr_c
    f = jnp.where(below, 1.0, jnp.clip((1.0 - sr) / (1.0 - sr_c), -1.0, 1.0))   # < 0 in overrun
    t_p = (w_e / p.k_capacity) ** 2 * f
    tr = jnp.where(below, p.torque_ratio_stall - (p.torque_ratio_stall - 1.0) * sr / sr_c, 1.0)
    return t_p, tr * t_p


def gearbox_torque(p: TransmissionParams, t_in, omega_out, ratio):
    """``ratio*t_in`` through one efficiency ``efficiency`` by power direction (eta driving, 1/eta in overrun).

    Kept for callers of the earlier one-efficiency model; the conventional truck uses :func:`axle_torque` (per-gear
    mesh, axle, spin drag; pump at the engine)."""
    return ratio * t_in * _direction_factor(p.efficiency, _power_sign(t_in, omega_out))


def _power_sign(t, omega_out):
    """Smooth power direction through the driveline: +1 driving (torque and wheel speed alike), -1 overrun."""
    return smooth_sign(t, 1.0) * smooth_sign(omega_out, 0.5)


def _direction_factor(eta, s):
    """eta where s = +1, 1/eta where s = -1, smooth between: (1 - a s)/(1 + a s), a = (1 - eta)/(1 + eta)."""
    a = (1.0 - eta) / (1.0 + eta)
    return (1.0 - a * s) / (1.0 + a * s)


def gear_efficiency(p: TransmissionParams, gear):
    """Mesh efficiency of gear 1..4 (float gear index): ``efficiency`` in 1, 2, 4, ``direct_gear_efficiency`` in 3."""
    e = jnp.stack([jnp.asarray(p.efficiency), jnp.asarray(p.efficiency), jnp.asarray(p.direct_gear_efficiency),
                   jnp.asarray(p.efficiency)])
    return e[jnp.clip(gear.astype(jnp.int32) - 1, 0, 3)]


def pump_torque(p: TransmissionParams, omega_e):
    """Transmission pump load on the engine (N m) at engine speed omega_e (rad/s): ``pump_torque +
    pump_torque_slope*omega_e`` while the engine turns, faded out below ~1 rad/s (no torque at rest)."""
    w = jnp.maximum(omega_e, 0.0)
    return (p.pump_torque + p.pump_torque_slope * w) * smooth_sign(w, 1.0)


def spin_torque(p: TransmissionParams, omega_in):
    """Gearbox spin/drag torque (N m) at the gearbox input, opposing its rotation: ``spin_drag*omega_in``."""
    return p.spin_drag * omega_in


def efficiency_factor(p: TransmissionParams, gear, t_net, omega_out):
    """Axle torque per unit of (net) gearbox input torque times ratio: mesh times axle efficiency, by power direction
    of ``t_net`` (the input torque less the spin drag) and the output speed."""
    s = _power_sign(t_net, omega_out)
    return _direction_factor(gear_efficiency(p, gear), s) * _direction_factor(p.axle_efficiency, s)


@pytree_dataclass
class AxleTorque:
    """The gearbox and axle at one step (torques at the axle are both driven wheels together)."""
    t_axle: jnp.ndarray = state("axle torque", "N m")
    t_spin: jnp.ndarray = state("spin/drag torque at the gearbox input", "N m")
    factor: jnp.ndarray = state("mesh x axle efficiency factor by power direction (eta or 1/eta)", "-")
    p_spin: jnp.ndarray = state("spin/drag power at the gearbox input", "W")
    p_mesh: jnp.ndarray = state("gear-mesh loss power (at the input speed)", "W")
    p_axle: jnp.ndarray = state("axle (hypoid) loss power", "W")


def axle_torque(p: TransmissionParams, gear, t_in, omega_in, omega_out) -> AxleTorque:
    """Axle torque from the gearbox input torque ``t_in`` (N m; the turbine's, or the engine's when locked) at input
    speed ``omega_in`` (rad/s, the turbine) and output (wheel) speed ``omega_out``.

    ``t_axle = ratio*(t_in - spin_drag*omega_in)*eta_gear^s*eta_axle^s`` (s = +1 driving, -1 overrun, smooth), the
    ratio being the gear's times the final drive; the loss powers are returned for diagnostics (they sum to
    ``t_in*omega_in - t_axle*omega_out`` when ``omega_in = ratio*omega_out``).
    """
    ratio = ratios(p, gear)
    t_spin = spin_torque(p, omega_in)
    t_net = t_in - t_spin
    s = _power_sign(t_net, omega_out)
    f_gear = _direction_factor(gear_efficiency(p, gear), s)
    f_axle = _direction_factor(p.axle_efficiency, s)
    t_axle = ratio * t_net * f_gear * f_axle
    p_mesh = t_net * omega_in * (1.0 - f_gear)
    p_axle = t_net * omega_in * f_gear * (1.0 - f_axle)
    return AxleTorque(t_axle=t_axle, t_spin=t_spin, factor=f_gear * f_axle, p_spin=t_spin * omega_in,
                      p_mesh=p_mesh, p_axle=p_axle)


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
