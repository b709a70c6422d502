"""``python -m hydrojax.sweep CONFIG``: run a design sweep and write its Pareto report.

    python -m hydrojax.sweep sweeps/quick.toml [--out DIR] [--resume | --force] [--dry-run] [--cache DIR]
                                               [--scheduler tcp://HOST:PORT | local:N]
    python -m hydrojax.sweep show OUT --design ID [--out DIR]

Exit codes: 0 done, 1 a task the cluster could not finish (finished chunks kept; continue with --resume), 2 bad config
or arguments, or a scheduler that cannot be reached (nothing written), 130 interrupted (finished chunks kept;
continue with --resume).
"""
from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import sys
import time


def _fail(msg: str) -> int:
    print(f"hydrojax.sweep: error: {msg}", file=sys.stderr)
    return 2


def _config_hash(cfg) -> str:
    h = hashlib.sha256()
    with open(cfg.path, "rb") as f:
        h.update(f.read())
    for inc in cfg.raw.get("include", []):
        p = inc if os.path.isabs(inc) else os.path.join(os.path.dirname(cfg.path), inc)
        with open(p, "rb") as f:
            h.update(f.read())
    return h.hexdigest()


def _estimate(cfg, n):
    """Rough run time: simulated design-seconds over the measured throughput (reports/bench.json if present)."""
    import json

    import hydrojax as hj
    rate = 25000.0
    bench = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), os.pardir, "reports",
                         "bench.json")
    if os.path.exists(bench):
        with open(bench) as f:
            recs = [r for r in json.load(f)            # the simulate rows, not the executor comparison's
                    if r.get("executor") == "local" and r.get("bench", "simulate") == "simulate"]
        if recs:
            rate = max(recs, key=lambda r: -abs(r["batch"] - cfg.chunk))["design_s_per_s"]
    seconds = sum(hj.drive_cycle(c).duration_s for c in cfg.cycles) + (30.0 if cfg.acceleration else 0.0)
    chunks = -(-n // cfg.chunk)
    return (chunks * cfg.chunk + 2) * seconds / rate + 15.0 * len(cfg.scenario_names), rate


def _require_a_valid_design(cfg, variations):
    """Stop before anything is written if no generated design passes the rules (the first one's reasons shown)."""
    from ..design import check_rules
    from .config import ConfigError
    from .runner import build_design
    first = None
    for v in variations:
        msgs = check_rules([build_design(cfg, v)])[0]
        if not msgs:
            return
        first = first or msgs
    raise ConfigError(f"no valid design: every one of the {len(variations)} designs breaks a rule, e.g. "
                      f"{'; '.join(first)}")


def run(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m hydrojax.sweep", description="Run a design sweep (TOML config) "
                                 "and write results.csv, pareto.csv, report.md, pareto.png and run.json.")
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
    args = ap.parse_args(argv)
    from .config import ConfigError, generate, load_config
    from .executors import ExecutorError, LocalExecutor, connect, parse_scheduler
    if args.scheduler is not None:
        try:
            parse_scheduler(args.scheduler)
        except ExecutorError as e:
            return _fail(str(e))
    try:
        cfg = load_config(args.config)
        variations = generate(cfg)
        n = len(variations)
        import jax
        with jax.enable_x64(cfg.dtype == "float64"):    # as the tasks build designs: the paper design is cached
            _require_a_valid_design(cfg, variations)    # per process, in the precision of its first use
    except ConfigError as e:
        return _fail(str(e))
    out = args.out or os.path.join("reports", "sweeps", cfg.name)
    if args.dry_run:
        est, rate = _estimate(cfg, n)
        print(f"{cfg.name}: {n} designs (+ the paper design and the conventional truck) x {len(cfg.scenario_names)} "
              f"scenarios ({', '.join(cfg.scenario_names)}); {-(-n // cfg.chunk)} chunks of {cfg.chunk}; "
              f"estimated {est / 60:.1f} min at {rate:.0f} design-s/s; output {out}")
        return 0
    if os.path.isdir(out) and os.listdir(out) and not (args.resume or args.force):
        return _fail(f"output folder {out!r} exists and is not empty: pass --resume to continue it or --force to "
                     f"replace it")
    if args.resume and os.path.isdir(out):
        import json
        prev = os.path.join(out, "sweep_config.json")
        if os.path.exists(prev):
            from .runner import config_json
            with open(prev) as f:
                old = json.load(f)
            if old != json.loads(json.dumps(config_json(cfg), default=str)):
                return _fail(f"--resume: {args.config!r} differs from the config the sweep in {out!r} was started "
                             f"with; use --force to start over")
    executor = LocalExecutor()
    if args.scheduler is not None:      # connect before anything is deleted or written
        try:
            executor = connect(args.scheduler, cache=args.cache)
        except ExecutorError as e:
            return _fail(str(e))
    try:
        return _run(args, cfg, n, out, executor)
    finally:
        executor.close()


def _run(args, cfg, n, out, executor) -> int:
    from .executors import ExecutorError, compilation_cache
    if args.force and os.path.isdir(out):
        shutil.rmtree(out)
    cache = compilation_cache(args.cache)

    import json

    import jax
    import numpy as np

    import hydrojax as hj
    from .pareto import dominance_rank, non_dominated
    from .report import write_report
    from .report import constraint_ok
    from .runner import config_json, dump_json, run_sweep
    os.makedirs(out, exist_ok=True)
    dump_json(os.path.join(out, "sweep_config.json"), config_json(cfg))
    where = (f"{jax.local_device_count()} device(s)" if executor.workers is None else
             f"{executor.workers} Dask worker(s) at {executor.scheduler}")
    print(f"{cfg.name}: {n} designs, {-(-n // cfg.chunk)} chunks of {cfg.chunk}, scenarios "
          f"{', '.join(cfg.scenario_names)}, {where}; writing {out}", flush=True)
    t0 = time.perf_counter()
    try:
        df, info = run_sweep(cfg, out, executor=executor)
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished chunks are kept in {out}; continue with --resume", file=sys.stderr)
        return 130
    except ExecutorError as e:
        print(f"\nhydrojax.sweep: error: {e}\nfinished chunks are kept in {out}; continue with --resume",
              file=sys.stderr)
        return 1
    elapsed = time.perf_counter() - t0
    designs = df["kind"] == "design"
    ok = (df["status"] == "ok").to_numpy()
    feasible = ok & designs.to_numpy()
    for c in cfg.constraints:          # the report's own check: a missing or NaN value fails
        feasible &= constraint_ok(df, c)
    vals = np.column_stack([df[o["metric"]].to_numpy(float) for o in cfg.objectives])
    senses = [o["sense"] for o in cfg.objectives]
    front = non_dominated(vals, senses, feasible)
    df_out = df.copy()
    df_out["pareto"] = front
    df_out["dominance_rank"] = dominance_rank(vals, senses, feasible)
    from .runner import _write_atomic
    _write_atomic(os.path.join(out, "results.csv"), df_out.to_csv(index=False))
    _write_atomic(os.path.join(out, "pareto.csv"), df_out[front].to_csv(index=False))
    report_cfg = dict(name=cfg.name, objectives=cfg.objectives, constraints=cfg.constraints, varied=cfg.varied,
                      color_by=cfg.color_by)
    files = write_report(out, df, report_cfg, front)
    sim_seconds = sum(hj.drive_cycle(c).duration_s for c in cfg.cycles) + (30.0 if cfg.acceleration else 0.0)
    from ..fileio import versions as package_versions
    versions = package_versions()
    ex = executor.describe()            # on a cluster the devices are the workers', not this process's
    devices = (dict(device_count=jax.local_device_count(), devices=str(jax.devices())) if "worker_devices" not in ex
               else dict(device_count=sum(ex["worker_devices"]), devices=f"{ex['workers']} workers with "
                         f"{'/'.join(map(str, sorted(set(ex['worker_devices']))))} {'/'.join(ex['worker_platform'])} "
                         f"device(s) each"))
    run_info = dict(config=cfg.raw, config_hash=_config_hash(cfg), package_versions=versions, dt_s=cfg.dt,
                    dtype=cfg.dtype, **devices, **ex, elapsed_s=round(elapsed, 2), designs=n,
                    simulated_this_run=info["simulated"],
                    chunks=info["chunks"], chunk=cfg.chunk, compilation_cache=cache,
                    throughput_design_s_per_s=round(info["simulated"] * sim_seconds / max(elapsed, 1e-9), 1))
    dump_json(os.path.join(out, "run.json"), run_info)
    print(f"done in {elapsed:.0f} s: {int(designs.sum())} designs ({int((ok & designs.to_numpy()).sum())} ok), "
          f"{int(front.sum())} on the front; wrote {out}/results.csv, pareto.csv, report.md, "
          f"{', '.join(f for f in files if f.endswith('.png'))}, run.json")
    return 0


def show(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m hydrojax.sweep show",
                                 description="Re-run one design of a finished sweep and plot its time histories.")
    ap.add_argument("sweep_dir")
    ap.add_argument("--design", required=True, help="design id (results.csv design_id, e.g. d00012, paper)")
    ap.add_argument("--out", help="folder for the plots (default <sweep_dir>/show_<id>/)")
    args = ap.parse_args(argv)
    import json
    path = os.path.join(args.sweep_dir, "sweep_config.json")
    if not os.path.exists(path):
        return _fail(f"{args.sweep_dir!r} is not a sweep folder (no sweep_config.json)")
    from .runner import config_from_json
    with open(path) as f:
        cfg = config_from_json(json.load(f))
    from .show import show_design
    try:
        files = show_design(cfg, args.design, args.out or os.path.join(args.sweep_dir, f"show_{args.design}"))
    except KeyError as e:
        return _fail(str(e.args[0]))
    print("wrote " + ", ".join(files))
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "show":
        return show(argv[1:])
    return run(argv)


if __name__ == "__main__":
    sys.exit(main())
