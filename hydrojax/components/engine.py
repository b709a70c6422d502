"""Engine and engine-pump shaft (SPEC §3.1, paper §2.1.1, eq. 1).

What it models:

- **Fuel**: a fuel-rate map (kg/s inside the code, g/s in the CSV) over (speed rad/s, brake torque N m) on a regular
  grid, bilinear (:func:`fuel_rate`); zero when off. BSFC is never tabulated (infinite at zero torque).
- **WOT**: a wide-open-throttle torque curve over speed (regular grid, linear). Its power ``omega*WOT(omega)`` must rise
  to one maximum (rated) and fall after it; ``engine_map.engine_params`` checks this, because the operating point
  relies on it.
- **Min-BSFC line**: for each power, the speed/torque with least fuel among ``idle <= omega <= WOT end``,
  ``T <= WOT(omega)``. Derived once per map at construction (``engine_map.derive_line``, numpy brute force over a
  1 rpm grid at every power node), stored as three 1-D tables over power (speed, torque, fuel rate).
- **Operating point** (hot path, :func:`operating_point`): the line point for the commanded power, subject to what the
  pump absorbs now (``T <= t_pump_max``, ``omega <= omega_max``) and WOT. Structure used instead of a search: along an
  iso-power curve the fuel rate is unimodal in speed (checked on the map by the tests and by
  ``engine_map.iso_power_defect``),
  and the speeds at which power P is feasible form one interval ``[P/t_pump_max, omega_cap]`` intersected with the WOT
  window that already contains the line point (because WOT power is unimodal). So the least-fuel feasible point is the
  line speed clipped to ``[P/t_pump_max, omega_cap]``. Where P itself is infeasible, P is first cut to
  :func:`max_power`, the maximum over speed of ``omega*min(WOT(omega), t_pump_max)``, found exactly by evaluating every
  WOT segment's candidates (its two ends, the crossing WOT = t_pump_max, the vertex of ``omega*WOT(omega)``): 4 per
  segment, a fixed handful of multiply-adds, no search.
- **Shaft dynamics** (eq. 1 with the time derivative the paper drops): ``J_eq*d(omega)/dt = T_shaft - T_pump``,
  :func:`speed_step`. Torque follows its command at once (paper). ``T_shaft`` is the brake torque minus the accessory
  torque when on, minus the engine's motoring drag when off (it spins down to rest).
- **Speed control**: a PI on the pump load torque, output the pump displacement fraction ``x_pump`` in [0, 1]
  (:func:`speed_control`): two degrees of freedom (a filtered speed reference whose acceleration torque is fed
  forward with the engine torque, so the PI only corrects disturbances), back-calculation anti-windup. Gain choice:
  poles of ``J s^2 + kp s + ki`` at -2 and -4 rad/s for J = 0.25 kg m^2 (kp = 6 J, ki = 8 J), well inside the
  bandwidth of the pump's 80 ms displacement actuator (12.5 rad/s), so the loop stays damped with the lag.
- **Start/stop latch** with minimum on and off times (:func:`on_off_step`) and the start costs (:func:`start_cost`).

Pump sign convention. ``x_pump`` in [0, 1] is the pumping displacement fraction of the engine pump. In the
pump/motor model's four-quadrant convention (``hydrojax.components.pump_motor``: ``t_shaft = x*d*dp - sign(omega)*
t_loss``, pumping at omega > 0 is x < 0) the machine runs at ``x = -x_pump`` and its load on the crank is
``T_pump = ratio*(x_pump*d*dp + t_loss)`` at pump speed ``ratio*omega`` (``ratio = pump_drive_ratio``, pump/engine
speed). The wiring computes ``T_pump`` from that model and passes it to :func:`speed_step`; :func:`speed_control`
needs only ``torque_per_x = ratio*d*dp`` and, optionally, the loss torque at the crank. :func:`pump_limits` gives the
operating point's ``t_pump_max = pump_torque_fraction*ratio*d*dp`` (SPEC ``T_e <= d_p*dP*eta``) and
``omega_max = omega_pump_rated/ratio``.

Power accounting. ``power_cmd`` and the operating point are **engine brake power**. The accessory load
(``accessory_power``) is taken from the crank when the engine is on, so the pump receives ``P - accessory_power``; the
power management adds the accessory load to its command if it wants a net hydraulic power. The pump-torque limit is
applied to the brake torque, which is conservative by the accessory torque (~5 N m at 2000 rpm). When the engine is
off the caller takes the accessory load from the accumulator (SPEC §3.1). Fuel energy for the audit is
``mass*lhv``; note the shipped map was generated with LHV = 42.9 MJ/kg, so changing ``lhv`` alone changes the
implied engine efficiency.

Starts (:func:`on_off_step`, :func:`start_cost`, :func:`cranking`). A start spins the engine up to idle at once (its
kinetic energy plus ``start_loss`` is drawn from the accumulator); then, for ``crank_time`` (0.35 s: a warm restart to
first firing and stable combustion, Mazda i-stop 0.35 s, conventional starter-motor start-stop ~0.7 s), the engine is
*cranking*: on (latched, counting towards ``min_on_time``) but producing no brake torque and burning no map fuel (the
per-start ``start_fuel`` covers the enrichment of the first firings); the starting machine holds it at its start speed
(shaft torque 0, no pump load), its work being part of ``start_loss``. :func:`cranking` gives the 0/1 flag from the
state (``on`` and the time in mode ``t_switch``, which is dt on the step of the switch), :func:`firing` its
complement ``on*(1 - cranking)``; :func:`shaft_torque`, :func:`fuel_rate`, :func:`speed_control` and
:func:`speed_step` take it as an optional last argument ``crank`` (default 0: the behaviour without a crank delay,
unchanged for existing callers). Minimum on/off times (``min_on_time`` 2 s, ``min_off_time`` 1 s) are estimates.

Simplifications: the spin-up at a start is instantaneous (the speed jumps to idle); the crank delay is a pure delay
(no torque, then the commanded torque at once, no ramp); torque has no lag; the line is derived once per map and
idle speed (``engine_map.rederive`` after changing either). The maps are read by :mod:`hydrojax.io.engine_maps`
and prepared by :mod:`hydrojax.components.engine_map` (numpy, once per design); this module is the traced part.
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from ..params import param, pytree_dataclass, state, static
from ..tables import RegularTable, interp
from ..units import RPM

__all__ = ["EngineParams", "EngineState", "initial_state", "wot_torque", "pump_limits", "max_power", "operating_point",
           "fuel_rate", "shaft_torque", "speed_control", "speed_step", "on_off_step", "start_cost", "cranking",
           "firing"]

_TINY_TORQUE = 1e-3     # N m: floor of divisions by a pump torque (t_pump_max, torque_per_x may be 0 at dp = 0)
_OMEGA_FLOOR = 1e-3     # rad/s: the operating speed divides the power; a cap <= 0 must not make it 0
_TINY_SLOPE = 1e-9      # N m / (rad/s): a WOT segment flatter than this has no crossing or vertex
_CRANK_TOL = 1e-5       # s: t_switch is a float sum of dt's; cranking while t_switch <= crank_time + this
_T_SAT_MARGIN = 1.0     # s: t_switch saturates at max(min_on_time, min_off_time, crank_time + this)


def _table_field(unit: str, doc: str):
    return dataclasses.field(metadata=dict(kind="data", unit=unit, doc=doc))


@pytree_dataclass
class EngineParams:
    """Engine, its maps and derived min-BSFC line, the shaft and its speed controller, the start/stop latch."""
    fuel_map: RegularTable = _table_field("kg/s over (rad/s, N m)", "fuel-rate map over (speed, brake torque)")
    wot: RegularTable = _table_field("N m over rad/s", "wide-open-throttle torque over speed")
    line_speed: RegularTable = _table_field("rad/s over W", "min-BSFC line: speed vs brake power (derived)")
    line_torque: RegularTable = _table_field("N m over W", "min-BSFC line: torque vs brake power (derived)")
    line_fuel: RegularTable = _table_field("kg/s over W", "min-BSFC line: fuel rate vs brake power (derived)")
    j_eq: float = param(0.25, "kg m^2", 0.05, 3.0,
                        "engine + pump inertia at the crank (estimate: V8 crank, rods, flexplate ~0.2, "
                        "125 cc pump rotor and coupling ~0.05)")
    omega_idle: float = param(650.0 * RPM, "rad/s", 500.0 * RPM, 1000.0 * RPM,
                              "idle speed, lowest speed of the min-BSFC line (rederive() after changing)")
    lhv: float = param(42.9e6, "J/kg", 42.6e6, 43.2e6, "gasoline lower heating value (fuel energy in the audit)")
    fuel_density: float = param(745.0, "kg/m^3", 700.0, 780.0, "gasoline density (MPG)")
    accessory_power: float = param(1.0e3, "W", 0.0, 10.0e3, "accessory load (from the crank when on)")
    start_fuel: float = param(3.0e-3, "kg", 0.0, 10.0e-3,
                              "fuel per start, booked once at the start (covers the enrichment of the first firings; "
                              "no map fuel while cranking): ~9 s of this engine's warm idle fuel (0.34 g/s), the "
                              "warm-restart equivalent measured by Argonne (Gaines, Rask, Keller 2013: a restart uses "
                              "less fuel than 10 s of idling; DOE VTO Fact of the Week #1239); 0.5-3 g for "
                              "sensitivity")
    start_loss: float = param(1.5e3, "J", 0.0, 20.0e3,
                              "accumulator energy lost per start beyond the spin-up kinetic energy (estimate: "
                              "~0.3 s cranking at idle against ~88 N m friction, plus pump losses)")
    crank_time: float = param(0.35, "s", 0.0, 2.0,
                              "crank delay after a start: no brake torque and no map fuel (warm restart to first "
                              "firing and stable combustion; Mazda i-stop 0.35 s, conventional starter-motor "
                              "start-stop ~0.7 s)")
    min_on_time: float = param(2.0, "s", 0.0, 60.0,
                               "minimum time on after a start (estimate: crank 0.35 s plus ~1.2 s for the speed loop "
                               "to reach the operating point; battery-hybrid tools use 10 s (VECTO) to 30 s "
                               "(FASTSim), sized for much larger storage)")
    min_off_time: float = param(1.0, "s", 0.0, 60.0,
                                "minimum time off after a stop (estimate: spin-down J*idle/drag_off ~0.2 s to rest "
                                "before a restart, plus margin)")
    kp: float = param(1.5, "N m s/rad", 0.0, 50.0,
                      "speed PI proportional gain (pump load torque per rad/s of speed error; poles at -2, -4 "
                      "rad/s with J = 0.25)")
    ki: float = param(2.0, "N m/rad", 0.0, 200.0, "speed PI integral gain (pump load torque per rad of error)")
    aw_time: float = param(0.1, "s", 1e-3, 10.0, "back-calculation anti-windup tracking time")
    tau_ref: float = param(0.3, "s", 0.0, 5.0,
                           "time constant of the speed reference filter (the PI tracks the filtered operating-point "
                           "speed, with its acceleration torque fed forward)")
    pump_drive_ratio: float = param(1.0, "-", 0.3, 3.0, "engine pump speed / engine speed")
    pump_torque_fraction: float = param(0.95, "-", 0.5, 1.0,
                                        "share of the pump's ideal full-displacement torque the operating point "
                                        "may use (SPEC T_e <= d_p*dP*eta; the rest is speed-control authority)")
    drag_off: float = param(88.0, "N m", 0.0, 300.0,
                            "motoring friction torque when off (Willans l = 2.4 bar FMEP at 4.6 L)")
    name: str = static("v8_4p6", "name of the map set (reports)")


@pytree_dataclass
class EngineState:
    omega: jnp.ndarray = state("engine (crank) speed", "rad/s")
    omega_ref: jnp.ndarray = state("filtered speed reference of the speed PI", "rad/s")
    pi_integ: jnp.ndarray = state("speed PI integral term, as pump load torque", "N m")
    on: jnp.ndarray = state("on/off latch, 0.0 or 1.0", "-")
    t_switch: jnp.ndarray = state("time in the current on/off mode (dt on the step of a switch), saturating at "
                                  "max(min_on, min_off, crank_time + 1 s)", "s")


def initial_state(p: EngineParams, on=0.0, omega=None, dtype=jnp.float32) -> EngineState:
    """Engine at rest and off (default), or on at idle (``on=1``, firing: not cranking); timers saturated so it may
    switch at once."""
    on = jnp.asarray(on, dtype)
    omega = on * p.omega_idle if omega is None else omega
    t_sat = _t_saturation(p)
    omega = jnp.asarray(omega, dtype)
    return EngineState(omega=omega, omega_ref=omega, pi_integ=jnp.zeros((), dtype),
                       on=on, t_switch=jnp.asarray(t_sat, dtype))


# ----------------------------------------------------------------------------------------------------------------
# Hot path (pure, traced, one design; vmap from outside)
# ----------------------------------------------------------------------------------------------------------------

def wot_torque(p: EngineParams, omega):
    """WOT torque (N m) at engine speed omega (rad/s), clamped to the curve's end values outside it."""
    return interp(p.wot, omega)


def pump_limits(p: EngineParams, displacement, dp, omega_pump_rated):
    """``(t_pump_max, omega_max)`` at the crank for the operating point, from the engine pump's displacement
    (m^3/rev), the pressure difference across it (Pa) and its rated speed (rad/s)."""
    d = displacement * (1.0 / (2.0 * math.pi))
    t_pump_max = p.pump_torque_fraction * p.pump_drive_ratio * d * jnp.maximum(dp, 0.0)
    return t_pump_max, omega_pump_rated / p.pump_drive_ratio


def _speed_cap(p: EngineParams, omega_max):
    return jnp.minimum(omega_max, float(p.wot.axis(0)[-1]))      # Python float: weakly typed, keeps float32


def max_power(p: EngineParams, t_pump_max, omega_max):
    """Maximum feasible brake power (W): max over ``idle <= omega <= min(omega_max, WOT end)`` of
    ``omega*min(WOT(omega), t_pump_max)``.

    Exact for the piecewise-linear WOT: on each segment the maximum of ``omega*min(T0 + s*(omega - omega0), t_p)``
    lies at an end, at the crossing ``WOT = t_p``, or at the vertex of ``omega*WOT(omega)`` (concave segments), all
    clipped to the segment's allowed part. If the speed cap is below idle, the cap itself is the only speed.
    """
    values = p.wot.values
    step = p.wot.step[0]
    w0 = p.wot.origin[0] + step * jnp.arange(values.shape[0] - 1, dtype=values.dtype)   # keeps the table's dtype
    t0, t1 = values[:-1], values[1:]
    s = (t1 - t0) / step
    tp = jnp.maximum(t_pump_max, 0.0)
    cap = _speed_cap(p, omega_max)
    lo_all = jnp.minimum(p.omega_idle, cap)
    lo = jnp.maximum(w0, lo_all)
    hi = jnp.minimum(w0 + step, cap)
    valid = lo <= hi
    hi = jnp.maximum(hi, lo)
    flat = jnp.abs(s) <= _TINY_SLOPE
    s_safe = jnp.where(flat, 1.0, s)
    w_cross = jnp.where(flat, lo, w0 + (tp - t0) / s_safe)
    concave = s < -_TINY_SLOPE
    w_vert = jnp.where(concave, (s * w0 - t0) / (2.0 * jnp.where(concave, s, -1.0)), lo)
    cands = jnp.stack([lo, hi, jnp.clip(w_cross, lo, hi), jnp.clip(w_vert, lo, hi)])     # (4, n - 1)
    g = cands * jnp.minimum(t0 + s * (cands - w0), tp)
    g = jnp.where(valid, g, 0.0)
    g_cap = cap * jnp.minimum(wot_torque(p, cap), tp)        # covers cap < idle (then no segment is valid)
    return jnp.maximum(jnp.max(g), jnp.where(cap <= p.omega_idle, g_cap, 0.0))


def operating_point(p: EngineParams, power_cmd, t_pump_max, omega_max, power_max=None):
    """``(omega_des rad/s, torque_des N m, power W, fuel_rate kg/s)`` for a commanded brake power (W);
    ``power_max``: :func:`max_power` at these limits where the caller has it already (XLA did not merge the two
    copies: each took about 8 % of the dynamic step's kernel time, jax.profiler at batch 512 per device, YNNPACK
    reductions on).

    The min-BSFC point where feasible; else the least-fuel feasible point (line speed clipped to
    ``[P/t_pump_max, min(omega_max, WOT end)]``, exact for iso-power-unimodal fuel and unimodal WOT power); where the
    power is infeasible, the maximum feasible power. The torque is finally capped by ``t_pump_max`` and WOT, so the
    point is feasible even where the line's interpolation in power grazes WOT (then ``power`` is a hair below).
    """
    tp = jnp.maximum(t_pump_max, 0.0)
    cap = _speed_cap(p, omega_max)
    power = jnp.clip(power_cmd, 0.0, max_power(p, tp, omega_max) if power_max is None else power_max)
    omega_line = interp(p.line_speed, power)
    omega_lo = jnp.maximum(power / jnp.maximum(tp, _TINY_TORQUE), p.omega_idle)   # idle: the line already is
    omega = jnp.minimum(jnp.maximum(omega_line, omega_lo), cap)                    # (kept if idle is swept)
    omega = jnp.maximum(omega, _OMEGA_FLOOR)   # only a degenerate cap (<= 0) gets here
    torque = jnp.minimum(jnp.minimum(power / omega, tp), wot_torque(p, omega))
    return omega, torque, omega * torque, interp(p.fuel_map, omega, torque)


def fuel_rate(p: EngineParams, omega, torque, on=1.0, crank=0.0):
    """Fuel rate (kg/s) from the map at speed (rad/s) and brake torque (N m, floored at 0); zero when off and, with
    ``crank`` = :func:`cranking` (0/1, default 0), zero while cranking (the start fuel covers it)."""
    return on * (1.0 - crank) * interp(p.fuel_map, omega, jnp.maximum(torque, 0.0))


def shaft_torque(p: EngineParams, on, omega, torque_cmd, crank=0.0):
    """``(torque_brake, torque_shaft)`` in N m.

    ``torque_brake``: the commanded torque within [0, WOT(omega)] when on, 0 when off (feed it to :func:`fuel_rate`).
    ``torque_shaft``: what drives the pump: brake torque minus the accessory torque
    ``accessory_power/max(omega, idle/2)`` when on; ``-drag_off`` when off (the engine spins down;
    :func:`speed_step` stops it at 0).
    ``crank`` (0/1, :func:`cranking`; default 0): while cranking both are 0 (on but not firing: the starting machine
    holds the speed and pays friction and accessories, see the module notes).
    """
    t_on = jnp.clip(torque_cmd, 0.0, wot_torque(p, omega))
    t_acc = p.accessory_power / jnp.maximum(omega, 0.5 * p.omega_idle)
    fire = on * (1.0 - crank)
    return fire * t_on, fire * (t_on - t_acc) - (1.0 - on) * p.drag_off


def speed_control(p: EngineParams, state: EngineState, omega_des, torque_shaft, torque_per_x, dt, torque_loss=0.0,
                  crank=0.0):
    """Pump displacement fraction ``x_pump`` in [0, 1] holding ``omega_des``; returns ``(x_pump, new_state)`` with
    the controller fields (``omega_ref``, ``pi_integ``) advanced and ``omega`` untouched.

    Two degrees of freedom. The reference ``omega_ref`` follows ``omega_des`` through a first-order filter
    (``tau_ref``, implicit step); the PI acts on the pump load torque at the crank,
    ``u = torque_shaft - J*d(omega_ref)/dt + kp*e + integ`` with ``e = omega - omega_ref`` (feed-forward: the load
    that balances the engine while the shaft follows the reference), and
    ``x_pump = clip((u - torque_loss)/torque_per_x, 0, 1)``, ``torque_per_x = ratio*d*dp`` the ideal load per unit x,
    ``torque_loss`` the pump's loss torque at the crank (0 if unknown: the integral absorbs it). With the ideal pump the
    error obeys ``J s^2 + kp s + ki``, so a step in ``omega_des`` that the pump can follow gives no PI action and no
    overshoot. Anti-windup by back-calculation, ``integ += dt*ki*e + (u_sat - u)*dt/(aw_time + dt)`` (continuous, no
    switching; the implicit weight is stable for any dt). Off, or cranking (``crank`` = 1, :func:`cranking`; default
    0): ``x_pump = 0``, integral reset, reference = speed.
    """
    omega_ref = state.omega_ref + (omega_des - state.omega_ref) * (dt / (p.tau_ref + dt))
    accel_ref = (omega_des - state.omega_ref) / (p.tau_ref + dt)
    e = state.omega - omega_ref
    u = torque_shaft - p.j_eq * accel_ref + p.kp * e + state.pi_integ
    x = jnp.clip((u - torque_loss) / jnp.maximum(torque_per_x, _TINY_TORQUE), 0.0, 1.0)
    u_sat = x * torque_per_x + torque_loss
    integ = state.pi_integ + dt * p.ki * e + (u_sat - u) * (dt / (p.aw_time + dt))
    on = state.on * (1.0 - crank)
    new = state.replace(omega_ref=on * omega_ref + (1.0 - on) * state.omega, pi_integ=on * integ)
    return on * x, new


def speed_step(p: EngineParams, omega, torque_shaft, torque_pump, dt, damping=0.0, crank=0.0):
    """Next engine speed (rad/s) from ``J_eq*d(omega)/dt = torque_shaft - torque_pump`` (eq. 1), never below 0.

    ``damping`` (N m s/rad, >= 0) is d(torque_pump - torque_shaft)/d(omega) if the caller has it: the step is then
    linearly implicit in it (``omega + dt*f/(J + dt*damping)``); with 0 it is explicit Euler, exact for torques
    constant over the step. While cranking (``crank`` = 1, :func:`cranking`; default 0) the speed is held (the
    starting machine holds it; pass torques that are 0 then, as :func:`shaft_torque` gives).
    """
    free = jnp.maximum(omega + dt * (torque_shaft - torque_pump) / (p.j_eq + dt * damping), 0.0)
    return crank * omega + (1.0 - crank) * free


def on_off_step(p: EngineParams, state: EngineState, request_on, dt):
    """Advance the on/off latch by one step: ``(new_state, started, stopped)`` (events as 0.0/1.0).

    The latch follows ``request_on`` (> 0.5 means on) once the engine has been in its current mode at least
    ``min_on_time`` (on) or ``min_off_time`` (off); the crank delay counts as on time. A start sets the speed to at
    least idle (instant spin-up, paid by :func:`start_cost`); a switch resets the PI (integral 0, reference = speed).
    The timer restarts at dt on a switch and saturates at ``max(min_on_time, min_off_time, crank_time + 1 s)`` (it is
    only compared with those); :func:`cranking` of the returned state is 1 from the step of the start for
    ``crank_time``.
    """
    on = state.on
    want = (jnp.asarray(request_on) > 0.5).astype(on.dtype)
    t_min = on * p.min_on_time + (1.0 - on) * p.min_off_time
    may = state.t_switch >= t_min - 0.5 * dt
    new_on = jnp.where(may, want, on)
    started = new_on * (1.0 - on)
    stopped = on * (1.0 - new_on)
    switched = started + stopped
    t_next = jnp.where(switched > 0.5, dt, jnp.minimum(state.t_switch + dt, _t_saturation(p)))
    omega = jnp.where(started > 0.5, jnp.maximum(state.omega, p.omega_idle), state.omega).astype(state.omega.dtype)
    omega_ref = jnp.where(switched > 0.5, omega, state.omega_ref).astype(state.omega_ref.dtype)
    integ = jnp.where(switched > 0.5, 0.0, state.pi_integ).astype(state.pi_integ.dtype)
    new = EngineState(omega=omega, omega_ref=omega_ref, pi_integ=integ, on=new_on,
                      t_switch=t_next.astype(state.t_switch.dtype))
    return new, started, stopped


def start_cost(p: EngineParams, started, omega_before):
    """``(fuel kg, accumulator energy J, lost energy J)`` of the starts flagged by ``started`` (0/1).

    The accumulator energy is the spin-up kinetic energy ``J/2*(idle^2 - omega_before^2)`` (stored in the shaft,
    which the audit counts) plus ``start_loss`` (counted as a loss), so the energy books balance for any J and idle.
    """
    ke = 0.5 * p.j_eq * jnp.maximum(p.omega_idle ** 2 - omega_before ** 2, 0.0)
    return started * p.start_fuel, started * (ke + p.start_loss), started * p.start_loss


def _t_saturation(p: EngineParams):
    """Where ``t_switch`` saturates: past every time it is compared with (min on/off times, the crank delay)."""
    return jnp.maximum(jnp.maximum(p.min_on_time, p.min_off_time), p.crank_time + _T_SAT_MARGIN)


def cranking(p: EngineParams, state: EngineState):
    """1.0 while the engine is cranking, else 0.0 (same dtype as ``state.on``): on, and in its current (on) mode for
    at most ``crank_time``.

    ``t_switch`` is dt on the step of the start (:func:`on_off_step`), so the start step and the following ones up to
    ``t_switch <= crank_time`` crank: ``floor(crank_time/dt)`` steps, the crank delay to within one step.
    ``crank_time = 0`` never cranks. Use the state *after* :func:`on_off_step` of this step.
    """
    inside = state.t_switch <= p.crank_time + _CRANK_TOL
    return state.on * inside.astype(state.on.dtype)


def firing(p: EngineParams, state: EngineState):
    """1.0 while the engine is on and past its crank delay (producing torque, burning map fuel), else 0.0."""
    return state.on * (1.0 - cranking(p, state))
