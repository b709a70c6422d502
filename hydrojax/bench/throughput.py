"""Throughput benchmark of the whole simulator: ``hydrojax.simulate`` on a drive cycle at several batch sizes.

Usage: ``python -m hydrojax.bench [--batches 1,16,64,256,1024,4096] [--cycle udds] [--duration S] [--dt DT]
[--out-dir reports] [--append] [--dask | --only dask]``. Writes ``OUT_DIR/bench.json`` (one record per batch) and
``OUT_DIR/bench.md`` (the records as a table, the machine, and where the time goes). A benchmark, not a test: run it
on an idle machine.

Executors (``--dask`` adds them, ``--only dask`` runs only them and merges them into the existing files): one sweep
(``--sweep-designs`` designs in chunks of ``--sweep-chunk`` on the cycle) run by the sweep's own task function here,
one chunk after the other over this process's devices, and on a Dask LocalCluster of ``--workers`` one-thread
workers sharing the cores out (``hydrojax.sweep.executors``). Both are timed warm: each process (or worker) first
runs one chunk to compile. ``per_task_overhead_ms`` = (wall x workers - the workers' own time in the tasks) / tasks,
the scheduling, transfer and idle time per task; ``task_round_trip_ms`` the median submit-to-result time of a task
that does nothing.

Per batch: one call of ``simulate`` compiles and runs (``first``), a second call runs the compiled program
(``steady``); ``compile_s = first - steady``. ``design_s_per_s`` = batch x simulated seconds / steady, and
``ns_per_design_step`` = steady / (batch x steps). The designs are the paper truck with the accumulator volume varied
by +-2 % across the batch (the reservoir re-derived), stacked once outside the timing; batches are padded to a
multiple of the device count and sharded as ``simulate`` does.

Flops: XLA's ``cost_analysis()`` counts the body of a ``while`` loop once, whatever its trip count (``lax.scan`` is
a while loop), so the cost of the compiled ``simulate`` program is the prologue + one block + one step, not the run.
``flops_per_step`` is therefore taken from the same per-design step the scan runs, ``model.step`` (``truck.step``
with the scenario's wheel groups, dt and dtype), ``vmap``-ped over the whole batch, jitted and compiled unsharded on
one device: its ``cost_analysis()['flops']`` divided by the batch. It excludes the scan's per-step bookkeeping
(trace interpolation, energy sums, monitors: small) and the per-run prologue/epilogue; the compiled step
is checked to hold no while loop, so nothing inside it is undercounted. ``gflops = flops_per_step x design-steps per
second / 1e9``.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import fastsim_timing as bench_fastsim
from . import vehicle as bench_vehicle
from ..fileio import OutputError, check_file, check_writable, run_cli, write_atomic as _write_atomic
from ..design import paper_design, stack_designs
from ..models import QUASI_STATIC, model_of
from ..models.quasi_static import DEFAULT_DT_QS
from ..numerics import cast_floats
from ..scenarios import drive_cycle
from ..devices import use_host_devices
from ..io.cycles import load_cycle
from ..sweep.config import load_config
from ..sweep.executors import DaskExecutor, devices_per_worker, run_task, worker_env
from ..sweep.runner import n_chunks, spec_text, task_rows

sim = importlib.import_module("hydrojax.simulate")   # the module: the package attribute `simulate` is the function

__all__ = ["KEYS", "EXECUTOR_KEYS", "main", "run_batch", "run_executors", "step_flops", "device_description",
           "make_designs"]

KEYS = ("executor", "fidelity", "device", "cycle", "batch", "dt_s", "design_s_per_s", "ns_per_design_step", "compile_s",
        "peak_rss_mb", "flops_per_step", "gflops", "measured")
EXECUTOR_KEYS = ("bench", "executor", "device", "cycle", "batch", "dt_s", "designs", "tasks", "workers",
                 "devices_per_worker", "per_device_batch", "wall_s", "design_s_per_s", "designs_per_s",
                 "ns_per_design_step", "compile_s", "task_s", "per_task_overhead_ms", "task_round_trip_ms",
                 "peak_rss_mb", "load_before", "measured")
DEFAULT_BATCHES = "1,16,64,256,1024,4096"
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f")
DTYPE = jnp.float32          # simulate's default; the records carry no dtype


# --------------------------------------------------------------------------------------------------- the machine

def _cpuinfo() -> dict:
    info = {}
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if ":" in line:
                    k, v = (s.strip() for s in line.split(":", 1))
                    info.setdefault(k, v)            # the first processor's entries
    except OSError:
        pass
    return info


def cpu_model() -> str | None:
    name = _cpuinfo().get("model name")
    return name or (platform.processor() or None)


def device_description() -> str:
    """``"cpu x2 (AMD EPYC)"``: platform and count of ``jax.devices()``, the CPU model (or the device kind)."""
    devs = jax.devices()
    plat = devs[0].platform
    model = cpu_model() if plat == "cpu" else getattr(devs[0], "device_kind", None)
    return f"{plat} x{len(devs)}" + (f" ({model})" if model else "")


def rough_peak_gflops(n_cores: int, dtype=DTYPE) -> tuple[float | None, str]:
    """A rough single-precision (or double) FMA peak of ``n_cores`` CPU cores from /proc/cpuinfo: clock x SIMD lanes x
    FMA units x 2. (None, why) where it cannot be guessed (not a CPU, no clock)."""
    if jax.devices()[0].platform != "cpu":
        return None, "not a CPU"
    info = _cpuinfo()
    flags = set(info.get("flags", "").split())
    try:
        ghz = float(info["cpu MHz"]) / 1e3
    except (KeyError, ValueError):
        return None, "no clock in /proc/cpuinfo"
    lanes32, isa = ((16, "AVX-512") if "avx512f" in flags else (8, "AVX2") if "avx2" in flags
                    else (8, "AVX") if "avx" in flags else (4, "SSE"))
    fma = "fma" in flags or "avx512f" in flags
    lanes = lanes32 if jnp.dtype(dtype).itemsize == 4 else lanes32 // 2
    per_cycle = lanes * 2 * 2 if fma else lanes * 2     # two FMA pipes of 2 flops (Zen 2+, Skylake+); else add + mul
    peak = n_cores * ghz * per_cycle
    return peak, (f"{n_cores} cores x {ghz:.2f} GHz x {per_cycle} {jnp.dtype(dtype).name} flops/cycle "
                  f"({isa}{', 2 FMA pipes' if fma else ''})")


def _peak_rss_mb() -> float:
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2 ** 20 if sys.platform == "darwin" else rss / 1024.0      # bytes on macOS, KiB on Linux


# --------------------------------------------------------------------------------------------------- the batch

def make_designs(n: int):
    """``n`` paper trucks, accumulator volume spread over +-2 % (reservoir re-derived), stacked."""
    d = paper_design()
    v0 = float(d.get("accumulator.volume"))
    vols = np.linspace(0.98, 1.02, n) * v0 if n > 1 else [v0]
    return stack_designs([d.replace(**{"accumulator.volume": float(v), "reservoir.volume": None}) for v in vols])


def _steps(scen, dt) -> tuple[int, float]:
    block_steps, n_blocks = sim.step_count(scen, dt)
    return n_blocks * block_steps, n_blocks * block_steps * dt


FIDELITIES = {"dynamic": None, "quasi_static": QUASI_STATIC}      # the model each fidelity runs (None: the design's)


def _prepared(designs, scen, dtype, model=None):
    """(model, prepared designs, initial states), batched, exactly as ``simulate``'s per-design run builds them."""
    designs = cast_floats(designs, dtype)
    model = model or model_of(designs)
    groups = scen.groups

    def one(d):
        pp = model.prepare(d, groups)
        s0 = model.initial_state(pp, groups, jnp.asarray(model.default_soc(d), dtype), jnp.asarray(0.0, dtype), dtype)
        return pp, s0
    pp, s0 = jax.jit(jax.vmap(one))(designs)
    return model, pp, s0


def _step_fn(model, scen, dt, dtype):
    """One step of every design: ``vmap`` of ``model.step`` with the scenario's inputs at step ``k``."""
    groups = scen.groups
    scen = cast_floats(scen, dtype)

    def step_all(pp, s, k, trace):
        def one(p, st):
            u = sim.step_inputs(scen.replace(trace=trace), p.design, dt, dtype)(k)
            return model.step(p, st, u, dt, groups)
        return jax.vmap(one)(pp, s)
    return step_all


_FLOPS_CACHE = {}


def step_flops(designs, scen, dt, dtype=DTYPE, model=None) -> dict:
    """XLA cost analysis of one step of the batch (see the module docstring), per design. The count depends on the
    batch shape, not on the values: cached per (batch, scenario shape, dt, dtype)."""
    n = int(np.asarray(designs.vehicle.chassis.mass).shape[0])
    key = (n, scen.name, scen.kind, scen.groups, np.shape(scen.trace), float(dt), jnp.dtype(dtype).name, model)
    if key not in _FLOPS_CACHE:
        _FLOPS_CACHE[key] = _step_flops(designs, scen, dt, dtype, n, model)
    return dict(_FLOPS_CACHE[key])


def _step_flops(designs, scen, dt, dtype, n, model=None) -> dict:
    model, pp, s0 = _prepared(designs, scen, dtype, model)
    trace = jnp.asarray(scen.trace, dtype)
    compiled = jax.jit(_step_fn(model, scen, dt, dtype)).lower(pp, s0, jnp.int32(0), trace).compile()
    ca = compiled.cost_analysis()
    if isinstance(ca, (list, tuple)):
        ca = ca[0] if ca else {}
    ca = ca or {}
    whiles = len(re.findall(r"\bwhile\(", compiled.as_text() or ""))
    return dict(flops=float(ca.get("flops", float("nan"))) / n,
                transcendentals=float(ca.get("transcendentals", float("nan"))) / n,
                bytes=float(ca.get("bytes accessed", float("nan"))) / n, while_loops=whiles)


def time_truck_step(designs, scen, dt, steps, shard: bool, dtype=DTYPE, repeats=2, model=None) -> float:
    """ns per design-step of the bare truck step in a ``lax.scan`` (no blocks, sums, monitors or metrics), on one
    device or sharded over all of them like ``simulate``."""
    n = int(np.asarray(designs.vehicle.chassis.mass).shape[0])
    designs = cast_floats(designs, dtype)
    if shard:
        designs, _, _ = sim.shard_batch(designs, n)
    model, pp, s0 = _prepared(designs, scen, dtype, model)
    trace = jnp.asarray(scen.trace, dtype)
    step_all = _step_fn(model, scen, dt, dtype)

    def run(pp, s0, trace):
        def body(c, _):
            s, k = c
            s, en, _log = step_all(pp, s, k, trace)
            return (s, k + 1), en.fuel
        (s, _), fuel = jax.lax.scan(body, (s0, jnp.int32(0)), None, length=steps)
        return s.x_pump, jnp.sum(fuel, axis=0)
    f = jax.jit(run)
    jax.block_until_ready(f(pp, s0, trace))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(pp, s0, trace))
        best = min(best, time.perf_counter() - t0)
    return 1e9 * best / (n * steps)


# --------------------------------------------------------------------------------------------------- the runs

def run_batch(batch: int, scen, dt: float, device: str, repeats: int = 1,
              fidelity: str = "dynamic") -> tuple[dict, dict]:
    """Benchmark one batch size of one fidelity (:data:`FIDELITIES`). Returns (record, extra: transcendentals,
    first/steady times, flags)."""
    model = FIDELITIES[fidelity]
    designs = make_designs(batch)
    steps, sim_s = _steps(scen, dt)
    with np.errstate(divide="ignore", invalid="ignore"):      # label MPG of a zero-distance excerpt
        t0 = time.perf_counter()
        m, _ = sim.simulate(scen, designs, dt=dt, dtype=DTYPE, model=model)
        first = time.perf_counter() - t0
        steady = float("inf")
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            m, _ = sim.simulate(scen, designs, dt=dt, dtype=DTYPE, model=model)
            steady = min(steady, time.perf_counter() - t0)
    rss = _peak_rss_mb()
    fl = step_flops(designs, scen, dt, model=model)
    ns = 1e9 * steady / (batch * steps)
    rec = dict(executor="local", fidelity=fidelity, device=device, cycle=scen.name, batch=int(batch), dt_s=float(dt),
               design_s_per_s=batch * sim_s / steady, ns_per_design_step=ns, compile_s=max(first - steady, 0.0),
               peak_rss_mb=rss, flops_per_step=fl["flops"], gflops=fl["flops"] / ns)
    extra = dict(first_s=first, steady_s=steady, steps=steps, sim_s=sim_s, transcendentals=fl["transcendentals"],
                 while_loops=fl["while_loops"], flags=int(np.count_nonzero(m["flags"])),
                 mpg=float(np.nanmean(m["mpg_raw"])))
    return rec, extra


def breakdown(batch: int, scen, dt: float, steps: int, qs_dt=None) -> list[tuple[str, float, int]]:
    """(what, ns per design-step, devices used) for the vehicle step alone (``bench_vehicle.bench``: full 7-DOF and
    straight-line, one device) and the bare truck step (one device, and sharded over every device); with ``qs_dt``
    the quasi-static model's bare step too (sharded)."""
    rows_v, _ = bench_vehicle.bench(batch=batch, steps=steps, dtype=jnp.dtype(DTYPE).name, repeats=2)
    n_dev = len(jax.local_devices())
    designs = make_designs(batch)
    out = [(f"vehicle step alone, {name} (bench_vehicle)", ns, 1) for name, _f, _t, ns in rows_v]
    out.append(("truck step alone (truck.step in a bare scan)", time_truck_step(designs, scen, dt, steps, False), 1))
    if n_dev > 1:
        out.append(("truck step alone, sharded", time_truck_step(designs, scen, dt, steps, True), n_dev))
    if qs_dt is not None:
        out.append((f"quasi-static truck step alone ({qs_dt:g} s per step), sharded",
                    time_truck_step(designs, scen, qs_dt, steps, True, model=QUASI_STATIC), n_dev))
    return out


# --------------------------------------------------------------------------------------------------- the files

def _key(r) -> tuple:
    return (r.get("bench", "simulate"), r["executor"], r.get("fidelity", "dynamic"), r["device"], r["cycle"],
            int(r["batch"]), round(float(r["dt_s"]), 12))


def _simulate_records(records):
    return [r for r in records if r.get("bench", "simulate") == "simulate"]


def merge(old: list[dict], new: list[dict]) -> list[dict]:
    """``old`` without the records ``new`` replaces (same bench, executor, device, cycle, batch, dt), then ``new``."""
    keys = {_key(r) for r in new}
    return [r for r in old if _key(r) not in keys] + list(new)




def _fmt(x, nd=1) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        if not np.isfinite(x):
            return str(x)
        return f"{x:,.{nd}f}" if abs(x) >= 1 or x == 0 else f"{x:.3g}"
    return str(x)


def table(records: list[dict]) -> str:
    lines = ["| " + " | ".join(KEYS) + " |", "|" + "---|" * len(KEYS)]
    for r in records:
        cells = []
        for k in KEYS:
            v = r.get(k, "dynamic" if k == "fidelity" else None)
            nd = 3 if k in ("dt_s", "compile_s", "gflops") else 0 if k in ("flops_per_step",) else 1
            cells.append(_fmt(v, nd))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def report(records: list[dict], run: dict) -> str:
    n_dev = len(jax.devices())
    peak, peak_how = rough_peak_gflops(n_dev)
    info = _cpuinfo()
    executors = [r for r in records if r.get("bench") == "executors"]
    records = _simulate_records(records)
    here = [r for r in records if _key(r) in run["keys"]]
    dynamic = [r for r in here if r["executor"] == "local" and r.get("fidelity", "dynamic") == "dynamic"]
    lines = [
        TITLE, "",
        f"Command: `{run['command']}`", "",
        "## Machine", "",
        f"- device: {run['device']} (`jax.devices()`: {n_dev} x `{jax.devices()[0].device_kind}`; JAX "
        f"{jax.__version__}; XLA_FLAGS `{os.environ.get('XLA_FLAGS', '')}`)",
        f"- CPU: {cpu_model() or 'unknown'}; {os.cpu_count()} logical CPUs; "
        f"{info.get('cpu MHz', '?')} MHz (/proc/cpuinfo); SIMD: "
        f"{', '.join(f for f in SIMD_FLAGS if f in info.get('flags', '').split()) or '?'}",
        f"- host: {platform.platform()}; Python {platform.python_version()}",
        f"- run: cycle {run['cycle']}, {run['sim_s']:g} s simulated ({run['steps']} steps of dt = {run['dt']:g} s), "
        f"{jnp.dtype(DTYPE).name}, designs = the paper truck with the accumulator volume spread +-2 %; batches padded "
        f"to a multiple of {len(jax.local_devices())} devices and sharded as `simulate` does (the padding is simulated "
        f"but not counted).", "",
        "## Results", "",
        table(records),
        "Columns: `design_s_per_s` simulated design-seconds per wall second and `ns_per_design_step` from the second "
        "(compiled) call of `simulate` (host work included: batch padding, transfers, metrics); `compile_s` first call "
        "minus that; `peak_rss_mb` the process's ru_maxrss after the batch (a running maximum: later batches include "
        "earlier peaks); `flops_per_step` XLA `cost_analysis()` flops of the vmapped `truck.step` compiled for the "
        "whole batch, per design (XLA counts a while/scan body once, so the whole `simulate` program's own count is "
        "one step plus prologue, not the run; the scan's per-step bookkeeping is left out); "
        "`gflops` = flops_per_step / ns_per_design_step; `measured` the start of the bench run that wrote the row "
        "(UTC; `-`: written before the key existed). `--append` keeps the rows of earlier runs: compare rows of one "
        "`measured` only, as ratios (a machine's speed varies between sittings).", "",
        "## Where the time goes", "",
    ]
    bd = run.get("breakdown")
    whole = next((r for r in dynamic if r["batch"] == run.get("breakdown_batch")), None)
    if bd:
        lines += [f"Measured at batch {run['breakdown_batch']}, {run['breakdown_steps']} steps per scan (best of 2), "
                  f"{jnp.dtype(DTYPE).name}. `core-ns` = ns per design-step x devices used (the cost in core "
                  f"time).", "",
                  "| what | ns / design-step | devices | core-ns / design-step |", "|---|---|---|---|"]
        for what, ns, nd in bd:
            lines.append(f"| {what} | {ns:.1f} | {nd} | {ns * nd:.1f} |")
        if whole is not None:
            lines.append(f"| whole simulate (scan blocks, sums, monitors, metrics), sharded | "
                         f"{whole['ns_per_design_step']:.1f} | {n_dev} | {whole['ns_per_design_step'] * n_dev:.1f} |")
        lines.append("")
        veh = next((ns for what, ns, _ in bd if "straight" in what), None)
        truck1 = next((ns for what, ns, nd in bd if what.startswith("truck step alone (")), None)
        truckn = next((ns * nd for what, ns, nd in bd if what.startswith("truck step alone, sharded")), None)
        parts = []
        if veh is not None and truck1:
            parts.append(f"The straight-line vehicle step (what cycles run; bench_vehicle's own parameters) costs "
                         f"{veh:.1f} ns of the truck step's {truck1:.1f} ns on one device "
                         f"({100 * veh / truck1:.0f} %); "
                         f"the rest is the driver, power management, allocation, pump/motors, lines, engine and the "
                         f"two gas vessels.")
        if truckn and truck1:
            parts.append(f"Sharding the bare step over {n_dev} devices costs {truckn:.1f} core-ns "
                         f"({truckn / truck1:.2f}x the one-device core time).")
        if whole is not None and truckn:
            w = whole["ns_per_design_step"] * n_dev
            parts.append(f"The whole `simulate` costs {w:.1f} core-ns per design-step, {w / truckn:.2f}x the bare "
                         f"sharded step: the difference is the scan's blocks, energy sums and monitors, the trace "
                         f"interpolation, and per-call host work (padding, transfers, metrics), which matters most "
                         f"at small batches and short runs.")
        lines += [" ".join(parts), ""] if parts else []
    else:
        lines += ["(breakdown not measured in this run)", ""]
    if dynamic:
        best = max(dynamic, key=lambda r: r["gflops"])
        tr = run["extras"].get(best["batch"], {}).get("transcendentals", float("nan"))
        txt = (f"Flop rate (dynamic model): the truck step is {best['flops_per_step']:.0f} XLA flops plus "
               f"{tr:.0f} transcendentals "
               f"(exp, log, pow, tanh, ...: not in the flop count) per design-step; the best rate here is "
               f"{best['gflops']:.2f} GFLOP/s (batch {best['batch']})")
        if peak:
            txt += (f", {100 * best['gflops'] / peak:.2f} % of a rough {peak:.0f} GFLOP/s peak ({peak_how}). "
                    f"The step is a long chain of small elementwise ops on a few dozen state variables per design: "
                    f"it is bound by memory traffic between fused kernels, transcendentals, selects and the "
                    f"loop-carried state, not by FMA throughput: a few % of peak at most is the expected order.")
        else:
            txt += f" (no peak estimate: {peak_how})."
        lines += [txt, ""]
    lines += fidelity_section(here)
    if executors:
        lines.append(executors_section(executors))
    return "\n".join(lines)


def fidelity_section(here: list[dict]) -> list[str]:
    """The models side by side, from this run's records: each fidelity's rate at its largest batch against
    FASTSim's single-thread rate measured in the same process."""
    fs = next((r for r in here if r["executor"] == "fastsim"), None)
    ours = {}
    for r in here:
        if r["executor"] == "local" and r["batch"] >= ours.get(r.get("fidelity", "dynamic"), {}).get("batch", 0):
            ours[r.get("fidelity", "dynamic")] = r
    if not ours:
        return []
    lines = ["## Fidelities and FASTSim", ""]
    if fs is None:
        lines += ["FASTSim not measured in this run (`pip install -e \".[bench]\"` adds it).", ""]
    else:
        lines += [f"FASTSim {fs.get('fastsim_version', '?')}, its own conventional car ({fs.get('vehicle', '?')}) on "
                  f"its bundled {fs['cycle'].upper()} at {fs['dt_s']:g} s steps, median of {fs.get('runs', '?')} runs "
                  f"in a fresh Python process of this bench run (beside JAX's threads it measured 50x slower), one thread: "
                  f"{fs['design_s_per_s']:,.0f} design-s/s.", ""]
    lines += ["| fidelity | dt (s) | batch | design-s/s | x FASTSim | x dynamic |", "|---|---|---|---|---|---|"]
    dyn = ours.get("dynamic")
    for name, r in ours.items():
        x_fs = f"{r['design_s_per_s'] / fs['design_s_per_s']:.2f}" if fs else "-"
        x_dyn = f"{r['design_s_per_s'] / dyn['design_s_per_s']:.1f}" if dyn else "-"
        lines.append(f"| {name} | {r['dt_s']:g} | {r['batch']} | {r['design_s_per_s']:,.0f} | {x_fs} | {x_dyn} |")
    lines += ["", "Rates from one process run only: machines differ 2-3x, so compare them as these ratios. FASTSim "
              "simulates a 1-D conventional powertrain one design at a time; hydrojax here a batch of hydraulic "
              "hybrids over every core.", ""]
    return lines


# --------------------------------------------------------------------------------------------------- the executors

EXECUTOR_SECTION = "## Executors: one sweep, local vs Dask"
TITLE = "# Simulator throughput (`python -m hydrojax.bench`)"      # bench.md's first line (or EXECUTOR_SECTION's)

_SWEEP_TOML = """name = "bench"
[variations]
method = "lhs"
samples = {designs}
seed = 0
[variations.ranges]
"accumulator.volume" = [0.06, 0.10]
[scenarios]
cycles = ["{cycle}"]
acceleration = false
[[objectives]]
metric = "{name}.mpg_raw"
sense = "max"
[[objectives]]
metric = "{name}.fuel_kg"
sense = "min"
[run]
chunk = {chunk}
dt = {dt!r}
dtype = "float32"
"""


def _sweep_config(folder, cycle, duration, dt, designs, chunk):
    """A sweep config of ``designs`` paper trucks (accumulator volume varied) on the cycle (or its first
    ``duration`` s)."""
    if duration is not None:
        name, t, v = load_cycle(cycle)
        keep = t <= duration + 1e-9
        path = os.path.join(folder, f"{name}_{duration:g}s.csv")
        _write_atomic(path, "time_s,speed_mps\n" + "".join(f"{a:g},{b:.6f}\n" for a, b in zip(t[keep], v[keep])))
        cycle = path
    cfg_path = os.path.join(folder, "bench_sweep.toml")
    scen = drive_cycle(cycle)
    _write_atomic(cfg_path, _SWEEP_TOML.format(designs=designs, cycle=cycle, name=scen.name, chunk=chunk, dt=float(dt)))
    return load_config(cfg_path), scen


def _no_op():
    return None


def _record(executor, device, scen, dt, cfg, n_tasks, workers, devices, wall, compile_s, task_s, overhead, trip, rss,
            load):
    steps, sim_s = _steps(scen, dt)
    designs = cfg.samples
    return dict(bench="executors", executor=executor, device=device, cycle=scen.name, batch=cfg.chunk, dt_s=float(dt),
                designs=designs, tasks=n_tasks, workers=workers, devices_per_worker=devices,
                per_device_batch=-(-cfg.chunk // devices), wall_s=wall, design_s_per_s=designs * sim_s / wall,
                designs_per_s=designs / wall, ns_per_design_step=1e9 * wall / (designs * steps),
                compile_s=max(compile_s, 0.0), task_s=task_s, per_task_overhead_ms=overhead,
                task_round_trip_ms=trip, peak_rss_mb=rss, load_before=load)


def run_executors(cycle="udds", duration=None, dt=sim.DEFAULT_DT, designs=256, chunk=64, workers=2,
                  repeats=2) -> list[dict]:
    """Time one sweep's chunks here and on a LocalCluster of ``workers`` one-thread workers (see the module
    docstring), ``repeats`` times each, alternately, the best kept (other work on a shared machine only slows a run
    down). Returns two records (bench = "executors")."""
    from distributed import Client, LocalCluster      # optional: the dask extra
    with tempfile.TemporaryDirectory(prefix="hydrojax-bench-") as tmp:
        cfg, scen = _sweep_config(tmp, cycle, duration, dt, designs, chunk)
        spec, tasks = spec_text(cfg), list(range(n_chunks(cfg, cfg.samples)))
        print(f"  executors: {designs} designs in {len(tasks)} chunks of {chunk} on {scen.name}, best of {repeats} "
              f"...", flush=True)
        load = os.getloadavg()[0]
        per = devices_per_worker(workers)
        cache = os.path.join(tmp, "jax-cache")            # cold: the compile time is measured, not a cache hit
        with np.errstate(divide="ignore", invalid="ignore"), \
                LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                             env=worker_env(per)) as cluster, Client(cluster) as client:
            t0 = time.perf_counter()
            task_rows(spec, tasks[0])                     # compile here
            first = time.perf_counter() - t0
            addrs = list(client.nthreads())
            warm = [client.submit(run_task, spec, tasks[0], None, cache, workers=[a], allow_other_workers=False,
                                  pure=False) for a in addrs]
            warm_s = [f.result()["seconds"] for f in warm]   # each worker compiles once
            local_wall, dask_wall, dask_tasks = float("inf"), float("inf"), []
            for i in range(repeats):                      # alternately: a burst of other work hits both alike
                t0 = time.perf_counter()
                for t in tasks:
                    task_rows(spec, t)
                local_wall = min(local_wall, time.perf_counter() - t0)
                ex = DaskExecutor(client, cluster.scheduler_address, cache=cache)
                t0 = time.perf_counter()
                n_rows = sum(len(rows) for _, rows in ex.map(spec, tasks))
                wall = time.perf_counter() - t0
                assert n_rows == cfg.samples, (n_rows, cfg.samples)
                if wall < dask_wall:
                    dask_wall, dask_tasks = wall, ex.task_seconds
                print(f"    run {i + 1}: local {local_wall:.2f} s, dask {wall:.2f} s", flush=True)
            trips = []
            for _ in range(20):
                t0 = time.perf_counter()
                client.submit(_no_op, pure=False).result()
                trips.append(time.perf_counter() - t0)
            rss = max(client.run(_peak_rss_mb).values())
        n = len(tasks)
        local = _record("local", device_description(), scen, dt, cfg, n, 1, len(jax.local_devices()), local_wall,
                        first - local_wall / n, local_wall / n, None, None, _peak_rss_mb(), load)
        task_s = float(np.median(dask_tasks))
        overhead = 1e3 * (dask_wall * len(addrs) - sum(dask_tasks)) / n
        dask = _record("dask", f"LocalCluster {len(addrs)} workers x cpu x{per}" +
                       (f" ({cpu_model()})" if cpu_model() else ""), scen, dt, cfg, n, len(addrs), per, dask_wall,
                       float(np.median(warm_s)) - task_s, task_s, overhead, 1e3 * float(np.median(trips)), rss, load)
        print(f"    local: {local['design_s_per_s']:,.0f} design-s/s; dask ({len(addrs)} workers): "
              f"{dask['design_s_per_s']:,.0f} design-s/s, per-task overhead {overhead:.1f} ms, trivial-task round "
              f"trip {dask['task_round_trip_ms']:.1f} ms", flush=True)
    return [local, dask]


def executors_section(records: list[dict]) -> str:
    """The executor comparison as markdown, from its records alone (so ``--only dask`` can splice it in)."""
    cols = ("executor", "device", "cycle", "designs", "batch", "tasks", "workers", "devices_per_worker",
            "per_device_batch", "wall_s", "design_s_per_s", "designs_per_s", "compile_s", "task_s",
            "per_task_overhead_ms", "task_round_trip_ms", "peak_rss_mb", "load_before", "measured")
    lines = [EXECUTOR_SECTION, "",
             "Regenerate with `python -m hydrojax.bench --only dask` (merged into the files; the sweep's own task "
             "function, `hydrojax.sweep.runner.task_rows`, float32; `batch` = the sweep's chunk).", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in records:
        lines.append("| " + " | ".join("-" if r.get(k) is None else _fmt(r[k], 2 if k.endswith(("_s", "_ms")) else 1)
                                       for k in cols) + " |")
    lines += ["", "Both timed warm (each process or worker first runs one chunk; `compile_s` is that run minus a "
              "steady chunk, cold: the persistent cache is off; a worker's also holds its first import of hydrojax "
              "and JAX). Local: the chunks one after the other, each sharded "
              "over this process's devices. Dask: every chunk a task on a LocalCluster of one-thread workers, each "
              "with its share of the cores as its devices (one each here), each chunk sharded over them. `task_s`: the "
              "median time a chunk takes inside its worker (local: wall / tasks). `per_task_overhead_ms` = "
              "(wall x workers - the workers' time inside the tasks) / tasks: scheduling, pickling the rows back and "
              "idle workers, per task. `task_round_trip_ms`: the median submit-to-result time of a task that does "
              "nothing (the latency a task adds). `peak_rss_mb`: this process (local) or the largest worker (Dask). "
              "`load_before`: the 1-minute load average before the runs started (other work on the cores). Each "
              "executor is timed `--sweep-repeats` times (default 2), alternately, the best kept."]
    same = lambda r, q: all(r[k] == q[k] for k in ("cycle", "batch", "designs", "dt_s"))
    da = next((r for r in reversed(records) if r["executor"] == "dask"), None)
    lo = da and next((r for r in reversed(records) if r["executor"] == "local" and same(r, da)), None)
    if lo:                                                     # the latest pair timed on the same sweep
        lines += ["", f"On this machine the Dask executor ran the sweep at {da['design_s_per_s']:,.0f} design-s/s, "
                  f"{da['design_s_per_s'] / lo['design_s_per_s']:.2f}x the local executor's "
                  f"{lo['design_s_per_s']:,.0f}: its {da['workers']} workers run {da['workers']} chunks at once, "
                  f"each on its worker's {da['devices_per_worker']} device(s) (per-device batch "
                  f"{da['per_device_batch']}), where the local executor shards each chunk over its "
                  f"{lo['devices_per_worker']} devices (per-device batch "
                  f"{lo['per_device_batch']}). The per-task overhead is {da['per_task_overhead_ms']:.0f} ms, "
                  f"{100 * da['per_task_overhead_ms'] / 1e3 / da['task_s']:.1f} % of a {da['task_s']:.1f} s chunk; a "
                  f"trivial task's round trip is {da['task_round_trip_ms']:.1f} ms."]
    return "\n".join(lines) + "\n"


def splice_section(md: str, section: str) -> str:
    """``md`` with its executor section replaced by ``section`` (or ``section`` appended)."""
    start = md.find(EXECUTOR_SECTION)
    if start < 0:
        return md.rstrip("\n") + "\n\n" + section
    end = md.find("\n## ", start + len(EXECUTOR_SECTION))
    return md[:start] + section + ("" if end < 0 else md[end:])


# --------------------------------------------------------------------------------------------------- main

def _parse_fidelities(s: str) -> tuple[str, ...]:
    names = tuple(x.strip() for x in s.split(",") if x.strip())
    bad = [x for x in names if x not in FIDELITIES]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"--fidelity {s!r}: expected a comma-separated list of "
                                         f"{', '.join(FIDELITIES)}")
    return names


def _fastsim(cycle: str, runs: int) -> list[dict]:
    """FASTSim's own conventional car on ``cycle`` (its bundled copy of the cycle), as a record, or nothing (said on
    the console) where it is not installed or has no such cycle."""
    if not bench_fastsim.available():
        print("  FASTSim: not installed (pip install -e \".[bench]\"), skipped", flush=True)
        return []
    if cycle not in bench_fastsim.CYCLES:
        print(f"  FASTSim: no bundled cycle {cycle!r} (has {', '.join(bench_fastsim.CYCLES)}), skipped", flush=True)
        return []
    rec = _fastsim_child(cycle, runs)
    print(f"  FASTSim {rec['fastsim_version']} ({rec['vehicle']}), {runs} runs: median {rec['run_ms_median']:.1f} ms "
          f"-> {rec['design_s_per_s']:,.0f} design-s/s on one thread", flush=True)
    return [rec]


def _fastsim_child(cycle: str, runs: int) -> dict:
    """:func:`hydrojax.bench.fastsim_timing.run` in a fresh Python of this bench run. In this process, after the JAX
    runs, a FASTSim run measured 1.39 s against 27 ms alone (XLA's worker threads sharing the cores; not isolated
    further), so FASTSim gets a process of its own, loaded from its file (the hydrojax package, and so JAX, is not
    imported there)."""
    code = ("import importlib.util, json, sys; spec = importlib.util.spec_from_file_location('bench_fastsim', "
            "sys.argv[1]); m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m); "
            "print(json.dumps(m.run(sys.argv[2], int(sys.argv[3]))))")
    out = subprocess.run([sys.executable, "-c", code, bench_fastsim.__file__, cycle, str(runs)], capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _parse_batches(s: str) -> list[int]:
    try:
        out = [int(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--batches {s!r}: expected comma-separated integers") from None
    if not out or min(out) < 1:
        raise argparse.ArgumentTypeError(f"--batches {s!r}: expected positive integers")
    return out


def _read_records(path):
    """The records of an existing bench.json ([] if there is none); OutputError if it is not one."""
    if not os.path.exists(path):
        return []
    with open(path, encoding="utf-8") as f:
        try:
            records = json.load(f)
        except ValueError as e:
            raise OutputError(f"{path!r} is not a bench.json ({e}): refusing to overwrite it; choose another "
                              f"--out-dir") from None
    if not isinstance(records, list) or not all(isinstance(r, dict) and "executor" in r for r in records):
        raise OutputError(f"{path!r} is not a bench.json (a list of records): refusing to overwrite it; choose "
                          f"another --out-dir")
    return records


def _fail(msg: str) -> int:
    print(f"hydrojax.bench: error: {msg}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    use_host_devices()            # measure what the sweep runs: batches split over the CPU cores
    return run_cli("hydrojax.bench", _main, argv)


def _main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m hydrojax.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=_parse_batches, default=_parse_batches(DEFAULT_BATCHES),
                    help=f"comma-separated batch sizes (default {DEFAULT_BATCHES})")
    ap.add_argument("--cycle", default="udds", help="drive cycle name or CSV (default udds)")
    ap.add_argument("--duration", type=float, default=None, help="simulate only the first S seconds (default: all)")
    ap.add_argument("--dt", type=float, default=sim.DEFAULT_DT,
                    help=f"step of the dynamic model, s (default {sim.DEFAULT_DT})")
    ap.add_argument("--fidelity", type=_parse_fidelities, default=tuple(FIDELITIES),
                    help="comma-separated models to time: dynamic, quasi_static (default both)")
    ap.add_argument("--qs-dt", type=float, default=DEFAULT_DT_QS,
                    help=f"step of the quasi-static model, s (default {DEFAULT_DT_QS})")
    ap.add_argument("--fastsim-runs", type=int, default=200,
                    help="runs of FASTSim's own conventional car on the cycle, median taken, in this process (needs "
                         "the bench extra; 0: skip; default 200)")
    ap.add_argument("--out-dir", default="reports", help="where bench.json and bench.md go (default reports)")
    ap.add_argument("--append", action="store_true",
                    help="merge into an existing bench.json (replacing records with the same executor/device/cycle/"
                         "batch/dt)")
    ap.add_argument("--repeats", type=int, default=1, help="steady calls per batch, best taken (default 1)")
    ap.add_argument("--breakdown-batch", type=int, default=None,
                    help="batch of the where-the-time-goes measurements (default the largest of --batches)")
    ap.add_argument("--breakdown-steps", type=int, default=500, help="steps per breakdown scan (default 500)")
    ap.add_argument("--no-breakdown", action="store_true", help="skip the where-the-time-goes measurements")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--dask", action="store_true", help="also time one sweep on the local executor and on a Dask "
                   "LocalCluster (needs the dask extra)")
    g.add_argument("--only", choices=("dask",), help="run only that comparison and merge its rows into the existing "
                   "bench.json and bench.md")
    ap.add_argument("--sweep-designs", type=int, default=256, help="designs of the executor sweep (default 256)")
    ap.add_argument("--sweep-chunk", type=int, default=64, help="its chunk, one Dask task each (default 64)")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster workers (default 2)")
    ap.add_argument("--sweep-repeats", type=int, default=2, help="timed runs of each executor, best kept (default 2)")
    args = ap.parse_args(argv)
    command = "python -m hydrojax.bench " + " ".join(sys.argv[1:] if argv is None else argv)
    # every record of this run carries its start (a sitting): --append keeps older rows, which only compare as
    # ratios with rows of their own sitting (machines and sittings differ 2-3x)
    sitting = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())

    def stamped(records):
        return [dict(r, measured=sitting) for r in records]
    json_path, md_path = os.path.join(args.out_dir, "bench.json"), os.path.join(args.out_dir, "bench.md")
    old = _read_records(json_path)       # before anything is timed: the files it may overwrite, the cycle
    check_file(md_path, TITLE, EXECUTOR_SECTION)
    check_writable(args.out_dir)
    try:
        scen = drive_cycle(args.cycle, duration_s=args.duration)
    except ValueError as e:
        return _fail(str(e))
    if args.dask or args.only:
        try:
            import distributed  # noqa: F401  # optional: the dask extra, only checked for
        except ImportError:
            return _fail("--dask and --only dask need Dask.distributed: pip install -e \".[dask]\"")
    exec_args = dict(cycle=args.cycle, duration=args.duration, dt=args.dt, designs=args.sweep_designs,
                     chunk=args.sweep_chunk, workers=args.workers, repeats=args.sweep_repeats)
    if args.only == "dask":
        new = stamped(run_executors(**exec_args))
        records = merge(old, new)
        _write_atomic(json_path, json.dumps(records, indent=2) + "\n")
        md = ""
        if os.path.exists(md_path):
            with open(md_path, encoding="utf-8") as f:
                md = f.read()
        section = executors_section([r for r in records if r.get("bench") == "executors"])
        _write_atomic(md_path, splice_section(md, section) if md else section)
        print(f"written {json_path} ({len(records)} records) and {md_path}", flush=True)
        return 0

    device = device_description()
    steps, sim_s = _steps(scen, args.dt)
    print(f"hydrojax.bench: {device}; cycle {scen.name}, {sim_s:g} s ({steps} steps of {args.dt:g} s); "
          f"batches {args.batches}", flush=True)
    new, extras = [], {}
    for fidelity, b in [(f, b) for f in args.fidelity for b in args.batches]:
        dt = args.dt if fidelity == "dynamic" else args.qs_dt
        rec, ex = run_batch(b, scen, dt, device, args.repeats, fidelity)
        new.append(rec)
        if fidelity == "dynamic":
            extras[b] = ex
        print(f"  {fidelity} batch {b:>5}: first {ex['first_s']:.2f} s, steady {ex['steady_s']:.3f} s -> "
              f"{rec['design_s_per_s']:,.0f} design-s/s, {rec['ns_per_design_step']:.1f} ns/design-step, "
              f"compile {rec['compile_s']:.1f} s, {rec['flops_per_step']:.0f} flops/step, {rec['gflops']:.2f} GFLOP/s, "
              f"peak RSS {rec['peak_rss_mb']:.0f} MB" + (f"; {ex['flags']} designs flagged" if ex["flags"] else ""),
              flush=True)
        if ex["while_loops"]:
            print(f"  warning: the compiled step holds {ex['while_loops']} while loop(s): XLA counts their body once, "
                  f"so flops_per_step is an undercount", flush=True)

    if args.fastsim_runs > 0:
        new += _fastsim(scen.name, args.fastsim_runs)
    if args.dask:
        new += run_executors(**exec_args)
    run = dict(command=command, device=device, cycle=scen.name, sim_s=sim_s, steps=steps, dt=args.dt, extras=extras,
               keys={_key(r) for r in new})
    if not args.no_breakdown:
        bb = args.breakdown_batch or max(args.batches)
        bs = max(1, min(args.breakdown_steps, steps))
        print(f"  breakdown at batch {bb}, {bs} steps ...", flush=True)
        qs_dt = args.qs_dt if "quasi_static" in args.fidelity else None
        run.update(breakdown=breakdown(bb, scen, args.dt, bs, qs_dt), breakdown_batch=bb, breakdown_steps=bs)
        for what, ns, nd in run["breakdown"]:
            print(f"    {what}: {ns:.1f} ns/design-step on {nd} device(s)", flush=True)

    new = stamped(new)
    records = merge(old, new) if args.append else new
    _write_atomic(json_path, json.dumps(records, indent=2) + "\n")
    _write_atomic(md_path, report(records, run))
    print(f"written {json_path} ({len(records)} records) and {md_path}", flush=True)
    return 0
