"""``python -m hydrojax.tune CONFIG``: tune controller gains by gradient descent through the simulated maneuvers.

    python -m hydrojax.tune sweeps/tune_vsc.toml [--out DIR] [--force] [--cache DIR] [--quiet]

Writes ``reports/tune/<name>/`` (or ``--out``): ``gains.toml`` (include it from a sweep config), ``criteria.csv``
(every tuning and held-out run before/after), ``loss_curve.csv/.png``, ``responses.png``, ``report.md`` and
``run.json`` (timings, simulation counts, costs, memory). One progress line per iteration on stderr.

Exit codes: 0 done, 2 bad config or arguments (nothing written), 130 interrupted.
"""
from __future__ import annotations

import argparse
import os
import sys


def _fail(msg: str) -> int:
    print(f"hydrojax.tune: error: {msg}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(prog="python -m hydrojax.tune", description="Tune controller gains by gradient "
                                 "descent (optax) through batches of simulated sine-with-dwell maneuvers.")
    ap.add_argument("config", help="tuning config (TOML); see docs/tune.md and sweeps/tune_vsc.toml")
    ap.add_argument("--out", help="output folder (default reports/tune/<name>/ under the working directory)")
    ap.add_argument("--force", action="store_true", help="replace an existing output folder")
    ap.add_argument("--cache", help="JAX persistent compilation cache folder (default: none)")
    ap.add_argument("--quiet", action="store_true", help="no per-iteration progress lines")
    args = ap.parse_args(argv)
    from ..design import check_rules
    from .config import ConfigError, build_designs, load_config, start_gains
    try:
        cfg = load_config(args.config)
        designs = build_designs(cfg)
        broken = [(i, m) for i, m in enumerate(check_rules(designs)) if m]
        if broken:
            raise ConfigError(f"design {broken[0][0]} breaks a rule: {'; '.join(broken[0][1])}")
        gains0 = start_gains(cfg, designs)
    except ConfigError as e:
        return _fail(str(e))
    out = args.out or os.path.join("reports", "tune", cfg.name)
    if os.path.isdir(out) and os.listdir(out) and not args.force:
        return _fail(f"output folder {out!r} exists and is not empty: pass --force to replace it")
    if args.cache:
        import jax
        os.makedirs(args.cache, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", args.cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    try:
        from .run import run_tuning
        files = run_tuning(cfg, designs, gains0, out, log=None if args.quiet else sys.stderr, force=args.force)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
    print(f"wrote {', '.join(os.path.join(out, f) for f in files)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
