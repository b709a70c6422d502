"""Throughput benchmark of the whole simulator: ``hydrojax.simulate`` on a drive cycle at several batch sizes.

Usage: ``python -m hydrojax.bench [--batches 1,16,64,256,1024,4096] [--cycle udds] [--duration S] [--dt DT]
[--out-dir reports] [--append]``. Writes ``OUT_DIR/bench.json`` (one record per batch) and ``OUT_DIR/bench.md`` (the
records as a table, the machine, and where the time goes). A benchmark, not a test: run it on an idle machine.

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
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import bench_vehicle
from .fileio import write_atomic as _write_atomic
from .design import paper_design, stack_designs
from .scenarios import drive_cycle

sim = importlib.import_module("hydrojax.simulate")   # the module: the package attribute `simulate` is the function

__all__ = ["KEYS", "main", "run_batch", "step_flops", "device_description", "make_designs"]

KEYS = ("executor", "device", "cycle", "batch", "dt_s", "design_s_per_s", "ns_per_design_step", "compile_s",
        "peak_rss_mb", "flops_per_step", "gflops")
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
    block_steps, blocks_per_s = sim._block_steps(dt, None)
    n_blocks = int(round(scen.duration_s * blocks_per_s))
    return n_blocks * block_steps, n_blocks * block_steps * dt


def _prepared(designs, scen, dtype):
    """(model, prepared designs, initial states), batched, exactly as ``simulate``'s per-design run builds them."""
    designs = sim._cast(designs, dtype)
    model = sim._model(designs)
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
    from .truck import TruckInputs

    def step_all(pp, s, k, trace):
        def one(p, st):
            t_end = (k + 1).astype(dtype) * dt
            zero = jnp.zeros((), dtype)
            u = TruckInputs(v_ref=sim._interp_trace(trace, t_end, scen.trace_dt),
                            v_ref_ahead=sim._interp_trace(trace, t_end + p.design.driver.preview_s, scen.trace_dt),
                            pedal=zero, use_pedal=jnp.asarray(scen.use_pedal, dtype), steer=zero)
            return model.step(p, st, u, dt, groups)
        return jax.vmap(one)(pp, s)
    return step_all


_FLOPS_CACHE = {}


def step_flops(designs, scen, dt, dtype=DTYPE) -> dict:
    """XLA cost analysis of one step of the batch (see the module docstring), per design. The count depends on the
    batch shape, not on the values: cached per (batch, scenario shape, dt, dtype)."""
    n = int(np.asarray(designs.vehicle.chassis.mass).shape[0])
    key = (n, scen.name, scen.kind, scen.groups, np.shape(scen.trace), float(dt), jnp.dtype(dtype).name)
    if key not in _FLOPS_CACHE:
        _FLOPS_CACHE[key] = _step_flops(designs, scen, dt, dtype, n)
    return dict(_FLOPS_CACHE[key])


def _step_flops(designs, scen, dt, dtype, n) -> dict:
    model, pp, s0 = _prepared(designs, scen, dtype)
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


def time_truck_step(designs, scen, dt, steps, shard: bool, dtype=DTYPE, repeats=2) -> float:
    """ns per design-step of the bare truck step in a ``lax.scan`` (no blocks, sums, monitors or metrics), on one
    device or sharded over all of them like ``simulate``."""
    n = int(np.asarray(designs.vehicle.chassis.mass).shape[0])
    designs = sim._cast(designs, dtype)
    if shard:
        designs, _, _ = sim._shard(designs, n)
    model, pp, s0 = _prepared(designs, scen, dtype)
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

def run_batch(batch: int, scen, dt: float, device: str, repeats: int = 1) -> tuple[dict, dict]:
    """Benchmark one batch size. Returns (record, extra: transcendentals, first/steady times, flags)."""
    designs = make_designs(batch)
    steps, sim_s = _steps(scen, dt)
    with np.errstate(divide="ignore", invalid="ignore"):      # label MPG of a zero-distance excerpt
        t0 = time.perf_counter()
        m, _ = sim.simulate(scen, designs, dt=dt, dtype=DTYPE)
        first = time.perf_counter() - t0
        steady = float("inf")
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            m, _ = sim.simulate(scen, designs, dt=dt, dtype=DTYPE)
            steady = min(steady, time.perf_counter() - t0)
    rss = _peak_rss_mb()
    fl = step_flops(designs, scen, dt)
    ns = 1e9 * steady / (batch * steps)
    rec = dict(executor="local", device=device, cycle=scen.name, batch=int(batch), dt_s=float(dt),
               design_s_per_s=batch * sim_s / steady, ns_per_design_step=ns, compile_s=max(first - steady, 0.0),
               peak_rss_mb=rss, flops_per_step=fl["flops"], gflops=fl["flops"] / ns)
    extra = dict(first_s=first, steady_s=steady, steps=steps, sim_s=sim_s, transcendentals=fl["transcendentals"],
                 while_loops=fl["while_loops"], flags=int(np.count_nonzero(m["flags"])),
                 mpg=float(np.nanmean(m["mpg_raw"])))
    return rec, extra


def breakdown(batch: int, scen, dt: float, steps: int) -> list[tuple[str, float, int]]:
    """(what, ns per design-step, devices used) for the vehicle step alone (``bench_vehicle.bench``: full 7-DOF and
    straight-line, one device) and the bare truck step (one device, and sharded over every device)."""
    rows_v, _ = bench_vehicle.bench(batch=batch, steps=steps, dtype=jnp.dtype(DTYPE).name, repeats=2)
    n_dev = len(jax.local_devices())
    designs = make_designs(batch)
    out = [(f"vehicle step alone, {name} (bench_vehicle)", ns, 1) for name, _f, _t, ns in rows_v]
    out.append(("truck step alone (truck.step in a bare scan)", time_truck_step(designs, scen, dt, steps, False), 1))
    if n_dev > 1:
        out.append(("truck step alone, sharded", time_truck_step(designs, scen, dt, steps, True), n_dev))
    return out


# --------------------------------------------------------------------------------------------------- the files

def _key(r) -> tuple:
    return (r["executor"], r["device"], r["cycle"], int(r["batch"]), round(float(r["dt_s"]), 12))


def merge(old: list[dict], new: list[dict]) -> list[dict]:
    """``old`` without the records ``new`` replaces (same executor, device, cycle, batch, dt), then ``new``."""
    keys = {_key(r) for r in new}
    return [r for r in old if _key(r) not in keys] + list(new)




def _fmt(x, nd=1) -> str:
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
            v = r[k]
            nd = 3 if k in ("dt_s", "compile_s", "gflops") else 0 if k in ("flops_per_step",) else 1
            cells.append(_fmt(v, nd))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def report(records: list[dict], run: dict) -> str:
    n_dev = len(jax.devices())
    peak, peak_how = rough_peak_gflops(n_dev)
    info = _cpuinfo()
    here = [r for r in records if _key(r) in run["keys"]]
    lines = [
        "# Simulator throughput (`python -m hydrojax.bench`)", "",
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
        "`gflops` = flops_per_step / ns_per_design_step.", "",
        "## Where the time goes", "",
    ]
    bd = run.get("breakdown")
    whole = next((r for r in here if r["batch"] == run.get("breakdown_batch")), None)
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
    if here:
        best = max(here, key=lambda r: r["gflops"])
        tr = run["extras"].get(best["batch"], {}).get("transcendentals", float("nan"))
        txt = (f"Flop rate: the truck step is {best['flops_per_step']:.0f} XLA flops plus {tr:.0f} transcendentals "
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
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------- main

def _parse_batches(s: str) -> list[int]:
    try:
        out = [int(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--batches {s!r}: expected comma-separated integers") from None
    if not out or min(out) < 1:
        raise argparse.ArgumentTypeError(f"--batches {s!r}: expected positive integers")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hydrojax.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=_parse_batches, default=_parse_batches(DEFAULT_BATCHES),
                    help=f"comma-separated batch sizes (default {DEFAULT_BATCHES})")
    ap.add_argument("--cycle", default="udds", help="drive cycle name or CSV (default udds)")
    ap.add_argument("--duration", type=float, default=None, help="simulate only the first S seconds (default: all)")
    ap.add_argument("--dt", type=float, default=sim.DEFAULT_DT, help=f"step, s (default {sim.DEFAULT_DT})")
    ap.add_argument("--out-dir", default="reports", help="where bench.json and bench.md go (default reports)")
    ap.add_argument("--append", action="store_true",
                    help="merge into an existing bench.json (replacing records with the same executor/device/cycle/"
                         "batch/dt)")
    ap.add_argument("--repeats", type=int, default=1, help="steady calls per batch, best taken (default 1)")
    ap.add_argument("--breakdown-batch", type=int, default=None,
                    help="batch of the where-the-time-goes measurements (default the largest of --batches)")
    ap.add_argument("--breakdown-steps", type=int, default=500, help="steps per breakdown scan (default 500)")
    ap.add_argument("--no-breakdown", action="store_true", help="skip the where-the-time-goes measurements")
    args = ap.parse_args(argv)

    scen = drive_cycle(args.cycle, duration_s=args.duration)
    device = device_description()
    steps, sim_s = _steps(scen, args.dt)
    print(f"hydrojax.bench: {device}; cycle {scen.name}, {sim_s:g} s ({steps} steps of {args.dt:g} s); "
          f"batches {args.batches}", flush=True)
    new, extras = [], {}
    for b in args.batches:
        rec, ex = run_batch(b, scen, args.dt, device, args.repeats)
        new.append(rec)
        extras[b] = ex
        print(f"  batch {b:>5}: first {ex['first_s']:.2f} s, steady {ex['steady_s']:.3f} s -> "
              f"{rec['design_s_per_s']:,.0f} design-s/s, {rec['ns_per_design_step']:.1f} ns/design-step, "
              f"compile {rec['compile_s']:.1f} s, {rec['flops_per_step']:.0f} flops/step, {rec['gflops']:.2f} GFLOP/s, "
              f"peak RSS {rec['peak_rss_mb']:.0f} MB" + (f"; {ex['flags']} designs flagged" if ex["flags"] else ""),
              flush=True)
        if ex["while_loops"]:
            print(f"  warning: the compiled step holds {ex['while_loops']} while loop(s): XLA counts their body once, "
                  f"so flops_per_step is an undercount", flush=True)

    run = dict(command="python -m hydrojax.bench " + " ".join(sys.argv[1:] if argv is None else argv),
               device=device, cycle=scen.name, sim_s=sim_s, steps=steps, dt=args.dt, extras=extras,
               keys={_key(r) for r in new})
    if not args.no_breakdown:
        bb = args.breakdown_batch or max(args.batches)
        bs = max(1, min(args.breakdown_steps, steps))
        print(f"  breakdown at batch {bb}, {bs} steps ...", flush=True)
        run.update(breakdown=breakdown(bb, scen, args.dt, bs), breakdown_batch=bb, breakdown_steps=bs)
        for what, ns, nd in run["breakdown"]:
            print(f"    {what}: {ns:.1f} ns/design-step on {nd} device(s)", flush=True)

    json_path = os.path.join(args.out_dir, "bench.json")
    records = new
    if args.append and os.path.exists(json_path):
        with open(json_path, encoding="utf-8") as f:
            records = merge(json.load(f), new)
    _write_atomic(json_path, json.dumps(records, indent=2) + "\n")
    md_path = os.path.join(args.out_dir, "bench.md")
    _write_atomic(md_path, report(records, run))
    print(f"written {json_path} ({len(records)} records) and {md_path}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
