"""Sweep execution: designs from a config, fixed-size chunks (the last padded with copies of a valid design and
masked), one compiled program per scenario and chunk shape, results written atomically per chunk so an interrupted
sweep keeps what it finished and ``--resume`` continues without recomputing.

The work is split into tasks (the references, then each chunk), each a function of the config and its index
(``task_rows``), so the local loop and the Dask executor (``executors``) run the same code and give the same rows."""
from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import sys
import time

import numpy as np
import pandas as pd

from ..devices import use_host_devices
from ..fileio import write_atomic as _write_atomic
from .config import CATEGORICAL, SweepConfig, variations

__all__ = ["build_design", "run_sweep", "assemble", "STATUS", "CHUNK_DIR", "REFERENCES", "reference_rows", "task_rows",
           "spec_text", "pending"]

CHUNK_DIR = "chunks"
REFERENCES = "references"                 # the task of the paper design and the conventional truck
STATUS = ("ok", "could not follow", "diverged", "out of bounds", "invalid")


def build_design(cfg: SweepConfig, variation: dict):
    """The resolved design for one variation (:func:`hydrojax.design.from_values`): the paper design of the chosen
    layout, loss set and chassis, the config's data files and base overrides, then the variation; derived defaults
    follow their parents unless set explicitly."""
    from ..components import engine as eng
    from ..design import from_values
    engine = eng.engine_params(cfg.data.get("engine_map"), cfg.data.get("engine_wot")) if cfg.data else None
    return from_values({**cfg.base, **variation}, engine)


def _scenarios(cfg: SweepConfig):
    import hydrojax as hj
    out = [(name, hj.drive_cycle(c)) for name, c in zip(cfg.scenario_names, cfg.cycles)]
    if cfg.acceleration:
        out.append(("accel", hj.acceleration()))
    return out


def _status(per_scen: dict, i: int):
    """(status, reason) of design i from its per-scenario flags."""
    from ..simulate import FLAGS
    reasons = []
    worst = "ok"
    for name, m in per_scen.items():
        f = int(m["flags"][i])
        if f & FLAGS["nan_inf"]:
            return "diverged", f"{name}: NaN/Inf in the states or sums"
        if f & FLAGS["out_of_bounds"]:
            worst = "out of bounds"
            reasons.append(f"{name}: left physical bounds (pressure, oil, temperature or speed)")
        elif f & FLAGS["not_followed"] and worst == "ok":
            worst = "could not follow"
            reasons.append(f"{name}: {m['trace_s_outside'][i]:.0f} s outside the EPA band "
                           f"(worst {m['trace_max_err_mph'][i]:.1f} mph)")
        elif f & FLAGS["target_not_reached"] and worst == "ok":
            worst = "could not follow"
            reasons.append(f"{name}: 60 mph not reached")
    return worst, "; ".join(reasons)


def _combined(row: dict):
    from ..metrics import combined
    for m in ("mpg_label", "mpg_raw"):
        u, h = row.get(f"udds.{m}"), row.get(f"hwfet.{m}")
        if u is not None and h is not None:
            row[f"combined.{m}"] = float(combined(u, h)) if u > 0 and h > 0 else float("nan")


def _handling(cfg, designs):
    """SIS -> A -> the sine-with-dwell series per design (two dependent batched runs, SPEC §9); the conventional
    truck has no stability control to test, so its row gets NaN and no flag."""
    from .. import handling
    from ..conventional import ConventionalDesign
    if isinstance(designs[0], ConventionalDesign):
        n = len(designs)
        out = {k: np.full(n, np.nan) for k in handling.SUMMARY_METRICS}
        out["flags"] = np.zeros(n, np.int64)
        return out
    return handling.summarize(designs, dt=cfg.dt, driver=cfg.handling)


def _model(cfg, scenario, designs) -> dict:
    """``simulate``'s model and step for a scenario of the sweep: the quasi-static model at its own step where the
    config asks for it and the design is a hybrid (the conventional reference has no quasi-static model), else the
    dynamic one at ``run.dt``."""
    from ..design import Design
    from ..models import QUASI_STATIC
    from ..models.quasi_static import default_dt
    if cfg.fidelity == "quasi_static" and isinstance(designs[0], Design):
        return dict(dt=default_dt(scenario), model=QUASI_STATIC)
    return dict(dt=cfg.dt)


def _simulate_rows(cfg, designs, ids, kinds, variations, scenarios):
    """Simulate a list of designs (all valid) on every scenario; one row per design."""
    import jax.numpy as jnp

    import hydrojax as hj
    dtype = jnp.float64 if cfg.dtype == "float64" else jnp.float32
    per_scen = {}
    for name, sc in scenarios:
        per_scen[name], _ = hj.simulate(sc, designs, dtype=dtype, **_model(cfg, sc, designs))
    if cfg.handling:
        per_scen["handling"] = _handling(cfg, designs)
    rows = []
    for i, (did, kind, var) in enumerate(zip(ids, kinds, variations)):
        row = {"design_id": did, "kind": kind}
        row.update({k: var.get(k, "") for k in cfg.varied})
        row["mass_kg"] = float(designs[i].vehicle.chassis.mass)       # the test mass it ran at (derived or set)
        if cfg.handling:                                                # ... and the maneuvers' (FMVSS 126 load)
            row["maneuver_mass_kg"] = float(designs[i].vehicle.chassis.maneuver_mass)
        for name, m in per_scen.items():
            for k, v in m.items():
                row[f"{name}.{k}"] = v[i].item() if hasattr(v[i], "item") else v[i]
        _combined(row)
        row["status"], row["reason"] = _status(per_scen, i)
        rows.append(row)
    return rows


def _chunk_path(out_dir, k):
    return os.path.join(out_dir, CHUNK_DIR, f"chunk_{k:05d}.csv")


def reference_rows(cfg: SweepConfig):
    """The paper design and the conventional truck, marked, outside the design count."""
    from ..conventional import conventional_design
    import hydrojax as hj
    scen = _scenarios(cfg)
    p = hj.paper_design()
    own = {k: (CATEGORICAL[k][0] if k in CATEGORICAL else float(p.get(k))) for k in cfg.varied}   # its own inputs
    paper = _simulate_rows(cfg, [p], ["paper"], ["paper"], [own], scen)
    conv = _simulate_rows(cfg, [conventional_design()], ["conventional"], ["conventional"], [{}], scen)
    return paper + conv


@functools.lru_cache(maxsize=4)
def _context(spec: str):
    """(config, scenarios) of a config spec, built once per process and config: a worker running many chunks of one
    sweep parses and loads its cycles once (the compiled programs are cached by ``simulate``); each chunk generates
    only its own designs (``variations``)."""
    cfg = config_from_json(json.loads(spec))
    return cfg, _scenarios(cfg)


def spec_text(cfg: SweepConfig) -> str:
    """The config as canonical JSON: what a task needs to rebuild its designs anywhere, and its cache key."""
    return json.dumps(config_json(cfg), sort_keys=True, default=str)


def n_chunks(cfg: SweepConfig, n: int) -> int:
    return math.ceil(n / cfg.chunk)


def task_rows(spec: str, task, designs_override=None) -> list[dict]:
    """The rows of one task of a sweep: ``REFERENCES`` (the paper design and the conventional truck) or chunk ``k``
    (designs ``k*chunk`` ... , invalid ones marked, the rest simulated padded to the static chunk shape). A function
    of the config spec and the task only, so every executor runs the same thing and resume can skip any task.

    JAX's x64 mode is set from the config's dtype for the task: float64 needs it (without it JAX silently truncates
    to float32), and a float32 run gives the same numbers whatever the calling process chose."""
    import jax
    use_host_devices()      # in a Dask worker: the count its HYDROJAX_HOST_DEVICES asks for, if JAX has not started
    with jax.enable_x64(json.loads(spec)["dtype"] == "float64"):
        return _task_rows(spec, task, designs_override)


def _task_rows(spec, task, designs_override):
    from ..design import check_rules
    cfg, scenarios = _context(spec)
    if task == REFERENCES:
        return reference_rows(cfg)
    k, n = int(task), cfg.count()
    lo, hi = k * cfg.chunk, min((k + 1) * cfg.chunk, n)
    ids = [f"d{i:05d}" for i in range(lo, hi)]
    var = variations(cfg, lo, hi)
    designs = [build_design(cfg, v) for v in var]
    if designs_override is not None:
        designs = [designs_override(lo + j, d) for j, d in enumerate(designs)]
    msgs = check_rules(designs)
    valid = [j for j, m in enumerate(msgs) if not m]
    rows = [None] * len(designs)
    for j, m in enumerate(msgs):
        if m:
            rows[j] = {"design_id": ids[j], "kind": "design", **{c: var[j].get(c, "") for c in cfg.varied},
                       "status": "invalid", "reason": "; ".join(m)}
    tuned = {}
    if valid and cfg.tune:
        designs, tuned = _tune(cfg, designs, valid)
    if valid:
        filler = designs[valid[0]]
        sim_designs = [designs[j] if j in set(valid) else filler for j in range(len(designs))]
        sim_designs += [filler] * (cfg.chunk - len(sim_designs))        # padded to the static chunk shape
        sim_ids = ids + ["pad"] * (cfg.chunk - len(ids))
        sim_var = var + [{}] * (cfg.chunk - len(var))
        sim_rows = _simulate_rows(cfg, sim_designs, sim_ids, ["design"] * cfg.chunk, sim_var, scenarios)
        for j in valid:
            rows[j] = {**sim_rows[j], **tuned.get(j, {})}
    return rows


def _tune(cfg, designs, valid):
    """Each valid design's own gains from the sweep's tune config (all tuned at once, vmapped); the rows record
    them as ``tune.<path>`` with the losses before and after."""
    from ..tune.config import load_config as load_tune
    from ..tune.run import tune_designs
    tcfg = load_tune(cfg.tune)
    df = tune_designs(tcfg, [designs[j] for j in valid])
    paths = list(tcfg.box.paths)
    out, extra = list(designs), {}
    for k, j in enumerate(valid):
        gains = {p: float(df[p].iloc[k]) for p in paths}
        out[j] = designs[j].replace(**gains)
        extra[j] = {**{f"tune.{p}": v for p, v in gains.items()}, "tune.loss_start": float(df["loss_start"].iloc[k]),
                    "tune.loss_tuned": float(df["loss_tuned"].iloc[k])}
    return out, extra


def task_path(out_dir: str, task) -> str:
    return os.path.join(out_dir, "references.csv") if task == REFERENCES else _chunk_path(out_dir, int(task))


def pending(cfg: SweepConfig, out_dir: str) -> list:
    """The tasks whose file is missing (resume = skip the rest), references first."""
    tasks = [REFERENCES] + list(range(n_chunks(cfg, cfg.count())))
    return [t for t in tasks if not os.path.exists(task_path(out_dir, t))]


def _local(spec, tasks, designs_override):
    for t in tasks:
        yield t, task_rows(spec, t, designs_override)


def _progress(done, total, t0, chunk_i, n_chunks, stream, where=""):
    el = time.perf_counter() - t0
    rate = done / el if el > 0 else 0.0
    eta = (total - done) / rate if rate > 0 else float("nan")
    eta_s = "--:--" if not math.isfinite(eta) else f"{int(eta // 60):02d}:{int(eta % 60):02d}"
    stream.write(f"\r[chunk {chunk_i}/{n_chunks}] {done}/{total} designs, {rate:.1f} designs/s, ETA {eta_s}{where}   ")
    stream.flush()


def run_sweep(cfg: SweepConfig, out_dir: str, progress=sys.stderr, designs_override=None, executor=None):
    """Run (or continue) a sweep into ``out_dir``. Finished chunks are never recomputed. Returns the results frame
    and run facts.

    ``executor`` (``hydrojax.sweep.executors``): where the tasks run; ``None`` runs them here, one after the other.
    Whatever runs them, this process alone writes the files, once per task as its result arrives, so a task retried
    on another worker can neither lose a chunk nor write one twice.

    ``designs_override`` (tests): a function ``(index, design) -> design`` applied after building, e.g. to force a
    design to diverge.
    """
    n = cfg.count()
    os.makedirs(os.path.join(out_dir, CHUNK_DIR), exist_ok=True)
    t0 = time.perf_counter()
    spec = spec_text(cfg)
    todo = pending(cfg, out_dir)
    chunks = [t for t in todo if t != REFERENCES]
    total_chunks = n_chunks(cfg, n)
    done_designs = n - sum(min(cfg.chunk, n - k * cfg.chunk) for k in chunks)
    where = "" if executor is None or executor.workers is None else f" on {executor.workers} worker(s)"
    results = _local(spec, todo, designs_override) if executor is None else executor.map(spec, todo, designs_override)
    t_run = time.perf_counter()
    simulated, finished, written = 0, 0, set()
    with contextlib.closing(results):                 # an interrupt cancels what is still in flight
        for task, rows in results:
            if task in written:                       # never twice, whatever an executor delivers
                continue
            _write_atomic(task_path(out_dir, task), pd.DataFrame(rows).to_csv(index=False))
            written.add(task)
            if task == REFERENCES:
                t_run = time.perf_counter()           # the rate counts design chunks only
                continue
            simulated += sum(r["status"] != "invalid" for r in rows)
            done_designs += len(rows)
            finished += 1
            if progress is not None:
                _progress(done_designs, n, t_run, finished, len(chunks), progress, where)
            assemble(out_dir)
    if progress is not None and chunks:
        progress.write("\n")
    return assemble(out_dir), dict(elapsed_s=time.perf_counter() - t0, simulated=simulated, chunks=total_chunks)


def assemble(out_dir: str) -> pd.DataFrame:
    """results.csv from the finished chunk files (designs) and the references, written atomically."""
    parts = [pd.read_csv(os.path.join(out_dir, "references.csv"))] if os.path.exists(
        os.path.join(out_dir, "references.csv")) else []
    chunk_dir = os.path.join(out_dir, CHUNK_DIR)
    for name in sorted(os.listdir(chunk_dir)) if os.path.isdir(chunk_dir) else []:
        if name.endswith(".csv"):
            parts.append(pd.read_csv(os.path.join(chunk_dir, name), keep_default_na=True))
    df = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    if len(df):
        _write_atomic(os.path.join(out_dir, "results.csv"), df.to_csv(index=False))
    return df


def config_json(cfg: SweepConfig) -> dict:
    """The resolved config (what ``show`` needs to rebuild a design), JSON-serialisable."""
    return dict(name=cfg.name, path=cfg.path, base=cfg.base, data=cfg.data, method=cfg.method, samples=cfg.samples,
                seed=cfg.seed, ranges={k: list(v) for k, v in cfg.ranges.items()}, grid=cfg.grid,
                choices=cfg.choices, cycles=cfg.cycles, acceleration=cfg.acceleration, objectives=cfg.objectives,
                constraints=cfg.constraints, chunk=cfg.chunk, handling=cfg.handling, tune=cfg.tune, dt=cfg.dt,
                dtype=cfg.dtype, color_by=cfg.color_by, fidelity=cfg.fidelity)


def config_from_json(d: dict) -> SweepConfig:
    d = dict(d)
    d["ranges"] = {k: tuple(v) for k, v in d["ranges"].items()}
    return SweepConfig(**d)


def dump_json(path, obj):
    _write_atomic(path, json.dumps(obj, indent=1, sort_keys=True, default=str))
