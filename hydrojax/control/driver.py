"""Cycle driver: feed-forward plus PI on speed error with a short preview (SPEC §4).

The driver works in acceleration units so its gains do not depend on the truck's mass: it asks for an acceleration
``a_dem = a_ff + kp*e + ki*integral(e)``, with ``e`` the error to the trace speed now (the end of the step) and
``a_ff`` the trace's slope over the preview (the preview enters the feed-forward only, so in steady tracking the
truck is not ahead of the trace). The wiring converts ``a_dem`` to a tractive-force demand with the truck's own
mass and resistance estimate, and to a pedal in [-1, 1] as a fraction of what the drive (or the brakes) can give.
"""
import jax.numpy as jnp

from ..params import param, pytree_dataclass

__all__ = ["DriverParams", "DriverState", "driver_init", "driver_step"]


@pytree_dataclass
class DriverParams:
    kp: float = param(1.5, "1/s", 0.0, 20.0, "driver proportional gain on speed error (acceleration per m/s)")
    ki: float = param(0.3, "1/s^2", 0.0, 10.0, "driver integral gain on speed error")
    preview_s: float = param(0.5, "s", 0.0, 3.0, "driver preview time on the speed trace")
    integral_limit: float = param(1.0, "m", 0.0, 10.0, "bound on the integrated speed error (anti-windup)")


@pytree_dataclass
class DriverState:
    integral: jnp.ndarray   # m, integrated speed error


def driver_init(dtype=jnp.float32) -> DriverState:
    return DriverState(integral=jnp.zeros((), dtype))


def driver_step(p: DriverParams, s: DriverState, v, v_ref_now, v_ref_ahead, saturated, dt):
    """One driver update. ``saturated`` (bool) freezes the integrator while the pedal is at a stop (anti-windup).

    Returns ``(new_state, a_dem)`` with ``a_dem`` the demanded acceleration in m/s^2.
    """
    tp = jnp.maximum(p.preview_s, 1e-3)
    a_ff = (v_ref_ahead - v_ref_now) / tp
    err = v_ref_now - v
    a_dem = a_ff + p.kp * err + p.ki * s.integral
    grow = jnp.where(saturated & (jnp.sign(err) == jnp.sign(a_dem)), 0.0, err)
    integral = jnp.clip(s.integral + grow * dt, -p.integral_limit, p.integral_limit)
    return DriverState(integral=integral), a_dem
