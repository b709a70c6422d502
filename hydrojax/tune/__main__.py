"""``python -m hydrojax.tune CONFIG``: tune controller gains by gradient descent through the simulated maneuvers.

    python -m hydrojax.tune sweeps/tune_vsc.toml [--out DIR] [--force] [--cache DIR] [--quiet]

Writes ``reports/tune/<name>/`` (or ``--out``): ``gains.toml`` (include it from a sweep config), ``criteria.csv``
(every tuning and held-out run before/after), ``loss_curve.csv/.png``, ``responses.png``, ``report.md`` and
``run.json`` (timings, simulation counts, costs, memory). One progress line per iteration on stderr.

The report is written into a folder beside the output folder and swapped in when complete, so a failure keeps the
old one; ``--force`` replaces only a folder hydrojax wrote (its ``.hydrojax-output`` marker) or an empty one.

Exit codes: 0 done, 1 a file that could not be read or written (the message names it; what existed is kept), 2 bad
config or arguments, or an output folder that is not hydrojax's (nothing written), 130 interrupted.
"""
from __future__ import annotations

import argparse
import os
import sys

import jax

from ..design import check_rules
from ..devices import use_host_devices
from ..fileio import check_output, check_writable, output_entries, run_cli
from . import run                  # run.run_tuning looked up when called (a test replaces it)
from .config import ConfigError, build_designs, load_config, start_gains


def _fail(msg: str) -> int:
    print(f"hydrojax.tune: error: {msg}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    use_host_devices()            # split each batch over the CPU cores (before JAX starts)
    return run_cli("hydrojax.tune", _main, sys.argv[1:] if argv is None else argv)


def _main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m hydrojax.tune", description="Tune controller gains by gradient "
                                 "descent (optax) through batches of simulated sine-with-dwell maneuvers.")
    ap.add_argument("config", help="tuning config (TOML); see docs/tune.md and sweeps/tune_vsc.toml")
    ap.add_argument("--out", help="output folder (default reports/tune/<name>/ under the working directory)")
    ap.add_argument("--force", action="store_true", help="replace an existing output folder")
    ap.add_argument("--cache", help="JAX persistent compilation cache folder (default: none)")
    ap.add_argument("--quiet", action="store_true", help="no per-iteration progress lines")
    args = ap.parse_args(argv)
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
    check_output(out, "replace")        # before any tuning: never a folder hydrojax did not write
    if output_entries(out) and not args.force:
        return _fail(f"output folder {out!r} exists and is not empty: pass --force to replace it")
    check_writable(os.path.dirname(os.path.abspath(out)))      # the report is staged beside it
    if args.cache:
        os.makedirs(args.cache, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", args.cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    try:
        files = run.run_tuning(cfg, designs, gains0, out, log=None if args.quiet else sys.stderr, force=args.force)
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
    print(f"wrote {', '.join(os.path.join(out, f) for f in files)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
