"""The quasi-static model against the dynamic one: ``reports/fidelity.md`` (#16 item 2).

Usage: ``python -m hydrojax.reports.fidelity [--config sweeps/paper.toml] [--designs 256] [--of 1024] [--out
reports]``. Everything is simulated here, both models in one process: the paper truck at every step size (MPG and
0-60 against the 10 ms dynamic model, ``fidelity_step.png``), the audit terms of both on each cycle (which mechanism
moves the answer), and ``--designs`` designs of the sweep config drawn at random from its first ``--of`` (its LHS
around the paper design, every engagement mode and layout): combined-label MPG, the EPA trace verdict and 0-60 per
design, where the misses come from, and the two Pareto fronts of the config's objectives. Per design:
``fidelity_designs.csv``.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import pandas as pd                 # loaded anyway by hydrojax.sweep.runner

from ..design import check_rules, paper_design
from ..devices import use_host_devices
from ..fileio import pyplot, run_cli, save_figure, write_atomic
from ..metrics import combined
from ..models import QUASI_STATIC
from ..models.quasi_static import DT
from ..scenarios import acceleration, drive_cycle
from ..simulate import simulate
from ..sweep.config import load_config, variations
from ..sweep.pareto import non_dominated, screen_selection
from ..sweep.runner import build_design

STEPS = (0.05, 0.1, 0.2, 0.25, 0.5, 1.0)
AUDIT_TERMS = ("crank_work", "engine_loss", "pump_loss", "pump_out", "pm_loss", "regen", "gear_loss", "tyre_slip",
               "brake", "rolling", "aero", "line_loss", "start_loss", "heat_wall", "mismatch")

SWEEP_STEPS = (0.25, 0.5)      # cycle steps compared over the sweep designs (with the default): the choice's evidence


def _runs(designs, cycle_dt, accel_dt, model=None, dynamic_dt=0.01):
    """Per scenario (udds, hwfet, accel) the metrics of ``designs``; ``model`` None: the dynamic model at
    ``dynamic_dt``."""
    out = {}
    for name, sc, dt in (("udds", drive_cycle("udds"), cycle_dt), ("hwfet", drive_cycle("hwfet"), cycle_dt),
                         ("accel", acceleration(), accel_dt)):
        kw = dict(dt=dynamic_dt) if model is None else dict(dt=dt, model=model)
        out[name], _ = simulate(sc, designs, **kw)
    out["combined"] = {"mpg_label": _combined(out["udds"]["mpg_label"], out["hwfet"]["mpg_label"])}
    return out


def _combined(u, h):
    return np.asarray(combined(np.asarray(u), np.asarray(h)), float)


def _pct(a, b):
    return 100.0 * (np.asarray(a, float) / np.asarray(b, float) - 1.0)


def step_study(design):
    """Rows per step: the paper truck's label MPG (UDDS, HWFET, combined), 0-60 and audit residuals, with the error
    against the 10 ms dynamic model."""
    ref = _runs([design], None, None)
    rows = []
    for dt in STEPS:
        q = _runs([design], dt, dt, QUASI_STATIC)
        row = dict(dt_s=dt)
        for key, (scen, metric) in dict(udds=("udds", "mpg_label"), hwfet=("hwfet", "mpg_label"),
                                        combined=("combined", "mpg_label"), t_0_60=("accel", "t_0_60_s")).items():
            row[key] = float(q[scen][metric][0])
            row[f"{key}_err_pct"] = float(_pct(q[scen][metric][0], ref[scen][metric][0]))
        row["residual_pct"] = max(abs(float(q[s]["audit_residual_pct"][0])) for s in ("udds", "hwfet", "accel"))
        rows.append(row)
    refrow = {k: float(ref[s][m][0]) for k, (s, m) in dict(
        udds=("udds", "mpg_label"), hwfet=("hwfet", "mpg_label"), combined=("combined", "mpg_label"),
        t_0_60=("accel", "t_0_60_s")).items()}
    return rows, refrow, ref


def sweep_designs(config, n, of=None, seed=0):
    """(config, variations, designs): the first ``n`` designs of a sweep config that pass its rules; with ``of``,
    ``n`` drawn at random (``seed``, without replacement, in sweep order) from its first ``of`` instead. A sweep
    orders its continuous sample fastest, then its choices and grid, so its first ``n`` can hold one engagement mode
    only, and every ``of / n``-th design repeats a few continuous points in every mode."""
    cfg = load_config(config)
    var = variations(cfg, 0, n if of is None else of)
    if of is not None and of > n:
        var = [var[i] for i in np.sort(np.random.default_rng(seed).choice(len(var), n, replace=False))]
    designs = [build_design(cfg, v) for v in var]
    ok = [j for j, m in enumerate(check_rules(designs)) if not m]
    return cfg, [var[j] for j in ok], [designs[j] for j in ok]


def agreement(dyn, qs):
    """Per-design errors and their summary."""
    mpg = _pct(qs["combined"]["mpg_label"], dyn["combined"]["mpg_label"])
    t60 = _pct(qs["accel"]["t_0_60_s"], dyn["accel"]["t_0_60_s"])
    verdict = ((np.asarray(qs["udds"]["trace_ok"]) == np.asarray(dyn["udds"]["trace_ok"]))
               & (np.asarray(qs["hwfet"]["trace_ok"]) == np.asarray(dyn["hwfet"]["trace_ok"])))
    fin = np.isfinite(mpg)
    t_fin = np.isfinite(t60)
    summary = dict(n=int(mpg.size), mpg_max_abs_pct=float(np.max(np.abs(mpg[fin]))),
                   mpg_median_abs_pct=float(np.median(np.abs(mpg[fin]))),
                   mpg_median_pct=float(np.median(mpg[fin])), mpg_p95_abs_pct=float(np.percentile(np.abs(mpg[fin]), 95)),
                   mpg_within_1pct=float(np.mean(np.abs(mpg[fin]) <= 1.0)),
                   verdict_identical=float(np.mean(verdict)),
                   t60_max_abs_pct=float(np.max(np.abs(t60[t_fin]))) if t_fin.any() else float("nan"),
                   t60_median_abs_pct=float(np.median(np.abs(t60[t_fin]))) if t_fin.any() else float("nan"),
                   t60_within_2pct=float(np.mean(np.abs(t60[t_fin]) <= 2.0)) if t_fin.any() else float("nan"),
                   t60_reached_identical=float(np.mean(t_fin == np.isfinite(np.asarray(dyn["accel"]["t_0_60_s"])))))
    return mpg, t60, verdict, summary


def fronts(cfg, dyn, qs, near=(0, 8, 32)):
    """The config's Pareto front from each model's values, and how much of the dynamic front a screen recovers: the
    quasi-static front plus the ``k`` non-front designs nearest to being on it (``pareto.dominance_gap``),
    re-run dynamic (here: their dynamic values), then that set's own dynamic front."""

    def table(res):
        cols = []
        for o in cfg.objectives:
            scen, metric = o["metric"].split(".", 1)
            cols.append(np.asarray(res[scen][metric], float))
        feas = np.ones(cols[0].shape, bool)
        for c in cfg.constraints:
            scen, metric = c["metric"].split(".", 1)
            v = np.asarray(res[scen][metric], float)
            feas &= {"==": v == c["value"], ">=": v >= c["value"], "<=": v <= c["value"]}[c["op"]]
        return np.stack(cols, axis=1), feas

    senses = [o["sense"] for o in cfg.objectives]
    vd, fd = table(dyn)
    vq, fq = table(qs)
    front_d = non_dominated(vd, senses, fd)
    front_q = non_dominated(vq, senses, fq)
    out = dict(dynamic_front=int(front_d.sum()), quasi_static_front=int(front_q.sum()),
               shared=int((front_d & front_q).sum()), screens=[])
    for k in near:                     # what a sweep's fidelity = "screen" re-runs, with screen_neighbours = k
        screened = screen_selection(vq, senses, fq, k)
        sub = np.zeros_like(front_d)
        idx = np.flatnonzero(screened)
        sub[idx] = non_dominated(vd[idx], senses, fd[idx])
        out["screens"].append(dict(neighbours=int(k), rerun=int(screened.sum()), recovered=int((sub & front_d).sum()),
                                   share=float((sub & front_d).sum() / max(front_d.sum(), 1)),
                                   false=int((sub & ~front_d).sum())))
    return out, vd, vq, front_d, front_q


def _write_designs(path, variations, dyn, qs):
    """Per design: its varied inputs, and each model's combined label MPG, 0-60, trace verdicts, engine starts."""
    df = pd.DataFrame(variations)
    for tag, res in (("dynamic", dyn), ("quasi_static", qs)):
        df[f"combined.mpg_label.{tag}"] = res["combined"]["mpg_label"]
        df[f"accel.t_0_60_s.{tag}"] = res["accel"]["t_0_60_s"]
        for c in ("udds", "hwfet"):
            df[f"{c}.mpg_label.{tag}"] = res[c]["mpg_label"]
            df[f"{c}.trace_ok.{tag}"] = res[c]["trace_ok"]
            df[f"{c}.engine_starts.{tag}"] = res[c]["engine_starts"]
            df[f"{c}.trace_s_excused.{tag}"] = res[c]["trace_s_excused"]
    df["combined_mpg_err_pct"] = _pct(df["combined.mpg_label.quasi_static"], df["combined.mpg_label.dynamic"])
    write_atomic(path, df.to_csv(index=False))
    return df


def misses(df, limit_pct=1.0):
    """The designs of ``fidelity_designs.csv`` whose combined MPG errs beyond ``limit_pct``, with what either model
    did differently there (EPA-excused seconds behind the trace, engine starts), and the agreement where neither
    model fell behind: ``(markdown lines, summary dict)``."""
    err = df["combined_mpg_err_pct"].to_numpy(float)
    excused = {c: np.maximum(df[f"{c}.trace_s_excused.dynamic"].to_numpy(float),
                             df[f"{c}.trace_s_excused.quasi_static"].to_numpy(float)) for c in ("udds", "hwfet")}
    behind = (excused["udds"] > 0.0) | (excused["hwfet"] > 0.0)
    out = np.abs(err) > limit_pct
    starts_differ = np.zeros(len(df), bool)
    for c in ("udds", "hwfet"):
        starts_differ |= df[f"{c}.engine_starts.dynamic"].to_numpy(float) != df[f"{c}.engine_starts.quasi_static"]
    rest = out & ~behind
    followed = np.abs(err[~behind & np.isfinite(err)])
    summary = dict(beyond=int(out.sum()), beyond_behind=int((out & behind).sum()), followed=int(followed.size),
                   followed_max_abs_pct=float(followed.max()) if followed.size else float("nan"),
                   followed_median_abs_pct=float(np.median(followed)) if followed.size else float("nan"),
                   followed_within=float(np.mean(followed <= limit_pct)) if followed.size else float("nan"))
    rows = []
    for i in np.flatnonzero(out)[np.argsort(-np.abs(err[out]))]:
        r = df.iloc[i]
        cells = [str(i), str(r["layout"]), str(r["allocation.engagement"]), f"{err[i]:+.2f}"]
        for c in ("udds", "hwfet"):
            cells.append(f"{_pct(r[f'{c}.mpg_label.quasi_static'], r[f'{c}.mpg_label.dynamic']):+.2f}")
        for key in ("trace_s_excused", "engine_starts"):
            for c in ("udds", "hwfet"):
                cells.append(f"{r[f'{c}.{key}.dynamic']:.0f} / {r[f'{c}.{key}.quasi_static']:.0f}")
        rows.append(cells)
    lines = [f"**Where the misses come from.** {summary['beyond']} design(s) lie beyond {limit_pct:g} % (row = the "
             "row of `fidelity_designs.csv`; each pair dynamic / quasi-static):", "",
             _md_table(["row", "layout", "engagement", "combined %", "UDDS %", "HWFET %", "UDDS s excused",
                        "HWFET s excused", "UDDS starts", "HWFET starts"], rows),
             f"{summary['beyond_behind']} of them {'falls' if summary['beyond_behind'] == 1 else 'fall'} behind "
             "the trace (at full pedal, which EPA excuses) in at "
             "least one model on at least one cycle: there the quasi-static model's deadbeat driver and the "
             "dynamic model's PI driver drive different speed histories below the trace (docs/model.md section "
             "25). "
             + (f"The other {int(rest.sum())} {'starts its engine' if rest.sum() == 1 else 'start their engines'} "
                "a different number of times in the two models "
                "(the SOC thermostat's switching located at step ends, docs/model.md section 25). "
                if rest.any() and np.all(starts_differ[rest]) else
                f"The other {int(rest.sum())}: not explained here. " if rest.any() else "")
             + "Over the "
             f"{summary['followed']} designs neither model excuses a second on either cycle: largest error "
             f"{summary['followed_max_abs_pct']:.2f} %, median {summary['followed_median_abs_pct']:.2f} %, "
             f"{100 * summary['followed_within']:.1f} % within {limit_pct:g} %.", ""]
    return lines, summary


def _pyplot():
    plt = pyplot()
    return plt


def _plot_steps(rows, path):
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    dts = [r["dt_s"] for r in rows]
    for key, label in (("udds", "UDDS label MPG"), ("hwfet", "HWFET label MPG"), ("combined", "combined label MPG"),
                       ("t_0_60", "0-60 mph time")):
        ax.plot(dts, [r[f"{key}_err_pct"] for r in rows], "o-", label=label)
    ax.axhspan(-1, 1, color="0.9", zorder=0)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("quasi-static step (s)")
    ax.set_ylabel("error against the 10 ms dynamic model (%)")
    ax.set_title("paper truck: quasi-static model against step size")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def _plot_agreement(dyn, qs, mpg_err, vd, vq, front_d, front_q, path):
    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    a.scatter(dyn["combined"]["mpg_label"], mpg_err, s=8)
    a.axhspan(-1, 1, color="0.9", zorder=0)
    a.set_xlabel("combined label MPG, dynamic (10 ms)")
    a.set_ylabel("quasi-static error (%)")
    a.set_title("every design")
    b.scatter(vd[:, 1], vd[:, 0], s=6, color="0.75", label="designs (dynamic)")
    b.scatter(vd[front_d, 1], vd[front_d, 0], s=30, facecolors="none", edgecolors="C0", label="dynamic front")
    b.scatter(vd[front_q, 1], vd[front_q, 0], s=10, color="C3", label="quasi-static front (dynamic values)")
    b.set_xlabel("0-60 mph (s)")
    b.set_ylabel("combined label MPG")
    b.set_title("Pareto fronts")
    b.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def _md_table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def report(args, steps, refrow, ref_paper, qs_paper, cycle_dt, accel_dt, summaries, fr, n_designs, wall,
           miss_lines=()):
    L = ["# The quasi-static model against the dynamic one (`python -m hydrojax.reports.fidelity`)", "",
         f"Command: `python -m hydrojax.reports.fidelity --config {args.config} --designs {args.designs} --of "
         f"{args.of}` "
         f"({wall:.0f} s wall). Dynamic: the 10 ms model; quasi-static: `hydrojax.models.QUASI_STATIC` "
         f"(docs/model.md section 25), default steps {DT['cycle']:g} s on cycles and {DT['acceleration']:g} s on "
         f"acceleration runs. Both float32, in one process.", "",
         "## Step size (the paper truck)", "",
         f"Dynamic reference: UDDS {refrow['udds']:.3f}, HWFET {refrow['hwfet']:.3f}, combined {refrow['combined']:.3f}"
         f" label MPG; 0-60 {refrow['t_0_60']:.2f} s.", "",
         _md_table(["step (s)", "UDDS MPG", "err %", "HWFET MPG", "err %", "combined", "err %", "0-60 (s)", "err %",
                    "max audit residual %"],
                   [[f"{r['dt_s']:g}", f"{r['udds']:.3f}", f"{r['udds_err_pct']:+.2f}", f"{r['hwfet']:.3f}",
                     f"{r['hwfet_err_pct']:+.2f}", f"{r['combined']:.3f}", f"{r['combined_err_pct']:+.2f}",
                     f"{r['t_0_60']:.2f}", f"{r['t_0_60_err_pct']:+.2f}", f"{r['residual_pct']:.3f}"] for r in steps]),
         "![MPG and 0-60 error against step](fidelity_step.png)", "",
         "## Where the difference comes from (the paper truck, default steps)", "",
         "Audit terms (kJ) of both models; the fuel difference is the crank work the engine delivers times its "
         "efficiency, so the rows that differ are the mechanisms that move the answer.", ""]
    rows = []
    for term in AUDIT_TERMS:
        k = f"audit_{term}_kj"
        row = [term]
        for c in ("udds", "hwfet"):
            a, b = float(ref_paper[c][k][0]), float(qs_paper[c][k][0])
            row += [f"{a:,.1f}", f"{b:,.1f}", f"{b - a:+,.1f}"]
        rows.append(row)
    for c_key, label in (("engine_on_s", "engine on (s)"), ("engine_starts", "engine starts"),
                         ("fuel_kg_corrected", "fuel, charge-corrected (kg)")):
        row = [label]
        for c in ("udds", "hwfet"):
            a, b = float(ref_paper[c][c_key][0]), float(qs_paper[c][c_key][0])
            row += [f"{a:,.4g}", f"{b:,.4g}", f"{b - a:+,.3g}"]
        rows.append(row)
    L += [_md_table(["term", "UDDS dynamic", "quasi-static", "diff", "HWFET dynamic", "quasi-static", "diff"], rows)]
    L += [f"## Agreement over the sweep ({n_designs} valid designs of `{args.config}`, drawn at random from its "
          f"first {args.of}, seed 0)", "",
          _md_table(["cycle step (s)", "designs", "combined MPG: max abs err %", "median abs %", "median (signed) %",
                     "p95 abs %", "within 1 %", "EPA trace verdict identical", "0-60 max abs err %", "0-60 median abs %",
                     "0-60 within 2 %"],
                    [[f"{dt:g}", s["n"], f"{s['mpg_max_abs_pct']:.2f}", f"{s['mpg_median_abs_pct']:.2f}",
                      f"{s['mpg_median_pct']:+.2f}", f"{s['mpg_p95_abs_pct']:.2f}", f"{100 * s['mpg_within_1pct']:.1f} %",
                      f"{100 * s['verdict_identical']:.1f} %", f"{s['t60_max_abs_pct']:.2f}",
                      f"{s['t60_median_abs_pct']:.2f}", f"{100 * s['t60_within_2pct']:.1f} %"]
                     for dt, s in summaries]),
          f"Acceleration runs at {accel_dt:g} s in every row. Targets (#16): combined MPG within 1 % for every design "
          "with the median within 0.3 %, the verdict identical for at least 99 %, 0-60 within 2 %.", "",
          *miss_lines,
          "## Pareto fronts (the config's objectives and constraints)", "",
          f"Dynamic front {fr['dynamic_front']} designs, quasi-static front {fr['quasi_static_front']}, both "
          f"{fr['shared']}. A screen re-runs the quasi-static front and the `k` non-front designs nearest to "
          "being on it (`pareto.dominance_gap`) dynamically "
          "and takes the front of those dynamic values:", "",
          _md_table(["k", "designs re-run", "dynamic front members recovered", "share", "false members"],
                    [[s["neighbours"], s["rerun"], s["recovered"], f"{100 * s['share']:.1f} %", s["false"]]
                     for s in fr["screens"]]),
          "![agreement and fronts](fidelity_agreement.png)", ""]
    return "\n".join(L)


def main(argv=None) -> int:
    use_host_devices()
    return run_cli("hydrojax.reports.fidelity", _main, argv)


def _main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m hydrojax.reports.fidelity", description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="sweeps/paper.toml", help="sweep config whose designs are compared")
    ap.add_argument("--designs", type=int, default=256, help="N of its designs (default 256) ...")
    ap.add_argument("--of", type=int, default=1024, help="... drawn at random (seed 0) from its first M (default "
                    "1024: every engagement mode and layout of sweeps/paper.toml)")
    ap.add_argument("--out", default="reports", help="output folder (default reports)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    os.makedirs(args.out, exist_ok=True)
    print("step study of the paper truck ...", flush=True)
    steps, refrow, ref_paper = step_study(paper_design())
    qs_paper = _runs([paper_design()], DT["cycle"], DT["acceleration"], QUASI_STATIC)
    _plot_steps(steps, os.path.join(args.out, "fidelity_step.png"))
    cfg, _var, designs = sweep_designs(args.config, args.designs, args.of)
    print(f"{len(designs)} designs, dynamic ...", flush=True)
    dyn = _runs(designs, None, None)
    summaries = []
    keep = None
    for dt in sorted({DT["cycle"], *SWEEP_STEPS}):
        print(f"  quasi-static at {dt:g} s ...", flush=True)
        qs = _runs(designs, dt, DT["acceleration"], QUASI_STATIC)
        mpg_err, _t60, _v, s = agreement(dyn, qs)
        summaries.append((dt, s))
        if dt == DT["cycle"]:
            keep = (qs, mpg_err)
    qs, mpg_err = keep
    per_design = _write_designs(os.path.join(args.out, "fidelity_designs.csv"), _var, dyn, qs)
    miss_lines, miss = misses(per_design)
    fr, vd, vq, front_d, front_q = fronts(cfg, dyn, qs)
    _plot_agreement(dyn, qs, mpg_err, vd, vq, front_d, front_q, os.path.join(args.out, "fidelity_agreement.png"))
    wall = time.perf_counter() - t0
    md = report(args, steps, refrow, ref_paper, qs_paper, DT["cycle"], DT["acceleration"], summaries, fr,
                len(designs), wall, miss_lines)
    write_atomic(os.path.join(args.out, "fidelity.md"), md)
    write_atomic(os.path.join(args.out, "fidelity.json"), json.dumps(
        dict(steps=steps, reference=refrow, agreement=[dict(cycle_dt=dt, **s) for dt, s in summaries], misses=miss,
             fronts=fr),
        indent=2) + "\n")
    print(f"written {args.out}/fidelity.md ({wall:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
