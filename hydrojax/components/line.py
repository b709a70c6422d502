"""Lumped resistive hydraulic line (SPEC §3.4): laminar Hagen-Poiseuille, turbulent Darcy-Weisbach with Blasius,
blended C1 across Re 2000-4000.

Sign convention: ``q`` is the volume flow through the line from its source end to its port end (m^3/s, either sign);
``pressure_drop(p, q)`` is the drop in the flow's direction, with the sign of q (odd in q). So

    port pressure = source pressure - pressure_drop(p, q)

e.g. HP line of a wheel machine: source = HP rail, q = q_hp (flow drawn by the machine): motoring (q > 0) lowers the
machine's HP port below the rail, pumping (q < 0) raises it above. LP line: source = reservoir, q = -q_hp (the machine
returns q_hp to the reservoir), so the machine's LP port sits above the reservoir while motoring.

    laminar    dp = 128*mu*L*q/(pi*d^4)                                 (f = 64/Re)
    turbulent  dp = f*(L/d)*rho*V*|V|/2, f = 0.316*Re^-0.25, V = 4q/(pi*d^2), Re = |V|*d/nu   (Blasius)
    blend      dp = (1 - w)*dp_lam + w*dp_turb,  w = smoothstep(Re; 2000, 4000)  (C1: w' = 0 at both ends)

The two friction factors cross near Re 1190, so max() would be both wrong and kinked. Re^-0.25 is evaluated on a
masked operand (Re >= Re_lo/2, where w = 0 anyway), so q = 0 gives a zero drop and the laminar slope as gradient.
Power lost in the line: ``q*pressure_drop(p, q) >= 0``.
Per call: one sqrt, one rsqrt and one division beyond a handful of multiplies (the per-design constants are cheap
enough that no separate ``prepare`` is needed).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from ..numerics import smooth_step
from ..params import param, pytree_dataclass, static

__all__ = ["LineParams", "pump_line_params", "reynolds", "pressure_drop", "port_pressure", "power_loss",
           "BLASIUS_COEFF"]

BLASIUS_COEFF = 0.316        # Blasius smooth-pipe friction factor f = 0.316*Re^-0.25 (Re ~ 4e3-1e5)


@pytree_dataclass
class LineParams:
    """One lumped line (defaults: wheel line, 19 mm bore, 2 m; estimates)."""
    diameter: float = param(19.0e-3, "m", 4.0e-3, 60.0e-3, "line bore")
    length: float = param(2.0, "m", 0.05, 20.0, "line length")
    rho: float = param(870.0, "kg/m^3", 700.0, 1000.0, "oil density")
    nu: float = param(32.0e-6, "m^2/s", 5.0e-6, 300.0e-6, "oil kinematic viscosity (32 cSt)")
    re_lo: float = static(2000.0, "Reynolds number where the laminar -> turbulent blend starts")
    re_hi: float = static(4000.0, "Reynolds number where the blend ends (fully turbulent)")


def pump_line_params(**overrides) -> LineParams:
    """Engine-pump line default: 25.4 mm bore, 1 m (estimate)."""
    return LineParams(**{"diameter": 25.4e-3, "length": 1.0, **overrides})


def reynolds(p: LineParams, q):
    """Re = |V|*d/nu = 4|q|/(pi*d*nu)."""
    return jnp.abs(q) * (4.0 / math.pi) / (p.diameter * p.nu)


def pressure_drop(p: LineParams, q):
    """Signed pressure drop (Pa) in the direction of the flow q (m^3/s)."""
    d2 = p.diameter * p.diameter
    mu = p.rho * p.nu
    dp_lam = (128.0 / math.pi) * mu * p.length / (d2 * d2) * q                   # Hagen-Poiseuille
    re = reynolds(p, q)
    re_safe = jnp.maximum(re, 0.5 * p.re_lo)          # w = 0 below re_lo: the clamp never changes the result
    re_m025 = jax.lax.rsqrt(jnp.sqrt(re_safe))        # Re^-0.25 without pow
    v = q * (4.0 / math.pi) / d2
    dp_turb = BLASIUS_COEFF * re_m025 * (p.length / p.diameter) * (0.5 * p.rho) * v * jnp.abs(v)
    w = smooth_step(re, p.re_lo, p.re_hi)
    return dp_lam + w * (dp_turb - dp_lam)


def port_pressure(p: LineParams, p_source, q):
    """Pressure at the port end of a line fed from ``p_source`` with flow ``q`` from source to port."""
    return p_source - pressure_drop(p, q)


def power_loss(p: LineParams, q):
    """Power dissipated in the line (W), q*dp >= 0."""
    return q * pressure_drop(p, q)
