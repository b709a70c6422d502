"""``simulate(scenario, designs)``: the scan, logging, batching and sharding (SPEC §5, §8).

One ``lax.scan`` per scenario, nested: the outer scan runs blocks (1 s, or ``log_every``), the inner one the fixed
steps of a block, so energy and fuel are summed in short partial sums (float32 stays accurate over a cycle). Time is
``k*dt`` from an integer step counter. On drive cycles the EPA speed tolerance (40 CFR 86.115-78(b)(1)-(2), paragraph
not verified; 40 CFR 600.109-08(b)(2) for the HWFET; :mod:`hydrojax.metrics`) is checked at every step: the band at
each step's end is computed once per run from the trace (:func:`hydrojax.metrics.trace_band_at_steps`, indexed by the
step counter like the trace) and the run monitor counts the excursions beyond it
(:func:`hydrojax.metrics.trace_monitor_step`).

Any :class:`hydrojax.models.Model` runs here (the hybrid and the conventional baseline; :func:`hydrojax.models.model_of`
picks it from the design's type unless ``model=`` is given): nothing below asks which. The metrics are computed
beside their criteria (:mod:`hydrojax.metrics`, :mod:`hydrojax.fmvss126`) from the typed :class:`Trajectory`.

Designs are ``vmap``-ped; the program is compiled once per model, scenario kind (its static fields), batch size, dt,
logging and dtype (``jax.jit`` caches it): changing a value never recompiles (``TRACE_COUNT`` counts traces, for
tests). Nor does changing a cycle or its length within a span of :data:`SHAPE_QUANTUM` blocks: a run's block count
and traces are padded to that quantum and the padding skipped (:func:`_padded`, :class:`RunSizes`), so a 60 s and a
400 s excerpt, or UDDS and HWFET, are one program (the compile, 10-50 s on a CPU, is most of a short run's cost).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import fmvss126 as fm
from . import metrics as mx
from .design import batch_size
from .fmvss126 import MANEUVER_METRICS
from .metrics import FLAGS, METRICS, decode_flags
from .models import Model, StepEnergy, StorageLimits, Summary, TruckInputs, model_of
from .numerics import cast_floats
from .params import pytree_dataclass, state
from .scenarios import Scenario
from .tables import RegularTable, interp
from . import vehicle as veh
from .vehicle import DEFAULT_DT

__all__ = ["simulate", "trajectory", "maneuver_metrics", "Trajectory", "step_inputs", "step_count", "at_test_load",
           "shard_batch",
           "batched", "DEFAULT_DT", "FLAGS", "METRICS", "MANEUVER_METRICS", "TRACE_COUNT", "decode_flags"]

TRACE_COUNT = {"n": 0}

PER_DESIGN = ("soc0", "v0", "pedal", "steer_amplitude", "reference_amplitude")     # the scenario's per-design leaves


@pytree_dataclass
class Trajectory:
    """One run's results (a batch's, leading axis, from :func:`simulate`'s program): what the metrics and the tuner
    read. JAX values from :func:`trajectory`; the block-end logs come beside it."""
    totals: StepEnergy = state("every audit term summed over the run", "J")
    monitor: mx.RunMonitor = state("target crossings and the extremes of the bounds checks")
    maneuver: object = state("fmvss126.ManeuverMonitor on maneuvers (FMVSS samples, running integrals); None else")
    soc_start: jnp.ndarray = state("HP SOC at the start", "-")
    soc_end: jnp.ndarray = state("HP SOC at the end", "-")
    p_acc_start: jnp.ndarray = state("HP pressure at the start", "Pa")
    p_acc_end: jnp.ndarray = state("HP pressure at the end", "Pa")
    available_energy_change: jnp.ndarray = state("end minus start energy available from both vessels", "J")
    stored_start: jnp.ndarray = state("energy stored in the states at the start (audit)", "J")
    stored_end: jnp.ndarray = state("energy stored in the states at the end (audit)", "J")
    eta_engine: jnp.ndarray = state("the model's charge-sustaining correction efficiency", "-")
    finite: jnp.ndarray = state("1 if the end state and every total are finite", "-")
    lhv: jnp.ndarray = state("fuel lower heating value", "J/kg")
    fuel_density: jnp.ndarray = state("fuel density", "kg/m^3")
    limits: StorageLimits = state("the storage bounds of the out-of-bounds flag")
    v0: jnp.ndarray = state("entry speed", "m/s")
    steer_amp: jnp.ndarray = state("signed handwheel amplitude", "rad")
    ref_amp: jnp.ndarray = state("FMVSS reference handwheel angle A (NaN: none)", "rad")
    gvwr: jnp.ndarray = state("gross vehicle weight rating", "kg")


# ------------------------------------------------------------------------------------------ one design's run

def _trace_at(values, t, step, n=None):
    """The uniformly sampled ``values`` (a trace from t = 0 at ``step``) at ``t``, linear, clamped at the ends.
    ``n``: how many of ``values`` are the trace (a traced count; the rest is padding, never read), default all; the
    clamp and the weights are :func:`hydrojax.tables.interp`'s, so a padded trace reads exactly as its own."""
    if n is None:
        return interp(RegularTable(values=values, origin=(0.0,), step=(step,)), t)
    s = jnp.clip(t / step, 0.0, (n - 1).astype(t.dtype))
    i = jnp.clip(jnp.floor(s), 0.0, (n - 2).astype(t.dtype)).astype(jnp.int32)
    f = s - i
    return (1.0 - f) * values[i] + f * values[i + 1]


def step_inputs(scenario: Scenario, design, dt, dtype, sizes=None):
    """``k -> TruckInputs``: what ``scenario`` prescribes at step ``k`` for one design (per-design leaves scalars).
    Traces are read at the step's end, the handwheel at mid-step (second order); maneuver speed traces are relative
    to the entry speed; 'hold' maneuvers freeze the pedal from the steer on (SPEC §5 interpretation). ``sizes``: the
    :class:`RunSizes` of a padded scenario (None: its arrays are the traces)."""
    sc = scenario
    maneuver = sc.kind == "maneuver"
    v_scale = jnp.asarray(sc.v0, dtype) if maneuver else jnp.asarray(1.0, dtype)
    freeze_from = sc.steer_start_s if (maneuver and sc.driver == "hold") else math.inf
    preview = design.driver.preview_s
    use_pedal = jnp.asarray(sc.use_pedal, dtype)
    zero = jnp.zeros((), dtype)
    steering_ratio = design.vehicle.chassis.steering_ratio
    n_trace, n_steer = (None, None) if sizes is None else (sizes.trace, sizes.steer)

    def inputs(k):
        t_end = (k + 1).astype(dtype) * dt
        t_mid = (k.astype(dtype) + 0.5) * dt
        steer = sc.steer_amplitude * _trace_at(sc.steer_profile, t_mid, sc.steer_dt, n_steer) / steering_ratio
        return TruckInputs(v_ref=v_scale * _trace_at(sc.trace, t_end, sc.trace_dt, n_trace),
                           v_ref_ahead=v_scale * _trace_at(sc.trace, t_end + preview, sc.trace_dt, n_trace),
                           pedal=sc.pedal, use_pedal=use_pedal, steer=steer + zero,
                           freeze_pedal=jnp.where(t_mid >= freeze_from, 1.0, 0.0).astype(dtype))
    return inputs


def _monitors(model: Model, pp, scen: Scenario, start: Summary, dt, dtype, n_steps, n_trace=None):
    """``(initial, step)`` of the run's monitors: the run monitor (on cycles with the EPA trace rule, against the band
    at every step's end; ``n_trace`` the trace's own samples in a padded one) and, on maneuvers, the FMVSS 126
    one."""
    targets = jnp.asarray(scen.targets_mps if scen.targets_mps else (0.0,), dtype)
    maneuver = scen.kind == "maneuver"
    cycle = scen.kind == "cycle"
    band = (mx.trace_band_at_steps(jnp.asarray(scen.trace, dtype), scen.trace_dt, dt, n_steps, n_valid=n_trace)
            if cycle else None)                                                                     # (n_steps, 2)
    times = fm.maneuver_times(scen.steer_start_s, scen.steer_amplitude, dtype) if maneuver else None
    initial = (mx.initial_monitor(targets, start.p_acc, start.oil_fraction, scen.v0, dtype),
               fm.initial_monitor(dtype) if maneuver else None)

    def step(mons, s_before, s_after, log, k):
        mon, man = mons
        vb, va = model.vehicle_state(s_before), model.vehicle_state(s_after)
        if maneuver:
            man = fm.maneuver_step(man, k, dt, times, scen.steer_amplitude, scen.v0, r_prev=vb.r, y_prev=vb.y,
                                   r=va.r, y=va.y, vx=va.vx, side_slip=log.side_slip, yaw_ref=log.yaw_ref,
                                   lifted=log.lifted, mz_cmd=log.mz_cmd, mz_wheel=log.mz_wheel,
                                   mz_tyre=log.mz_tyre)
        mon = mx.monitor_step(mon, targets, k.astype(dtype) * dt, dt, vb.vx, va.vx, log,
                              model.summary(pp, s_after).oil_fraction)
        if cycle:
            mon = mx.trace_monitor_step(mon, band[k], va.vx, log.pedal)
        return mon, man
    return initial, step


def _zeros_like_struct(struct):
    return jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), struct)


def _batched_like(tree, ref, tangents_from=None):
    """``tree`` unchanged, each leaf made to depend on ``ref``. Under ``vmap`` a scan carry that enters unbatched
    and leaves the body batched makes JAX batch the body again, once per such round and nested scans multiplying
    (four traces of the step where one does); carries that start batched, as ``ref`` is, are traced once.

    With ``tangents_from`` (the per-design constants, for a run that is differentiated) each floating leaf also
    depends on every floating leaf of it, in the branch the select never takes: under ``grad`` a carry whose
    tangent enters zero and leaves non-zero makes JAX differentiate the body again in the same way (the smoke
    tuning's gradient: 11.7 s of tracing -> 8.1 s, bitwise the same gradient). Values and gradients are
    unchanged: the taken branch is the leaf itself. The tie is built once per run, before the scan."""
    flag = jnp.any(jnp.isnan(ref)) | True                       # a scalar, whatever ref's shape
    if tangents_from is None:
        return jax.tree_util.tree_map(lambda a: jnp.where(flag, a, a), tree)
    floats = [x for x in jax.tree_util.tree_leaves(tangents_from) if jnp.issubdtype(jnp.result_type(x), jnp.inexact)]
    tie = 0.0 * sum(lax.reduce(x, jnp.zeros((), x.dtype), lax.add, tuple(range(jnp.ndim(x)))) for x in floats)

    def tied(a):
        if not jnp.issubdtype(a.dtype, jnp.inexact):
            return jnp.where(flag, a, a)
        return jnp.where(flag, a, a + tie.astype(a.dtype))
    return jax.tree_util.tree_map(tied, tree)


_STEP_SHAPES = {}


def _step_shapes(model: Model, pp, s, x, dt, groups):
    """The (energy, log) shapes of ``model.step``: traced once per model and argument types, not once a program."""
    leaves, tree = jax.tree_util.tree_flatten((pp, s, x))
    key = (model, groups, float(dt), tree, tuple(jax.typeof(a) for a in leaves))
    if key not in _STEP_SHAPES:
        _STEP_SHAPES[key] = jax.eval_shape(lambda p, s, x: model.step(p, s, x, dt, groups)[1:], pp, s, x)
    return _STEP_SHAPES[key]


def _scan(model: Model, pp, s0, inputs, monitors, groups, *, dt, block_steps, n_blocks, checkpoint, n_active=None,
          differentiable=False):
    """The nested scan: ``((end state, totals, monitors), logs at each block's end)``. With ``n_active`` (a traced
    count, the same for every design) only the first ``n_active`` of the ``n_blocks`` blocks run: the rest are
    skipped by a ``lax.cond`` on the unbatched block index (no work; zero logs), so runs of any length up to
    ``n_blocks`` share one program."""
    mons0, monitor_step = monitors
    en_struct, log_struct = _step_shapes(model, pp, s0, jax.eval_shape(inputs, jnp.int32(0)), dt, groups)
    ref = jax.tree_util.tree_leaves(s0)[0]
    tangents_from = pp if differentiable else None
    zeros = lambda struct: _batched_like(_zeros_like_struct(struct), ref, tangents_from)
    s0, mons0 = _batched_like((s0, mons0), ref, tangents_from)

    def inner(carry, _):
        s, k, sums, mons, _log = carry
        s_new, en, log = model.step(pp, s, inputs(k), dt, groups)
        mons = monitor_step(mons, s, s_new, log, k)
        sums = jax.tree_util.tree_map(jnp.add, sums, en)
        return (s_new, k + 1, sums, mons, log), None

    def block(carry):
        s, k, totals, mons = carry
        (s, k, sums, mons, log), _ = lax.scan(inner, (s, k, zeros(en_struct), mons, zeros(log_struct)), None,
                                              length=block_steps)
        return (s, k, jax.tree_util.tree_map(jnp.add, totals, sums), mons), log

    def outer(carry, b):
        if n_active is None:
            return block(carry)
        return lax.cond(b < n_active, block, lambda c: (c, zeros(log_struct)), carry)

    if checkpoint:          # reverse mode keeps one carry per block and recomputes the block's steps
        outer = jax.checkpoint(outer)
    (s_end, _, totals, mons), logs = lax.scan(outer, (s0, jnp.int32(0), zeros(en_struct), mons0),
                                              jnp.arange(n_blocks, dtype=jnp.int32))
    return (s_end, totals, mons), logs


def at_test_load(design, scenario: Scenario):
    """The design at the load its scenario is tested at: maneuvers at ``vehicle.chassis.maneuver_mass`` (its default
    the FMVSS 126 S6.3 load), drive cycles and acceleration runs at ``vehicle.chassis.mass`` (the EPA ETW)."""
    if scenario.kind != "maneuver":
        return design
    return design.replace(vehicle=veh.at_maneuver_mass(design.vehicle))


def _run_one(model: Model, design, scen: Scenario, *, dt, block_steps, n_blocks, dtype, checkpoint=False,
             sizes=None, differentiable=False):
    """One design's run of ``scen`` (its per-design leaves scalars): ``(Trajectory, logs)``; ``sizes``: the
    :class:`RunSizes` of a padded scenario (:func:`_padded`), None for one run at its own shape;
    ``differentiable``: a run that is differentiated w.r.t. its design (:func:`_batched_like`)."""
    groups = scen.groups
    design = at_test_load(design, scen)
    pp = model.prepare(design, groups)
    soc0 = jnp.where(jnp.isnan(scen.soc0), model.default_soc(design), scen.soc0).astype(dtype)
    s0 = model.initial_state(pp, groups, soc0, scen.v0, dtype)
    stored_start = model.stored_energy(pp, s0, groups)
    start = model.summary(pp, s0)
    monitors = _monitors(model, pp, scen, start, dt, dtype, block_steps * n_blocks,
                         None if sizes is None else sizes.trace)
    (s_end, totals, (mon, man)), logs = _scan(model, pp, s0, step_inputs(scen, design, dt, dtype, sizes), monitors,
                                              groups, dt=dt, block_steps=block_steps, n_blocks=n_blocks,
                                              checkpoint=checkpoint, n_active=None if sizes is None else sizes.blocks,
                                              differentiable=differentiable)
    stored_end = model.stored_energy(pp, s_end, groups)
    end = model.summary(pp, s_end)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves((s_end, totals))]))
    result = Trajectory(
        totals=totals, monitor=mon, maneuver=man, soc_start=start.soc, soc_end=end.soc, p_acc_start=start.p_acc,
        p_acc_end=end.p_acc, available_energy_change=end.available_energy - start.available_energy,
        stored_start=stored_start, stored_end=stored_end,
        eta_engine=model.correction_efficiency(pp), finite=finite, lhv=design.engine.lhv,
        fuel_density=design.engine.fuel_density, limits=model.limits(design, dtype),
        v0=jnp.asarray(scen.v0, dtype), steer_amp=jnp.asarray(scen.steer_amplitude, dtype),
        ref_amp=jnp.asarray(scen.reference_amplitude, dtype), gvwr=jnp.asarray(design.vehicle.chassis.gvwr, dtype))
    return result, logs


# ------------------------------------------------------------------------------------------ batching and shape

def _schedule(dt, log_every):
    """(steps per block, blocks per second)."""
    block_s = 1.0 if log_every is None else float(log_every)
    steps = int(round(block_s / dt))
    per_second = 1.0 / block_s
    if steps < 1 or abs(steps * dt - block_s) > 1e-9 * block_s or abs(per_second - round(per_second)) > 1e-9:
        raise ValueError(f"log_every = {log_every}: must be a multiple of dt = {dt} that divides one second")
    return steps, int(round(per_second))


def step_count(scenario: Scenario, dt: float, log_every: float | None = None) -> tuple[int, int]:
    """(steps per block, blocks) of a run of ``scenario``: blocks of 1 s, or ``log_every`` (a multiple of ``dt``
    dividing one second). ValueError when that does not fit."""
    block_steps, blocks_per_s = _schedule(dt, log_every)
    n_blocks = int(round(scenario.duration_s * blocks_per_s))
    if n_blocks < 1:
        raise ValueError(f"scenario {scenario.name!r}: duration {scenario.duration_s} s is shorter than one block")
    return block_steps, n_blocks


def batched(designs, model: Model | None = None):
    """A design, a list of them or a stacked batch, as a stacked batch (leading axis = design)."""
    model = model or model_of(designs)
    if isinstance(designs, (list, tuple)):
        return model.stack(list(designs))
    if np.ndim(designs.vehicle.chassis.mass) == 0:
        return model.stack([designs])
    return designs


def _pad(x, pad):
    """Append ``pad`` copies of the last entry along the leading axis."""
    return x if pad == 0 else jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)], axis=0)


def shard_batch(batch, n):
    """Pad the batch to a multiple of the local device count and shard it over the devices (both CPU cores when
    ``XLA_FLAGS=--xla_force_host_platform_device_count=2``; every GPU). Returns (batch, pad, sharding or None)."""
    devices = jax.local_devices()
    if len(devices) < 2:
        return batch, 0, None
    pad = (-n) % len(devices)
    batch = jax.tree_util.tree_map(lambda x: _pad(x, pad), batch)
    sharding = NamedSharding(Mesh(np.array(devices), ("design",)), PartitionSpec("design"))
    return jax.device_put(batch, sharding), pad, sharding


def _scenario_leaves(scenario: Scenario, dtype, n=None, pad=0, sharding=None) -> Scenario:
    """The scenario with its leaves as ``dtype`` arrays; with ``n``, the per-design ones broadcast to ``n``, padded
    and sharded like the designs."""
    leaves = {k: jnp.asarray(getattr(scenario, k), dtype) for k in PER_DESIGN}
    if n is not None:
        leaves = {k: _pad(jnp.broadcast_to(x, (n,)), pad) for k, x in leaves.items()}
        if sharding is not None:
            leaves = {k: jax.device_put(x, sharding) for k, x in leaves.items()}
    return scenario.replace(trace=jnp.asarray(scenario.trace, dtype),
                            steer_profile=jnp.asarray(scenario.steer_profile, dtype), **leaves)


SHAPE_QUANTUM = 512     # blocks and trace samples per program: a multiple of this (a 1 s block: 512 s of a cycle)
# How far past a run's end its trace is read: the driver's preview (driver.preview_s, at most 3 s by its range) and
# the EPA band's +-1 s window (metrics.TRACE_WINDOW_S), with a second to spare; samples beyond are never read.
READ_AHEAD_S = 3.0 + mx.TRACE_WINDOW_S + 1.0


@pytree_dataclass
class RunSizes:
    """The real extent of a padded scenario, traced (so runs of any length up to the program's share it)."""
    blocks: jnp.ndarray = state("blocks that run (the rest are skipped)", "-")
    trace: jnp.ndarray = state("samples of the speed trace (the rest repeat its last)", "-")
    steer: jnp.ndarray = state("samples of the handwheel profile (the rest repeat its last)", "-")


def _round_up(n: int) -> int:
    return -(-n // SHAPE_QUANTUM) * SHAPE_QUANTUM


def _pad_end(x, length):
    return jnp.concatenate([x, jnp.repeat(x[-1:], length - x.shape[0], axis=0)]) if length > x.shape[0] else x


def _padded(scen: Scenario, n_blocks: int) -> tuple[Scenario, RunSizes, int]:
    """``scen`` at its program's shape: block count and traces rounded up to :data:`SHAPE_QUANTUM` (the speed trace
    cut :data:`READ_AHEAD_S` past the run's end, then both padded with their last sample, which the clamped reads
    never reach), the name, label and length (not used inside a run) blanked, so that every scenario of one kind,
    dt and dtype up to that length is one program. Returns the scenario, its :class:`RunSizes` and the program's
    block count."""
    blocks = _round_up(n_blocks)
    read = min(scen.trace.shape[0], math.ceil((scen.duration_s + READ_AHEAD_S) / scen.trace_dt) + 1)
    sizes = RunSizes(blocks=jnp.int32(n_blocks), trace=jnp.int32(read), steer=jnp.int32(scen.steer_profile.shape[0]))
    scen = scen.replace(trace=_pad_end(scen.trace[:read], _round_up(read)),
                        steer_profile=_pad_end(scen.steer_profile, _round_up(scen.steer_profile.shape[0])),
                        name="", label="", duration_s=0.0)
    return scen, sizes, blocks


_COMPILED = {}


def _compiled(model: Model, scen: Scenario, dt, block_steps, n_blocks, dtype):
    """The jitted batch run of ``model`` on scenarios shaped like ``scen`` (its tree, static fields included, and
    its trace shapes)."""
    key = (model, jax.tree_util.tree_structure(scen), scen.trace.shape, scen.steer_profile.shape, float(dt),
           block_steps, n_blocks, jnp.dtype(dtype).name)
    if key not in _COMPILED:
        def run(designs, scen, sizes):
            TRACE_COUNT["n"] += 1
            axes = scen.replace(trace=None, steer_profile=None, **{k: 0 for k in PER_DESIGN})
            one = lambda d, sc: _run_one(model, d, sc, dt=dt, block_steps=block_steps, n_blocks=n_blocks,
                                         dtype=dtype, sizes=sizes)
            return jax.vmap(one, in_axes=(0, axes))(designs, scen)
        _COMPILED[key] = jax.jit(run)
    return _COMPILED[key]


# ---------------------------------------------------------------------------------------------- the faces

def trajectory(scenario: Scenario, design, dt: float = DEFAULT_DT, log_every: float | None = None,
               dtype=jnp.float32, checkpoint: bool = True, model: Model | None = None):
    """One design's run as a pure JAX function (jit-, vmap- and grad-able; what :mod:`hydrojax.tune` differentiates).

    ``design`` must be resolved (:func:`hydrojax.design.resolve`) and unbatched; the scenario's per-design leaves
    must be scalars. Returns ``(result, logs)``: ``result`` a :class:`Trajectory` of JAX values (``result.maneuver``
    holds the maneuver samples and running integrals of :class:`hydrojax.fmvss126.ManeuverMonitor` on maneuvers,
    ``result.totals`` the audit sums), ``logs`` the :class:`hydrojax.models.StepLog` at the end of each block (1 s,
    or ``log_every``). ``checkpoint``: rematerialise each block in reverse mode, so a gradient's memory grows with
    the number of blocks, not of steps."""
    model = model or model_of(design)
    block_steps, n_blocks = step_count(scenario, dt, log_every)
    return _run_one(model, cast_floats(design, dtype), _scenario_leaves(scenario, dtype), dt=dt,
                    block_steps=block_steps, n_blocks=n_blocks, dtype=dtype, checkpoint=checkpoint, differentiable=True)


def simulate(scenario: Scenario, designs, dt: float = DEFAULT_DT, log_every: float | None = None,
             dtype=jnp.float32, model: Model | None = None):
    """Run ``scenario`` for every design of ``designs`` (a Design, a list, or a stacked batch; or the conventional
    baseline's, or any ``model``'s).

    Returns ``(metrics, history)``: ``metrics`` a dict of per-design numpy arrays named as in :data:`METRICS`
    (plus ``audit_<term>_kj`` for every audit term, and :data:`MANEUVER_METRICS` on maneuvers); ``history`` ``None``
    unless ``log_every`` (s, a multiple of dt dividing one second) is given, then a dict of per-design arrays
    ``(batch, n_samples[, groups])`` of the :class:`hydrojax.models.StepLog` fields plus ``time_s``. The
    scenario's ``soc0``, ``v0`` and ``pedal`` may be scalars or one value per design.
    """
    model = model or model_of(designs)
    batch = batched(designs, model)
    n = batch_size(batch)
    batch, pad, sharding = shard_batch(cast_floats(batch, dtype), n)
    block_steps, n_blocks = step_count(scenario, dt, log_every)
    scen, sizes, program_blocks = _padded(_scenario_leaves(scenario, dtype, n, pad, sharding), n_blocks)
    result, logs = _compiled(model, scen, dt, block_steps, program_blocks, dtype)(batch, scen, sizes)
    result = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64)[:n], result)
    logs = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n, :n_blocks], logs)
    metrics = _metrics(model, scenario, result, dt)
    history = None
    if log_every is not None:
        history = {f: np.asarray(getattr(logs, f)) for f in logs.__dataclass_fields__}
        history["time_s"] = (np.arange(1, n_blocks + 1) * block_steps * dt)
    return metrics, history


def maneuver_metrics(result: Trajectory) -> dict:
    """The :data:`MANEUVER_METRICS` (numpy) of one or a batch of runs' :class:`Trajectory` (numpy leaves)."""
    return fm.maneuver_metrics(result.maneuver, steer_amp=result.steer_amp, ref_amp=result.ref_amp, v0=result.v0,
                               v_min=result.monitor.v_min, gvwr=result.gvwr)


def _metrics(model: Model, scen: Scenario, result: Trajectory, dt):
    """The run's metrics; the trace rule comes from the in-scan monitor (no 1 Hz speed samples needed)."""
    return mx.run_metrics(result, None, kind=scen.kind, label=scen.label, trace=scen.trace, trace_dt=scen.trace_dt,
                          duration_s=scen.duration_s, targets_mps=scen.targets_mps, has_storage=model.has_storage,
                          extra=maneuver_metrics(result) if scen.kind == "maneuver" else None, dt=dt)
