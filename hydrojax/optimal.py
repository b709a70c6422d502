"""The least fuel any engine controller could burn on a cycle with a design's hardware: a batched dynamic-programming
(DP) bound on the quasi-static model, charge-sustaining (docs/model.md section 27).

A sweep ranks designs under one heuristic controller (the SOC thermostat). The DP bound separates the hardware from
that controller: for each design it finds the engine on/off and power sequence of least fuel that follows the trace
and ends with the accumulator's oil where it started. ``mpg_dp / mpg_raw - 1`` is then the *control gap*, what a
better controller could still win on that design.

The problem (per design and cycle, stages of ``Settings.dt``, the engine command held over a stage):

- **state**: the HP accumulator's oil fraction ``y = oil/oil_max`` on a uniform grid over [0, 1] (the volume SOC), and
  the engine's on/off state with the time it has been in it (stages, saturating), so that ``min_on_time`` and
  ``min_off_time`` hold as in the model's latch and a start costs what the engine model says: ``start_fuel``, the
  accumulator's spin-up and ``start_loss`` energy, and ``crank_time`` of the start stage without power.
- **gas temperature**: taken at its quasi-static value, the foam-damped adiabat through the start (oil fraction
  ``y0`` at the wall temperature), both vessels. The thermal time constant (60 s) is long against the cycles'
  pressure swings and the heuristic's own runs stay on that adiabat (UDDS, the paper design: gas temperature a
  function of SOC within 3.1 K rms over a 276-330 K swing), so the one-dimensional state keeps the pressure right;
  what it leaves out is the slow relaxation to the wall and its loss (heat to the wall: 0.23 % of the fuel energy
  on that run).
- **controls**: engine off, or on at one of ``levels`` brake powers ``P_top*c/levels`` on the min-BSFC line
  (:func:`hydrojax.components.engine.operating_point`, pump-limited at the stage's pressure), ``P_top`` the design's
  highest pump-limited power over the grid. The engine sits at its operating point (no speed transient).
- **the wheel side**: the quasi-static model's own step (:func:`hydrojax.models.quasi_static.step`) with the engine
  held off and no accessory load, run at ``substeps`` steps per stage along the trace with the accumulator pinned
  at each of ``wheel_points`` oil fractions (its gas on the adiabat), the engagement latch and line flows carried:
  the oil the wheel machines, their line drops, engagements and the relief valve take from the accumulator over each
  stage, and how far the truck falls behind the trace there (beyond the best any oil fraction does: the hardware's
  own limit). Interpolated linearly between those oil fractions.
- **transition**: the oil change over a stage is the wheel side's plus the pump's delivery at the engine level, less
  the accessory motor's flow while the engine is not firing and a start's energy, at the midpoint oil fraction
  (two-stage, second order in the stage's change).
- **cost**: the engine map's fuel at the level (midpoint pressure) while firing, plus ``start_fuel`` per start.
- **constraints** (penalty method): a state is infeasible where the oil fraction leaves [0, 1] or where the latch
  forbids the switch; the cost there is :data:`PENALTY`. Falling behind the trace by more than
  :data:`STAGE_TOLERANCE` beyond the hardware's limit costs :data:`LAG_COST` per m/s (soft: far above any stage's
  fuel, so the path falls behind only where no command sequence keeps up; ``dp_lag_s`` says where). The end state must
  hold at least the start's oil (the terminal cost rises from 0 at ``y0`` to the penalty one grid step below it), so
  the DP ends charge-sustaining to within the grid and no correction is applied.

The backward pass is a ``lax.scan`` over the stages with the cost-to-go interpolated linearly on the grid. It keeps
the cost-to-go only at the end of every ``segment`` stages (checkpoints); the forward pass recomputes one segment's
cost-to-go at a time from its checkpoint and, at each stage, chooses the control of least fuel plus cost-to-go at the
state actually reached (continuous, not snapped to the grid), through the same transition, so the fuel it reports is
the fuel of a real control sequence. Memory per design: (K/S + S) * E * N floats (UDDS, the defaults: about 120 kB)
against K * E * N for the whole cost-to-go. Everything is one design; :func:`bound` vmaps, jits and shards it over a
batch.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import metrics as mx
from .components import engine as eng
from .components import gas_accumulator as gas
from .components import line as ln
from .components import pump_motor as pm
from .design import batch_size
from .models import hybrid as hy
from .models import quasi_static as qs
from .models.base import STRAIGHT
from .numerics import cast_floats
from .params import pytree_dataclass, state
from .scenarios import Scenario
from .simulate import _trace_at, batched, shard_batch, step_inputs
from . import vehicle as veh

__all__ = ["Settings", "Tables", "Path", "PENALTY", "STAGE_TOLERANCE", "LAG_COST", "METRICS", "REPLAY_METRICS",
           "CYCLE_METRICS", "COMBINED_METRICS", "GAP_MIN_DISTANCE", "control_gap", "trace_distance", "engine_states",
           "tables", "transition", "backward", "forward", "solve", "start_cost", "surplus_credit", "bound",
           "replay"]

PENALTY = 1.0e3       # kg: the cost of an infeasible state; a cost-to-go above half of it means "no feasible path"
# m/s: the speed a stage may lose behind the trace beyond the hardware's best at any oil fraction (summed over its
# steps, each restarted on the trace): interpolation noise only. The loss is not carried to the next stage, so a
# tolerance is a speed the bound could shed every stage for free: 0.09 m/s (a tenth of the EPA band) let it cruise
# HWFET at too low a pressure and moved the bound +28 % from dt 1 s to 0.5 s; 2 mm/s a stage is worth about 0.1 kW
# at highway speed
STAGE_TOLERANCE = 0.002
# kg per m/s: the cost of a stage's loss beyond that tolerance (a soft constraint: 1 mm/s costs 100 g, some forty
# stages' fuel, so no fuel saving buys a lag; a few forced stages of 0.3 m/s stay well below PENALTY): the bound falls
# behind only where no command sequence keeps up, as at a launch right after the start on a design whose start
# charge is too low for it, where the heuristic also falls behind (at full pedal, which EPA excuses); dp_lag_s
# reports it
LAG_COST = 100.0

METRICS = {
    "mpg_dp": "MPG of the DP bound (least fuel of any engine controller, charge-sustaining; no correction)",
    "mpg_label_dp": "EPA label-adjusted MPG of the DP bound (NaN for unlabelled cycles)",
    "fuel_kg_dp": "fuel of the DP bound's control sequence",
    "engine_starts_dp": "engine starts of the DP bound's control sequence",
    "engine_on_s_dp": "engine on time of the DP bound's control sequence",
    "soc_error_dp": "end minus start oil fraction of the DP bound's path (>= 0 up to the grid)",
    "dp_backward_kg": "the backward pass's cost-to-go at the start state (the forward fuel agrees with it; it adds "
                      "LAG_COST per m/s where the path falls behind, dp_lag_s > 0)",
    "dp_feasible": "1 where the DP found a feasible charge-sustaining path",
    "dp_hardware_limited_s": "time in stages where the truck falls behind the trace at any oil fraction (its "
                             "hardware's limit; the bound follows it as closely as the hardware can there)",
    "dp_lag_s": "time in stages where the bound's path falls behind more than the hardware must (no command "
                "sequence keeps up: typically the first launch from a low start charge)",
    "dp_surplus_kg": "the fuel the end's oil above the start would save had the cycle begun with it: the backward "
                     "pass's cost-to-go at the start, at y0 minus at the end's oil fraction (surplus_credit; NaN "
                     "where the path falls behind, dp_lag_s > 0, whose cost-to-go holds lag costs)",
    "mpg_dp_credited": "MPG of the DP bound with dp_surplus_kg credited (a variant: the surplus a cycle's last "
                       "braking forces valued at the bound's own cost of oil; mpg_dp credits nothing)",
}
REPLAY_METRICS = {            # bound(..., replay=True)
    "mpg_dp_replay": "the DP's engine commands replayed in the quasi-static model itself (its engine speed dynamics "
                     "and gas relaxation), charge-sustaining corrected as mpg_raw: what that open-loop sequence "
                     "achieves",
    "fuel_kg_dp_replay": "fuel of that replay",
    "soc_error_dp_replay": "end minus start oil fraction of that replay",
    "lag_dp_replay_mps": "the replay's largest speed shortfall behind the trace at a step",
}


# what a sweep with scenarios.optimal writes per cycle (<cycle>.<metric>) and combined (combined.<metric>)
CYCLE_METRICS = {**METRICS, "control_gap": "mpg_dp / mpg_raw - 1: what a better engine controller could still win "
                                           "on that design and cycle over the sweep's heuristic run (mpg_raw); NaN "
                                           "where that run fell behind (control_gap())"}
COMBINED_METRICS = {"mpg_dp": "55/45 harmonic combination of udds.mpg_dp and hwfet.mpg_dp",
                    "mpg_label_dp": "the label combination of udds.mpg_label_dp and hwfet.mpg_label_dp",
                    "control_gap": "combined.mpg_dp / combined.mpg_raw - 1"}


# the share of the trace's distance a heuristic run must cover for its control gap to be defined: below it, the run
# leaned on EPA's full-pedal excuse for long (the paper sweep's gap stays above +3.8 % up to 5 % short on UDDS and
# turns negative beyond, reports/optimal.md)
GAP_MIN_DISTANCE = 0.98


def control_gap(mpg_dp, mpg_raw, distance_m=None, trace_distance_m=None):
    """``mpg_dp / mpg_raw - 1``: NaN where either is missing or not positive, and where the heuristic run drove
    less than :data:`GAP_MIN_DISTANCE` of the trace's distance ``trace_distance_m`` (``distance_m`` its own): it
    leaned on EPA's full-pedal excuse to fall behind (40 CFR 86.115-78(b)(1)) and so did less work than the bound,
    which follows the trace as closely as the hardware can; the two answer different tasks there."""
    a, b = np.asarray(mpg_dp, np.float64), np.asarray(mpg_raw, np.float64)
    ok = (a > 0.0) & (b > 0.0) & np.isfinite(a) & np.isfinite(b)
    if distance_m is not None:
        ok &= np.asarray(distance_m, np.float64) >= GAP_MIN_DISTANCE * float(trace_distance_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ok, a / b - 1.0, np.nan)


@dataclasses.dataclass(frozen=True)
class Settings:
    """The DP's discretisation (static: one compiled program per settings)."""
    dt: float = 1.0              # s: the decision stage, the engine command held over it
    substeps: int = 4            # quasi-static steps per stage on the wheel side (0.25 s: the model's cycle step)
    soc_points: int = 101        # grid of the cost-to-go over oil fraction [0, 1]
    wheel_points: int = 21       # oil fractions where the wheel side is simulated (interpolated between them)
    levels: int = 10             # engine power levels on the min-BSFC line, besides off
    segment: int = 32            # stages between the backward pass's checkpoints of the cost-to-go

    def __post_init__(self):
        checks = [("dt", self.dt > 0.0), ("substeps", self.substeps >= 1), ("soc_points", self.soc_points >= 3),
                  ("wheel_points", self.wheel_points >= 2), ("levels", 1 <= self.levels <= 254),
                  ("segment", self.segment >= 1)]
        for name, ok in checks:
            if not ok:
                raise ValueError(f"optimal.Settings.{name} = {getattr(self, name)!r} is out of range")


@pytree_dataclass
class Tables:
    """One design's DP problem on one cycle (leaves per design; shapes in the docs)."""
    dv_wheel: jnp.ndarray = state("(K, Nw) oil change of the HP accumulator over each stage from the wheel side", "m^3")
    shortfall: jnp.ndarray = state("(K, Nw) the stage's summed speed shortfall behind the trace at that oil fraction "
                                   "beyond the best (short_best); above STAGE_TOLERANCE the stage is not followed",
                                   "m/s")
    short_best: jnp.ndarray = state("(K,) the stage's summed speed shortfall at the best oil fraction: the "
                                    "hardware's own limit, the same for any controller", "m/s")
    rows: jnp.ndarray = state("(C, N, 4) per control (0: off) and grid point: the pump's delivery into HP and the "
                              "engine's fuel rate, both firing (m^3/s, kg/s); the accessory motor's flow from HP "
                              "while the engine is not firing (m^3/s); the oil a start takes from HP (m^3)", "mixed")
    power: jnp.ndarray = state("(C,) the engine's brake power per control (0: off)", "W")
    start_fuel: jnp.ndarray = state("fuel per start", "kg")
    fire_start: jnp.ndarray = state("firing fraction of a start's stage (the crank delay without power)", "-")
    n_on: jnp.ndarray = state("stages the engine must stay on after a start", "-")
    n_off: jnp.ndarray = state("stages the engine must stay off after a stop", "-")
    oil_max: jnp.ndarray = state("oil at SOC 1", "m^3")
    y0: jnp.ndarray = state("start (and end) oil fraction, a grid point", "-")
    lo: jnp.ndarray = state("the grid's first oil fraction (the grid is lo + i*h, shifted to hold y0)", "-")
    h: jnp.ndarray = state("the grid's step, 1/(N - 1)", "-")
    dt: jnp.ndarray = state("stage length", "s")
    active: jnp.ndarray = state("(K,) 0 on the padding stages after the cycle (nothing moves there)", "-")


@pytree_dataclass
class Path:
    """The forward pass, per stage (leading axis K)."""
    y: jnp.ndarray = state("oil fraction at the stage's start", "-")
    engine: jnp.ndarray = state("engine state index at the stage's start", "-")
    control: jnp.ndarray = state("control (0 off, c: level c)", "-")
    fuel: jnp.ndarray = state("fuel over the stage", "kg")
    started: jnp.ndarray = state("1 where the engine starts in the stage", "-")
    lag: jnp.ndarray = state("the stage's loss behind the trace beyond the hardware's best and STAGE_TOLERANCE",
                             "m/s")
    feasible: jnp.ndarray = state("0 where the stage's transition is infeasible", "-")


# ------------------------------------------------------------------------------------------ the engine's latch

def engine_states(m: int, n_controls: int):
    """The latch as a finite machine: states ``0..m-1`` off for 1..m stages, ``m..2m-1`` on for 1..m stages (the
    count saturating at m). Returns numpy ``(next (E, C), started (E, C), firing (E, C), tau (E,), is_on (E,))``."""
    e = np.arange(2 * m)
    on = e >= m
    tau = e % m + 1
    c = np.arange(n_controls)
    nxt = np.where(c[None, :] == 0, np.where(on, 0, np.minimum(e + 1, m - 1))[:, None],
                   np.where(on, np.minimum(e + 1, 2 * m - 1), m)[:, None])
    started = (~on)[:, None] & (c[None, :] > 0)
    return nxt, started, (c[None, :] > 0) & np.ones((2 * m, 1), bool), tau, on


def _stages(t_min, dt):
    """Stages a latch mode must last: the model's rule ``time_in_mode >= t_min - dt/2`` counted in stages."""
    return jnp.maximum(jnp.ceil(t_min / dt - 0.5), 1.0)


def latch_size(designs, dt: float) -> int:
    """The (static) saturation count of :func:`engine_states` for a stacked batch: its longest minimum on/off time."""
    e = designs.engine
    t = max(float(np.max(np.asarray(e.min_on_time))), float(np.max(np.asarray(e.min_off_time))))
    return max(int(math.ceil(t / dt - 0.5)), 1)


# ------------------------------------------------------------------------------------------------ the tables

def _grid(n, dtype):
    return jnp.linspace(0.0, 1.0, n, dtype=dtype)


def _cell(n, y, lo, h):
    u = jnp.clip((y - lo) / h, 0.0, n - 1.0)
    i = jnp.clip(jnp.floor(u), 0, n - 2).astype(jnp.int32)
    return i, u - i


def _lerp(table, y, lo=0.0, h=None):
    """``table`` (n,) on the uniform grid ``lo + i*h`` (default: over [0, 1]) at ``y`` (any shape), linear,
    clamped."""
    n = table.shape[-1]
    i, w = _cell(n, y, lo, 1.0 / (n - 1) if h is None else h)
    return table[i] * (1.0 - w) + table[i + 1] * w


def _lerp_rows(table, rows, y, lo=0.0, h=None):
    """``table[rows, :]`` (C, n) interpolated at ``y`` as :func:`_lerp`; ``rows`` broadcasts against ``y``."""
    n = table.shape[-1]
    i, w = _cell(n, y, lo, 1.0 / (n - 1) if h is None else h)
    return table[rows, i] * (1.0 - w) + table[rows, i + 1] * w


def _adiabat(pp: hy.HybridPrepared, y0, ys, n_sub: int = 64):
    """``(acc dtemp, res dtemp)`` at oil fractions ``ys``: both vessels moved from ``y0`` at the wall temperature
    with no heat to the wall (the foam-damped adiabat), ``n_sub`` exact thermal steps each."""
    d = pp.design
    acc_c, res_c = pp.acc.replace(heat_rate=0.0 * pp.acc.heat_rate), pp.res.replace(heat_rate=0.0 * pp.res.heat_rate)
    oil0 = y0 * pp.acc.oil_max

    def one(y):
        dv = (y * pp.acc.oil_max - oil0) / n_sub
        z = jnp.zeros_like(oil0)

        def sub(carry, _):
            a, r = carry
            a2, _ = gas.step(d.accumulator, acc_c, a, dv, 1.0)
            r2, _ = gas.step(d.reservoir, res_c, r, -dv, 1.0, oil_volume_new=pp.oil_total - a2.oil_volume)
            return (a2, r2), None
        (a, r), _ = lax.scan(sub, (gas.GasState(oil_volume=oil0, dtemp=z),
                                   gas.GasState(oil_volume=pp.oil_total - oil0, dtemp=z)), None, length=n_sub)
        return a.dtemp, r.dtemp
    return jax.vmap(one)(ys)


def _pressures(pp: hy.HybridPrepared, ys, dtemp_acc, dtemp_res):
    d = pp.design
    oil = ys * pp.acc.oil_max
    acc = gas.observe(d.accumulator, pp.acc, gas.GasState(oil_volume=oil, dtemp=dtemp_acc))
    res = gas.observe(d.reservoir, pp.res, gas.GasState(oil_volume=pp.oil_total - oil, dtemp=dtemp_res))
    return acc.pressure - res.pressure


def _engine_at(pp: hy.HybridPrepared, dp_p, power):
    """``(delivery m^3/s, fuel kg/s)`` of the engine and pump at brake power ``power`` on the min-BSFC line, the pump
    at port pressure difference ``dp_p`` taking the shaft's torque (accessories off the crank)."""
    d = pp.design
    e = d.engine
    ratio = e.pump_drive_ratio
    t_max, w_max = eng.pump_limits(e, d.pump.displacement, dp_p, d.pump.speed_rated)
    w, t, _, _ = eng.operating_point(e, power, t_max, w_max)
    t_brake, t_shaft = eng.shaft_torque(e, 1.0, w, t)
    x = jnp.clip(-pm.x_for_torque(d.pump, -t_shaft / ratio, ratio * w, dp_p, prepared=pp.pump), 0.0, 1.0)
    out = pm.evaluate(d.pump, -x, ratio * w, dp_p, prepared=pp.pump)
    return -out.q_hp, eng.fuel_rate(e, w, t_brake)


def _engine_tables(pp: hy.HybridPrepared, dp_node, levels: int):
    """``(q_pump (C, N), fuel_rate (C, N), power (C,))`` on the grid's pressures; row 0 is the engine off. The pump
    line's drop is taken at the pump's own delivery (one fixed-point pass from the node pressure)."""
    d = pp.design
    e = d.engine
    t_max, w_max = eng.pump_limits(e, d.pump.displacement, dp_node, d.pump.speed_rated)
    p_top = jnp.max(jax.vmap(lambda a, b: eng.max_power(e, a, b))(t_max, jnp.broadcast_to(w_max, t_max.shape)))
    powers = p_top * jnp.arange(1, levels + 1, dtype=dp_node.dtype) / levels

    def at(dp, power):
        q0, _ = _engine_at(pp, dp, power)
        return _engine_at(pp, dp - 2.0 * ln.pressure_drop(d.pump_line, -q0), power)
    q, fuel = jax.vmap(jax.vmap(at, in_axes=(0, None)), in_axes=(None, 0))(dp_node, powers)
    zero = jnp.zeros_like(dp_node)[None, :]
    return jnp.concatenate([zero, q]), jnp.concatenate([zero, fuel]), jnp.concatenate([zero[:, 0], powers])


def _wheel_side(pp: hy.HybridPrepared, scen: Scenario, ys, dtemp_acc, dtemp_res, n_stages: int, substeps: int, dt_model,
                dtype):
    """``(dv (K, Nw), shortfall (K, Nw), short_best (K,))``: the quasi-static step with the engine held off and no
    accessories, the accumulator pinned at each oil fraction of ``ys`` (gas on the adiabat), the vehicle on the trace
    at every step's start; the engagement latch and the line flows carried step to step. ``short_best``: the stage's
    speed shortfall at the best of those oil fractions (the hardware's own limit)."""
    d = pp.design
    ws = d.replace(engine=d.engine.replace(accessory_power=jnp.asarray(0.0, dtype)))
    pw = pp.replace(design=ws)
    inputs = step_inputs(scen, ws, dt_model, dtype)
    s0 = hy.initial_state(pw, STRAIGHT, jnp.asarray(0.5, dtype), 0.0, dtype)
    # a step the machines cannot drive ends short of the trace (elsewhere on it, to rounding). Each step restarts on
    # the trace, so a stage's shortfalls add up to the speed it would lose; what counts against an oil fraction is
    # its loss beyond the best any oil fraction does (no controller follows closer than the hardware can)

    def at(y, da, dr):
        acc = gas.GasState(oil_volume=y * pp.acc.oil_max, dtemp=da)

        def sub(carry, k):
            q_pm, clutch, idle = carry
            u = inputs(k).replace(engine_power=jnp.zeros((), dtype))           # the engine held off
            v = _trace_at(scen.trace, k.astype(dtype) * dt_model, scen.trace_dt)
            s = s0.replace(vehicle=veh.initial_state_straight(pw.vehicle, v, dtype), acc=acc, res_dtemp=dr,
                           q_pm=q_pm, clutch=clutch, clutch_idle=idle)
            new, _, _ = qs.step(pw, s, u, dt_model, STRAIGHT)
            lim = jnp.maximum(u.v_ref - new.vehicle.vx, 0.0)
            return (new.q_pm, new.clutch, new.clutch_idle), (new.acc.oil_volume - acc.oil_volume, lim)

        def stage(carry, j):
            return lax.scan(sub, carry, j * substeps + jnp.arange(substeps))
        _, (dv, lim) = lax.scan(stage, (s0.q_pm, s0.clutch, s0.clutch_idle), jnp.arange(n_stages))
        return jnp.sum(dv, axis=1), jnp.sum(lim, axis=1)
    dv, short = jax.vmap(at)(ys, dtemp_acc, dtemp_res)                  # (Nw, K)
    best = jnp.min(short, axis=0)
    return dv.T, (short - best).T, best


def tables(design, scen: Scenario, settings: Settings, dtype=jnp.float32) -> Tables:
    """One (resolved, unbatched) design's DP problem on the cycle ``scen`` (traced: vmap it)."""
    st = settings
    pp = hy.prepare(design, STRAIGHT)
    d, e = design, design.engine
    soc0 = jnp.where(jnp.isnan(scen.soc0), hy.default_soc(d), scen.soc0).astype(dtype)
    y0 = gas.initial_state(d.accumulator, pp.acc, soc0).oil_volume / pp.acc.oil_max
    n_stages = int(round(scen.duration_s / st.dt))
    h = jnp.asarray(1.0 / (st.soc_points - 1), dtype)
    lo = y0 - jnp.round(y0 / h) * h                 # the grid holds y0: the terminal constraint is exact on it
    y = lo + h * jnp.arange(st.soc_points, dtype=dtype)
    yw = _grid(st.wheel_points, dtype)
    da, dr = _adiabat(pp, y0, y)
    dp_node = _pressures(pp, y, da, dr)
    q_pump, fuel_rate, power = _engine_tables(pp, dp_node, st.levels)
    daw, drw = _adiabat(pp, y0, yw)
    dv, lim, short = _wheel_side(pp, scen, yw, daw, drw, n_stages, st.substeps, st.dt / st.substeps, dtype)
    pad = -n_stages % st.segment
    dv, lim = jnp.pad(dv, ((0, pad), (0, 0))), jnp.pad(lim, ((0, pad), (0, 0)))
    short = jnp.pad(short, (0, pad))
    dp_safe = jnp.maximum(dp_node, 1e5)
    _, start_acc, _ = eng.start_cost(e, 1.0, 0.0)
    dt = jnp.asarray(st.dt, dtype)
    return Tables(dv_wheel=dv, shortfall=lim, short_best=short,
                  rows=stack_rows(q_pump, fuel_rate,
                                  e.accessory_power / (dp_safe * d.hydraulics.accessory_motor_efficiency),
                                  start_acc / dp_safe), power=power, start_fuel=jnp.asarray(e.start_fuel, dtype),
                  fire_start=jnp.clip(1.0 - e.crank_time / dt, 0.0, 1.0), n_on=_stages(e.min_on_time, dt),
                  n_off=_stages(e.min_off_time, dt), oil_max=pp.acc.oil_max, y0=y0, lo=lo, h=h, dt=dt,
                  active=(jnp.arange(n_stages + pad) < n_stages).astype(dtype))


# ------------------------------------------------------------------------------------------------ the DP

def stack_rows(q_pump, fuel_rate, q_aux, start_dv):
    """:attr:`Tables.rows` from the per-control ``q_pump``, ``fuel_rate`` (C, N) and the per-point ``q_aux``,
    ``start_dv`` (N,)."""
    shape = q_pump.shape
    return jnp.stack([q_pump, fuel_rate, jnp.broadcast_to(q_aux, shape), jnp.broadcast_to(start_dv, shape)], -1)


def _rows_at(t: Tables, control, y):
    """The rows of ``control`` at oil fraction ``y`` (linear; one gather of all four)."""
    i, w = _cell(t.rows.shape[1], y, t.lo, t.h)
    a, b = t.rows[control, i], t.rows[control, i + 1]
    return a + (b - a) * w[..., None]


def _wheel_at(wheel_k, y):
    """The wheel side's ``(dv, shortfall)`` (Nw, 2) of a stage at oil fraction ``y``."""
    i, w = _cell(wheel_k.shape[0], y, 0.0, 1.0 / (wheel_k.shape[0] - 1))
    a, b = wheel_k[i], wheel_k[i + 1]
    return a + (b - a) * w[..., None]


def transition(t: Tables, wheel_k, active, y, started, firing, control, first=None):
    """``(y_next, fuel, ok, lag)`` of ``control`` from oil fraction ``y`` over a stage whose wheel side is ``wheel_k``
    (Nw, 2: oil change, shortfall); ``started`` and ``firing`` (0/1) from the latch; ``first``: the wheel side and
    the rows at ``y`` when the caller has them (the grid); ``lag`` the stage's loss behind the trace beyond the
    hardware's best and :data:`STAGE_TOLERANCE` (m/s, at the midpoint). Broadcasts over its arguments."""
    phi = firing * jnp.where(started > 0.5, t.fire_start, 1.0)        # firing fraction of the stage

    def rate(wheel, rows):
        return (wheel[..., 0] + t.dt * (phi * rows[..., 0] - (1.0 - phi) * rows[..., 2])
                - started * rows[..., 3]) / t.oil_max
    wheel0, rows0 = first if first is not None else (_wheel_at(wheel_k, y), _rows_at(t, control, y))
    y_mid = y + 0.5 * rate(wheel0, rows0)
    wheel, rows = _wheel_at(wheel_k, y_mid), _rows_at(t, control, y_mid)
    y_next = jnp.where(active > 0.5, y + rate(wheel, rows), y)
    fuel = active * (started * t.start_fuel + t.dt * phi * rows[..., 1])
    ok = ((y_next >= 0.0) & (y_next <= 1.0)) | (active < 0.5)
    lag = active * jnp.maximum(wheel[..., 1] - STAGE_TOLERANCE, 0.0)
    return y_next, fuel, ok, lag


def _choices(t: Tables, m: int, j_next, xs, y, e, c):
    """``(total, y_next, fuel, feasible, next engine state, started, lag)`` of every control from oil fraction ``y`` and
    engine state ``e`` by control ``c`` (broadcasting: the backward pass asks all (E, C, N) at once, the forward one
    (C,)); the cost-to-go ``j_next`` (E, N) of the next stage on the grid."""
    wheel_k, active = xs
    n_c = t.rows.shape[0]
    nxt, started, firing, tau, is_on = (jnp.asarray(a) for a in engine_states(m, n_c))
    dtype = t.rows.dtype
    st, fi = started[e, c].astype(dtype), firing[e, c].astype(dtype)
    y1, fuel, ok, lag = transition(t, wheel_k, active, y, st, fi, c)
    ok = ok & (_allowed(t, tau[e], is_on[e], c) | (active < 0.5))
    e1 = nxt[e, c]
    total = jnp.where(ok, fuel + LAG_COST * lag + _lerp_rows(j_next, e1, y1, t.lo, t.h), PENALTY)
    return total, y1, fuel, ok, e1, st, lag


def _allowed(t: Tables, tau, is_on, control):
    """The latch's rule: a start after ``n_off`` stages off, a stop after ``n_on`` stages on."""
    return jnp.where(is_on, (control > 0) | (tau >= t.n_on), (control == 0) | (tau >= t.n_off))


def terminal(t: Tables, m: int):
    """The end's cost on the grid (E, N): 0 from the start's oil fraction up, :data:`PENALTY` below (linear
    interpolation makes it a ramp over the one grid step below ``y0``)."""
    n = t.rows.shape[1]
    y = t.lo + t.h * jnp.arange(n, dtype=t.rows.dtype)
    row = jnp.where(y >= t.y0 - 0.5 * t.h, 0.0, PENALTY).astype(t.rows.dtype)
    return jnp.broadcast_to(row, (2 * m, n))


def _bellman(t: Tables, m: int, j_next, xs):
    """The cost-to-go at a stage's start (E, N) from the next stage's. The transition depends on the engine state
    only through whether the control starts the engine, so it is evaluated for (starts, C, N), not (E, C, N); at the
    grid points the rows need no interpolation."""
    wheel_k, active = xs
    n_c, n = t.rows.shape[:2]
    dtype = t.rows.dtype
    nxt, _, _, tau, is_on = (jnp.asarray(a) for a in engine_states(m, n_c))
    y = (t.lo + t.h * jnp.arange(n, dtype=dtype))[None, None, :]
    c = jnp.arange(n_c)[None, :, None]
    firing = (c > 0).astype(dtype)
    starts = jnp.arange(2, dtype=dtype)[:, None, None] * firing          # row 1: from off, the engine starts
    first = (_wheel_at(wheel_k, y), t.rows[None])
    y1, fuel, ok, lag = transition(t, wheel_k, active, y, starts, firing, c, first)    # (2, C, N)
    row = 1 - is_on.astype(jnp.int32)                                                  # (E,)
    ok = ok[row] & (_allowed(t, tau[:, None, None], is_on[:, None, None], c) | (active < 0.5))
    total = jnp.where(ok, (fuel + LAG_COST * lag)[row] + _lerp_rows(j_next, nxt[:, :, None], y1[row], t.lo, t.h),
                      PENALTY)
    return jnp.minimum(jnp.min(total, axis=1), PENALTY)


def _segments(t: Tables, seg: int):
    k = t.active.shape[0]
    split = lambda x: x.reshape((k // seg, seg) + x.shape[1:])
    return split(jnp.stack([t.dv_wheel, t.shortfall], -1)), split(t.active)


def _segment_back(t: Tables, m: int, j_end, xs):
    """The backward pass over one segment from the cost-to-go at its end: ``(J at its start, J after each of its
    stages (S, E, N))``."""
    def stage(j_next, x):
        return _bellman(t, m, j_next, x), j_next
    return lax.scan(stage, j_end, xs, reverse=True)


def backward(t: Tables, m: int, seg: int):
    """``(J0 (E, N), checkpoints (K/S, E, N))``: the cost-to-go at the first stage, and at the end of every segment
    of ``seg`` stages (what the forward pass recomputes each segment from; memory K/S*E*N, not K*E*N)."""
    def segment(j_end, xs):
        j_start, _ = _segment_back(t, m, j_end, xs)
        return j_start, j_end
    return lax.scan(segment, terminal(t, m), _segments(t, seg), reverse=True)


def forward(t: Tables, checkpoints, m: int, seg: int):
    """``(path, y_end)``: from the start (oil ``y0``, the engine off for long), each stage the control of least fuel
    plus cost-to-go at the state actually reached (the segment's cost-to-go recomputed from its checkpoint), through
    :func:`transition`."""
    def segment(carry, xs):
        j_end, seg_xs = xs
        _, j_after = _segment_back(t, m, j_end, seg_xs)

        def stage(state, x):
            y, e = state
            j_next, xs_k = x
            total, y1, fuel, ok, e1, st, lag = _choices(t, m, j_next, xs_k, y, e, jnp.arange(t.rows.shape[0]))
            c = jnp.argmin(total)
            return (y1[c], e1[c]), Path(y=y, engine=e, control=c, fuel=fuel[c], started=st[c], lag=lag[c],
                                        feasible=(ok[c] & (total[c] < 0.5 * PENALTY)).astype(y.dtype))
        return lax.scan(stage, carry, (j_after, seg_xs))
    (y_end, _), path = lax.scan(segment, (t.y0, jnp.asarray(m - 1)), (checkpoints, _segments(t, seg)))
    path = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), path)
    return path, y_end


def solve(t: Tables, m: int, seg: int):
    """``(path, y_end, j_start)`` of one design's tables: the backward pass, then the forward one; ``j_start`` (N,)
    the cost-to-go at the first stage over the grid, the engine off for long (:func:`start_cost`)."""
    j0, checkpoints = backward(t, m, seg)
    path, y_end = forward(t, checkpoints, m, seg)
    return path, y_end, j0[m - 1]


def start_cost(t: Tables, j_start, y=None):
    """The cost-to-go at the first stage from oil fraction ``y`` (linear on the grid; default the start ``y0``, a
    grid point, read exactly): the least fuel (plus lag costs) from there to the end at ``y0`` or above."""
    if y is None:
        return j_start[jnp.round((t.y0 - t.lo) / t.h).astype(jnp.int32)]
    return _lerp(j_start, y, t.lo, t.h)


def surplus_credit(t: Tables, j_start, y_end):
    """The fuel the path's end oil above the start (``y_end - y0``, forced where the cycle's last braking fills the
    accumulator beyond what the path can spend) would save had the cycle begun with it:
    ``start_cost(y0) - start_cost(y_end)``, the bound's own value of that oil (kg; negative below ``y0``). The
    cost-to-go counts lag costs where a path falls behind, so the credit is fuel only where the path does not."""
    return start_cost(t, j_start) - start_cost(t, j_start, y_end)


# ------------------------------------------------------------------------------------------------ the batch

_COMPILED = {}


def _program(settings: Settings, scen_key, m: int, dtype, keep_path: bool, replay: bool):
    key = (settings, scen_key, m, jnp.dtype(dtype).name, keep_path, replay)
    if key not in _COMPILED:
        def run(designs, scen):
            def one(d, soc0):
                t = tables(d, scen.replace(soc0=soc0), settings, dtype)
                path, y_end, j_start = solve(t, m, settings.segment)
                j0 = start_cost(t, j_start)
                hw_limited = jnp.sum(t.dt * t.active * (t.short_best > STAGE_TOLERANCE))
                lag_s = jnp.sum(t.dt * (path.lag > 0.0))
                out = dict(fuel=jnp.sum(path.fuel), hw_limited=hw_limited, lag_s=lag_s,
                           starts=jnp.sum(path.started * t.active),
                           on_time=jnp.sum(jnp.where(path.control > 0, t.dt * t.active, 0.0)), y_end=y_end,
                           y0=t.y0, j0=j0, credit=surplus_credit(t, j_start, y_end),
                           feasible=jnp.min(path.feasible) * (j0 < 0.5 * PENALTY))
                if replay:
                    n_stages = int(round(scen.duration_s / settings.dt))       # the padding stages stay out
                    out["replay"] = _replay_one(d, scen.replace(soc0=soc0), t.power[path.control[:n_stages]],
                                                settings, dtype)
                if keep_path:
                    out["path"] = path
                    out["tables"] = t
                return out
            return jax.vmap(one)(designs, scen.soc0)
        _COMPILED[key] = jax.jit(run)
    return _COMPILED[key]


def bound(scenario: Scenario, designs, settings: Settings = Settings(), dtype=jnp.float32, keep_path: bool = False,
          replay: bool = True):
    """The DP bound of every design of ``designs`` (hybrid :class:`hydrojax.design.Design`, resolved; a list or a
    stacked batch) on the drive cycle ``scenario``. Returns a dict of per-design numpy arrays named as in
    :data:`METRICS` and, with ``replay``, :data:`REPLAY_METRICS` (the DP's commands run in the quasi-static model;
    about half the compile time); with ``keep_path``, also ``path`` (a :class:`Path` of arrays (batch, K)) and
    ``tables``."""
    if scenario.kind != "cycle":
        raise ValueError(f"optimal.bound: scenario {scenario.name!r} is a {scenario.kind!r}; the DP bound is "
                         f"defined on drive cycles")
    batch = batched(designs)
    n = batch_size(batch)
    crank = float(np.max(np.asarray(batch.engine.crank_time)))
    if crank >= settings.dt:
        raise ValueError(f"optimal.Settings.dt = {settings.dt} s: must exceed the engine's crank_time ({crank} s)")
    m = latch_size(batch, settings.dt)
    batch, pad, sharding = shard_batch(cast_floats(batch, dtype), n)
    soc0 = jnp.broadcast_to(jnp.asarray(scenario.soc0, dtype), (n + pad,))
    if sharding is not None:
        soc0 = jax.device_put(soc0, sharding)
    scen = scenario.replace(trace=jnp.asarray(scenario.trace, dtype), soc0=soc0)
    fn = _program(settings, (scenario.name, scenario.duration_s, scen.trace.shape), m, dtype, keep_path, replay)
    out = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], fn(batch, scen))
    dist = trace_distance(scenario, settings)
    fuel = out["fuel"].astype(np.float64)
    feasible = out["feasible"] > 0.5
    density = np.asarray(batch.engine.fuel_density, np.float64)[:n]
    with np.errstate(divide="ignore", invalid="ignore"):
        mpg_dp = np.where(feasible & (fuel > 0.0), mx.mpg(dist, fuel, density), np.nan)
    label = {"city": mx.label_city, "highway": mx.label_highway}.get(scenario.label)
    res = {"mpg_dp": mpg_dp, "mpg_label_dp": label(mpg_dp) if label else np.full(n, np.nan),
           "fuel_kg_dp": np.where(feasible, fuel, np.nan), "engine_starts_dp": out["starts"].astype(np.float64),
           "engine_on_s_dp": out["on_time"].astype(np.float64),
           "soc_error_dp": (out["y_end"] - out["y0"]).astype(np.float64),
           "dp_backward_kg": out["j0"].astype(np.float64),
           "dp_feasible": feasible.astype(np.float64),
           "dp_hardware_limited_s": out["hw_limited"].astype(np.float64),
           "dp_lag_s": out["lag_s"].astype(np.float64)}
    credit = np.where(feasible & (res["dp_lag_s"] == 0.0), out["credit"].astype(np.float64), np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        res["dp_surplus_kg"] = credit
        res["mpg_dp_credited"] = np.where(fuel - credit > 0.0, mx.mpg(dist, fuel - credit, density), np.nan)
    if replay:
        res.update({k: np.where(feasible, v, np.nan) for k, v in _replay_metrics(out["replay"], batch, n).items()})
    if keep_path:
        res["path"], res["tables"] = out["path"], out["tables"]
    return res


def _replay_one(design, scen: Scenario, power, settings: Settings, dtype):
    """One design's quasi-static run with the engine prescribed per stage: the sums the metrics need."""
    pp = hy.prepare(design, STRAIGHT)
    soc0 = jnp.where(jnp.isnan(scen.soc0), hy.default_soc(design), scen.soc0).astype(dtype)
    s0 = hy.initial_state(pp, STRAIGHT, soc0, 0.0, dtype)
    inputs = step_inputs(scen, design, settings.dt / settings.substeps, dtype)
    n = power.shape[0] * settings.substeps

    def step(s, k):
        u = inputs(k).replace(engine_power=power[k // settings.substeps])
        s1, en, _ = qs.step(pp, s, u, settings.dt / settings.substeps, STRAIGHT)
        sums = jnp.stack([en.fuel, en.starts, en.pump_out, en.pump_loss, en.distance])
        return s1, (sums, jnp.maximum(u.v_ref - s1.vehicle.vx, 0.0))
    s_end, (sums, lag) = lax.scan(step, s0, jnp.arange(n))
    fuel, starts, pump_out, pump_loss, dist = jnp.sum(sums, axis=0)
    return dict(fuel=fuel, starts=starts, pump_out=pump_out, pump_loss=pump_loss, distance=dist, lag=jnp.max(lag),
                d_avail=hy.summary(pp, s_end).available_energy - hy.summary(pp, s0).available_energy,
                eta=hy.correction_efficiency(pp), y_end=s_end.acc.oil_volume / pp.acc.oil_max,
                y0=s0.acc.oil_volume / pp.acc.oil_max)


def _replay_metrics(out, design_batch, n) -> dict:
    f = lambda k: np.asarray(out[k], np.float64)[:n]
    e = design_batch.engine
    lhv, density = np.asarray(e.lhv, np.float64)[:n], np.asarray(e.fuel_density, np.float64)[:n]
    fuel_cs = mx.corrected_fuel(f("fuel"), f("d_avail"), lhv, f("eta"), f("pump_out"), f("pump_loss"))
    with np.errstate(divide="ignore", invalid="ignore"):
        mpg_cs = np.where(fuel_cs > 0.0, mx.mpg(f("distance"), fuel_cs, density), np.nan)
    return dict(mpg_dp_replay=mpg_cs, fuel_kg_dp_replay=f("fuel"), soc_error_dp_replay=f("y_end") - f("y0"),
                lag_dp_replay_mps=f("lag"))


def replay(scenario: Scenario, designs, power, settings: Settings = Settings(), dtype=jnp.float32) -> dict:
    """The quasi-static model itself (:func:`hydrojax.models.quasi_static.step`: its gas relaxation to the wall,
    engine speed dynamics, latch and predictor-corrector) run on the cycle with the engine prescribed stage by stage
    (``power`` (batch, K) W, 0 off, K the cycle's stages; a bound's ``tables.power[path.control]`` without its
    padding stages): what the DP's reduced transition
    leaves out, measured. Returns per design the ``*_dp_replay`` entries of :data:`METRICS`."""
    batch = batched(designs)
    n = batch_size(batch)
    n_stages = int(round(scenario.duration_s / settings.dt))
    power = np.asarray(power)[:, :n_stages]
    soc0 = jnp.broadcast_to(jnp.asarray(scenario.soc0, dtype), (n,))
    scen = scenario.replace(trace=jnp.asarray(scenario.trace, dtype))
    fn = jax.jit(jax.vmap(lambda d, p, s: _replay_one(d, scen.replace(soc0=s), p, settings, dtype)))
    return _replay_metrics(fn(cast_floats(batch, dtype), jnp.asarray(power, dtype), soc0), batch, n)


def trace_distance(scenario: Scenario, settings: Settings = Settings()) -> float:
    """The trace's distance over the DP's stages (m): trapezoids at the wheel side's steps, as the model rolls."""
    dt = settings.dt / settings.substeps
    k = int(round(scenario.duration_s / settings.dt)) * settings.substeps
    t = np.arange(k + 1) * dt
    v = np.interp(t, np.arange(len(scenario.trace)) * scenario.trace_dt, np.asarray(scenario.trace, np.float64))
    return float(np.sum(0.5 * (v[1:] + v[:-1])) * dt)
