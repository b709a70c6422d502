"""Wheels: spin inertia, reduction gear, friction brakes and rolling resistance (paper eq. 8, SPEC §3.5).

    I_w d(omega_i)/dt = T_gear,i - Fx_i R_w - T_brake,i - T_rr,i

``I_w`` is the wheel + tyre + hub inertia plus the P/M rotor reflected through the gear, ``G^2 J_pm``.

Sign conventions: ``omega`` > 0 rolling forward; the P/M shaft torque ``T_pm`` > 0 drives the wheel forward
(motoring when ``T_pm * omega`` > 0, pumping when < 0); the gear output ``T_gear`` acts on the wheel with the sign
of ``T_pm``; brake and rolling-resistance torques are reported with the sign of the rotation they oppose (the
dissipated powers ``T_brake * omega`` and ``T_rr * omega`` are >= 0).

Gear (SPEC §3.5): ``T_gear = G * T_pm * e`` with ``e = eta_g`` when power flows to the wheel and ``1/eta_g`` when it
flows from the wheel (pumping), blended by a smooth sign of the power, ``s = ss(T_pm) * ss(omega)``, as
``e = (1 - a s) / (1 + a s)``, ``a = (1 - eta_g)/(1 + eta_g)``: e(1) = eta_g, e(-1) = 1/eta_g, and e < 1 exactly
when s > 0, so the gear loss ``(G T_pm - T_gear) omega = G T_pm omega (1 - e)`` is >= 0 everywhere: pumping never
creates energy. The blend widths (1 N m, 1 rad/s) keep d T_gear / d omega <= ~0.04 G |T_pm| s, a time constant well
above any usable dt for the explicit treatment of the gear.

Brakes and rolling resistance are one resistive torque with a Coulomb-like "stick": its capacity is
``T_cap = clip(T_cmd, 0, T_brake,max) + f_rr * max(Fz, 0) * R_w``; the torque applied is the one that would stop the
wheel this step, clipped to +-T_cap (the stick itself is solved in :mod:`hydrojax.vehicle`, coupled with the body).
It is split between brake and rolling resistance in proportion to their capacities, so the brake torque is exactly
zero unless commanded, a spinning wheel sees exactly ``f_rr Fz R_w`` of rolling resistance, and a wheel at rest with
no torque stays at rest (no tanh creep, no chatter).
"""
from __future__ import annotations

import jax.numpy as jnp

from ..numerics import safe_mask, smooth_sign
from ..params import param, pytree_dataclass, static

__all__ = ["WheelParams", "check", "wheel_inertia", "gear_torque", "gear_efficiency_factor", "brake_capacity",
           "rolling_moment", "split_resistive"]


@pytree_dataclass
class WheelParams:
    """Wheel-end parameters: reduction gear, inertias, friction brake capacity (same for all four wheels)."""
    gear_ratio: float = param(4.00, "-", 1.0, 10.0, "P/M to wheel reduction G (paper §4.1)")
    gear_efficiency: float = param(0.97, "-", 0.85, 1.0,
                                   "gear mechanical efficiency eta_g (estimate: one spur/planetary stage, 0.96-0.98)")
    wheel_inertia: float = param(2.0, "kg m^2", 0.5, 6.0,
                                 "wheel + tyre + hub + brake rotor spin inertia per wheel (estimate: a 265/70 R18 "
                                 "tyre and rim, ~30 kg at ~0.26 m radius of gyration)")
    pm_inertia: float = param(0.0042, "kg m^2", 0.0005, 0.05,
                              "P/M rotating group inertia J_pm (estimate: 55 cc/rev bent-axis datasheet value)")
    brake_torque_max: float = param(5000.0, "N m", 500.0, 15000.0,
                                    "friction brake torque capacity per wheel (estimate: locks a front wheel "
                                    "at 1 g, mu 0.9, 12 kN load, 0.39 m)")
    gear_torque_eps: float = static(1.0, "N m, width of the smooth sign of T_pm in the gear efficiency blend")
    gear_omega_eps: float = static(1.0, "rad/s, width of the smooth sign of omega in the gear efficiency blend")


def check(p: WheelParams) -> list[str]:
    msgs = []
    for name in ("gear_ratio", "wheel_inertia", "brake_torque_max"):
        v = float(getattr(p, name))
        if not v > 0.0:
            msgs.append(f"wheel.{name} = {v}: must be > 0")
    if float(p.pm_inertia) < 0.0:
        msgs.append(f"wheel.pm_inertia = {float(p.pm_inertia)}: must be >= 0")
    if not 0.0 < float(p.gear_efficiency) <= 1.0:
        msgs.append(f"wheel.gear_efficiency = {float(p.gear_efficiency)}: must lie in (0, 1]")
    return msgs


def wheel_inertia(p: WheelParams):
    """Total spin inertia at the wheel, I_w = J_wheel + G^2 J_pm (kg m^2)."""
    return p.wheel_inertia + p.gear_ratio * p.gear_ratio * p.pm_inertia


def gear_efficiency_factor(p: WheelParams, t_pm, omega):
    """e in T_gear = G T_pm e: eta_g when motoring, 1/eta_g when pumping, smooth between (module docstring)."""
    s = smooth_sign(t_pm, p.gear_torque_eps) * smooth_sign(omega, p.gear_omega_eps)
    a = (1.0 - p.gear_efficiency) / (1.0 + p.gear_efficiency)
    return (1.0 - a * s) / (1.0 + a * s)


def gear_torque(p: WheelParams, t_pm, omega):
    """Wheel-side gear torque (N m) from the P/M shaft torque ``t_pm`` (N m, > 0 motoring) at wheel speed ``omega``."""
    return p.gear_ratio * t_pm * gear_efficiency_factor(p, t_pm, omega)


def brake_capacity(p: WheelParams, t_cmd):
    """Friction brake torque available (N m, >= 0): the command clipped to [0, brake_torque_max]."""
    return jnp.clip(t_cmd, 0.0, p.brake_torque_max)


def rolling_moment(f_rr, fz, radius):
    """Rolling-resistance moment magnitude f_rr * Fz * R_w (N m); a lifted wheel (Fz <= 0) has none."""
    return f_rr * jnp.maximum(fz, 0.0) * radius


def split_resistive(t_res, brake_cap, rr_cap):
    """Split the applied resistive torque into (T_brake, T_rr) in proportion to their capacities.

    T_brake is exactly 0 where ``brake_cap`` is 0; both are 0 where the total capacity is 0 (double-where: no NaN).
    """
    cap = brake_cap + rr_cap
    frac = safe_mask(cap > 0.0, lambda cap: brake_cap / cap, cap, 0.0)
    t_brake = t_res * frac
    return t_brake, t_res - t_brake
