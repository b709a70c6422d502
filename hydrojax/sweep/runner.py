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

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from .. import handling, optimal
from ..conventional import ConventionalDesign, conventional_design
from ..design import (Design, check_rules, engine_from_files, from_values, loss_table_from_file, paper_design,
                      tire_from_file)
from ..devices import use_host_devices
from ..fileio import read_json, write_atomic as _write_atomic
from ..metrics import combined
from ..models import QUASI_STATIC
from ..models.quasi_static import default_dt
from ..optimal import control_gap
from ..scenarios import acceleration, drive_cycle
from ..simulate import FLAGS, batched, simulate
from ..tune.config import load_config as load_tune
from ..tune.run import tune_designs
from .config import CATEGORICAL, METRIC_SCENARIOS, SweepConfig, variations
from .pareto import non_dominated, screen_selection
from .report import constraint_ok

__all__ = ["build_design", "run_sweep", "assemble", "STATUS", "CHUNK_DIR", "REFERENCES", "RERUN_DIR", "SELECTION",
           "reference_rows", "task_rows", "task_fidelity", "spec_text", "pending", "rerun_tasks", "feasible",
           "screen_columns"]

CHUNK_DIR = "chunks"
REFERENCES = "references"                 # the task of the paper design and the conventional truck
RERUN_DIR = "rerun"                       # fidelity "screen": the dynamic re-runs of the screened designs ...
SELECTION = "screen_selection.json"       # ... and which designs they are (written once, before the first re-run)
RERUN = "rerun"                           # a re-run task: (RERUN, k, design indices, padded shape)
STATUS = ("ok", "could not follow", "diverged", "out of bounds", "invalid")


def build_design(cfg: SweepConfig, variation: dict):
    """The resolved design for one variation (:func:`hydrojax.design.from_values`): the paper design of the chosen
    layout, loss set and chassis, the config's data files and base overrides, then the variation; derived defaults
    follow their parents unless set explicitly."""
    return from_values({**cfg.base, **variation}, **_user_data(tuple(sorted(cfg.data.items())), _x64()))


def _x64() -> bool:
    return bool(jax.config.jax_enable_x64)


@functools.lru_cache(maxsize=4)
def _user_data(items, x64) -> dict:
    """``from_values``' data arguments from the config's [data] files, read once per process and precision."""
    data = dict(items)
    out = {}
    if "engine_map" in data or "engine_wot" in data:
        out["engine"] = engine_from_files(data.get("engine_map"), data.get("engine_wot"))
    for key, arg in (("wheel_pm_map", "wheel_pm_table"), ("pump_map", "pump_table")):
        if key in data:
            out[arg] = loss_table_from_file(data[key])
    if "tire" in data:
        out["tire"] = tire_from_file(data["tire"])
    return out


def _scenarios(cfg: SweepConfig):
    out = [(name, drive_cycle(c)) for name, c in zip(cfg.scenario_names, cfg.cycles)]
    if cfg.acceleration:
        out.append(("accel", acceleration()))
    return out


def _status(per_scen: dict, i: int):
    """(status, reason) of design i from its per-scenario flags."""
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
    for m in ("mpg_label", "mpg_raw", "mpg_label_dp", "mpg_dp"):
        u, h = row.get(f"udds.{m}"), row.get(f"hwfet.{m}")
        if u is not None and h is not None:
            row[f"combined.{m}"] = float(combined(u, h)) if u > 0 and h > 0 else float("nan")
    if "combined.mpg_dp" in row:                     # defined where both cycles' gaps are
        both = all(np.isfinite(row.get(f"{c}.control_gap", np.nan)) for c in ("udds", "hwfet"))
        row["combined.control_gap"] = float(control_gap(row["combined.mpg_dp"], row["combined.mpg_raw"])) if both \
            else float("nan")


def _handling(cfg, designs):
    """SIS -> A -> the sine-with-dwell series per design (two dependent batched runs, SPEC §9); the conventional
    truck has no stability control to test, so its row gets NaN and no flag."""
    if isinstance(designs[0], ConventionalDesign):
        n = len(designs)
        out = {k: np.full(n, np.nan) for k in handling.SUMMARY_METRICS}
        out["flags"] = np.zeros(n, np.int64)
        return out
    return handling.summarize(designs, dt=cfg.dt, driver=cfg.handling)


def is_rerun(task) -> bool:
    return isinstance(task, tuple) and task[0] == RERUN


def task_fidelity(cfg, task) -> str:
    """The model of a task's cycles and 0-60 runs: a screen sweep runs its chunks quasi-static, its references and
    re-runs dynamic (the front is drawn from dynamic values); other sweeps run everything at ``run.fidelity``."""
    if cfg.fidelity == "screen":
        return "dynamic" if task == REFERENCES or is_rerun(task) else "quasi_static"
    return cfg.fidelity


def _model(cfg, scenario, designs, fidelity) -> dict:
    """``simulate``'s model and step for a scenario of the sweep: the quasi-static model at its own step for a
    quasi-static task on a hybrid (the conventional reference has no quasi-static model), else the dynamic one at
    ``run.dt``."""
    if fidelity == "quasi_static" and isinstance(designs[0], Design):
        return dict(dt=default_dt(scenario), model=QUASI_STATIC)
    return dict(dt=cfg.dt)


def _simulate_rows(cfg, designs, ids, kinds, variations, scenarios, fidelity):
    """Simulate a list of designs (all valid) on every scenario; one row per design."""
    dtype = jnp.float64 if cfg.dtype == "float64" else jnp.float32
    per_scen = {}
    batch = batched(designs)                    # stacked once for every scenario
    for name, sc in scenarios:
        per_scen[name], _ = simulate(sc, batch, dtype=dtype, **_model(cfg, sc, designs, fidelity))
    if cfg.optimal and isinstance(designs[0], Design):        # the conventional truck has no controller to bound
        for name, sc in scenarios:
            if sc.kind == "cycle":
                dp = optimal.bound(sc, batch, dtype=dtype, replay=False)
                dp["control_gap"] = optimal.control_gap(dp["mpg_dp"], per_scen[name]["mpg_raw"],
                                                        per_scen[name]["distance_m"], optimal.trace_distance(sc))
                per_scen[name].update(dp)
    if cfg.handling:
        per_scen["handling"] = _handling(cfg, designs)
    ran = "quasi_static" if "model" in _model(cfg, scenarios[0][1], designs, fidelity) else "dynamic"
    rows = []
    for i, (did, kind, var) in enumerate(zip(ids, kinds, variations)):
        row = {"design_id": did, "kind": kind, "fidelity": ran}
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
    scen = _scenarios(cfg)
    fid = task_fidelity(cfg, REFERENCES)
    p = paper_design()
    own = {k: (CATEGORICAL[k][0] if k in CATEGORICAL else float(p.get(k))) for k in cfg.varied}   # its own inputs
    paper = _simulate_rows(cfg, [p], ["paper"], ["paper"], [own], scen, fid)
    conv = _simulate_rows(cfg, [conventional_design()], ["conventional"], ["conventional"], [{}], scen, fid)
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
    """The rows of one task of a sweep: ``REFERENCES`` (the paper design and the conventional truck), chunk ``k``
    (designs ``k*chunk`` ... , invalid ones marked, the rest simulated padded to the static chunk shape) or a screen
    sweep's re-run ``(RERUN, k, indices, shape)`` (those designs, dynamic, padded to ``shape``). A function of the
    config spec and the task only, so every executor runs the same thing and resume can skip any task.

    JAX's x64 mode is set from the config's dtype for the task: float64 needs it (without it JAX silently truncates
    to float32), and a float32 run gives the same numbers whatever the calling process chose."""
    use_host_devices()      # in a Dask worker: the count its HYDROJAX_HOST_DEVICES asks for, if JAX has not started
    with jax.enable_x64(json.loads(spec)["dtype"] == "float64"):
        return _task_rows(spec, task, designs_override)


def _task_rows(spec, task, designs_override):
    cfg, scenarios = _context(spec)
    if task == REFERENCES:
        return reference_rows(cfg)
    if is_rerun(task):
        index = list(task[2])
        var = [variations(cfg, i, i + 1)[0] for i in index]
    else:
        k = int(task)
        index = list(range(k * cfg.chunk, min((k + 1) * cfg.chunk, cfg.count())))
        var = variations(cfg, index[0], index[-1] + 1)
    ids = [design_id(i) for i in index]
    designs = [build_design(cfg, v) for v in var]
    if designs_override is not None:
        designs = [designs_override(i, d) for i, d in zip(index, designs)]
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
        shape = task[3] if is_rerun(task) else cfg.chunk
        sim_designs += [filler] * (shape - len(sim_designs))            # padded to the task's static shape
        sim_ids = ids + ["pad"] * (shape - len(ids))
        sim_var = var + [{}] * (shape - len(var))
        sim_rows = _simulate_rows(cfg, sim_designs, sim_ids, ["design"] * shape, sim_var, scenarios,
                                  task_fidelity(cfg, task))
        for j in valid:
            rows[j] = {**sim_rows[j], **tuned.get(j, {})}
    return rows


def _tune(cfg, designs, valid):
    """Each valid design's own gains from the sweep's tune config (all tuned at once, vmapped); the rows record
    them as ``tune.<path>`` with the losses before and after."""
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


def design_id(index: int) -> str:
    return f"d{index:05d}"


def task_path(out_dir: str, task) -> str:
    if task == REFERENCES:
        return os.path.join(out_dir, "references.csv")
    if is_rerun(task):
        return os.path.join(out_dir, RERUN_DIR, f"chunk_{int(task[1]):05d}.csv")
    return _chunk_path(out_dir, int(task))


def pending(cfg: SweepConfig, out_dir: str) -> list:
    """The tasks whose file is missing (resume = skip the rest), references first; a screen sweep's re-runs once
    its selection is written."""
    tasks = [REFERENCES] + list(range(n_chunks(cfg, cfg.count()))) + rerun_tasks(cfg, out_dir)
    return [t for t in tasks if not os.path.exists(task_path(out_dir, t))]


def rerun_tasks(cfg: SweepConfig, out_dir: str) -> list:
    """A screen sweep's re-run tasks from its written selection ([] before it exists): ``(RERUN, k, indices, shape)``,
    the selection in equal groups of at most ``run.chunk``, each padded to the one ``shape`` (a single compile per
    scenario, no more padding than a group needs: the chunk shape was compiled for the other model)."""
    sel = read_json(os.path.join(out_dir, SELECTION)) if cfg.fidelity == "screen" else None
    index = [int(i) for i in sel["index"]] if isinstance(sel, dict) else []
    if not index:
        return []
    groups = math.ceil(len(index) / cfg.chunk)
    shape = math.ceil(len(index) / groups)
    return [(RERUN, k, tuple(index[k * shape:(k + 1) * shape]), shape) for k in range(groups)]


def feasible(cfg: SweepConfig, df: pd.DataFrame) -> np.ndarray:
    """Rows that may be on the front: designs of status ok meeting every constraint (a missing or NaN value fails)."""
    ok = (df["kind"] == "design").to_numpy() & (df["status"] == "ok").to_numpy()
    for c in cfg.constraints:
        ok &= constraint_ok(df, c)
    return ok


def objective_values(cfg: SweepConfig, df: pd.DataFrame) -> np.ndarray:
    return np.column_stack([pd.to_numeric(df[o["metric"]], errors="coerce").to_numpy(float) for o in cfg.objectives])


def _select_screen(cfg: SweepConfig, out_dir: str):
    """Write a screen sweep's selection (once every chunk is in): the quasi-static front of the config's objectives
    and constraints and the ``run.screen_neighbours`` feasible designs nearest to being on it
    (``pareto.screen_selection``)."""
    df = assemble(out_dir, cfg)
    senses = [o["sense"] for o in cfg.objectives]
    feas = feasible(cfg, df)
    vals = objective_values(cfg, df)
    chosen = screen_selection(vals, senses, feas, cfg.screen_neighbours)
    front = non_dominated(vals, senses, feas)
    index = sorted(int(str(i)[1:]) for i in df.loc[chosen, "design_id"])      # design_id's inverse
    dump_json(os.path.join(out_dir, SELECTION), dict(
        index=index, quasi_static_front=sorted(df.loc[front, "design_id"].astype(str)),
        neighbours=cfg.screen_neighbours, rule="the quasi-static front and the screen_neighbours feasible designs "
        "nearest to being on it (pareto.dominance_gap: the least improvement of every objective at once, each "
        "divided by the front's range, that would put a design on the front), re-run dynamic"))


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
    todo = [t for t in pending(cfg, out_dir) if not is_rerun(t)]          # the re-runs after every chunk
    chunks = [t for t in todo if t != REFERENCES]
    total_chunks = n_chunks(cfg, n)
    done_designs = n - sum(min(cfg.chunk, n - k * cfg.chunk) for k in chunks)
    where = "" if executor is None or executor.workers is None else f" on {executor.workers} worker(s)"
    state = dict(simulated=0, finished=0, t_run=time.perf_counter(), done=done_designs, written=set())

    def run(tasks, count):
        results = _local(spec, tasks, designs_override) if executor is None else executor.map(spec, tasks,
                                                                                                designs_override)
        with contextlib.closing(results):                 # an interrupt cancels what is still in flight
            for task, rows in results:
                if task in state["written"]:              # never twice, whatever an executor delivers
                    continue
                _write_atomic(task_path(out_dir, task), pd.DataFrame(rows).to_csv(index=False))
                state["written"].add(task)
                if task == REFERENCES:
                    state["t_run"] = time.perf_counter()  # the rate counts design chunks only
                    continue
                state["simulated"] += sum(r["status"] != "invalid" for r in rows)
                state["finished"] += 1
                if count:
                    state["done"] += len(rows)
                    if progress is not None:
                        _progress(state["done"], n, state["t_run"], state["finished"], len(chunks), progress, where)
                assemble(out_dir, cfg)

    run(todo, count=True)
    if progress is not None and chunks:
        progress.write("\n")
    if cfg.fidelity == "screen":
        if not os.path.exists(os.path.join(out_dir, SELECTION)):
            _select_screen(cfg, out_dir)
        reruns = [t for t in rerun_tasks(cfg, out_dir) if not os.path.exists(task_path(out_dir, t))]
        if reruns and progress is not None:
            progress.write(f"screen: re-running {sum(len(t[2]) for t in reruns)} designs dynamic "
                           f"({len(reruns)} chunk(s))\n")
            progress.flush()
        run(reruns, count=False)
    return assemble(out_dir, cfg), dict(elapsed_s=time.perf_counter() - t0, simulated=state["simulated"],
                                        chunks=total_chunks)


def assemble(out_dir: str, cfg: SweepConfig | None = None) -> pd.DataFrame:
    """results.csv from the finished chunk files (designs) and the references, written atomically; in a screen
    sweep the re-runs merged in (:func:`_merge_reruns`)."""
    parts = [pd.read_csv(os.path.join(out_dir, "references.csv"))] if os.path.exists(
        os.path.join(out_dir, "references.csv")) else []
    for name in _csv_files(os.path.join(out_dir, CHUNK_DIR)):
        parts.append(pd.read_csv(name, keep_default_na=True))
    df = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    if len(df) and cfg is not None and cfg.fidelity == "screen":
        reruns = [pd.read_csv(f) for f in _csv_files(os.path.join(out_dir, RERUN_DIR))]
        df = _merge_reruns(cfg, df, pd.concat(reruns, ignore_index=True) if reruns else None)
    if len(df):
        _write_atomic(os.path.join(out_dir, "results.csv"), df.to_csv(index=False))
    return df


def _csv_files(folder):
    return [os.path.join(folder, f) for f in sorted(os.listdir(folder)) if f.endswith(".csv")] if os.path.isdir(
        folder) else []


def screen_columns(cfg: SweepConfig, columns) -> list[str]:
    """The columns a model's run of the cycles and 0-60 writes (what a re-run replaces): the status, its reason and
    every ``<cycle>.*``, ``accel.*`` and ``combined.*`` metric."""
    scen = {n for n in cfg.scenario_names if n != "handling"} | set(METRIC_SCENARIOS)
    return [c for c in columns if c in ("status", "reason") or ("." in c and c.split(".", 1)[0] in scen
                                                                and c not in cfg.varied)]


def _merge_reruns(cfg: SweepConfig, df: pd.DataFrame, reruns) -> pd.DataFrame:
    """A screen sweep's rows: every design keeps its quasi-static values as ``quasi_static.<column>``, and a re-run
    design's main columns (and ``fidelity``) take its dynamic values."""
    cols = screen_columns(cfg, df.columns)
    designs = (df["kind"] == "design").to_numpy()
    qs = df[cols].astype(object).where(pd.Series(designs, index=df.index), np.nan).add_prefix("quasi_static.")
    df = pd.concat([df, qs], axis=1)
    if reruns is not None and len(reruns):
        by_id = reruns.drop_duplicates("design_id").set_index("design_id")
        rows = np.flatnonzero(designs & df["design_id"].isin(by_id.index).to_numpy())
        take = [c for c in cols + ["fidelity"] if c in by_id.columns]
        for c in take:
            df[c] = df[c].astype(object)
        df.loc[df.index[rows], take] = by_id.loc[df["design_id"].iloc[rows], take].to_numpy(object)
    return df.infer_objects()


def config_json(cfg: SweepConfig) -> dict:
    """The resolved config (what ``show`` needs to rebuild a design), JSON-serialisable."""
    return dict(name=cfg.name, path=cfg.path, base=cfg.base, data=cfg.data, method=cfg.method, samples=cfg.samples,
                seed=cfg.seed, ranges={k: list(v) for k, v in cfg.ranges.items()}, grid=cfg.grid,
                choices=cfg.choices, cycles=cfg.cycles, acceleration=cfg.acceleration, objectives=cfg.objectives,
                constraints=cfg.constraints, chunk=cfg.chunk, handling=cfg.handling, optimal=cfg.optimal,
                tune=cfg.tune, dt=cfg.dt, dtype=cfg.dtype, color_by=cfg.color_by, fidelity=cfg.fidelity,
                screen_neighbours=cfg.screen_neighbours, scramble=cfg.scramble, optimization=cfg.optimization,
                sensitivity=cfg.sensitivity, analysis_metrics=cfg.analysis_metrics, levels=cfg.levels,
                resamples=cfg.resamples, confidence=cfg.confidence)


def config_from_json(d: dict) -> SweepConfig:
    d = dict(d)
    d["ranges"] = {k: tuple(v) for k, v in d["ranges"].items()}
    return SweepConfig(**d)


def dump_json(path, obj):
    _write_atomic(path, json.dumps(obj, indent=1, sort_keys=True, default=str))
