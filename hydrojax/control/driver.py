"""Cycle driver: feed-forward plus PI on speed error with a short preview (SPEC §4).

The driver works in acceleration units so its gains do not depend on the truck's mass: it asks for an acceleration
``a_dem = a_ff + kp*e + ki*integral(e)``, with ``e`` the error to the trace speed now (the end of the step) and
``a_ff`` the trace's slope over the preview (the preview enters the feed-forward only, so in steady tracking the
truck is not ahead of the trace). The wiring converts ``a_dem`` to a tractive-force demand with the truck's own
mass and resistance estimate, and to a pedal in [-1, 1] as a fraction of what the drive (or the brakes) can give.
"""
import jax.numpy as jnp

from ..params import param, pytree_dataclass

__all__ = ["DriverParams", "DriverState", "initial_state", "driver_step", "driver_pedal", "road_load"]

_PREVIEW_FLOOR = 1e-3    # s: a zero preview (swept to its bound) divides the feed-forward difference


@pytree_dataclass
class DriverParams:
    kp: float = param(1.5, "1/s", 0.0, 20.0, "driver proportional gain on speed error (acceleration per m/s)")
    ki: float = param(0.3, "1/s^2", 0.0, 10.0, "driver integral gain on speed error")
    preview_s: float = param(0.5, "s", 0.0, 3.0, "driver preview time on the speed trace")
    integral_limit: float = param(1.0, "m", 0.0, 10.0, "bound on the integrated speed error (anti-windup)")


@pytree_dataclass
class DriverState:
    integral: jnp.ndarray   # m, integrated speed error
    pedal: jnp.ndarray      # -, the last pedal (held while the driver is told to freeze it)


def initial_state(dtype=jnp.float32) -> DriverState:
    return DriverState(integral=jnp.zeros((), dtype), pedal=jnp.zeros((), dtype))


def driver_step(p: DriverParams, s: DriverState, v, v_ref_now, v_ref_ahead, dt):
    """One driver update: ``(new_state, a_dem)`` with ``a_dem`` the demanded acceleration in m/s^2."""
    tp = jnp.maximum(p.preview_s, _PREVIEW_FLOOR)
    a_ff = (v_ref_ahead - v_ref_now) / tp
    err = v_ref_now - v
    a_dem = a_ff + p.kp * err + p.ki * s.integral
    integral = jnp.clip(s.integral + err * dt, -p.integral_limit, p.integral_limit)
    return DriverState(integral=integral, pedal=s.pedal), a_dem


def road_load(chassis, v):
    """The driver's estimate of the resisting force at speed v (N): aero drag plus rolling resistance."""
    return (0.5 * chassis.rho_air * chassis.cda * v * jnp.abs(v)
            + chassis.rolling_resistance * chassis.mass * chassis.g * jnp.tanh(v / 0.5))


def driver_pedal(p: DriverParams, s: DriverState, v, v_ref_now, v_ref_ahead, pedal_cmd, use_pedal, m_eff, f_resist,
                 t_drive_max, t_brake_ref, radius, dt, freeze=0.0):
    """The pedal in [-1, 1] and the new driver state.

    The demanded acceleration becomes a wheel-torque demand with the truck's own effective mass and road load; the
    pedal is its fraction of what the drive can give now (``t_drive_max``, N m at the wheels) or, braking, of
    ``t_brake_ref``. Where ``use_pedal`` > 0.5 the prescribed ``pedal_cmd`` drives and the driver is frozen. The
    integrator is held while the pedal is at a stop and the error would wind it further (anti-windup). Where
    ``freeze`` > 0.5 the last pedal is held (a maneuver driver keeping the throttle steady) and the state with it.
    """
    new, a_dem = driver_step(p, s, v, v_ref_now, v_ref_ahead, dt)
    t_dem = (m_eff * a_dem + f_resist) * radius
    pedal = jnp.where(t_dem >= 0.0, t_dem / jnp.maximum(t_drive_max, 1.0), t_dem / t_brake_ref)
    err = v_ref_now - v
    hold = ((pedal > 1.0) & (err > 0.0)) | ((pedal < -1.0) & (err < 0.0)) | (use_pedal > 0.5) | (freeze > 0.5)
    pedal = jnp.where(use_pedal > 0.5, pedal_cmd, jnp.where(freeze > 0.5, s.pedal, jnp.clip(pedal, -1.0, 1.0)))
    return DriverState(integral=jnp.where(hold, s.integral, new.integral), pedal=pedal), pedal
