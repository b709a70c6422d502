"""The report command's pipeline: identify, tune, compare with random search, evaluate before/after, measure cost
and memory, write the report. :func:`tune_designs` is the library entry a sweep can call per chunk of designs."""
from __future__ import annotations

import dataclasses
import math
import os
import shutil
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from .. import fmvss126 as fm
from ..design import stack_designs
from ..fileio import OutputError, check_output, output_entries, stage_folder, swap_in, versions, write_atomic
from ..handling import identify, with_reference
from .config import TuneConfig, start_gains
from .loss import Maneuvers, make_functions
from .optimize import Tuner
from . import report as rp

__all__ = ["run_tuning", "tune_designs", "measure_costs", "gradient_memory", "gradient_check"]


def _references(cfg: TuneConfig, designs, log):
    """Each design's A (deg) and, with ``identify``, its identified K_us written into ``vsc.k_us``."""
    if not cfg.identify:
        return designs, np.full(len(designs), cfg.run.reference_deg), None
    t0 = time.perf_counter()
    ident = identify(designs, dt=cfg.run.dt)
    if not np.all(np.isfinite(ident["a_ref_deg"])):
        raise RuntimeError(f"slowly increasing steer did not reach 0.375 g for design(s) "
                           f"{np.flatnonzero(~np.isfinite(ident['a_ref_deg'])).tolist()}")
    if log is not None:
        print(f"identified A = {ident['a_ref_deg'].round(2).tolist()} deg, K_us = "
              f"{ident['k_us_rad_per_g'].round(5).tolist()} rad/g ({time.perf_counter() - t0:.0f} s)", file=log)
    return with_reference(designs, ident), ident["a_ref_deg"].to_numpy(), dict(
        seconds=time.perf_counter() - t0, a_ref_deg=ident["a_ref_deg"].tolist(),
        k_us_rad_per_g=ident["k_us_rad_per_g"].tolist())


def tune_designs(cfg: TuneConfig, designs, log=None) -> pd.DataFrame:
    """Tune every design of ``designs`` (resolved Designs) on ``cfg``'s maneuvers at once; one row per design with
    its tuned gains (the columns are the tuned paths) and losses. For a sweep's per-design tuning option."""
    designs, a_ref, _ = _references(cfg, list(designs), log)
    tuner = Tuner(cfg.box, cfg.run, cfg.loss, cfg.optimizer)
    res = tuner.tune(stack_designs(designs), a_ref, cfg.maneuvers, start_gains(cfg, designs), log=log)
    df = pd.DataFrame(res.gains, columns=list(cfg.box.paths))
    df["loss_start"] = res.loss[0]
    df["loss_tuned"] = np.nanmin(res.loss, axis=0)
    df["iterations"] = res.stopped_at
    df["a_ref_deg"] = a_ref
    return df


def measure_costs(tuner: Tuner, gains, designs, a_ref, maneuvers: Maneuvers, reps=7):
    """Median wall time of a forward batch and of a gradient batch (same designs, maneuvers and gains), measured
    interleaved so that a busy machine slows both alike; returns (forward_s, gradient_s)."""
    f, g = [], []
    for _ in range(reps):
        t0 = time.perf_counter()
        tuner.evaluate(gains, designs, a_ref, maneuvers)
        f.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        tuner.gradients(gains, designs, a_ref, maneuvers)
        g.append(time.perf_counter() - t0)
    return float(np.median(f)), float(np.median(g))


def gradient_memory(cfg: TuneConfig, design, a_ref_deg, after_cos_s, checkpoint):
    """XLA's compiled memory of one maneuver's gradient (bytes: temp, argument, output) at a maneuver length."""
    run = dataclasses.replace(cfg.run, after_cos_s=float(after_cos_s), checkpoint=bool(checkpoint))
    dtype = jnp.dtype(run.dtype)
    _, grad = make_functions(cfg.box, run, cfg.loss)
    man = cfg.maneuvers.pad(1)
    g = jnp.asarray([[float(np.asarray(design.get(p))) for p in cfg.box.paths]], dtype)
    args = (g, stack_designs([design]), jnp.asarray(np.radians([a_ref_deg]), dtype), man.leaves(dtype))
    t0 = time.perf_counter()
    ma = grad.lower(*args).compile().memory_analysis()
    steps = int(round((run.lead_s + 1.0 / 0.7 + 0.5 + run.after_cos_s) / run.dt))
    return dict(after_cos_s=float(after_cos_s), checkpoint=bool(checkpoint), steps=steps,
                temp_bytes=int(ma.temp_size_in_bytes), argument_bytes=int(ma.argument_size_in_bytes),
                output_bytes=int(ma.output_size_in_bytes), compile_s=round(time.perf_counter() - t0, 1))


def gradient_check(cfg: TuneConfig, design, a_ref_deg, amplitude_deg=120.0, mu_road=0.9, speed_kmh=80.0,
                   rel_step=1e-4):
    """Reverse-mode gradient of one full sine-with-dwell run's loss w.r.t. the tuned gains against central finite
    differences, in float64. Returns a dict with both and the worst relative error."""
    with jax.enable_x64(True):
        run = dataclasses.replace(cfg.run, dtype="float64")
        tuner = Tuner(cfg.box, run, cfg.loss, cfg.optimizer)
        man = Maneuvers(np.array([amplitude_deg]), np.array([1.0]), np.array([mu_road]), np.array([speed_kmh]))
        d = stack_designs([design])
        g0 = np.array([[float(np.asarray(design.get(p))) for p in cfg.box.paths]])
        loss, grads, _ = tuner.gradients(g0, d, [a_ref_deg], man)
        fd = []
        for j in range(g0.shape[1]):
            h = rel_step * abs(g0[0, j])
            gp, gm = g0.copy(), g0.copy()
            gp[0, j] += h
            gm[0, j] -= h
            lp = tuner.gradients(gp, d, [a_ref_deg], man)[0][0, 0]     # the same compiled program's value
            lm = tuner.gradients(gm, d, [a_ref_deg], man)[0][0, 0]
            fd.append((lp - lm) / (2.0 * h))
        ad = grads[0, 0]
        fd = np.array(fd)
        rel = np.abs(ad - fd) / np.maximum(np.abs(fd), 1e-300)
    return dict(amplitude_deg=amplitude_deg, mu_road=mu_road, speed_kmh=speed_kmh, rel_step=rel_step,
                paths=list(cfg.box.paths), gains=g0[0].tolist(), loss=float(loss[0, 0]), autodiff=ad.tolist(),
                finite_difference=fd.tolist(), rel_error=rel.tolist(), max_rel_error=float(rel.max()))


def _evaluate(tuner, gains, designs, a_ref, man: Maneuvers, k, grads=False):
    """Forward (or gradient) runs of ``man`` in padded chunks of ``k`` (the compiled batch): (loss, aux[, grads])."""
    losses, auxs, gs = [], [], []
    for part, n in man.chunks(k):
        if grads:
            loss, g, aux = tuner.gradients(gains, designs, a_ref, part)
            gs.append(g[:, :n])
        else:
            loss, aux = tuner.evaluate(gains, designs, a_ref, part)
        losses.append(loss[:, :n])
        auxs.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[:, :n], aux))
    cat = lambda *xs: np.concatenate(xs, axis=1)
    out = (np.concatenate(losses, 1), jax.tree_util.tree_map(cat, *auxs))
    return out + (np.concatenate(gs, 1),) if grads else out


def run_tuning(cfg: TuneConfig, designs, gains0, out, log=sys.stderr, force=False) -> list[str]:
    """The whole report command; returns the files written under ``out``. The report is written into a folder
    beside ``out`` and swapped in when complete, so a failure (a full disk, an interrupt) keeps the old one; an
    existing non-empty ``out`` needs ``force`` and must be hydrojax output (``fileio.check_output``)."""
    check_output(out, "replace")
    if output_entries(out) and not force:
        raise OutputError(f"output folder {out!r} exists and is not empty: pass --force to replace it")
    staged = []
    try:
        return _run_tuning(cfg, designs, gains0, out, log, staged)
    except OSError as e:                 # e.g. a full disk while the staged report is written
        if e.errno is None:
            raise
        raise OSError(e.errno, f"{e.strerror} ({out} is left as it was)", e.filename) from e
    finally:
        for stage in staged:
            if os.path.isdir(stage):
                shutil.rmtree(stage)


def _run_tuning(cfg, designs, gains0, out, log, staged) -> list[str]:
    t_all = time.perf_counter()
    timings = {}
    designs, a_ref, ident = _references(cfg, designs, log)
    if ident is not None:
        timings["identify_s"] = round(ident["seconds"], 2)
    batch = stack_designs(designs)
    tuner = Tuner(cfg.box, cfg.run, cfg.loss, cfg.optimizer)
    man = cfg.maneuvers
    k = len(man)
    n_d = len(designs)
    if log is not None:
        print(f"{cfg.name}: {n_d} design(s), {k} tuning runs, {len(cfg.holdout) if cfg.holdout else 0} held-out "
              f"runs, gains {', '.join(cfg.box.paths)}; compiling the forward batch", file=log, flush=True)

    t0 = time.perf_counter()
    loss0, aux0 = tuner.evaluate(gains0, batch, a_ref, man)
    timings["forward_compile_and_first_run_s"] = round(time.perf_counter() - t0, 2)
    if log is not None:
        print(f"default gains: tuning-batch loss {' '.join(f'{x:.5g}' for x in loss0.mean(1))} "
              f"({timings['forward_compile_and_first_run_s']:.0f} s); compiling the gradient", file=log, flush=True)

    res = tuner.tune(batch, a_ref, man, gains0, log=log)
    timings["gradient_first_step_s"] = round(float(res.step_s[0]), 2)
    timings["gradient_steps_s"] = round(float(res.step_s[1:].sum()), 3)
    timings["screen_s"] = round(res.screen_s, 3)

    t_fwd, t_grad = measure_costs(tuner, res.gains, batch, a_ref, man)
    ratio = t_grad / t_fwd
    timings.update(forward_batch_s=round(t_fwd, 4), gradient_batch_s=round(t_grad, 4),
                   gradient_over_forward=round(ratio, 2))
    if log is not None:
        print(f"cost: forward batch {t_fwd * 1e3:.1f} ms, gradient batch {t_grad * 1e3:.1f} ms: a gradient of "
              f"{k} runs = {ratio:.2f} forward batches", file=log, flush=True)

    search = None
    compare = []
    if cfg.rs_budget:
        search = tuner.random_search(batch, a_ref, man, cfg.rs_budget, cfg.rs_seed, log=log)
        timings["random_search_s"] = round(float(search.call_s.sum()), 3)
        best_gd = np.fmin.accumulate(res.loss, axis=0)
        step_median = float(np.median(res.step_s[1:])) if len(res.step_s) > 1 else float(res.step_s[0])
        fwd_screen = cfg.optimizer.screen + 1 if cfg.optimizer.screen else 0
        for d in range(n_d):
            target = search.best_so_far[-1, d]
            hit = np.flatnonzero(best_gd[:, d] <= target)
            rs_found = int(np.argmax(search.loss[:, d] <= target)) + 1
            row = dict(design=d, random_search_best=float(target), random_search_batches=cfg.rs_budget,
                       random_search_found_at=rs_found,
                       random_search_fwd_equiv=cfg.rs_budget * k, random_search_wall_s=float(search.call_s.sum()),
                       gradient_best=float(best_gd[-1, d]), gradient_iters=len(res.loss))
            if hit.size:
                n_it = int(hit[0]) + 1
                row.update(gradient_reached_at_iter=n_it,
                           gradient_fwd_equiv=round((fwd_screen + n_it * ratio) * k, 1),
                           gradient_wall_s=round(res.screen_s + n_it * step_median, 3))
            else:
                row.update(gradient_reached_at_iter=None, gradient_fwd_equiv=None, gradient_wall_s=None)
            compare.append(row)

    # before / after, tuning and held-out runs, with gradients (finiteness on every shipped run)
    rows = []
    histories = {}
    grad_ok = {}
    for which, gains in (("default", gains0), ("tuned", res.gains)):
        for tuning, m in ((True, man), (False, cfg.holdout)):
            if m is None:
                continue
            loss, aux, g = _evaluate(tuner, gains, batch, a_ref, m, k, grads=True)
            grad_ok[(which, "tuning" if tuning else "holdout")] = int(np.sum(~np.all(np.isfinite(g), axis=-1)))
            rows.append(rp.criteria_frame(loss, aux, m.rows(), list(range(n_d)), which, tuning))
            histories[(which, tuning)] = aux["logs"]
    crit = pd.concat(rows, ignore_index=True)
    key = ["design", "set", "amplitude_deg", "direction", "mu_road", "speed_kmh"]
    wide = crit[crit.gains == "default"][key + ["loss", "pass", "yaw_stable"]].merge(
        crit[crit.gains == "tuned"][key + ["loss", "pass", "yaw_stable"]], on=key, suffixes=("_default", "_tuned"))
    broken = wide[wide.pass_default & ~wide.pass_tuned]
    fixed = wide[~wide.pass_default & wide.pass_tuned]

    # memory of a gradient step against maneuver length, with and without checkpointing
    memory = []
    for after in cfg.memory_after_cos_s:
        for ck in (True, False):
            m = gradient_memory(cfg, designs[0], a_ref[0], after, ck)
            memory.append(m)
            if log is not None:
                print(f"memory: {m['steps']} steps, checkpoint {ck}: temp {m['temp_bytes'] / 2**20:.1f} MiB",
                      file=log, flush=True)
    gcheck = None
    if cfg.gradient_check:
        gcheck = gradient_check(cfg, designs[0], float(a_ref[0]), **cfg.gradient_check)
        if log is not None:
            print(f"gradient check (float64, full sine with dwell): max relative error {gcheck['max_rel_error']:.2e}",
                  file=log, flush=True)
    timings["total_s"] = round(time.perf_counter() - t_all, 1)

    # ---- files: written into a folder beside ``out`` (removed by run_tuning if this fails) and swapped in whole
    final, out = out, stage_folder(out, "hydrojax.tune")
    staged.append(out)
    files = []
    header = [f"Tuned by `python -m hydrojax.tune {os.path.relpath(cfg.path)}` ({cfg.name}): "
              f"loss {res.loss[0, 0]:.5g} -> {np.nanmin(res.loss[:, 0]):.5g} on the tuning batch (design 0).",
              "Use it from a sweep config with  include = [\"<path to this file>\"]  (its [base] merges into the "
              "sweep's base).", f"Tuned for the base design overrides {cfg.base or '{}'}"
              + (f", K_us identified per design {[round(x, 7) for x in ident['k_us_rad_per_g']]} rad/g" if ident
                 else "") + "."]
    per_design = {k_: v for k_, v in cfg.designs.items()} if n_d > 1 else None
    write_atomic(os.path.join(out, "gains.toml"), rp.gains_toml(cfg.box.paths, res.gains, header, per_design))
    files.append("gains.toml")
    write_atomic(os.path.join(out, "criteria.csv"), crit.to_csv(index=False))
    files.append("criteria.csv")
    curve = pd.DataFrame({"iteration": np.repeat(np.arange(len(res.loss)), n_d),
                          "design": np.tile(np.arange(n_d), len(res.loss)), "loss": res.loss.ravel(),
                          "grad_norm_z": res.grad_norm.ravel(), "step_s": np.repeat(res.step_s, n_d),
                          "nonfinite_runs": res.nonfinite.ravel(), "clipped_runs": res.clipped.ravel()})
    for j, p in enumerate(cfg.box.paths):
        curve[p] = res.gains_path[:, :, j].ravel()
    write_atomic(os.path.join(out, "loss_curve.csv"), curve.to_csv(index=False))
    rp.write_loss_curve(os.path.join(out, "loss_curve.png"), res, search, ratio, k)
    files += ["loss_curve.csv", "loss_curve.png"]
    if search is not None:
        write_atomic(os.path.join(out, "random_search.csv"), pd.DataFrame(
            {"sample": np.repeat(np.arange(cfg.rs_budget), n_d), "design": np.tile(np.arange(n_d), cfg.rs_budget),
             "loss": search.loss.ravel(), "best_so_far": search.best_so_far.ravel(),
             "call_s": np.repeat(search.call_s, n_d)}).to_csv(index=False))
        files.append("random_search.csv")
    files.append(_responses(out, cfg, man, histories, wide))

    gains_df = pd.DataFrame([dict(design=d, gain=p, default=gains0[d, j], tuned=res.gains[d, j],
                                  random_search_best=search.gains[d, j] if search is not None else math.nan,
                                  lo=cfg.box.lo[j], hi=cfg.box.hi[j])
                             for d in range(n_d) for j, p in enumerate(cfg.box.paths)])
    summary = (crit.groupby(["design", "set", "gains"])
               .agg(runs=("loss", "size"), mean_loss=("loss", "mean"), passed=("pass", "sum"),
                    yaw_stable=("yaw_stable", "sum"), mean_yaw_error=("term_yaw_error", "mean"),
                    mean_side_slip2=("term_side_slip", "mean")).reset_index())
    both = wide[wide.pass_default & wide.pass_tuned]
    classes = pd.DataFrame([dict(design=d, set=st, runs_passing_both=int(len(sub)),
                                 mean_loss_default=float(sub.loss_default.mean()) if len(sub) else math.nan,
                                 mean_loss_tuned=float(sub.loss_tuned.mean()) if len(sub) else math.nan)
                            for (d, st), sub in both.groupby(["design", "set"])])
    design_rows = pd.DataFrame([dict(design=i, **{k: v[i] for k, v in cfg.designs.items()}, a_ref_deg=float(a_ref[i]),
                                     k_us_rad_per_g=float(np.asarray(designs[i].vsc.k_us)))
                                for i in range(n_d)])
    costs = pd.DataFrame([dict(quantity="forward batch (K runs x D designs), s", value=t_fwd),
                          dict(quantity="gradient batch, s", value=t_grad),
                          dict(quantity="gradient / forward", value=ratio),
                          dict(quantity="gradient step incl. update (median), s",
                               value=float(np.median(res.step_s[1:])) if len(res.step_s) > 1 else math.nan),
                          dict(quantity="first gradient step incl. compilation, s", value=float(res.step_s[0])),
                          dict(quantity="forward compilation + first run, s",
                               value=timings["forward_compile_and_first_run_s"])])
    lines = []
    for d in range(n_d):
        t_ = summary[(summary.design == d)].set_index(["set", "gains"])
        txt = (f"design {d}: tuning-batch loss {t_.loc[('tuning', 'default'), 'mean_loss']:.4g} -> "
               f"{t_.loc[('tuning', 'tuned'), 'mean_loss']:.4g}")
        if cfg.holdout is not None:
            txt += (f", held-out {t_.loc[('holdout', 'default'), 'mean_loss']:.4g} -> "
                    f"{t_.loc[('holdout', 'tuned'), 'mean_loss']:.4g}")
        n_pass = {g_: int(crit[(crit.design == d) & (crit.gains == g_)]["pass"].sum()) for g_ in ("default", "tuned")}
        txt += (f"; runs meeting the criteria {n_pass['default']} -> {n_pass['tuned']} of "
                f"{int(((crit.design == d) & (crit.gains == 'default')).sum())}, "
                f"{int((broken.design == d).sum())} lost, {int((fixed.design == d).sum())} gained")
        if compare:
            c = compare[d]
            txt += (f"; random search best {c['random_search_best']:.4g} after {c['random_search_fwd_equiv']} "
                    f"forward runs ({c['random_search_wall_s']:.1f} s), reached by the gradient "
                    + (f"after {c['gradient_fwd_equiv']:.0f} forward-run equivalents ({c['gradient_wall_s']:.1f} s)"
                       if c["gradient_fwd_equiv"] is not None else "not within its iterations"))
        lines.append(f"- {txt}.")
    sections = [("", f"# Gain tuning report: {cfg.name}\n\nConfig `{os.path.relpath(cfg.path)}`; {n_d} design(s); "
                     f"{k} tuning runs, {len(cfg.holdout) if cfg.holdout else 0} held-out runs; dt {cfg.run.dt} s, "
                     f"{cfg.run.dtype}; {len(res.loss)} iterations ({cfg.optimizer.method}, learning rate "
                     f"{cfg.optimizer.learning_rate}, screen {cfg.optimizer.screen}); total {timings['total_s']:.0f} s "
                     f"on {jax.devices()[0].platform}. Loss = mean over runs of the config's weighted terms "
                     f"(capped per run at {cfg.loss.cap:g} by cap tanh(loss/cap) when cap > 0).\n\n"
                     + "\n".join(lines)),
                ("Designs", design_rows), ("Gains", gains_df),
                ("Loss and criteria before/after (per design and run set)", summary),
                ("Loss on the runs that meet the criteria with both gain sets", classes),
                ("Runs that passed before and fail after", broken[key] if len(broken) else "none"),
                ("Runs that failed before and pass after", fixed[key] if len(fixed) else "none"),
                ("Non-finite gradients (runs)", "; ".join(f"{a} gains, {b}: {v}" for (a, b), v in grad_ok.items())),
                ("Cost", costs)]
    if compare:
        sections.append(("Against random search (same box, same loss, fixed budget)", pd.DataFrame(compare)))
    if memory:
        sections.append(("Gradient memory (one run, XLA temp buffers) against maneuver length",
                         pd.DataFrame(memory)))
    if gcheck:
        sections.append(("Gradient check (float64, central differences)", pd.DataFrame(
            dict(path=gcheck["paths"], autodiff=gcheck["autodiff"], finite_difference=gcheck["finite_difference"],
                 rel_error=gcheck["rel_error"]))))
    rp.write_report_md(os.path.join(out, "report.md"), sections)
    files.append("report.md")
    run_json = dict(config=cfg.raw, config_path=os.path.relpath(cfg.path), package_versions=versions(),
                    devices=str(jax.devices()), timings=timings, simulation_counts=dict(
                        tuner.sim_counts, identify_runs=n_d if ident else 0,
                        gradient_check_runs=(1 + 2 * len(cfg.box.paths)) if gcheck else 0),
                    identify=ident, iterations=len(res.loss), stopped_at=res.stopped_at.tolist(),
                    best_iter=res.best_iter.tolist(), gains_default=gains0.tolist(), gains_tuned=res.gains.tolist(),
                    gains_start=res.start.tolist(),
                    loss_curve=[[float(x) if np.isfinite(x) else None for x in row] for row in res.loss],
                    cost=dict(forward_batch_s=t_fwd, gradient_batch_s=t_grad, gradient_over_forward=ratio,
                              runs_per_batch=k, designs=n_d),
                    random_search=compare, memory=memory, gradient_check=gcheck,
                    nonfinite_gradients={f"{a}/{b}": v for (a, b), v in grad_ok.items()},
                    broken_runs=int(len(broken)), fixed_runs=int(len(fixed)))
    rp.dump_json(os.path.join(out, "run.json"), run_json)
    files.append("run.json")
    swap_in(out, final)
    return files


def _responses(out, cfg, man, histories, wide) -> str:
    """responses.png: yaw rate before/after, per design (up to two), the three runs (first direction +1) whose loss
    tuning lowered most, tuning and held-out alike."""
    t = (np.arange(np.shape(histories[("default", True)]["yaw_rate"])[-1]) + 1) * cfg.run.log_every
    picks = []
    sets = [(True, man)] + ([(False, cfg.holdout)] if cfg.holdout is not None else [])
    for d in sorted(set(wide.design.tolist()))[:2]:
        cands = []
        for tuning, m in sets:
            sub = wide[(wide.design == d) & (wide.set == ("tuning" if tuning else "holdout"))].reset_index(drop=True)
            change = (sub.loss_default - sub.loss_tuned).to_numpy()
            for j in np.flatnonzero(m.direction > 0):
                cands.append((change[j], tuning, j, f"design {d}, {'tuning' if tuning else 'held-out'}: "
                                                    f"{m.amplitude_deg[j]:.0f} deg, mu {m.mu_road[j]:g}, "
                                                    f"{m.speed_kmh[j]:.0f} km/h", d))
        cands.sort(key=lambda c: -c[0])
        picks += cands[:3]
    get = lambda which, key: np.array([histories[(which, tu)][key][d, j] for _, tu, j, _, d in picks])
    before = {k: get("default", k) for k in ("yaw_rate", "yaw_ref")}
    after = {k: get("tuned", k) for k in ("yaw_rate", "yaw_ref")}
    rp.write_responses(os.path.join(out, "responses.png"), t, before, after, [p[3] for p in picks],
                       cfg.run.lead_s + fm.T_COS)
    return "responses.png"
