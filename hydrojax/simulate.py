"""``simulate(scenario, designs)``: the scan, logging, batching and the metrics (SPEC §5, §8).

One ``lax.scan`` per scenario, nested: the outer scan runs blocks (1 s, or ``log_every``), the inner one the fixed
steps of a block, so energy and fuel are summed in short partial sums (float32 stays accurate over a cycle) and the
speed is sampled every second for the EPA trace check. Time is ``k*dt`` from an integer step counter.

Designs are ``vmap``-ped; the program is compiled once per scenario shape, batch size, dt, logging and dtype
(``jax.jit`` caches it): changing a value never recompiles (``TRACE_COUNT`` counts traces, for tests).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import metrics as mx
from . import truck as tr
from .design import Design, batch_size, resolve, stack_designs
from .params import pytree_dataclass, state
from .scenarios import Scenario
from .units import MPH
from .vehicle import DEFAULT_DT

__all__ = ["simulate", "trajectory", "maneuver_metrics", "DEFAULT_DT", "FLAGS", "METRICS", "MANEUVER_METRICS", "TRACE_COUNT", "decode_flags"]

TRACE_COUNT = {"n": 0}

FLAGS = {"nan_inf": 1, "out_of_bounds": 2, "not_followed": 4, "target_not_reached": 8}

AUDIT_LOSSES = ("engine_loss", "accessories", "start_loss", "pump_loss", "pm_loss", "line_loss", "relief_loss",
                "driveline_loss", "gear_loss", "brake", "tyre_slip", "rolling", "aero", "grade", "heat_wall")

METRICS = {
    "mpg_raw": "MPG on the cycle, charge-sustaining corrected (fuel for the change of the accumulators' available "
               "energy at the marginal engine-to-accumulator efficiency)",
    "mpg_raw_uncorrected": "MPG on the cycle from the fuel burnt",
    "mpg_label": "EPA label-adjusted MPG (2008 city or highway formula on mpg_raw; NaN for unlabelled cycles)",
    "fuel_kg": "fuel burnt, kg", "fuel_kg_corrected": "charge-sustaining corrected fuel, kg",
    "distance_m": "distance travelled, m",
    "soc_start": "HP SOC at the start", "soc_end": "HP SOC at the end", "soc_change": "soc_end - soc_start",
    "p_acc_start_pa": "HP pressure at the start, Pa", "p_acc_end_pa": "HP pressure at the end, Pa",
    "p_acc_max_pa": "highest HP pressure, Pa",
    "available_energy_change_kj": "change of the energy available from both vessels against the wall, U - T_w S",
    "trace_s_outside": "seconds outside +-2 mph of the trace within +-1 s", "trace_max_err_mph": "worst excursion",
    "trace_ok": "at most 1 % of the trace's seconds outside the band (EPA tolerance)",
    "t_0_30_s": "0-30 mph time, s (inf: not reached; NaN: not an acceleration run)",
    "t_0_60_s": "0-60 mph time, s (inf: not reached; NaN: not an acceleration run)",
    "engine_starts": "engine starts", "engine_on_s": "engine on-time, s",
    "regen_kj": "hydraulic energy into the HP node from pumping wheel P/Ms, kJ",
    "brake_kj": "friction-brake energy, kJ", "fuel_energy_kj": "fuel energy (LHV), kJ",
    "audit_residual_pct": "energy audit residual, % of fuel energy (or of the throughput without fuel)",
    "audit_mismatch_pct": "of which the explicit machine-speed timing, %",
    "flags": "bitmask: 1 nan_inf, 2 out_of_bounds, 4 not_followed, 8 target_not_reached",
}

# Maneuver runs (kind 'maneuver') add these (FMVSS 126 by hydrojax.fmvss126's definitions, sampled in the scan).
MANEUVER_METRICS = {
    "amplitude_deg": "handwheel amplitude of the run, deg", "direction": "first steer direction, +1 left / -1 right",
    "yaw_peak_rad_s": "first yaw-rate peak after the steering reversal (signed), rad/s",
    "yaw_ratio_1s": "yaw rate at COS + 1.00 s over the peak (criterion <= 0.35)",
    "yaw_ratio_175s": "yaw rate at COS + 1.75 s over the peak (criterion <= 0.20)",
    "lateral_disp_m": "lateral displacement of the CG at BOS + 1.07 s in the first steer direction, m",
    "yaw_stable": "both yaw-rate ratio criteria met",
    "pass": "yaw_stable and, from 5A up, the displacement criterion by GVWR (1.83 m <= 3500 kg, else 1.52 m)",
    "peak_side_slip_deg": "peak |side-slip angle|, deg", "speed_loss_kmh": "entry speed minus the lowest speed, km/h",
    "wheel_lift_s": "wheel-seconds with a wheel lifted", "wheel_lift": "any wheel lifted during the run",
    "mz_cmd_max_knm": "peak |corrective yaw moment command|, kN m",
    "mz_wheel_max_knm": "peak |yaw moment of the wheel torques (P/M gear minus friction brakes) at the tyre radius|, kN m",
    "int_yaw_error2": "integral of (r_ref - r)^2, rad^2/s", "int_side_slip2": "integral of side-slip^2, rad^2 s",
    "int_mz2": "integral of Mz_cmd^2, (kN m)^2 s", "int_speed_loss_m": "integral of max(v0 - v, 0), m",
}


def decode_flags(flags: int) -> list[str]:
    return [name for name, bit in FLAGS.items() if int(flags) & bit]


@pytree_dataclass
class _Monitor:
    t_cross: jnp.ndarray = state("first crossing times of the targets", "s")
    p_acc_max: jnp.ndarray = state("highest HP pressure", "Pa")
    soc_volume_min: jnp.ndarray = state("lowest HP oil fraction (< 0: accumulator ran dry)", "-")
    p_res_min: jnp.ndarray = state("lowest reservoir pressure", "Pa")
    t_gas_min: jnp.ndarray = state("lowest HP gas temperature", "K")
    t_gas_max: jnp.ndarray = state("highest HP gas temperature", "K")
    v_min: jnp.ndarray = state("lowest speed", "m/s")
    maneuver: object = state("_ManeuverMonitor on maneuvers, None otherwise")


@pytree_dataclass
class _ManeuverMonitor:
    """In-graph FMVSS 126 sampling and the running integrals of a maneuver (the tuning loss reads them too)."""
    s_prev: jnp.ndarray = state("previous sample of the yaw rate in the reversed direction", "rad/s")
    rising: jnp.ndarray = state("1 while that signal was not falling at the previous sample", "-")
    peak: jnp.ndarray = state("first yaw-rate peak after the steering reversal (signed); 0 until found", "rad/s")
    found: jnp.ndarray = state("1 once the first peak is found", "-")
    s_max: jnp.ndarray = state("largest reversed-direction yaw rate in the window (fallback peak)", "rad/s")
    r_max: jnp.ndarray = state("the signed yaw rate at s_max", "rad/s")
    r_1s: jnp.ndarray = state("yaw rate at COS + 1.00 s", "rad/s")
    r_175s: jnp.ndarray = state("yaw rate at COS + 1.75 s", "rad/s")
    y_bos: jnp.ndarray = state("lateral position at BOS", "m")
    y_107: jnp.ndarray = state("lateral position at BOS + 1.07 s", "m")
    beta_max: jnp.ndarray = state("peak |side-slip|", "rad")
    lifted_s: jnp.ndarray = state("wheel-seconds with a wheel lifted", "s")
    err2: jnp.ndarray = state("integral of (r_ref - r)^2", "rad^2/s")
    beta2: jnp.ndarray = state("integral of side-slip^2", "rad^2 s")
    mz2: jnp.ndarray = state("integral of Mz_cmd^2", "N^2 m^2 s")
    speed_loss: jnp.ndarray = state("integral of max(v0 - v, 0)", "m")
    mz_abs_max: jnp.ndarray = state("peak |Mz_cmd|", "N m")
    mz_wheel_max: jnp.ndarray = state("peak |yaw moment of the wheel torques|", "N m")


def _maneuver_init(dtype):
    z = jnp.zeros((), dtype)
    return _ManeuverMonitor(s_prev=z, rising=z + 1.0, peak=z, found=z, s_max=z, r_max=z, r_1s=z, r_175s=z, y_bos=z,
                            y_107=z, beta_max=z, lifted_s=z, err2=z, beta2=z, mz2=z, speed_loss=z, mz_abs_max=z,
                            mz_wheel_max=z)


def _maneuver_times(scen: Scenario, steer_amp, dtype):
    """(reversal, COS + 1.00, COS + 1.75, BOS, BOS + 1.07) in s of simulated time; BOS = when the handwheel first
    reaches 5 deg on the sine (per design, from its amplitude; never when it stays below)."""
    from . import fmvss126 as fm
    t0 = scen.steer_start_s
    a_deg = jnp.abs(steer_amp) * (180.0 / math.pi)
    ratio = jnp.clip(fm.BOS_DEG / jnp.maximum(a_deg, 1e-3), 0.0, 1.0)
    bos = jnp.where(a_deg > fm.BOS_DEG, t0 + jnp.arcsin(ratio) / (2.0 * math.pi * fm.FREQ_HZ), jnp.inf)
    c = lambda x: jnp.asarray(x, dtype)
    return (c(t0 + fm.T_REVERSAL), c(t0 + fm.T_COS + 1.0), c(t0 + fm.T_COS + 1.75), bos.astype(dtype),
            (bos + 1.07).astype(dtype))


def _sample(value, t_star, t1, dt, x0, x1):
    """Linear interpolation of x at t_star if it falls in (t1 - dt, t1], else the value kept."""
    inside = (t_star > t1 - dt) & (t_star <= t1)
    f = (t_star - (t1 - dt)) / dt
    return jnp.where(inside, x0 + f * (x1 - x0), value)


def _maneuver_after(m, vb, vs, log, k, dt, times, steer_amp, v0):
    """Update the FMVSS samples after one step (first-peak rule as :func:`hydrojax.fmvss126.yaw_ratios`: the first
    local maximum of the reversed-direction yaw rate in [reversal, COS + 1 s], the window maximum if none)."""
    t_rev, t_1, t_175, t_bos, t_107 = times
    t1 = (k + 1).astype(vs.r.dtype) * dt
    direction = jnp.where(steer_amp >= 0.0, 1.0, -1.0)
    r1 = vs.r
    sig = -direction * r1
    in_window = (t1 >= t_rev) & (t1 <= t_1)
    # the previous sample is a local maximum if it was rising into it and this one is not above it
    is_peak = in_window & (m.found < 0.5) & (m.s_prev > 0.0) & (m.rising > 0.5) & (sig <= m.s_prev) & (
        t1 - dt >= t_rev)
    peak = jnp.where(is_peak, -direction * m.s_prev, m.peak)
    found = jnp.where(is_peak, 1.0, m.found)
    better = in_window & (sig > m.s_max)
    r_prev = vb.r
    beta = log.side_slip
    err = log.yaw_ref - r1
    return _ManeuverMonitor(
        s_prev=sig, rising=(sig >= m.s_prev).astype(sig.dtype), peak=peak, found=found,
        s_max=jnp.where(better, sig, m.s_max), r_max=jnp.where(better, r1, m.r_max),
        r_1s=_sample(m.r_1s, t_1, t1, dt, r_prev, r1), r_175s=_sample(m.r_175s, t_175, t1, dt, r_prev, r1),
        y_bos=_sample(m.y_bos, t_bos, t1, dt, vb.y, vs.y),
        y_107=_sample(m.y_107, t_107, t1, dt, vb.y, vs.y),
        beta_max=jnp.maximum(m.beta_max, jnp.abs(beta)), lifted_s=m.lifted_s + jnp.sum(log.lifted) * dt,
        err2=m.err2 + err * err * dt, beta2=m.beta2 + beta * beta * dt, mz2=m.mz2 + log.mz_cmd ** 2 * dt,
        speed_loss=m.speed_loss + jnp.maximum(v0 - vs.vx, 0.0) * dt,
        mz_abs_max=jnp.maximum(m.mz_abs_max, jnp.abs(log.mz_cmd)),
        mz_wheel_max=jnp.maximum(m.mz_wheel_max, jnp.abs(log.mz_wheel)))


def _zeros_like_struct(struct):
    return jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), struct)


def _model(design):
    """The module that steps this kind of design (same prepare/initial_state/step/stored_energy/summary API)."""
    from . import conventional
    return conventional if isinstance(design, conventional.ConventionalDesign) else tr


def _interp_trace(trace, t, trace_dt):
    n = trace.shape[0]
    s = jnp.clip(t / trace_dt, 0.0, n - 1.0)
    i = jnp.clip(jnp.floor(s), 0, n - 2).astype(jnp.int32)
    f = s - i
    return trace[i] * (1.0 - f) + trace[i + 1] * f


def _run_one(design: Design, trace, steer_profile, soc0, v0, pedal, steer_amp, ref_amp, *, scen: Scenario, dt,
             block_steps, n_blocks, dtype, checkpoint=False):
    groups = scen.groups
    model = _model(design)
    pp = model.prepare(design, groups)
    soc0 = jnp.where(jnp.isnan(soc0), model.default_soc(design), soc0).astype(dtype)
    s0 = model.initial_state(pp, groups, soc0, v0, dtype)
    e0 = model.stored_energy(pp, s0, groups)
    soc_a, p_a, avail_a, oil_a = model.summary(pp, s0)
    targets = jnp.asarray(scen.targets_mps if scen.targets_mps else (0.0,), dtype)
    preview = design.driver.preview_s
    use_pedal = jnp.asarray(scen.use_pedal, dtype)
    zero = jnp.zeros((), dtype)

    steering_ratio = design.vehicle.chassis.steering_ratio
    maneuver = scen.kind == "maneuver"
    v_scale = jnp.asarray(v0, dtype) if maneuver else jnp.asarray(1.0, dtype)     # maneuver traces are relative
    # 'hold': the driver holds the entry speed up to the steer, then keeps that throttle (SPEC §5 interpretation)
    freeze_from = scen.steer_start_s if (maneuver and scen.driver == "hold") else math.inf

    def inputs(k):
        t_end = (k + 1).astype(dtype) * dt
        t_mid = (k.astype(dtype) + 0.5) * dt          # prescribed inputs sampled at mid-step (second order)
        steer = steer_amp * _interp_trace(steer_profile, t_mid, scen.steer_dt) / steering_ratio
        return tr.TruckInputs(v_ref=v_scale * _interp_trace(trace, t_end, scen.trace_dt),
                              v_ref_ahead=v_scale * _interp_trace(trace, t_end + preview, scen.trace_dt),
                              pedal=pedal, use_pedal=use_pedal, steer=steer + zero,
                              freeze_pedal=jnp.where(t_mid >= freeze_from, 1.0, 0.0).astype(dtype))

    en_struct, log_struct = jax.eval_shape(lambda s: model.step(pp, s, inputs(jnp.int32(0)), dt, groups)[1:], s0)

    def inner(carry, _):
        s, k, sums, mon, _log = carry
        v_before = s.vehicle.vx
        vs_before = s.vehicle
        s, en, log = model.step(pp, s, inputs(k), dt, groups)
        if maneuver:
            mon = mon.replace(maneuver=_maneuver_after(mon.maneuver, vs_before, s.vehicle, log, k, dt, man_times,
                                                       steer_amp, v0))
        sums = jax.tree_util.tree_map(jnp.add, sums, en)
        t0 = k.astype(dtype) * dt
        v1 = s.vehicle.vx
        frac = jnp.clip((targets - v_before) / jnp.where(v1 > v_before, v1 - v_before, 1.0), 0.0, 1.0)
        crossed = (v_before < targets) & (v1 >= targets) & jnp.isinf(mon.t_cross)
        mon = mon.replace(t_cross=jnp.where(crossed, t0 + frac * dt, mon.t_cross),
                       p_acc_max=jnp.maximum(mon.p_acc_max, log.p_acc),
                       soc_volume_min=jnp.minimum(mon.soc_volume_min, model.summary(pp, s)[3]),
                       p_res_min=jnp.minimum(mon.p_res_min, log.p_res),
                       t_gas_min=jnp.minimum(mon.t_gas_min, log.t_gas), t_gas_max=jnp.maximum(mon.t_gas_max, log.t_gas),
                       v_min=jnp.minimum(mon.v_min, v1))
        return (s, k + 1, sums, mon, log), None

    def outer(carry, _):
        s, k, totals, mon = carry
        (s, k, sums, mon, log), _ = lax.scan(inner, (s, k, _zeros_like_struct(en_struct), mon,
                                                     _zeros_like_struct(log_struct)), None, length=block_steps)
        totals = jax.tree_util.tree_map(jnp.add, totals, sums)
        return (s, k, totals, mon), log

    if checkpoint:          # reverse mode keeps one carry per block and recomputes the block's steps
        outer = jax.checkpoint(outer)
    big = jnp.asarray(jnp.inf, dtype)
    man_times = _maneuver_times(scen, steer_amp, dtype) if maneuver else None
    mon0 = _Monitor(t_cross=jnp.full(targets.shape, jnp.inf, dtype), p_acc_max=p_a,
                    soc_volume_min=oil_a, p_res_min=big, t_gas_min=big,
                    t_gas_max=-big, v_min=jnp.asarray(v0, dtype),
                    maneuver=_maneuver_init(dtype) if maneuver else None)
    (s_end, _, totals, mon), logs = lax.scan(outer, (s0, jnp.int32(0), _zeros_like_struct(en_struct), mon0), None,
                                             length=n_blocks)
    e_end = model.stored_energy(pp, s_end, groups)
    soc_b, p_b, avail_b, _ = model.summary(pp, s_end)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves((s_end, totals))]))
    hybrid = model is tr
    out = dict(totals=totals, mon=mon, e0=e0, e_end=e_end, soc0=soc_a, soc1=soc_b, p0=p_a, p1=p_b,
               d_avail=avail_b - avail_a, eta_engine=model.correction_efficiency(pp), finite=finite,
               lhv=design.engine.lhv, fuel_density=design.engine.fuel_density,
               p_max=design.accumulator.p_max if hybrid else jnp.asarray(jnp.inf, dtype),
               p_lp_pre=design.reservoir.p_precharge if hybrid else jnp.asarray(0.0, dtype),
               hybrid=jnp.asarray(1.0 if hybrid else 0.0), v0=jnp.asarray(v0, dtype),
               steer_amp=jnp.asarray(steer_amp, dtype), ref_amp=jnp.asarray(ref_amp, dtype),
               gvwr=jnp.asarray(design.vehicle.chassis.gvwr, dtype))
    return out, logs


def _cast(tree, dtype):
    def f(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x
    return jax.tree_util.tree_map(f, tree)


def _batched(designs):
    from .conventional import ConventionalDesign
    if isinstance(designs, (list, tuple)) and designs and isinstance(designs[0], ConventionalDesign):
        return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *designs)
    if isinstance(designs, (list, tuple)):
        return stack_designs(designs)
    if isinstance(designs, (Design, ConventionalDesign)):
        if np.ndim(designs.vehicle.chassis.mass) == 0:
            return _batched([designs])
        return designs
    raise TypeError(f"designs must be a Design (or ConventionalDesign), a stacked batch of them or a list, "
                    f"got {type(designs)}")


def _block_steps(dt, log_every):
    block_s = 1.0 if log_every is None else float(log_every)
    steps = int(round(block_s / dt))
    per_second = 1.0 / block_s
    if steps < 1 or abs(steps * dt - block_s) > 1e-9 * block_s or abs(per_second - round(per_second)) > 1e-9:
        raise ValueError(f"log_every = {log_every}: must be a multiple of dt = {dt} that divides one second")
    return steps, int(round(per_second))


def _pad(x, pad):
    """Append ``pad`` copies of the last entry along the leading axis."""
    return x if pad == 0 else jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)], axis=0)


def _shard(batch, n):
    """Pad the batch to a multiple of the local device count and shard it over the devices (both CPU cores when
    ``XLA_FLAGS=--xla_force_host_platform_device_count=2``; every GPU). Returns (batch, pad, sharding or None)."""
    devices = jax.local_devices()
    if len(devices) < 2:
        return batch, 0, None
    pad = (-n) % len(devices)
    batch = jax.tree_util.tree_map(lambda x: _pad(x, pad), batch)
    sharding = NamedSharding(Mesh(np.array(devices), ("design",)), PartitionSpec("design"))
    return jax.device_put(batch, sharding), pad, sharding


_COMPILED = {}


def _compiled(scen_static, dt, block_steps, n_blocks, dtype):
    key = (scen_static, float(dt), block_steps, n_blocks, jnp.dtype(dtype).name)
    if key not in _COMPILED:
        def run(designs, trace, steer_profile, soc0, v0, pedal, steer_amp, ref_amp, scen):
            TRACE_COUNT["n"] += 1
            one = lambda d, s, v, p, a, ra: _run_one(d, trace, steer_profile, s, v, p, a, ra, scen=scen, dt=dt,
                                                     block_steps=block_steps, n_blocks=n_blocks, dtype=dtype)
            return jax.vmap(one)(designs, soc0, v0, pedal, steer_amp, ref_amp)
        _COMPILED[key] = jax.jit(run, static_argnames=("scen",))
    return _COMPILED[key]


def trajectory(scenario: Scenario, design: Design, dt: float = DEFAULT_DT, log_every: float | None = None,
               dtype=jnp.float32, checkpoint: bool = True):
    """One design's run as a pure JAX function (jit-, vmap- and grad-able; what :mod:`hydrojax.tune` differentiates).

    ``design`` must be resolved (:func:`hydrojax.design.resolve`) and unbatched; the scenario's per-design leaves
    must be scalars. Returns ``(out, logs)``: ``out`` a dict of JAX values (``out["mon"].maneuver`` holds the
    maneuver samples and running integrals of :class:`_ManeuverMonitor` on maneuvers, ``out["totals"]`` the audit
    sums), ``logs`` the :class:`hydrojax.truck.StepLog` at the end of each block (1 s, or ``log_every``).
    ``checkpoint``: rematerialise each block in reverse mode, so a gradient's memory grows with the number of blocks,
    not of steps."""
    block_steps, blocks_per_s = _block_steps(dt, log_every)
    n_blocks = int(round(scenario.duration_s * blocks_per_s))
    if n_blocks < 1:
        raise ValueError(f"scenario {scenario.name!r}: duration {scenario.duration_s} s is shorter than one block")
    leaves = [jnp.asarray(x, dtype) for x in (scenario.soc0, scenario.v0, scenario.pedal, scenario.steer_amplitude,
                                               scenario.reference_amplitude)]
    static_part = scenario.replace(trace=None, soc0=None, v0=None, pedal=None, steer_profile=None,
                                   steer_amplitude=None, reference_amplitude=None)
    return _run_one(_cast(design, dtype), jnp.asarray(scenario.trace, dtype),
                    jnp.asarray(scenario.steer_profile, dtype), *leaves, scen=static_part, dt=dt,
                    block_steps=block_steps, n_blocks=n_blocks, dtype=dtype, checkpoint=checkpoint)


def simulate(scenario: Scenario, designs, dt: float = DEFAULT_DT, log_every: float | None = None,
             dtype=jnp.float32):
    """Run ``scenario`` for every design of ``designs`` (a Design, a list, or a stacked batch).

    Returns ``(metrics, history)``: ``metrics`` a dict of per-design numpy arrays named as in :data:`METRICS`
    (plus ``audit_<term>_kj`` for every audit term); ``history`` ``None`` unless ``log_every`` (s, a multiple of dt
    dividing one second) is given, then a dict of per-design arrays ``(batch, n_samples[, groups])`` of the
    :class:`hydrojax.truck.StepLog` fields plus ``time_s``. The scenario's ``soc0``, ``v0`` and ``pedal`` may be
    scalars or one value per design.
    """
    batch = _batched(designs)
    n = batch_size(batch)
    batch = _cast(batch, dtype)
    batch, pad, sharding = _shard(batch, n)
    block_steps, blocks_per_s = _block_steps(dt, log_every)
    n_blocks = int(round(scenario.duration_s * blocks_per_s))
    if n_blocks < 1:
        raise ValueError(f"scenario {scenario.name!r}: duration {scenario.duration_s} s is shorter than one block")
    per_design = [_pad(jnp.broadcast_to(jnp.asarray(x, dtype), (n,)), pad) for x in
                  (scenario.soc0, scenario.v0, scenario.pedal, scenario.steer_amplitude,
                   scenario.reference_amplitude)]
    if sharding is not None:
        per_design = [jax.device_put(x, sharding) for x in per_design]
    trace = jnp.asarray(scenario.trace, dtype)
    profile = jnp.asarray(scenario.steer_profile, dtype)
    static_part = scenario.replace(trace=None, soc0=None, v0=None, pedal=None, steer_profile=None,
                                   steer_amplitude=None, reference_amplitude=None)
    fn = _compiled((scenario.name, scenario.kind, scenario.duration_s, trace.shape, profile.shape), dt, block_steps,
                   n_blocks, dtype)
    out, logs = fn(batch, trace, profile, *per_design, scen=static_part)
    out = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64)[:n], out)
    logs = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], logs)
    metrics = _metrics(scenario, out, logs, dt, blocks_per_s, n)
    history = None
    if log_every is not None:
        history = {k: np.asarray(v) for k, v in vars_of(logs).items()}
        history["time_s"] = (np.arange(1, n_blocks + 1) * block_steps * dt)
    return metrics, history


def vars_of(tree) -> dict:
    return {f: getattr(tree, f) for f in tree.__dataclass_fields__}


def _metrics(scen: Scenario, out, logs, dt, blocks_per_s, n):
    t = vars_of(out["totals"])
    mon = out["mon"]
    fuel = t["fuel"]
    dist = t["distance"]
    lhv, rho_f = out["lhv"], out["fuel_density"]
    fuel_energy = t["fuel_energy"]
    # Charge-sustaining correction: the change of the energy available from both vessels against the wall
    # (U - T_w S), bought back at the marginal engine-to-accumulator efficiency: the engine at the threshold power
    # on its min-BSFC line times the run's average pump efficiency (0.9 if the pump never ran).
    pump_in = t["pump_out"] + t["pump_loss"]
    eta_pump = np.where(pump_in > 0.0, t["pump_out"] / np.maximum(pump_in, 1e-9), 0.9)
    eta_charge = np.clip(out["eta_engine"] * eta_pump, 0.05, 1.0)
    fuel_cs = fuel - out["d_avail"] / (lhv * eta_charge)
    with np.errstate(divide="ignore", invalid="ignore"):
        mpg_unc = np.where(fuel > 0.0, mx.mpg(dist, fuel, rho_f), np.inf)
        mpg_cs = np.where(fuel_cs > 0.0, mx.mpg(dist, fuel_cs, rho_f), np.inf)
    if scen.label == "city":
        label = mx.label_city(mpg_cs)
    elif scen.label == "highway":
        label = mx.label_highway(mpg_cs)
    else:
        label = np.full(n, np.nan)
    losses = sum(t[k] for k in AUDIT_LOSSES)
    d_stored = out["e_end"] - out["e0"]
    residual = fuel_energy - d_stored - losses
    scale = np.maximum(fuel_energy, np.maximum(losses, 1.0))
    m = {
        "mpg_raw": mpg_cs, "mpg_raw_uncorrected": mpg_unc, "mpg_label": label, "fuel_kg": fuel,
        "fuel_kg_corrected": fuel_cs, "distance_m": dist, "soc_start": out["soc0"], "soc_end": out["soc1"],
        "soc_change": out["soc1"] - out["soc0"], "p_acc_start_pa": out["p0"], "p_acc_end_pa": out["p1"],
        "p_acc_max_pa": mon.p_acc_max, "available_energy_change_kj": out["d_avail"] / 1e3,
        "engine_starts": t["starts"], "engine_on_s": t["engine_on_time"], "regen_kj": t["regen"] / 1e3,
        "brake_kj": t["brake"] / 1e3, "fuel_energy_kj": fuel_energy / 1e3,
        "audit_residual_pct": 100.0 * residual / scale, "audit_mismatch_pct": 100.0 * t["mismatch"] / scale,
    }
    for k in AUDIT_LOSSES + ("regen", "mismatch", "pump_out"):
        m[f"audit_{k}_kj"] = t[k] / 1e3
    m["audit_stored_change_kj"] = d_stored / 1e3
    flags = np.where(out["finite"] > 0.5, 0, FLAGS["nan_inf"])
    oob = ((mon.p_acc_max > 1.05 * out["p_max"]) | (mon.soc_volume_min < 0.0)
           | (mon.p_res_min < 0.98 * out["p_lp_pre"]) | (mon.t_gas_min < 150.0) | (mon.t_gas_max > 600.0)
           | ((mon.v_min < -0.5) & (scen.kind != "maneuver")))       # a spun-out maneuver is a result, not a fault
    flags = flags | np.where(oob & (out["hybrid"] > 0.5), FLAGS["out_of_bounds"], 0)
    nan = np.full(n, np.nan)
    if scen.kind == "cycle":
        speeds = np.asarray(logs.speed, np.float64)[:, blocks_per_s - 1::blocks_per_s]     # at t = 1, 2, ... s
        speeds = np.concatenate([out["v0"][:, None], speeds], axis=1)
        n_s = speeds.shape[1]
        grid = np.arange(n_s, dtype=np.float64)
        trace = np.interp(grid, np.arange(len(scen.trace)) * scen.trace_dt, np.asarray(scen.trace, np.float64))
        lo, hi = mx.trace_tolerance_band(grid, trace)
        outside, worst = mx.trace_errors(lo, hi, speeds)
        ok = outside <= 0.01 * scen.duration_s
        m.update(trace_s_outside=outside, trace_max_err_mph=worst / MPH, trace_ok=ok)
        flags = flags | np.where(ok, 0, FLAGS["not_followed"])
        m.update(t_0_30_s=nan, t_0_60_s=nan)
    else:
        m.update(trace_s_outside=nan, trace_max_err_mph=nan, trace_ok=np.ones(n, bool))
        tc = np.asarray(mon.t_cross)
        names = {round(30 * MPH, 6): "t_0_30_s", round(60 * MPH, 6): "t_0_60_s"}
        m.update(t_0_30_s=nan, t_0_60_s=nan)
        for j, target in enumerate(scen.targets_mps):
            if round(target, 6) in names:
                m[names[round(target, 6)]] = tc[:, j]
        if scen.targets_mps:
            flags = flags | np.where(np.all(np.isfinite(tc), axis=1), 0, FLAGS["target_not_reached"])
    if scen.kind == "maneuver":
        m.update(maneuver_metrics(out, mon))
    m["flags"] = flags.astype(np.int64)
    return m


def maneuver_metrics(out, mon) -> dict:
    """The :data:`MANEUVER_METRICS` (numpy) from one or a batch of runs' ``out`` dict and monitor (as
    :func:`trajectory` returns them, converted to numpy)."""
    mm = mon.maneuver
    peak = np.where(mm.found > 0.5, mm.peak, np.where(mm.s_max > 0.0, mm.r_max, np.nan))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1, r175 = mm.r_1s / peak, mm.r_175s / peak
    direction = np.where(out["steer_amp"] >= 0.0, 1.0, -1.0)
    amp = np.abs(out["steer_amp"]) * 180.0 / np.pi
    ref = out["ref_amp"] * 180.0 / np.pi
    disp = direction * (mm.y_107 - mm.y_bos)
    stable = (r1 <= 0.35) & (r175 <= 0.20)
    need = np.where(out["gvwr"] <= 3500.0, 1.83, 1.52)
    disp_rule = np.isfinite(ref) & (amp >= 5.0 * ref - 1e-6)
    passed = stable & (~disp_rule | (disp >= need))
    return {"amplitude_deg": amp, "direction": direction, "yaw_peak_rad_s": peak, "yaw_ratio_1s": r1,
            "yaw_ratio_175s": r175, "lateral_disp_m": disp, "yaw_stable": stable, "pass": passed,
            "peak_side_slip_deg": np.degrees(mm.beta_max), "speed_loss_kmh": (out["v0"] - mon.v_min) * 3.6,
            "wheel_lift_s": mm.lifted_s, "wheel_lift": mm.lifted_s > 0.0, "mz_cmd_max_knm": mm.mz_abs_max / 1e3,
            "mz_wheel_max_knm": mm.mz_wheel_max / 1e3,
            "int_yaw_error2": mm.err2, "int_side_slip2": mm.beta2, "int_mz2": mm.mz2 / 1e6,
            "int_speed_loss_m": mm.speed_loss}
