"""``python -m hydrojax.sweep CONFIG``: run a design sweep and write its Pareto report.

    python -m hydrojax.sweep sweeps/quick.toml [--out DIR] [--resume | --force] [--dry-run] [--cache DIR]
                                               [--scheduler tcp://HOST:PORT | local:N] [--max-designs N]
    python -m hydrojax.sweep show OUT --design ID [--out DIR] | --front

The output folder is marked as hydrojax output (``.hydrojax-output``, written first); ``--force`` deletes only a
marked or empty folder, ``--resume`` continues only a folder of this hydrojax version and config.

Exit codes: 0 done, 1 a task the cluster could not finish or a file that could not be read or written (finished
chunks kept; continue with --resume), 2 bad config or arguments, a sweep over --max-designs, an output folder that is
not hydrojax's, or a scheduler that cannot be reached (nothing written), 130 interrupted (finished chunks kept;
continue with --resume).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time

import jax
import pandas as pd                  # loaded anyway by .runner and .report

from ..io.cycles import CycleError
from ..design import check_rules
from ..devices import use_host_devices
from ..fileio import (MARKER, check_output, check_writable, os_error, output_entries, read_json, read_marker,
                      remove_output, run_cli, versions as package_versions, write_marker)
from ..models.quasi_static import DT
from ..scenarios import drive_cycle
from ..version import __version__
from . import executors, runner, sensitivity   # executors.compilation_cache, runner.run_sweep: looked up when called
from .config import QMC, ConfigError, config_files, load_config, sample_quality, variations
from .executors import ExecutorError, LocalExecutor, connect, parse_scheduler
from .pareto import dominance_rank, non_dominated
from .report import write_page, write_report
from .runner import _write_atomic, build_design, config_from_json, config_json, dump_json
from .show import show_design

MAX_DESIGNS = 1_000_000      # default --max-designs: about a day on 2 CPU cores for the paper's scenarios
DESIGN_BYTES = 8_000         # this process's memory per design: its results row (~1.5 kB in pandas, ~2 kB of CSV in
                             # reports/sweeps/paper) held about three times while results.csv is assembled


def _fail(msg: str) -> int:
    print(f"hydrojax.sweep: error: {msg}", file=sys.stderr)
    return 2


def _config_hash(cfg) -> str:
    h = hashlib.sha256()
    for p in config_files(cfg.path):
        with open(p, "rb") as f:
            h.update(f.read())
    return h.hexdigest()


# Throughput behind the time estimates: design-seconds per second of the dynamic model at batch 1024 on UDDS, as
# `python -m hydrojax.bench --batches 1024` measured it on a 2-core CPU (reports/bench.md). A constant, not a read of
# reports/bench.json: an installed package has no reports folder, and an estimate needs no file to go wrong.
REFERENCE_RATE = 30400.0
# A quasi-static design-step costs this many dynamic ones (bench, batch 1024, UDDS, one sitting: 1102 vs 1028 ns,
# the quasi-static at 0.25 s)
QUASI_STATIC_STEP_COST = 1.1


SCREEN_FRONT = 16            # the front size a screen's estimate assumes (the paper sweep's: 10 designs)
# Host time per design outside the compiled run: building it (mass model, derived defaults) 4.5 ms, its rules 0.7 ms,
# stacking 0.9 ms (cProfile of a 512-design chunk of sweeps/sensitivity.toml, 2-core CPU). It is a third of a
# quasi-static sweep's time, a few per cent of a dynamic one's.
HOST_S_PER_DESIGN = 0.006
# The DP bound (scenarios.optimal): wall seconds per design and second of cycle, 1024 designs on UDDS in one call
# with the program compiled (reports/optimal.md, 2-core CPU)
DP_S_PER_CYCLE_S = 1.8e-4


def _estimate(cfg, n):
    """Rough run time: simulated design-seconds over the reference throughput (:data:`REFERENCE_RATE`), the
    quasi-static scenarios' at their longer steps (:data:`QUASI_STATIC_STEP_COST`); a screen adds its dynamic
    re-runs (:data:`SCREEN_FRONT` plus ``run.screen_neighbours`` designs); every design its host time
    (:data:`HOST_S_PER_DESIGN`), and with ``scenarios.optimal`` its DP bounds (:data:`DP_S_PER_CYCLE_S`). Returns
    (s, the overall design-s/s it assumes)."""
    scen = [(drive_cycle(c).duration_s, "cycle") for c in cfg.cycles]
    scen += [(30.0, "acceleration")] if cfg.acceleration else []
    seconds = sum(s for s, _ in scen)
    quasi = cfg.fidelity in ("quasi_static", "screen")
    speedup = {k: (DT[k] / cfg.dt / QUASI_STATIC_STEP_COST if quasi else 1.0) for k in DT}
    cost = sum(s / (REFERENCE_RATE * speedup[kind]) for s, kind in scen)        # wall s per design
    padded = -(-n // cfg.chunk) * cfg.chunk
    if cfg.fidelity == "screen":
        padded_rerun = min(n, SCREEN_FRONT + cfg.screen_neighbours)       # re-runs pad to their own shape
        sim = padded * cost + (padded_rerun + 2) * seconds / REFERENCE_RATE
    else:
        sim = (padded + 2) * cost
    sim += n * HOST_S_PER_DESIGN
    if cfg.optimal:                                  # the bound of every design (and the paper's) on every cycle
        sim += (padded + 1) * DP_S_PER_CYCLE_S * sum(s for s, kind in scen if kind == "cycle")
    return sim + 15.0 * len(cfg.scenario_names), n * seconds / max(sim, 1e-12)


def _require_a_valid_design(cfg, n):
    """Stop before anything is written if no generated design passes the rules (the first one's reasons shown)."""
    first = None
    for lo in range(0, n, cfg.chunk):               # generated chunk by chunk, as the tasks do
        for v in variations(cfg, lo, lo + cfg.chunk):
            msgs = check_rules([build_design(cfg, v)])[0]
            if not msgs:
                return
            first = first or msgs
    raise ConfigError(f"no valid design: every one of the {n} designs breaks a rule, e.g. {'; '.join(first)}")


BYTES = ((1, "B"), (1e3, "kB"), (1e6, "MB"), (1e9, "GB"), (1e12, "TB"))
SECONDS = ((1, "s"), (60, "min"), (3600, "h"), (86400, "days"), (3.156e7, "years"))


def _size(x: float, units) -> str:
    scale, unit = next((u for u in units if x < 999.5 * u[0]), units[-1])
    return f"{x / scale:.3g} {unit}"


def _check_size(cfg, n, limit):
    """Refuse a sweep over ``limit`` designs before anything is generated, with its memory and time estimate."""
    if n <= limit:
        return
    seconds, rate = _estimate(cfg, n)
    lhs = cfg.samples * len(cfg.ranges) * 24 if cfg.ranges and cfg.method in QMC else 0   # u, its draws, perms
    factors = " x ".join([f"samples {cfg.samples}"] * bool(cfg.ranges)
                         + [f"{len(v)} {k}" for k, v in {**cfg.grid, **cfg.choices}.items()])
    if cfg.sensitivity:                 # SALib's sample: n rows of every factor, held whole in every process
        lhs = n * len(sensitivity.factors(cfg)) * 8
        factors = f"{cfg.samples} {cfg.sensitivity} base samples x {sensitivity.block(cfg)} designs each"
    raise ConfigError(
        f"variations: {n} designs ({factors}) is over the limit of {limit} designs: about "
        f"{_size(n * DESIGN_BYTES, BYTES)} of memory here for the results ({DESIGN_BYTES // 1000} kB per design)"
        + (f" and {_size(lhs, BYTES)} in every process for the {cfg.method} sample"
           + ("" if cfg.sensitivity else " (method 'random' draws each chunk's samples alone)") if lhs else "")
        + f", and {_size(seconds, SECONDS)} at {rate:.0f} design-s/s. To run it anyway (e.g. on a cluster, "
        f"--scheduler: each chunk's designs are generated where it runs, never held whole), pass --max-designs {n}")


def run(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m hydrojax.sweep", description="Run a design sweep (TOML config) "
                                 "and write results.csv, pareto.csv, report.md, report.html, pareto.png and run.json.")
    ap.add_argument("config", help="sweep config (TOML); see the README's 'Sweep configs'")
    ap.add_argument("--out", help="output folder (default reports/sweeps/<name>/ under the working directory)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="continue an interrupted sweep in its folder")
    g.add_argument("--force", action="store_true", help="delete an existing output folder first")
    ap.add_argument("--dry-run", action="store_true", help="print the design count, chunking and an estimate; run nothing")
    ap.add_argument("--cache", help="JAX compilation cache folder (default ~/.cache/hydrojax/jax or $HYDROJAX_CACHE)")
    ap.add_argument("--scheduler", help="run the chunks on Dask.distributed (the dask extra): tcp://HOST:PORT of a "
                    "running scheduler, or local:N to start a LocalCluster of N one-thread workers here; default: "
                    "this process")
    ap.add_argument("--max-designs", type=int, default=MAX_DESIGNS, metavar="N", help="refuse a sweep of more "
                    f"designs, with its memory and time estimate (default {MAX_DESIGNS})")
    args = ap.parse_args(argv)
    if args.max_designs < 1:
        return _fail(f"--max-designs {args.max_designs}: expected a positive integer")
    if args.scheduler is not None:
        try:
            parse_scheduler(args.scheduler)
        except ExecutorError as e:
            return _fail(str(e))
    try:
        cfg = load_config(args.config)
        n = cfg.count()
        _check_size(cfg, n, args.max_designs)          # before any design is generated
        with jax.enable_x64(cfg.dtype == "float64"):    # as the tasks build designs: the paper design is cached
            _require_a_valid_design(cfg, n)             # per process, in the precision of its first use
    except ConfigError as e:
        return _fail(str(e))
    out = args.out or os.path.join("reports", "sweeps", cfg.name)
    if args.dry_run:
        est, rate = _estimate(cfg, n)
        print(f"{cfg.name}: {n} designs (+ the paper design and the conventional truck) x {len(cfg.scenario_names)} "
              f"scenarios ({', '.join(cfg.scenario_names)}); {-(-n // cfg.chunk)} chunks of {cfg.chunk}; "
              f"estimated {est / 60:.1f} min at {rate:.0f} design-s/s; output {out}")
        return 0
    check_output(out, "delete" if args.force else "write into")     # never a folder hydrojax did not write
    if output_entries(out) and not (args.resume or args.force):
        return _fail(f"output folder {out!r} exists and is not empty: pass --resume to continue it or --force to "
                     f"replace it")
    config_hash = _config_hash(cfg)
    if args.resume and os.path.isdir(out) and os.listdir(out):
        msg = _resume_conflict(args.config, cfg, out, config_hash)
        if msg:
            return _fail(msg)
    check_writable(out)
    executor = LocalExecutor()
    if args.scheduler is not None:      # connect before anything is deleted or written
        try:
            executor = connect(args.scheduler, cache=args.cache)
        except ExecutorError as e:
            return _fail(str(e))
    try:
        return _run(args, cfg, n, out, executor, config_hash)
    finally:
        executor.close()


def _resume_conflict(path, cfg, out, config_hash) -> str | None:
    """Why the sweep in ``out`` cannot be continued with this config and this hydrojax (None if it can): its marker
    and run.json must name this version and config hash, and its sweep_config.json this resolved config."""
    facts = []
    marker = read_marker(out)
    if marker is not None:
        facts.append((MARKER, marker.get("hydrojax"), marker.get("config_hash")))
    run = read_json(os.path.join(out, "run.json"))
    if isinstance(run, dict):
        facts.append(("run.json", (run.get("package_versions") or {}).get("hydrojax"), run.get("config_hash")))
    if not facts:
        return (f"--resume: {out!r} has no {MARKER} marker nor run.json: it was started by an older hydrojax, whose "
                f"rows are not to be mixed with this one's; use --force to start over")
    for name, version, h in facts:
        if version != __version__:
            return (f"--resume: the sweep in {out!r} was written by hydrojax {version} ({name}), this is "
                    f"{__version__}: its rows are not to be mixed with this version's; use --force to start "
                    f"over or choose another --out")
        if h != config_hash:
            return (f"--resume: {path!r} differs from the config the sweep in {out!r} was started with ({name}: "
                    f"config_hash {str(h)[:12]}..., now {config_hash[:12]}...); use --force to start over")
    prev = os.path.join(out, "sweep_config.json")
    if os.path.exists(prev):
        if read_json(prev) != json.loads(json.dumps(config_json(cfg), default=str)):
            return (f"--resume: {path!r} differs from the config the sweep in {out!r} was started with; use --force "
                    f"to start over")
    return None


def _run(args, cfg, n, out, executor, config_hash) -> int:
    if args.force:
        remove_output(out)
    os.makedirs(out, exist_ok=True)
    write_marker(out, "hydrojax.sweep", config_hash=config_hash)      # first: --force may delete it, --resume checks it
    cache = executors.compilation_cache(args.cache)
    os.makedirs(out, exist_ok=True)
    dump_json(os.path.join(out, "sweep_config.json"), config_json(cfg))
    where = (f"{jax.local_device_count()} device(s)" if executor.workers is None else
             f"{executor.workers} Dask worker(s) at {executor.scheduler}")
    print(f"{cfg.name}: {n} designs, {-(-n // cfg.chunk)} chunks of {cfg.chunk}, scenarios "
          f"{', '.join(cfg.scenario_names)}, {where}; writing {out}", flush=True)
    t0 = time.perf_counter()
    try:
        df, info = runner.run_sweep(cfg, out, executor=executor)
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished chunks are kept in {out}; continue with --resume", file=sys.stderr)
        return 130
    except (ExecutorError, OSError, MemoryError) as e:
        msg = os_error(e) if isinstance(e, OSError) else "out of memory" if isinstance(e, MemoryError) else e
        print(f"\nhydrojax.sweep: error: {msg}\nfinished chunks are kept in {out}; continue with --resume",
              file=sys.stderr)
        return 1
    elapsed = time.perf_counter() - t0
    designs = df["kind"] == "design"
    ok = (df["status"] == "ok").to_numpy()
    feasible = runner.feasible(cfg, df)
    if cfg.fidelity == "screen":       # the front from dynamic values: the re-run designs only
        feasible &= (df["fidelity"] == "dynamic").to_numpy()
    vals = runner.objective_values(cfg, df)
    senses = [o["sense"] for o in cfg.objectives]
    front = non_dominated(vals, senses, feasible)
    df_out = df.copy()
    df_out["pareto"] = front
    df_out["dominance_rank"] = dominance_rank(vals, senses, feasible)
    _write_atomic(os.path.join(out, "results.csv"), df_out.to_csv(index=False))
    _write_atomic(os.path.join(out, "pareto.csv"), df_out[front].to_csv(index=False))
    report_cfg = _report_config(cfg)
    indices = None
    if cfg.sensitivity:
        indices = sensitivity.analyze(cfg, df)
        _write_atomic(os.path.join(out, "sensitivity.csv"), indices.to_csv(index=False))
    files = write_report(out, df, report_cfg, front, indices)
    sim_seconds = sum(drive_cycle(c).duration_s for c in cfg.cycles) + (30.0 if cfg.acceleration else 0.0)
    versions = package_versions()
    ex = executor.describe()            # on a cluster the devices are the workers', not this process's
    devices = (dict(device_count=jax.local_device_count(), devices=str(jax.devices())) if "worker_devices" not in ex
               else dict(device_count=sum(ex["worker_devices"]), devices=f"{ex['workers']} workers with "
                         f"{'/'.join(map(str, sorted(set(ex['worker_devices']))))} {'/'.join(ex['worker_platform'])} "
                         f"device(s) each"))
    run_info = dict(config=cfg.raw, config_hash=config_hash, package_versions=versions, dt_s=cfg.dt,
                    dtype=cfg.dtype, **devices, **ex, elapsed_s=round(elapsed, 2), designs=n,
                    simulated_this_run=info["simulated"],
                    chunks=info["chunks"], chunk=cfg.chunk, compilation_cache=cache,
                    sample=sample_quality(cfg),
                    throughput_design_s_per_s=round(info["simulated"] * sim_seconds / max(elapsed, 1e-9), 1))
    dump_json(os.path.join(out, "run.json"), run_info)
    print(f"done in {elapsed:.0f} s: {int(designs.sum())} designs ({int((ok & designs.to_numpy()).sum())} ok), "
          f"{int(front.sum())} on the front; wrote {out}/results.csv, pareto.csv, "
          f"{'sensitivity.csv, ' if cfg.sensitivity else ''}report.md, report.html, "
          f"{', '.join(f for f in files if f.endswith('.png'))}, run.json")
    return 0


def _report_config(cfg) -> dict:
    """What the report writers read of a sweep's config."""
    return dict(name=cfg.name, objectives=cfg.objectives, constraints=cfg.constraints, varied=cfg.varied,
                color_by=cfg.color_by, fidelity=cfg.fidelity, screen_neighbours=cfg.screen_neighbours,
                sensitivity=cfg.sensitivity, confidence=cfg.confidence)


def show(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m hydrojax.sweep show",
                                 description="Re-run one design of a finished sweep and plot its time histories.")
    ap.add_argument("sweep_dir")
    which = ap.add_mutually_exclusive_group(required=True)
    which.add_argument("--design", help="design id (results.csv design_id, e.g. d00012, paper)")
    which.add_argument("--front", action="store_true", help="every design on the sweep's front, each into "
                       "<sweep_dir>/show_<id>/, then report.html re-written to link them")
    ap.add_argument("--out", help="folder for the plots (default <sweep_dir>/show_<id>/; not with --front)")
    args = ap.parse_args(argv)
    if args.front and args.out:
        return _fail("--out: not with --front (each design goes to <sweep_dir>/show_<id>/)")
    path = os.path.join(args.sweep_dir, "sweep_config.json")
    if not os.path.exists(path):
        return _fail(f"{args.sweep_dir!r} is not a sweep folder (no sweep_config.json)")
    try:
        with open(path, encoding="utf-8") as f:
            cfg = config_from_json(json.load(f))
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        return _fail(f"{path!r} is not a sweep config this hydrojax can read ({type(e).__name__}: {e})")
    ids = [args.design]
    if args.front:
        results = os.path.join(args.sweep_dir, "results.csv")
        if not os.path.exists(results):
            return _fail(f"{args.sweep_dir!r} has no results.csv (the sweep is not finished)")
        df = pd.read_csv(results)
        ids = list(df.loc[df["pareto"].astype(bool) & (df["kind"] == "design"), "design_id"].astype(str))
        if not ids:
            return _fail(f"{results!r}: no design is on the front")
    outs = [args.out or os.path.join(args.sweep_dir, f"show_{i}") for i in ids]
    for out in outs:                        # every folder checked before the first is written
        check_output(out)
        check_writable(out)
    for i, out in zip(ids, outs):
        try:
            files = show_design(cfg, i, out)
        except KeyError as e:
            return _fail(str(e.args[0]))
        except CycleError as e:
            return _fail(f"{path!r}: {e}")
        print(f"{i}: wrote " + ", ".join(files), flush=True)
    if args.front:
        sens = os.path.join(args.sweep_dir, "sensitivity.csv")
        indices = pd.read_csv(sens) if cfg.sensitivity and os.path.exists(sens) else None
        page = write_page(args.sweep_dir, df, _report_config(cfg), df["pareto"].astype(bool).to_numpy(), indices)
        print(f"re-wrote {os.path.join(args.sweep_dir, page)} with links to the front's histories")
    return 0


def main(argv=None) -> int:
    use_host_devices()            # split each chunk over the CPU cores (before JAX starts)
    argv = sys.argv[1:] if argv is None else argv
    return run_cli("hydrojax.sweep", lambda a: show(a[1:]) if a and a[0] == "show" else run(a), argv)


if __name__ == "__main__":
    sys.exit(main())
