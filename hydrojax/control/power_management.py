"""SOC-based power management (paper §3.1 after Kim & Filipi 2007; SPEC §4).

Thermostat with a dead band: the engine is requested off while SOC > SOC_high; once SOC falls to
``soc_low = SOC_high - dead_band`` it is requested on and delivers the threshold power ``p_threshold`` until SOC is
back at SOC_high. Below the band the power rises progressively (the documented law below) along the min-BSFC line, up
to the feasible maximum; full pedal (kick-down) asks for the feasible maximum at once.

Progressive law (our choice; the paper leaves it open):
``P = P_thr + (P_max - P_thr) * clip((soc_low - soc) / soc_span, 0, 1)``, and never less than the propulsion demand
while SOC is at or below ``soc_floor`` (so the accumulator is not drained below the floor when the engine can help).
"""
import jax.numpy as jnp

from ..params import param, pytree_dataclass

__all__ = ["PowerManagementParams", "ThermostatState", "initial_state", "step", "prescribed"]


@pytree_dataclass
class PowerManagementParams:
    soc_high: float = param(0.40, "-", 0.05, 0.95, "SOC above which the engine is off (paper 40 %)")
    dead_band: float = param(0.10, "-", 0.0, 0.5, "SOC dead band below soc_high (paper 10 %)")
    p_threshold: float = param(45e3, "W", 0.0, 200e3, "engine power inside the dead band (paper 45 kW)")
    soc_span: float = param(0.10, "-", 0.01, 0.5, "SOC deficit below the band over which power rises to the maximum")
    soc_floor: float = param(0.05, "-", 0.0, 0.5, "SOC at or below which engine power covers the propulsion demand")
    kickdown_pedal: float = param(0.95, "-", 0.5, 1.0, "pedal above which the engine goes to maximum power at once")


@pytree_dataclass
class ThermostatState:
    request_on: jnp.ndarray   # 0/1, the thermostat latch


def initial_state(soc0, p: PowerManagementParams, dtype=jnp.float32) -> ThermostatState:
    return ThermostatState(request_on=jnp.asarray(soc0 <= p.soc_high - p.dead_band, dtype))


def step(p: PowerManagementParams, s: ThermostatState, soc, pedal, power_demand, power_max):
    """Returns ``(new_state, request_on, power_cmd)``: the latch, whether the engine is wanted, its power (W)."""
    soc_low = p.soc_high - p.dead_band
    kick = pedal >= p.kickdown_pedal
    latch = jnp.where(soc <= soc_low, 1.0, jnp.where(soc >= p.soc_high, 0.0, s.request_on))
    latch = latch.astype(s.request_on.dtype)
    deficit = jnp.clip((soc_low - soc) / p.soc_span, 0.0, 1.0)
    power = p.p_threshold + (power_max - p.p_threshold) * deficit
    power = jnp.where(soc <= p.soc_floor, jnp.maximum(power, power_demand), power)
    power = jnp.where(kick, power_max, power)
    request = jnp.maximum(latch, kick.astype(latch.dtype))
    power = jnp.clip(power, 0.0, power_max) * request
    return ThermostatState(request_on=latch), request, power


def prescribed(request, power, engine_power, power_max):
    """``(request, power)`` of the power management unless ``engine_power`` (W) prescribes the engine: on at that
    power (within the feasible maximum), off at 0; NaN leaves the power management's decision."""
    given = jnp.isfinite(engine_power)
    p = jnp.clip(jnp.where(given, engine_power, 0.0), 0.0, power_max)
    return (jnp.where(given, (p > 0.0).astype(request.dtype), request).astype(request.dtype),
            jnp.where(given, p, power).astype(power.dtype))
