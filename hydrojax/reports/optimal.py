"""The DP fuel bound against the heuristic controller: ``reports/optimal.md`` (#18).

Usage: ``python -m hydrojax.reports.optimal [--config sweeps/paper.toml] [--designs 1024] [--out reports]``.
Everything is computed here in one process: the paper design's bound on UDDS and HWFET beside its heuristic run on
the same (quasi-static) model and the conventional truck, the DP's commands replayed in the model, the bound's grid
and step convergence, and the control gap ``mpg_dp / mpg_raw - 1`` over the first ``--designs`` designs of the sweep
config with the run time of their DP on UDDS (the figure #18 asks for: 1024 designs within 5 minutes on 2 cores).
Per design: ``optimal_designs.csv``; the plot: ``optimal_gap.png``.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import pandas as pd                 # loaded anyway by .fidelity (hydrojax.sweep.runner)
from jax import monitoring

from .. import optimal as op
from ..conventional import conventional_design
from ..design import paper_design
from ..devices import use_host_devices
from ..fileio import pyplot, run_cli, save_figure, write_atomic
from ..metrics import combined
from ..models import QUASI_STATIC
from ..models.quasi_static import DT
from ..scenarios import drive_cycle
from ..simulate import simulate
from .fidelity import sweep_designs

CYCLES = ("udds", "hwfet")
# the convergence study: one setting changed at a time from the defaults
VARIANTS = (("defaults", {}), ("soc_points 201", dict(soc_points=201)), ("soc_points 401", dict(soc_points=401)),
            ("dt 0.5 s (substeps 2)", dict(dt=0.5, substeps=2)), ("substeps 8", dict(substeps=8)),
            ("levels 20", dict(levels=20)), ("wheel_points 41", dict(wheel_points=41)))


class _CompileClock:
    """XLA compile seconds since construction (jax.monitoring), to split a cold run's wall time."""

    def __init__(self):
        self.s = 0.0

        def listen(event, duration, **_):
            if event == "/jax/core/compile/backend_compile_duration":
                self.s += duration
        monitoring.register_event_duration_secs_listener(listen)


def _heuristic(designs, cycles):
    """The SOC thermostat on the quasi-static model at its cycle step: metrics per cycle."""
    return {c: simulate(drive_cycle(c), designs, dt=DT["cycle"], model=QUASI_STATIC)[0] for c in cycles}


def paper_rows():
    """The paper design on each cycle: the bound (with its replay), the heuristic, the conventional truck. Returns
    ``(rows, commands)``: ``commands`` the bound's engine power per stage and cycle, for :func:`replay_terms`."""
    p = paper_design()
    heur = _heuristic([p], CYCLES)
    rows, commands = {}, {}
    for c in CYCLES:
        dp = op.bound(drive_cycle(c), [p], keep_path=True)
        commands[c] = np.asarray(dp["tables"].power)[0][np.asarray(dp["path"].control)[0]]
        conv, _ = simulate(drive_cycle(c), [conventional_design()], dt=0.01)
        h = heur[c]
        rows[c] = dict(
            mpg_dp=dp["mpg_dp"][0], mpg_label_dp=dp["mpg_label_dp"][0], fuel_kg_dp=dp["fuel_kg_dp"][0],
            dp_backward_kg=dp["dp_backward_kg"][0], engine_starts_dp=dp["engine_starts_dp"][0],
            engine_on_s_dp=dp["engine_on_s_dp"][0], soc_error_dp=dp["soc_error_dp"][0], dp_lag_s=dp["dp_lag_s"][0],
            dp_surplus_kg=dp["dp_surplus_kg"][0], mpg_dp_credited=dp["mpg_dp_credited"][0],
            mpg_dp_replay=dp["mpg_dp_replay"][0], soc_error_dp_replay=dp["soc_error_dp_replay"][0],
            lag_dp_replay_mps=dp["lag_dp_replay_mps"][0],
            mpg_raw=h["mpg_raw"][0], mpg_label=h["mpg_label"][0], fuel_kg=h["fuel_kg"][0],
            fuel_kg_corrected=h["fuel_kg_corrected"][0], engine_starts=h["engine_starts"][0],
            soc_change=h["soc_end"][0] - h["soc_start"][0], flags=int(h["flags"][0]),
            conventional_mpg=conv["mpg_raw"][0], conventional_mpg_label=conv["mpg_label"][0])
        for gap, mpg in (("control_gap", "mpg_dp"), ("control_gap_credited", "mpg_dp_credited")):
            rows[c][gap] = float(op.control_gap(rows[c][mpg], rows[c]["mpg_raw"], h["distance_m"][0],
                                                op.trace_distance(drive_cycle(c))))
    return {c: {k: float(v) for k, v in r.items()} for c, r in rows.items()}, commands


# what the DP's reduced transition leaves out, removed from the replayed model one term after another (cumulative)
REPLAY_TERMS = ("the model as it is", "gas adiabatic (tau 1e9 s, both vessels)",
                "and engine inertia 0.01 kg m^2", "and speed reference filter tau_ref 0.01 s")


def _without_terms(d):
    """The design of each :data:`REPLAY_TERMS` row."""
    a = d.replace(accumulator=d.accumulator.replace(tau=1e9), reservoir=d.reservoir.replace(tau=1e9))
    b = a.replace(engine=a.engine.replace(j_eq=0.01))
    return [d, a, b, b.replace(engine=b.engine.replace(tau_ref=0.01))]


def replay_terms(paper, commands):
    """The paper design's DP commands on each cycle (:func:`paper_rows`' ``commands``, its ``paper`` rows the bound's
    figures) replayed in the quasi-static model with the terms of :data:`REPLAY_TERMS` removed one after another: the
    replay's end oil fraction against the DP's, and its MPG (charge-sustaining corrected) against the bound's, plain
    and with its surplus credited."""
    variants = _without_terms(paper_design())
    rows = []
    for c in CYCLES:
        r = op.replay(drive_cycle(c), variants, np.repeat(commands[c][None], len(variants), axis=0))
        b = paper[c]
        for k, label in enumerate(REPLAY_TERMS):
            rows.append(dict(cycle=c, variant=label,
                             y_end_minus_dp=float(r["soc_error_dp_replay"][k]) - b["soc_error_dp"],
                             vs_bound=float(r["mpg_dp_replay"][k] / b["mpg_dp"] - 1.0),
                             vs_credited=float(r["mpg_dp_replay"][k] / b["mpg_dp_credited"] - 1.0),
                             lag_mps=float(r["lag_dp_replay_mps"][k])))
    return rows


def convergence_rows():
    """The paper design's bound (fuel, MPG, forward against backward) per discretisation variant and cycle."""
    p = paper_design()
    rows = []
    for label, kw in VARIANTS:
        row = dict(variant=label)
        for c in CYCLES:
            t0 = time.perf_counter()
            dp = op.bound(drive_cycle(c), [p], op.Settings(**kw), replay=False)
            row[f"{c}_mpg_dp"] = float(dp["mpg_dp"][0])
            row[f"{c}_fuel_kg_dp"] = float(dp["fuel_kg_dp"][0])
            row[f"{c}_forward_vs_backward_pct"] = float(100.0 * (dp["fuel_kg_dp"][0] / dp["dp_backward_kg"][0] - 1))
            row[f"{c}_soc_error"] = float(dp["soc_error_dp"][0])
            row[f"{c}_wall_s"] = time.perf_counter() - t0
        rows.append(row)
    return rows


def sweep_study(config, n):
    """The first ``n`` valid designs of the sweep config: the bound on each cycle (UDDS timed, cold and warm), the
    heuristic on the same model, and the control gap."""
    cfg, var, designs = sweep_designs(config, n)
    heur = _heuristic(designs, CYCLES)
    clock = _CompileClock()
    out, timing = {}, {}
    for c in CYCLES:
        c0, t0 = clock.s, time.perf_counter()
        out[c] = op.bound(drive_cycle(c), designs, replay=False)
        timing[c] = dict(wall_s=time.perf_counter() - t0, compile_s=clock.s - c0)
    t0 = time.perf_counter()
    op.bound(drive_cycle("udds"), designs, replay=False)          # warm: the same program again
    timing["udds"]["warm_s"] = time.perf_counter() - t0
    return cfg, var, designs, heur, out, timing


# the designs whose bound lies under their heuristic, bounded again on finer grids: grid error, or a bug?
RECHECK = (("soc_points 201", dict(soc_points=201)), ("substeps 8", dict(substeps=8)),
           ("soc_points 201, substeps 8", dict(soc_points=201, substeps=8)))


def _below(df, c):
    """Rows whose heuristic drove (nearly) the whole trace and whose bound lies under it on cycle ``c``."""
    full = df[f"{c}.distance_m"].to_numpy(float) >= op.GAP_MIN_DISTANCE * op.trace_distance(drive_cycle(c))
    ratio = df[f"{c}.mpg_dp"].to_numpy(float) / df[f"{c}.mpg_raw"].to_numpy(float) - 1.0
    return np.flatnonzero(full & (df["valid"].to_numpy(bool)) & (ratio < 0.0))


def recheck_rows(df, designs):
    """Each design of :func:`_below`, bounded again at every :data:`RECHECK` setting: ``mpg_dp / mpg_raw - 1``."""
    rows = []
    for c in CYCLES:
        idx = _below(df, c)
        if not len(idx):
            continue
        ratios = {"defaults": df[f"{c}.mpg_dp"].to_numpy(float)[idx] / df[f"{c}.mpg_raw"].to_numpy(float)[idx] - 1}
        for label, kw in RECHECK:
            dp = op.bound(drive_cycle(c), [designs[i] for i in idx], op.Settings(**kw), replay=False)
            ratios[label] = np.asarray(dp["mpg_dp"], float) / df[f"{c}.mpg_raw"].to_numpy(float)[idx] - 1.0
        rows += [dict(cycle=c, row=int(i), **{k: float(v[j]) for k, v in ratios.items()}) for j, i in enumerate(idx)]
    return rows


_DP_COLUMNS = ("mpg_dp", "mpg_label_dp", "fuel_kg_dp", "engine_starts_dp", "dp_feasible", "dp_lag_s",
               "dp_hardware_limited_s", "soc_error_dp", "dp_surplus_kg", "mpg_dp_credited")
_HEURISTIC_COLUMNS = ("distance_m", "trace_s_excused", "mpg_raw", "fuel_kg_corrected", "engine_starts", "flags")


def _gap_table(var, heur, dp):
    """Per design and cycle: the bound, the heuristic, the gap; and whether the heuristic run is valid."""
    df = pd.DataFrame(var)
    for c in CYCLES:
        for k in _DP_COLUMNS:
            df[f"{c}.{k}"] = dp[c][k]
        for k in _HEURISTIC_COLUMNS:
            df[f"{c}.{k}"] = heur[c][k]
    for m in ("mpg_raw", "mpg_dp", "mpg_label_dp"):
        df[f"combined.{m}"] = np.asarray(combined(df[f"udds.{m}"].to_numpy(), df[f"hwfet.{m}"].to_numpy()))
    df["valid"] = (df["udds.flags"] == 0) & (df["hwfet.flags"] == 0)
    return _with_gaps(df)


def _with_gaps(df):
    """The control gaps of the table's rows (optimal.control_gap: NaN where the heuristic fell behind)."""
    for c in CYCLES:
        df[f"{c}.control_gap"] = op.control_gap(df[f"{c}.mpg_dp"], df[f"{c}.mpg_raw"], df[f"{c}.distance_m"],
                                                op.trace_distance(drive_cycle(c)))
    both = np.isfinite(df["udds.control_gap"]) & np.isfinite(df["hwfet.control_gap"])
    df["combined.control_gap"] = np.where(both, op.control_gap(df["combined.mpg_dp"], df["combined.mpg_raw"]), np.nan)
    return df


def _spearman(x, y):
    ok = np.isfinite(x) & np.isfinite(y)
    return float(pd.Series(x[ok]).rank().corr(pd.Series(y[ok]).rank())) if ok.sum() > 2 else float("nan")


def _plot_gap(df, varied, path):
    plt = pyplot()
    gaps = [f"{c}.control_gap" for c in CYCLES] + ["combined.control_gap"]
    fig, axes = plt.subplots(len(gaps), len(varied), figsize=(2.9 * len(varied), 2.5 * len(gaps)), squeeze=False)
    ok = df["valid"].to_numpy()
    jitter = np.random.default_rng(0).uniform(-0.25, 0.25, len(df))
    for j, v in enumerate(varied):
        col = df[v]
        numeric = pd.api.types.is_numeric_dtype(col)
        if numeric:
            x = col.to_numpy(float)
        else:
            cats = sorted(set(col.astype(str)))
            x = np.array([cats.index(s) for s in col.astype(str)], float) + jitter
        for i, g in enumerate(gaps):
            ax = axes[i, j]
            y = 100.0 * df[g].to_numpy(float)
            ax.scatter(x[ok], y[ok], s=3, lw=0, alpha=0.5, rasterized=True)
            if not numeric:
                ax.set_xticks(range(len(cats)))
                ax.set_xticklabels(cats, fontsize=7)
            ax.set_xlabel(v, fontsize=7)
            ax.set_ylabel(f"{g} (%)", fontsize=7)
            ax.tick_params(labelsize=6)
            ax.grid(alpha=0.3)
    fig.suptitle("control gap mpg_dp / mpg_raw - 1 (quasi-static model, valid heuristic runs) against each varied "
                 "input", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)


def _f(x, nd=4):
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{nd}g}"


def _replay_table(replay) -> list[str]:
    """The replay's drift term by term (:func:`replay_terms`' rows; nothing without them)."""
    if not replay:
        return []
    terms = {(r["cycle"], r["variant"]): r for r in replay}
    lines = ["What the DP's reduced state leaves out, removed from the replayed model one term after another (end "
             "oil fractions: the replay's end - start minus the DP's; MPG against the bound and against the bound "
             "with its surplus credited):", "",
             "| replayed model | UDDS end - DP's end | vs bound | vs credited | largest lag (m/s) "
             "| HWFET end - DP's end | vs bound | vs credited | largest lag (m/s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for label in REPLAY_TERMS:
        cells = []
        for c in CYCLES:
            r = terms[(c, label)]
            cells += [f"{r['y_end_minus_dp']:+.3f}", f"{100 * r['vs_bound']:+.2f} %",
                      f"{100 * r['vs_credited']:+.2f} %", f"{r['lag_mps']:.2f}"]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    text = [f"{c.upper()} {terms[(c, REPLAY_TERMS[0])]['y_end_minus_dp']:+.3f} -> "
            f"{terms[(c, REPLAY_TERMS[-1])]['y_end_minus_dp']:+.3f}" for c in CYCLES]
    lines += ["", "The replay's end minus the DP's, with every term -> without the three: " + ", ".join(text) + ". "
              "What remains is the rest of what the DP's transition and the model do differently (the wheel side "
              "at pinned oil fractions on the trace, interpolated between them; the two-stage oil update), not split "
              "further.", ""]
    return lines


def report(paper, conv_rows, df, varied, timing, n_designs, wall, recheck=None, replay=()):
    s = op.Settings()
    trace_km = {c: op.trace_distance(drive_cycle(c), s) / 1000.0 for c in CYCLES}
    lines = ["# The DP fuel bound: the best each design can do", "",
             "Generated by `python -m hydrojax.reports.optimal` (every number below is computed in that run; "
             f"{wall / 60:.0f} min on this machine). The bound (`hydrojax.optimal`, docs/model.md section 27) is the "
             "least fuel any engine controller could burn on the cycle with the design's hardware, on the "
             "quasi-static model, following the trace, ending with at least the accumulator's start oil (no "
             "correction). Defaults: stages of "
             f"{s.dt:g} s ({s.substeps} wheel-side steps each), {s.soc_points} oil-fraction grid points, {s.levels} "
             f"engine power levels on the min-BSFC line besides off, the wheel side at {s.wheel_points} oil "
             "fractions. The heuristic is the sweep's SOC thermostat on the same quasi-static model at its cycle "
             "step (0.25 s), charge-sustaining corrected (`mpg_raw`).", "",
             "## The paper design", "",
             "| | UDDS | HWFET |", "|---|---|---|"]
    u, h = paper["udds"], paper["hwfet"]
    table = [("DP bound `mpg_dp`", "mpg_dp", 4), ("DP bound, label `mpg_label_dp`", "mpg_label_dp", 4),
             ("DP fuel (kg)", "fuel_kg_dp", 4), ("backward pass's cost-to-go at the start (kg)", "dp_backward_kg", 4),
             ("DP engine starts", "engine_starts_dp", 3), ("DP engine on time (s)", "engine_on_s_dp", 4),
             ("DP end - start oil fraction", "soc_error_dp", 3),
             ("what that surplus saves from the start, `dp_surplus_kg` (kg)", "dp_surplus_kg", 3),
             ("DP bound, surplus credited, `mpg_dp_credited` (variant)", "mpg_dp_credited", 4),
             ("heuristic `mpg_raw`", "mpg_raw", 4), ("heuristic `mpg_label`", "mpg_label", 4),
             ("heuristic fuel, CS-corrected (kg)", "fuel_kg_corrected", 4),
             ("heuristic engine starts", "engine_starts", 3), ("heuristic end - start SOC", "soc_change", 3),
             ("**control gap** `mpg_dp / mpg_raw - 1`", "control_gap", 3),
             ("control gap, surplus credited (variant)", "control_gap_credited", 3),
             ("conventional truck `mpg_raw` (dynamic model)", "conventional_mpg", 4),
             ("DP's commands replayed in the model, `mpg_dp_replay` (CS-corrected)", "mpg_dp_replay", 4),
             ("replay end - start oil fraction", "soc_error_dp_replay", 3),
             ("replay's largest shortfall behind the trace (m/s)", "lag_dp_replay_mps", 3)]
    for label, key, nd in table:
        if key == "control_gap":
            lines.append(f"| {label} | **{100 * u[key]:.1f} %** | **{100 * h[key]:.1f} %** |")
        elif key == "control_gap_credited":
            lines.append(f"| {label} | {100 * u[key]:.1f} % | {100 * h[key]:.1f} % |")
        else:
            lines.append(f"| {label} | {_f(u[key], nd)} | {_f(h[key], nd)} |")
    lines += ["",
              f"On UDDS the bound burns {100 * (1 - u['fuel_kg_dp'] / u['fuel_kg_corrected']):.1f} % less fuel "
              f"than the thermostat, with {u['engine_starts_dp']:.0f} engine starts against "
              f"{u['engine_starts']:.0f}: the thermostat's dead band cycles the engine at each SOC swing, and each "
              "start costs its fuel and its spin-up (how much of the gap the starts make, against the choice of "
              f"when and how hard to run, was not separated). On HWFET the gap is {100 * h['control_gap']:.1f} %: "
              "the bound "
              f"starts the engine {h['engine_starts_dp']:.0f} time(s) and keeps it on {h['engine_on_s_dp']:.0f} s, "
              f"against the thermostat's {h['engine_starts']:.0f} starts. The bound against the conventional truck: "
              f"{100 * (u['mpg_dp'] / u['conventional_mpg'] - 1):+.0f} % on UDDS, "
              f"{100 * (h['mpg_dp'] / h['conventional_mpg'] - 1):+.0f} % on HWFET"
              + (": no engine controller makes this hybrid beat the conventional truck on the highway, so what it "
                 "loses there is lost in its hardware (the losses `reports/paper/table1.md` audits), not in its "
                 "control (the bound is of the quasi-static model, the conventional truck's run of the dynamic one)."
                 if h["mpg_dp"] < h["conventional_mpg"] else "."), "",
              "The forward pass's fuel (a real command sequence through the DP's transition) against the backward "
              f"pass's promise: {100 * (u['fuel_kg_dp'] / u['dp_backward_kg'] - 1):+.2f} % on UDDS, "
              f"{100 * (h['fuel_kg_dp'] / h['dp_backward_kg'] - 1):+.2f} % on HWFET.", "",
              "**The end's surplus.** The end holds at least the start's oil (the terminal constraint), here "
              f"{u['soc_error_dp']:.3f} (UDDS) and {h['soc_error_dp']:.3f} (HWFET) of the oil fraction above it (the "
              f"grid step is {1 / (s.soc_points - 1):.2f}). Each cycle ends with a stop, which the model's fixed "
              "hydraulic-first blend brakes into the accumulator whatever the engine did before; a path that could "
              "end lower would burn less, so what the bound leaves above the start beyond a grid step is oil no "
              "command sequence could spend. Braking the surplus away by friction at that stop instead, the same "
              "commands end exactly at the start on the same fuel: `mpg_dp` is also the bound of exactly "
              "charge-sustaining operation with friction allowed at the last stop (with the brake split a control "
              "throughout, docs/model.md section 27's simplification 7, it could be lower still), and credits "
              "nothing. What the surplus is worth, had the cycle begun with "
              "it (the backward pass's own cost-to-go, `optimal.surplus_credit`): "
              f"{1000 * u['dp_surplus_kg']:.1f} g ({100 * u['dp_surplus_kg'] / u['fuel_kg_dp']:.2f} % of the "
              f"bound's fuel, UDDS) and {1000 * h['dp_surplus_kg']:.1f} g "
              f"({100 * h['dp_surplus_kg'] / h['fuel_kg_dp']:.2f} %, HWFET). The heuristic's `mpg_raw` credits its "
              f"own surplus ({u['soc_change']:.3f} and {h['soc_change']:.3f} of SOC) through its charge-sustaining "
              "correction, so the plain gap compares a credited run with an uncredited bound and understates what a "
              "better controller wins; the credited row above is the like-for-like variant.", "",
              "The replay runs the DP's engine commands, stage by stage, in the quasi-static model itself (its gas "
              "relaxation to the wall, the engine's speed dynamics and the latch), open loop. Corrected as the "
              f"heuristic is, it lands {100 * (u['mpg_dp_replay'] / u['mpg_dp'] - 1):+.1f} % (UDDS) and "
              f"{100 * (h['mpg_dp_replay'] / h['mpg_dp'] - 1):+.1f} % (HWFET) from the bound, "
              f"{100 * (u['mpg_dp_replay'] / u['mpg_dp_credited'] - 1):+.1f} % and "
              f"{100 * (h['mpg_dp_replay'] / h['mpg_dp_credited'] - 1):+.1f} % from the bound with its surplus "
              "credited (the replay's correction credits its own). Its end SOC drifts from the DP's, and with the "
              "accumulator lower than the DP assumed it falls behind the trace at some launches by up to "
              f"{u['lag_dp_replay_mps']:.2f} m/s (UDDS) and {h['lag_dp_replay_mps']:.2f} m/s (HWFET): an open-loop "
              "replay is a check of the transition, not a controller.", ""] + _replay_table(replay) + [
              "## Grid and step convergence (the paper design)", "",
              "One setting changed at a time; MPG of the bound, its change against the defaults, and the forward "
              "pass against the backward one.", "",
              "| variant | UDDS mpg_dp | change | fwd - bwd | HWFET mpg_dp | change | fwd - bwd | wall s (both) |",
              "|---|---|---|---|---|---|---|---|"]
    base = conv_rows[0]
    for r in conv_rows:
        cu = 100 * (r["udds_mpg_dp"] / base["udds_mpg_dp"] - 1)
        ch = 100 * (r["hwfet_mpg_dp"] / base["hwfet_mpg_dp"] - 1)
        lines.append(f"| {r['variant']} | {r['udds_mpg_dp']:.3f} | {cu:+.2f} % | "
                     f"{r['udds_forward_vs_backward_pct']:+.2f} % | {r['hwfet_mpg_dp']:.3f} | {ch:+.2f} % | "
                     f"{r['hwfet_forward_vs_backward_pct']:+.2f} % | {r['udds_wall_s'] + r['hwfet_wall_s']:.0f} |")
    grid2 = conv_rows[1]
    lines += ["", f"The SOC grid doubled moves the bound by "
              f"{100 * abs(grid2['udds_fuel_kg_dp'] / base['udds_fuel_kg_dp'] - 1):.2f} % (UDDS) and "
              f"{100 * abs(grid2['hwfet_fuel_kg_dp'] / base['hwfet_fuel_kg_dp'] - 1):.2f} % (HWFET) in fuel. "
              "Each variant's wall time includes its own compile (a new grid is a new program).", ""]
    valid = df["valid"].to_numpy()
    n_valid = int(valid.sum())
    feas = (df["udds.dp_feasible"] > 0.5) & (df["hwfet.dp_feasible"] > 0.5)
    lines += ["## The control gap across the paper sweep", "",
              f"The first {n_designs} designs of `sweeps/paper.toml` (its LHS around the paper design, four "
              f"engagement modes, 4WD and FWD): {n_valid} have heuristic runs without flags on both cycles, "
              f"{int(feas.sum())} a feasible bound on both. The gap is defined where the heuristic drove at least "
              f"{100 * op.GAP_MIN_DISTANCE:g} % of the trace's distance (`optimal.control_gap`; why: below); the "
              "combined gap where both cycles' are.", "",
              "| gap | designs | min | 10 % | median | 90 % | max |", "|---|---|---|---|---|---|---|"]
    for g in [f"{c}.control_gap" for c in CYCLES] + ["combined.control_gap"]:
        v = 100 * df[g].to_numpy(float)[valid]
        v = v[np.isfinite(v)]
        q = np.percentile(v, [0, 10, 50, 90, 100]) if len(v) else [np.nan] * 5
        lines.append(f"| `{g}` | {len(v)} | " + " | ".join(f"{x:.1f} %" for x in q) + " |")
    step = 1.0 / (s.soc_points - 1)
    lines += ["", "**The end's surplus across the sweep** (as for the paper design above: oil the bound could not "
              "spend; credited at what it saves from the start where the bound's path keeps up, `dp_lag_s` = 0; "
              "credited gaps where the heuristic drove the trace):", "",
              "| cycle | bounds keeping up | ending > 2 grid steps above the start | their median surplus (oil "
              "fraction) | credit, median / max (% of the bound's fuel) | credited gap: min / median | credited "
              "bound under mpg_raw |", "|---|---|---|---|---|---|---|"]
    for c in CYCLES:
        credit = df[f"{c}.dp_surplus_kg"].to_numpy(float)
        keeps = valid & np.isfinite(credit)
        surplus = df[f"{c}.soc_error_dp"].to_numpy(float)
        above = keeps & (surplus > 2.0 * step)
        pct = 100.0 * credit / df[f"{c}.fuel_kg_dp"].to_numpy(float)
        gap_c = op.control_gap(df[f"{c}.mpg_dp_credited"], df[f"{c}.mpg_raw"], df[f"{c}.distance_m"],
                               trace_km[c] * 1000.0)
        g = gap_c[keeps & np.isfinite(gap_c)]
        lines.append(f"| {c} | {int(keeps.sum())} | {int(above.sum())} | "
                     + (f"{np.median(surplus[above]):.3f}" if above.any() else "-") + " | "
                     + (f"{np.median(pct[keeps]):.2f} / {np.max(pct[keeps]):.2f} %" if keeps.any() else "-") + " | "
                     + (f"{100 * np.min(g):.1f} / {100 * np.median(g):.1f} %" if len(g) else "-")
                     + f" | {int((g < 0.0).sum())} |")
    lines += ["", "**The bound against the heuristic, design by design.** No controller that follows the trace "
              "can beat the bound, so a heuristic run above it is a bug in one of them or the bound's own "
              "discretisation error (the convergence table above):", "",
              f"| cycle | designs | heuristic drove >= {100 * op.GAP_MIN_DISTANCE:g} % of the trace | of those, "
              "mpg_dp < mpg_raw | of those, fuel_kg_dp > fuel_kg_corrected | smallest gap among them | heuristic "
              "fell behind | of those, mpg_dp < mpg_raw | bound falls behind (dp_lag_s > 0): designs, FWD, median "
              "s, max s |", "|---|---|---|---|---|---|---|---|---|"]
    notes = []
    for c in CYCLES:
        both = valid & np.isfinite(df[f"{c}.mpg_dp"].to_numpy(float))
        ratio = df[f"{c}.mpg_dp"].to_numpy(float) / df[f"{c}.mpg_raw"].to_numpy(float) - 1.0
        full = both & (df[f"{c}.distance_m"].to_numpy(float) >= op.GAP_MIN_DISTANCE * trace_km[c] * 1000.0)
        more = full & (df[f"{c}.fuel_kg_dp"] > df[f"{c}.fuel_kg_corrected"]).to_numpy()
        smallest = f"{100 * np.min(ratio[full]):.1f} %" if full.any() else "-"
        behind = both & ~full
        lag_s = df[f"{c}.dp_lag_s"].to_numpy(float)
        lag = both & (lag_s > 0.0)
        fwd = int((lag & (df["layout"].astype(str) == "FWD").to_numpy()).sum())
        lag_txt = (f"{int(lag.sum())}, {fwd}, {np.median(lag_s[lag]):.0f}, {np.max(lag_s[lag]):.0f}" if lag.any()
                   else "0")
        below = np.isin(np.arange(len(df)), _below(df, c))       # the rows recheck_rows bounds again
        lines.append(f"| {c} | {int(both.sum())} | {int(full.sum())} | {int(below.sum())} | "
                     f"{int(more.sum())} | {smallest} | {int(behind.sum())} | {int((behind & (ratio < 0)).sum())} | "
                     f"{lag_txt} |")
        if below.any():
            credited = (df[f"{c}.mpg_dp_credited"].to_numpy(float) / df[f"{c}.mpg_raw"].to_numpy(float) - 1.0)[below]
            notes.append(f"{c.upper()}: {int(below.sum())} design(s) with mpg_dp below mpg_raw, by at most "
                         f"{-100 * np.min(ratio[below]):.2f} %, inside the bound's own grid and step error (its "
                         f"soc_points and substeps rows above move it by up to half a per cent). With the end's "
                         f"surplus credited on both sides (`mpg_dp_credited`, as `mpg_raw` credits the heuristic's) "
                         f"they lie {100 * np.nanmin(credited):+.2f} % to {100 * np.nanmax(credited):+.2f} % from "
                         "their heuristic.")
    lines += [""] + notes if notes else []
    if recheck:
        labels = ["defaults"] + [label for label, _ in RECHECK]
        lines += ["", "Those designs bounded again on finer grids (`mpg_dp / mpg_raw - 1`, the heuristic unchanged; "
                  "row = the row of `optimal_designs.csv`, counted from 0):", "",
                  "| cycle | row | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
        lines += [f"| {r['cycle']} | {r['row']} | " + " | ".join(f"{100 * r[k]:+.2f} %" for k in labels) + " |"
                  for r in recheck]
        finest = min(r[labels[-1]] for r in recheck)
        lines += ["", "At the finest setting every one of them lies " + (
            "above its heuristic: the shortfall lies within the bound's own discretisation error (compare the "
            "columns), not a sign of a control the DP misses." if finest >= 0
            else f"still below its heuristic by up to {-100 * finest:.2f} %: more than grid error; not explained.")]
    short = {c: 100 * (1 - df[f"{c}.distance_m"].to_numpy(float)[valid] / (trace_km[c] * 1000.0)) for c in CYCLES}
    behind_fwd = {}
    for c in CYCLES:
        b = (valid & np.isfinite(df[f"{c}.mpg_dp"].to_numpy(float))
             & (df[f"{c}.distance_m"].to_numpy(float) < op.GAP_MIN_DISTANCE * trace_km[c] * 1000.0))
        behind_fwd[c] = (int((b & (df["layout"].astype(str) == "FWD").to_numpy()).sum()), int(b.sum()))
    lines += ["", "`mpg_dp / mpg_raw - 1` by how far the heuristic fell short of the trace's distance (valid designs):",
              "", "| cycle | distance short | designs | smallest | median |", "|---|---|---|---|---|"]
    for c in CYCLES:
        ratio = (df[f"{c}.mpg_dp"].to_numpy(float) / df[f"{c}.mpg_raw"].to_numpy(float) - 1.0)[valid]
        for lo, hi in ((0.0, 0.5), (0.5, 2.0), (2.0, 5.0), (5.0, 100.0)):
            band = (short[c] >= lo) & (short[c] < hi) & np.isfinite(ratio)
            cells = (f"{100 * np.min(ratio[band]):.1f} % | {100 * np.median(ratio[band]):.1f} %" if band.any()
                     else "- | -")
            lines.append(f"| {c} | {lo:g}-{hi:g} % | {int(band.sum())} | {cells} |")
    lines += ["", "Where the heuristic fell behind, the two answer different tasks: a design whose wheel machines "
              "run out of torque at the thermostat's pressure falls behind at full pedal, which EPA excuses (40 CFR "
              "86.115-78(b)(1)), so it drives less distance and does less work (here its distance falls short of "
              f"the trace by up to {np.max(short['udds']):.1f} % on UDDS and {np.max(short['hwfet']):.1f} % on "
              f"HWFET; {behind_fwd['udds'][0]} of the {behind_fwd['udds'][1]} UDDS designs below "
              f"{100 * op.GAP_MIN_DISTANCE:g} % and {behind_fwd['hwfet'][0]} of the {behind_fwd['hwfet'][1]} HWFET "
              "ones are FWD, two wheel machines), while the bound keeps the "
              "pressure that follows the trace and pays for it, in fuel and in MPG. Those designs have no gap; "
              "that the heuristic's own numbers rest on a long excused shortfall is worth knowing of them. "
              "Where the bound itself falls behind, no command sequence keeps up: on HWFET a few stages, at the first "
              "launch from a start charge too low for it (looked at on one design); on UDDS the FWD designs above, "
              "for up to a minute and a half, where, we believe, the pump cannot recharge between launches what "
              "the two machines need (not measured). Its fuel there is counted at the trace's distance "
              "(docs/model.md section 27).", "",
              "Which inputs drive the gap (Spearman rank correlation with the combined gap over the valid designs; "
              "categorical inputs by their median gap):", "",
              "| input | rank correlation / medians |", "|---|---|"]
    gap = df["combined.control_gap"].to_numpy(float)
    for v in varied:
        col = df[v]
        if pd.api.types.is_numeric_dtype(col) and col.nunique() > 4:
            lines.append(f"| `{v}` | {_spearman(col.to_numpy(float)[valid], gap[valid]):+.2f} |")
        else:
            med = {k: np.nanmedian(gap[valid & (col == k).to_numpy()]) for k in sorted(col.unique())}
            lines.append(f"| `{v}` | " + ", ".join(f"{k}: {100 * m:.1f} %" for k, m in med.items()) + " |")
    lines += ["", "![control gap](optimal_gap.png)", "",
              "## Run time", "",
              "The bound of every design above on each cycle, one batched call each (jitted, vmapped, sharded over "
              "the host's devices), on this machine (2 cores, no GPU):", "",
              "| cycle | designs | wall (s) | of which XLA compile (s) | per design (ms) |", "|---|---|---|---|---|"]
    for c in CYCLES:
        t = timing[c]
        lines.append(f"| {c} | {n_designs} | {t['wall_s']:.0f} | {t['compile_s']:.0f} | "
                     f"{1000 * t['wall_s'] / n_designs:.0f} |")
    lines += ["", f"UDDS again with the program compiled: {timing['udds']['warm_s']:.0f} s "
              f"({1000 * timing['udds']['warm_s'] / n_designs:.0f} ms per design). #18 asks for 1024 designs on "
              "UDDS within 5 minutes here: "
              + ("met." if timing["udds"]["wall_s"] <= 300.0 else
                 f"missed, by {timing['udds']['wall_s'] - 300.0:.0f} s (where the time goes: the wheel side, "
                 "wheel_points quasi-static steps per substep, and the DP, (starts, controls, grid) transitions per "
                 "stage; not profiled further this session).")
              + " No GPU was lent to this session, so there is no GPU figure. Memory per "
              "design: the cost-to-go kept at every segment's end plus one segment, (K/S + S) E N floats (UDDS "
              "with the defaults: about 120 kB), and the wheel-side tables, K x wheel_points x 2.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    use_host_devices()
    return run_cli("hydrojax.reports.optimal", _main, argv)


def _main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m hydrojax.reports.optimal", description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="sweeps/paper.toml", help="sweep config whose designs are bounded")
    ap.add_argument("--designs", type=int, default=1024, help="its first N designs (default 1024)")
    ap.add_argument("--out", default="reports", help="output folder (default reports)")
    ap.add_argument("--render-only", action="store_true",
                    help="re-write optimal.md and the plot from the optimal.json and optimal_designs.csv there")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    os.makedirs(args.out, exist_ok=True)
    data_json, data_csv = os.path.join(args.out, "optimal.json"), os.path.join(args.out, "optimal_designs.csv")
    if args.render_only:
        with open(data_json) as f:
            data = json.load(f)
        df = _with_gaps(pd.read_csv(data_csv))
    else:
        print(f"the control gap of {args.designs} sweep designs (the bound on each cycle, UDDS timed) ...",
              flush=True)
        cfg, var, designs, heur, dp, timing = sweep_study(args.config, args.designs)
        df = _gap_table(var, heur, dp)
        write_atomic(data_csv, df.to_csv(index=False))                 # the costly part kept before rendering
        print("the paper design ...", flush=True)
        paper, commands = paper_rows()
        print("convergence ...", flush=True)
        conv = convergence_rows()
        print("the designs below their heuristic, on finer grids ...", flush=True)
        recheck = recheck_rows(df, designs)
        print("the replay, term by term ...", flush=True)
        terms = replay_terms(paper, commands)
        data = dict(paper=paper, convergence=conv, recheck=recheck, replay_terms=terms, timing=timing,
                    varied=cfg.varied, wall_s=time.perf_counter() - t0)
        write_atomic(data_json, json.dumps(data, indent=2) + "\n")
    _plot_gap(df, data["varied"], os.path.join(args.out, "optimal_gap.png"))
    md = report(data["paper"], data["convergence"], df, data["varied"], data["timing"], len(df), data["wall_s"],
                data.get("recheck"), data.get("replay_terms", ()))
    write_atomic(os.path.join(args.out, "optimal.md"), md)
    print(f"written {args.out}/optimal.md ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
