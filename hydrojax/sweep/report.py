"""A sweep's Pareto report: ``report.md`` with ``pareto.png`` and ``effects.png`` beside it.

``write_report(out_dir, results, config, pareto_mask)`` is called by ``python -m hydrojax.sweep`` once every design
has run. ``results`` holds one row per design (``design_id``, ``kind`` = design | paper | conventional, the varied
inputs by name, metrics ``<scenario>.<metric>``, ``status``, ``reason``); ``config`` the sweep's ``name``,
``objectives``, ``constraints``, ``varied`` and ``color_by``; ``pareto_mask`` the front rows (aligned with
``results``; ``None``: computed here). Only designs (not the two references) are counted, ranked and put on the
front; a design is *feasible* when its status is ok, it meets every constraint and its objectives are finite.
Every number in ``report.md`` comes from ``results``; the file has no timestamps, so the same results give the same
report.
"""
from __future__ import annotations

import os
from collections import Counter

import numpy as np

import pandas as pd

from ..fileio import pyplot, save_figure, write_atomic as _write_atomic
from . import sensitivity
from .html import write_html
from .pareto import distance_to_front, dominated_by, non_dominated, rank_of

__all__ = ["write_report", "write_page", "constraint_ok", "FRONT_ROWS"]

FRONT_ROWS = 20                 # rows of the front table in report.md (pareto.csv has them all)
REFERENCES = (("paper", "paper design"), ("conventional", "conventional truck"))
_OPS = {"==": np.equal, "!=": np.not_equal, "<": np.less, "<=": np.less_equal, ">": np.greater, ">=": np.greater_equal}


# ---------------------------------------------------------------------------------------------------------- helpers

def _numeric(col: pd.Series) -> np.ndarray:
    """A column as floats: booleans (also "True"/"False" read back from CSV) as 1/0, anything else NaN."""
    if col.dtype == bool:
        return col.to_numpy(float)
    mapped = col.map(lambda x: {True: 1.0, False: 0.0, "True": 1.0, "False": 0.0}.get(x, x)
                     if isinstance(x, (bool, np.bool_, str)) else x)
    return pd.to_numeric(mapped, errors="coerce").to_numpy(float)


def _is_numeric(col: pd.Series) -> bool:
    """A varied input is continuous when every non-empty value reads as a number (and it is not boolean)."""
    if col.dtype == bool:
        return False
    vals = col[col.notna() & (col.astype(str) != "")]
    return len(vals) > 0 and bool(np.all(np.isfinite(pd.to_numeric(vals, errors="coerce").to_numpy(float))))


def constraint_ok(results: pd.DataFrame, constraint: dict) -> np.ndarray:
    """Boolean (n,) mask of the rows meeting one ``{metric, op, value}`` constraint; a missing or NaN value fails
    (``!=`` included), as does a metric column the results lack."""
    if constraint["metric"] not in results:
        return np.zeros(len(results), dtype=bool)
    col = _numeric(results[constraint["metric"]])
    value = float(constraint["value"])
    with np.errstate(invalid="ignore"):
        return np.isfinite(col) & _OPS[constraint["op"]](col, value)


def _fmt(x, nd=4) -> str:
    """Numbers to ``nd`` significant figures, missing values as ``n/a``, the rest as text (table-safe)."""
    if x is None:
        return "n/a"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        return "n/a" if not np.isfinite(x) else f"{float(x):.{nd}g}"
    s = str(x)
    return "n/a" if s in ("", "nan") else s.replace("|", "\\|").replace("\n", " ")


def _constraint_text(c) -> str:
    v = c["value"]
    return f"`{c['metric']} {c['op']} {v if not isinstance(v, bool) else str(v).lower()}`"


def _sense_word(sense) -> str:
    return "higher is better" if sense == "max" else "lower is better"


class _Sweep:
    """The results with everything the figures and the markdown share, computed once."""

    def __init__(self, results: pd.DataFrame, config: dict, pareto_mask):
        df = results.reset_index(drop=True)
        self.df = df
        self.name = str(config.get("name", "sweep"))
        self.objectives = [dict(o) for o in config["objectives"]]
        if not self.objectives:
            raise ValueError("config['objectives'] is empty: a report needs at least one objective")
        self.constraints = [dict(c) for c in config.get("constraints", []) or []]
        self.metrics = [o["metric"] for o in self.objectives]
        self.senses = [o["sense"] for o in self.objectives]
        missing = [m for m in self.metrics if m not in df]
        if missing:
            raise KeyError(f"results have no column for objective(s) {', '.join(missing)}")
        self.varied = [v for v in (config.get("varied") or []) if v in df]
        self.missing_varied = [v for v in (config.get("varied") or []) if v not in df]
        cb = config.get("color_by")
        self.color_by = cb if cb is not None and cb in df else None

        kind = df["kind"].astype(str).to_numpy() if "kind" in df else np.full(len(df), "design")
        self.is_design = kind == "design"
        self.status = df["status"].fillna("n/a").astype(str).to_numpy() if "status" in df else np.full(len(df), "ok")
        self.ok = self.status == "ok"
        self.meets = [constraint_ok(df, c) for c in self.constraints]
        self.meets_all = np.logical_and.reduce(self.meets) if self.meets else np.ones(len(df), dtype=bool)
        self.values = np.column_stack([_numeric(df[m]) for m in self.metrics])
        self.finite = np.all(np.isfinite(self.values), axis=1)
        # a screen sweep (run.fidelity = "screen"): only the designs re-run dynamic may be on the front
        self.screen = config.get("fidelity") == "screen" and "fidelity" in df
        self.full = (df["fidelity"].astype(str) == "dynamic").to_numpy() if self.screen else np.ones(len(df), bool)
        self.feasible = self.is_design & self.ok & self.meets_all & self.finite & self.full
        self.neighbours = config.get("screen_neighbours")
        if pareto_mask is None:
            front = non_dominated(self.values, self.senses, self.feasible)
        else:
            front = np.asarray(pareto_mask, dtype=bool).reshape(-1)
            if front.shape[0] != len(df):
                raise ValueError(f"pareto_mask has {front.shape[0]} entries for {len(df)} result rows")
        self.front = front & self.is_design
        self.ids = df["design_id"].astype(str).to_numpy() if "design_id" in df else np.arange(len(df)).astype(str)
        self.numeric_varied = {v: _is_numeric(df.loc[self.is_design, v]) for v in self.varied}
        self.refs = {}
        for key, label in REFERENCES:
            rows = np.flatnonzero(kind == key)
            if len(rows):
                self.refs[key] = (int(rows[0]), label)

    def front_order(self) -> np.ndarray:
        """Row indices of the front, best first by the first objective, then the others, then the design id."""
        rows = np.flatnonzero(self.front)
        sign = np.array([-1.0 if s == "max" else 1.0 for s in self.senses])
        v = self.values[rows] * sign
        keys = [self.ids[rows]] + [v[:, c] for c in range(v.shape[1] - 1, -1, -1)]
        return rows[np.lexsort(keys)]

    def scale(self) -> np.ndarray:
        """Per-objective scale for distances: the front's range, else the feasible designs' range, else 1."""
        def ptp(mask):
            return np.ptp(self.values[mask], axis=0) if mask.any() else np.zeros(len(self.metrics))
        s = ptp(self.front & self.finite)
        s = np.where(s > 0, s, ptp(self.feasible))
        return np.where(s > 0, s, 1.0)


# ---------------------------------------------------------------------------------------------------------- figures




def _axes_choice(sw: _Sweep):
    """(x objective index, y objective index): x the one to minimise (0-60 time), y the other (MPG); with one
    objective, y it and x None."""
    if len(sw.metrics) == 1:
        return None, 0
    a, b = 0, 1
    if sw.senses[a] == "min" and sw.senses[b] == "max":
        return a, b
    return b, a


def _color_groups(sw: _Sweep, rows: np.ndarray):
    """[(label, row indices, colour values or a colour)] for the ok designs, and the colour map spec."""
    if sw.color_by is None:
        return [("designs", rows, "C0")], None
    col = sw.df[sw.color_by]
    if _is_numeric(col[sw.is_design]):
        return [(sw.color_by, rows, _numeric(col)[rows])], "numeric"
    cats = col.astype(str).to_numpy()
    out = []
    for i, c in enumerate(sorted(set(cats[rows]))):
        out.append((f"{sw.color_by} = {c}", rows[cats[rows] == c], f"C{i % 10}"))
    return out, "categorical"


def _pareto_figure(out_dir, sw: _Sweep, name: str = "pareto.png", title: str = "") -> str:
    plt = pyplot()
    xi, yi = _axes_choice(sw)
    if xi is None:                     # one objective: against the first continuous varied input, else the row
        num = [v for v in sw.varied if sw.numeric_varied[v]]
        xv = _numeric(sw.df[num[0]]) if num else np.arange(len(sw.df), dtype=float)
        xlabel = num[0] if num else "row"
    else:
        xv = sw.values[:, xi]
        xlabel = f"{sw.metrics[xi]} ({_sense_word(sw.senses[xi])})"
    yv = sw.values[:, yi]
    ylabel = f"{sw.metrics[yi]} ({_sense_word(sw.senses[yi])})"
    drawable = np.isfinite(xv) & np.isfinite(yv)
    n_design = int(sw.is_design.sum())
    size = float(np.clip(4000.0 / max(n_design, 1), 4.0, 30.0))

    fig, ax = plt.subplots(figsize=(9, 6.5))
    bad = sw.is_design & ~sw.ok & drawable
    if bad.any():
        ax.scatter(xv[bad], yv[bad], s=size, c="0.75", alpha=0.35, lw=0, rasterized=True,
                   label=f"status not ok ({int((sw.is_design & ~sw.ok).sum())} designs)")
    out = sw.is_design & sw.ok & drawable & ~sw.full
    if out.any():
        ax.scatter(xv[out], yv[out], s=size, c="0.6", alpha=0.3, lw=0, rasterized=True,
                   label=f"screened out: quasi-static values ({int(out.sum())} designs)")
    good = np.flatnonzero(sw.is_design & sw.ok & drawable & sw.full)
    groups, kind = _color_groups(sw, good)
    vio = ~sw.meets_all
    for label, rows, color in groups:
        inside, outside = rows[~vio[rows]], rows[vio[rows]]
        if kind == "numeric":
            cv = _numeric(sw.df[sw.color_by])
            fin = color[np.isfinite(color)]
            lo, hi = (float(fin.min()), float(fin.max())) if len(fin) else (0.0, 1.0)
            sc = ax.scatter(xv[inside], yv[inside], s=size, c=cv[inside], cmap="viridis", vmin=lo, vmax=hi, lw=0,
                            alpha=0.85, rasterized=True, label="ok designs")
            if len(outside):
                ax.scatter(xv[outside], yv[outside], s=size, c=cv[outside], cmap="viridis", vmin=lo, vmax=hi,
                           marker="x", lw=0.8, alpha=0.35, rasterized=True)
            fig.colorbar(sc, ax=ax, label=sw.color_by)
        else:
            ax.scatter(xv[inside], yv[inside], s=size, color=color, lw=0, alpha=0.85, rasterized=True, label=label)
            if len(outside):
                ax.scatter(xv[outside], yv[outside], s=size, color=color, marker="x", lw=0.8, alpha=0.35,
                           rasterized=True)
    if (sw.is_design & sw.ok & vio & drawable).any():
        ax.scatter([], [], s=25, c="0.4", marker="x", label=f"ok, violates a constraint "
                                                             f"({int((sw.is_design & sw.ok & vio).sum())})")
    fr = np.flatnonzero(sw.front & drawable)
    if len(fr):
        if len(sw.metrics) == 2:
            fr_line = fr[np.argsort(xv[fr], kind="stable")]
            ax.plot(xv[fr_line], yv[fr_line], "-", color="crimson", lw=1.2, zorder=4)
        ax.scatter(xv[fr], yv[fr], s=max(size * 1.8, 25), facecolors="none", edgecolors="crimson", lw=1.2, zorder=5,
                   label=f"Pareto front ({int(sw.front.sum())})")
    for key, marker, color in (("paper", "*", "gold"), ("conventional", "s", "k")):
        if key not in sw.refs:
            continue
        i, label = sw.refs[key]
        if np.isfinite(xv[i]) and np.isfinite(yv[i]):
            ax.scatter([xv[i]], [yv[i]], s=220 if marker == "*" else 90, marker=marker, c=color, edgecolors="k",
                       lw=1.0, zorder=6, label=label)
            ax.annotate(label, (xv[i], yv[i]), xytext=(8, 8), textcoords="offset points", fontsize=9, zorder=7)
    for c in sw.constraints:            # a constraint on a plotted metric: its boundary
        if c["op"] in ("<", "<=", ">", ">=") and not isinstance(c["value"], bool):
            if xi is not None and c["metric"] == sw.metrics[xi]:
                ax.axvline(float(c["value"]), color="0.3", ls="--", lw=0.8, label=f"constraint {c['metric']} "
                                                                                  f"{c['op']} {c['value']}")
            elif c["metric"] == sw.metrics[yi]:
                ax.axhline(float(c["value"]), color="0.3", ls="--", lw=0.8, label=f"constraint {c['metric']} "
                                                                                  f"{c['op']} {c['value']}")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(f"{sw.name}{title}: {n_design} designs, {int(sw.feasible.sum())} feasible, {int(sw.front.sum())} "
                 f"on the front")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    path = os.path.join(out_dir, name)
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return os.path.basename(path)


def _effects_figure(out_dir, sw: _Sweep) -> str:
    """Every objective against every varied input (ok designs): one row per objective, up to four inputs a row."""
    plt = pyplot()
    params, objs = sw.varied, sw.metrics
    ncols = min(4, len(params))
    blocks = -(-len(params) // ncols)
    nrows = blocks * len(objs)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.7 * ncols, 2.9 * nrows), squeeze=False)
    n_design = int(sw.is_design.sum())
    size = float(np.clip(2000.0 / max(n_design, 1), 2.0, 16.0))
    ok = sw.is_design & sw.ok
    jitter = np.random.default_rng(0).uniform(-0.25, 0.25, len(sw.df))   # seeded: same picture every run
    for p_i, p in enumerate(params):
        block, col = divmod(p_i, ncols)
        if sw.numeric_varied[p]:
            x = _numeric(sw.df[p])
            ticks = None
        else:
            labels = sw.df[p].astype(str).to_numpy()
            cats = sorted(set(labels[sw.is_design]))
            pos = {c: float(i) for i, c in enumerate(cats)}
            x = np.array([pos.get(s, np.nan) for s in labels]) + jitter
            ticks = cats
        for o_i, m in enumerate(objs):
            ax = axes[block * len(objs) + o_i, col]
            y = sw.values[:, o_i]
            good = ok & np.isfinite(x) & np.isfinite(y)
            ax.scatter(x[good & ~sw.feasible], y[good & ~sw.feasible], s=size, c="0.7", lw=0, alpha=0.5,
                       rasterized=True, label="ok, violates a constraint")
            ax.scatter(x[sw.feasible & good], y[sw.feasible & good], s=size, c="C0", lw=0, alpha=0.6,
                       rasterized=True, label="feasible")
            fr = sw.front & good
            ax.scatter(x[fr], y[fr], s=max(size * 2, 12), facecolors="none", edgecolors="crimson", lw=0.9,
                       zorder=5, label="front")
            if "paper" in sw.refs:
                i = sw.refs["paper"][0]
                if np.isfinite(y[i]):
                    ax.axhline(y[i], color="goldenrod", ls="--", lw=1.0, label="paper design")
            if ticks is not None:
                ax.set_xticks(range(len(ticks)))
                ax.set_xticklabels(ticks, fontsize=8)
            ax.set_xlabel(p, fontsize=8)
            ax.set_ylabel(m, fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
    for j in range(len(params), blocks * ncols):        # empty slots of the last block
        block, col = divmod(j, ncols)
        for o_i in range(len(objs)):
            axes[block * len(objs) + o_i, col].axis("off")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{sw.name}: objectives against each varied input (ok designs; front circled)", fontsize=10)
    fig.tight_layout()
    path = os.path.join(out_dir, "effects.png")
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return os.path.basename(path)


# ----------------------------------------------------------------------------------- the DP bound (optimal)

DP_COUNTERPART = {"mpg_raw": "mpg_dp", "mpg_label": "mpg_label_dp", "fuel_kg": "fuel_kg_dp",
                  "fuel_kg_corrected": "fuel_kg_dp", "engine_starts": "engine_starts_dp"}   # heuristic -> DP bound


def dp_config(config: dict, columns) -> dict | None:
    """The config of the second front: every MPG objective and constraint on its DP bound's value
    (``<cycle>.mpg_label`` -> ``<cycle>.mpg_label_dp``; scenarios.optimal), the rest as they are; ``None`` when no
    objective has a DP counterpart in ``columns``."""
    def to_dp(metric):
        scen, _, name = metric.partition(".")
        alt = f"{scen}.{DP_COUNTERPART.get(name, name)}"
        return alt if alt in columns else metric
    objectives = [dict(o, metric=to_dp(o["metric"])) for o in config["objectives"]]
    if all(o["metric"] == p["metric"] for o, p in zip(objectives, config["objectives"])):
        return None
    return dict(config, objectives=objectives,
                constraints=[dict(c, metric=to_dp(c["metric"])) for c in config.get("constraints", []) or []])


def _count(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _gap_columns(sw: _Sweep) -> list[str]:
    return [c for c in sw.df.columns if c.endswith(".control_gap")]


def _control_gap_figure(out_dir, sw: _Sweep) -> str:
    """The control gap of every cycle (and combined) against each varied input: which designs the heuristic serves
    badly."""
    plt = pyplot()
    gaps, params = _gap_columns(sw), sw.varied or ["design_id"]
    fig, axes = plt.subplots(len(gaps), len(params), figsize=(3.7 * len(params), 2.9 * len(gaps)), squeeze=False)
    ok = sw.is_design & sw.ok
    jitter = np.random.default_rng(0).uniform(-0.25, 0.25, len(sw.df))
    for j, p in enumerate(params):
        if p in sw.numeric_varied and sw.numeric_varied[p]:
            x, ticks = _numeric(sw.df[p]), None
        else:
            labels = sw.df[p].astype(str).to_numpy()
            ticks = sorted(set(labels[sw.is_design]))
            x = np.array([ticks.index(v) if v in ticks else np.nan for v in labels], float) + jitter
        for i, g in enumerate(gaps):
            ax = axes[i, j]
            y = 100.0 * _numeric(sw.df[g])
            good = ok & np.isfinite(x) & np.isfinite(y)
            ax.scatter(x[good], y[good], s=8, c="C0", lw=0, alpha=0.6, rasterized=True, label="ok designs")
            fr = sw.front & good
            ax.scatter(x[fr], y[fr], s=18, facecolors="none", edgecolors="crimson", lw=0.9, label="heuristic front")
            if "paper" in sw.refs and np.isfinite(y[sw.refs["paper"][0]]):
                ax.axhline(y[sw.refs["paper"][0]], color="goldenrod", ls="--", lw=1.0, label="paper design")
            if ticks is not None:
                ax.set_xticks(range(len(ticks)))
                ax.set_xticklabels(ticks, fontsize=7, rotation=30 if p == "design_id" else 0)
            ax.set_xlabel(p, fontsize=8)
            ax.set_ylabel(f"{g} (%)", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{sw.name}: control gap mpg_dp / mpg_raw - 1 against each varied input (ok designs)", fontsize=10)
    fig.tight_layout()
    path = os.path.join(out_dir, "control_gap.png")
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return os.path.basename(path)


def _dp_section(sw: _Sweep, dp: _Sweep):
    """The DP bound beside the heuristic: the control gap per cycle, the second front and how it differs."""
    lines = ["## The DP bound: what a better engine controller could still win", "",
             "With `scenarios.optimal = true` every design also gets its DP fuel bound on each cycle "
             "(`hydrojax.optimal`, docs/model.md section 27): the least fuel any engine on/off and power sequence "
             "burns with that hardware on the quasi-static model, following the trace and ending with at least the "
             "accumulator's start oil (a surplus the cycle's last stop forces is not credited: `dp_surplus_kg`, "
             "`mpg_dp_credited`). The control gap `mpg_dp / mpg_raw - 1` is what the SOC thermostat leaves "
             "on the table. In a dynamic or screen sweep `mpg_raw` comes from the dynamic model and `mpg_dp` from "
             "the quasi-static one (their agreement: reports/fidelity.md). The gap is left out (NaN) where the "
             "heuristic run drove less than 98 % of the trace's distance (`optimal.GAP_MIN_DISTANCE`): it fell "
             "behind at full pedal, which EPA excuses, and did less work than the bound, which follows the trace "
             "as closely as the hardware can.", "",
             "| gap | designs with a gap | min | median | max | paper design | heuristic fell behind (no gap) "
             "| DP infeasible |", "|---|---|---|---|---|---|---|---|"]
    for g in _gap_columns(sw):
        v = 100.0 * _numeric(sw.df[g])
        good = sw.is_design & sw.ok & np.isfinite(v)
        feas_col = g.replace("control_gap", "dp_feasible")
        infeasible = (int((sw.is_design & sw.ok & (_numeric(sw.df[feas_col]) < 0.5)).sum())
                      if feas_col in sw.df else "")
        mpg_col = g.replace("control_gap", "mpg_dp")
        behind = (int((sw.is_design & sw.ok & np.isfinite(_numeric(sw.df[mpg_col])) & ~np.isfinite(v)).sum())
                  if mpg_col in sw.df else "")
        paper = _fmt(v[sw.refs["paper"][0]], 3) + " %" if "paper" in sw.refs else "n/a"
        lines.append(f"| `{g}` | {int(good.sum())} | " + (" | ".join(
            f"{_fmt(f(v[good]), 3)} %" for f in (np.min, np.median, np.max)) if good.any() else "n/a | n/a | n/a")
            + f" | {paper} | {behind} | {infeasible} |")
    both = int((sw.front & dp.front).sum())
    objectives = ", ".join(f"`{m}` ({s})" for m, s in zip(dp.metrics, dp.senses))
    lines += ["", f"The second front ranks the designs on their bounds ({objectives}): "
              f"{_count(int(dp.front.sum()), 'design')}, {both} of them also on the heuristic's front of "
              f"{int(sw.front.sum())}. A design on the bound's front but not on the heuristic's loses there to its "
              f"controller, not to its hardware."]
    rows = dp.front_order()[:FRONT_ROWS]
    if len(rows):
        lines += ["", "| # | design | " + " | ".join(f"`{v}`" for v in sw.varied) + (" | " if sw.varied else "")
                  + " | ".join(f"`{m}`" for m in dp.metrics) + " | on the heuristic front |",
                  "|---|---|" + "---|" * (len(sw.varied) + len(dp.metrics) + 1)]
        for n, i in enumerate(rows, 1):
            cells = [_fmt(sw.df[v].iloc[i]) for v in sw.varied] + [_fmt(x) for x in dp.values[i]]
            lines.append(f"| {n} | `{dp.ids[i]}` | " + " | ".join(cells) + f" | {'yes' if sw.front[i] else 'no'} |")
    return lines


# --------------------------------------------------------------------------------------------------------- markdown

def _status_section(sw: _Sweep):
    st = sw.status[sw.is_design]
    reasons = sw.df["reason"].astype(object).fillna("").astype(str).to_numpy()[sw.is_design] if "reason" in sw.df else \
        np.full(len(st), "")
    order = ["ok", "could not follow", "diverged", "out of bounds", "invalid"]
    seen = order + sorted(set(st) - set(order))
    lines = ["## Designs by status", "", "| status | designs | most common reason |", "|---|---|---|"]
    for s in seen:
        n = int((st == s).sum())
        if n == 0 and s != "ok":
            continue
        common = Counter(r for r in reasons[st == s] if r).most_common(1)
        why = f"{_fmt(common[0][0])} ({common[0][1]})" if common and s != "ok" else ""
        lines.append(f"| {s} | {n} | {why} |")
    lines.append(f"| **all** | {len(st)} | |")
    n_ok = int((sw.is_design & sw.ok).sum())
    lines += ["", f"Of the {n_ok} ok designs, {int((sw.is_design & sw.ok & sw.meets_all).sum())} meet every "
              f"constraint and {int(sw.feasible.sum())} of those have every objective finite (the feasible "
              f"designs); {int(sw.front.sum())} are on the Pareto front.", ""]
    for key, label in REFERENCES:
        if key in sw.refs:
            i = sw.refs[key][0]
            r = _fmt(sw.df["reason"].iloc[i]) if "reason" in sw.df else "n/a"
            lines.append(f"- The {label} (`{sw.ids[i]}`), a reference outside the counts: status {sw.status[i]}"
                         + (f" ({r})." if sw.status[i] != "ok" and r != "n/a" else "."))
    return lines


def _screen_section(sw: _Sweep):
    """A screen sweep: what was re-run, where the dynamic front came from, and how far the quasi-static values of
    the re-run designs were from their dynamic ones (the sweep's own agreement check)."""
    if not sw.screen:
        return []
    df = sw.df
    qs_cols = {c[len("quasi_static."):]: c for c in df.columns if c.startswith("quasi_static.")}
    qdf = df.assign(**{c: df[q] for c, q in qs_cols.items()})          # every design at its quasi-static values
    q_vals = np.column_stack([_numeric(qdf[m]) for m in sw.metrics])
    q_ok = (qdf["status"].astype(str) == "ok").to_numpy()
    q_feas = sw.is_design & q_ok & np.logical_and.reduce([constraint_ok(qdf, c) for c in sw.constraints] +
                                                          [np.all(np.isfinite(q_vals), axis=1)])
    q_front = non_dominated(q_vals, sw.senses, q_feas)
    rerun = sw.is_design & sw.full
    n, r = int(sw.is_design.sum()), int(rerun.sum())
    lines = ["## Screening (`run.fidelity = \"screen\"`)", "",
             f"All {n} designs ran the cycles and 0-60 on the quasi-static model (`hydrojax.models.quasi_static`, "
             f"docs/model.md section 25); its front ({int(q_front.sum())} designs) and its "
             f"{sw.neighbours} feasible designs nearest to being on it (`pareto.dominance_gap`), {r} in all, "
             f"were re-run on the dynamic model, and the "
             f"front in this report is drawn from their dynamic values. `results.csv` holds both: each row's main "
             f"columns from the model its `fidelity` names, its quasi-static values in `quasi_static.<column>`.", ""]
    if sw.front.any():
        from_q = int((sw.front & q_front).sum())
        lines += [f"Of the {int(sw.front.sum())} designs on the dynamic front, {from_q} were on the quasi-static "
                  f"front and {int(sw.front.sum()) - from_q} came from its neighbours.", ""]
    lines += ["Quasi-static against dynamic on the re-run designs (both ran them):", "",
              "| quantity | designs | quasi-static - dynamic: median | largest | largest at |", "|---|---|---|---|---|"]
    for m, qv in zip(sw.metrics, q_vals.T):
        dv = _numeric(df[m])
        both = rerun & np.isfinite(qv) & np.isfinite(dv) & (dv != 0)
        if both.any():
            rel = 100.0 * (qv[both] / dv[both] - 1.0)
            j = int(np.argmax(np.abs(rel)))
            lines.append(f"| `{m}` | {int(both.sum())} | {np.median(rel):+.2f} % | {rel[j]:+.2f} % | "
                         f"`{sw.ids[np.flatnonzero(both)[j]]}` |")
    changed = rerun & (qdf["status"].astype(str).to_numpy() != sw.status)
    lines += ["", f"Status changed by the re-run: {int(changed.sum())} of {r}. A design the quasi-static model places "
              f"outside the front and its {sw.neighbours} neighbours is never re-run; "
              f"`reports/fidelity.md` measures how much of the dynamic front such a screen recovers.", ""]
    return lines


def _objectives_section(sw: _Sweep):
    refs = [(k, lab) for k, lab in REFERENCES if k in sw.refs]
    head = "| objective | sense | best feasible design |" + "".join(f" {lab} |" for _, lab in refs)
    lines = ["## Objectives and constraints", "", head, "|---|---|---|" + "---|" * len(refs)]
    for c, (m, s) in enumerate(zip(sw.metrics, sw.senses)):
        v = sw.values[sw.feasible, c]
        best = (np.max(v) if s == "max" else np.min(v)) if len(v) else np.nan
        lines.append(f"| `{m}` | {s} | {_fmt(best)} |" + "".join(f" {_fmt(sw.values[sw.refs[k][0], c])} |"
                                                                  for k, _ in refs))
    lines.append("")
    if not sw.constraints:
        lines.append("No constraints: every ok design with finite objectives is feasible.")
        return lines
    lines += ["| constraint | ok designs violating it |" + "".join(f" {lab} |" for _, lab in refs),
              "|---|---|" + "---|" * len(refs)]
    for c, meets in zip(sw.constraints, sw.meets):
        n_vio = int((sw.is_design & sw.ok & ~meets).sum())
        lines.append(f"| {_constraint_text(c)} | {n_vio} |" + "".join(
            f" {'meets' if meets[sw.refs[k][0]] else 'violates'} |" for k, _ in refs))
    return lines


def _front_section(sw: _Sweep):
    rows = sw.front_order()
    lines = ["## The Pareto front", ""]
    if not len(rows):
        return lines + ["No design is feasible, so there is no front."]
    shown = rows[:FRONT_ROWS]
    more = f"; the first {len(shown)} below, the rest in `pareto.csv`" if len(rows) > len(shown) else ""
    lines += [f"{len(rows)} designs, best `{sw.metrics[0]}` first{more}.", "",
              "| # | design | " + " | ".join(f"`{v}`" for v in sw.varied) + (" | " if sw.varied else "")
              + " | ".join(f"`{m}`" for m in sw.metrics) + " |",
              "|---|---|" + "---|" * (len(sw.varied) + len(sw.metrics))]
    for n, i in enumerate(shown, 1):
        cells = [_fmt(sw.df[v].iloc[i]) for v in sw.varied] + [_fmt(x) for x in sw.values[i]]
        lines.append(f"| {n} | `{sw.ids[i]}` | " + " | ".join(cells) + " |")
    return lines


def _reference_section(sw: _Sweep):
    lines = ["## The references against the front", ""]
    fr = np.flatnonzero(sw.front & sw.finite)
    scale = sw.scale()
    scale_txt = ", ".join(f"{_fmt(s)} for `{m}`" for s, m in zip(scale, sw.metrics))
    for key, label in REFERENCES:
        if key not in sw.refs:
            lines.append(f"- **{label[0].upper() + label[1:]}**: not in the results.")
            continue
        i = sw.refs[key][0]
        p = sw.values[i]
        if sw.status[i] != "ok" or not np.all(np.isfinite(p)):
            lines.append(f"- **{label[0].upper() + label[1:]}** (`{sw.ids[i]}`): not ranked (status "
                         f"{sw.status[i]}, objectives {', '.join(_fmt(x) for x in p)}).")
            continue
        rank = rank_of(p, sw.values, sw.senses, sw.feasible)
        n_dom = int(dominated_by(p, sw.values, sw.senses, sw.feasible).sum())
        broken = [_constraint_text(c) for c, meets in zip(sw.constraints, sw.meets) if not meets[i]]
        note = f" It violates {', '.join(broken)}; ranked on its objectives alone." if broken else ""
        where = ("on the front (no feasible design dominates it)" if rank == 0 else
                 f"dominated by {n_dom} of the {int(sw.feasible.sum())} feasible designs")
        text = (f"- **{label[0].upper() + label[1:]}** (`{sw.ids[i]}`; "
                + ", ".join(f"`{m}` {_fmt(x)}" for m, x in zip(sw.metrics, p))
                + f"): dominance rank **{rank}** among the feasible designs (0 = on the front), {where}.{note}")
        if len(fr):
            d = distance_to_front(p, sw.values[fr], sw.senses, scale)
            j = fr[int(np.argmin(np.sum(((sw.values[fr] - p) / scale) ** 2, axis=1)))]
            text += (f" Normalised distance to the front: **{_fmt(d, 3)}** (objectives divided by {scale_txt}); "
                     f"the nearest front design is `{sw.ids[j]}` ("
                     + ", ".join(f"`{m}` {_fmt(x)}" for m, x in zip(sw.metrics, sw.values[j])) + ").")
        lines.append(text)
    return lines


def _where_section(sw: _Sweep):
    lines = ["## Where the front lies", ""]
    if not sw.front.any():
        return lines + ["No front."]
    lines += ["| quantity | front min | front max | feasible min | feasible max |", "|---|---|---|---|---|"]
    cols = [(f"`{m}`", sw.values[:, c]) for c, m in enumerate(sw.metrics)]
    cols += [(f"`{v}`", _numeric(sw.df[v])) for v in sw.varied if sw.numeric_varied[v]]
    for name, x in cols:
        f, a = x[sw.front & np.isfinite(x)], x[sw.feasible & np.isfinite(x)]
        rng = lambda y: (_fmt(np.min(y)), _fmt(np.max(y))) if len(y) else ("n/a", "n/a")
        lines.append(f"| {name} | {' | '.join(rng(f))} | {' | '.join(rng(a))} |")
    cats = [v for v in sw.varied if not sw.numeric_varied[v]]
    if cats:
        lines += ["", "| input | on the front | feasible designs |", "|---|---|---|"]
        for v in cats:
            lab = sw.df[v].astype(str).to_numpy()
            count = lambda m: ", ".join(f"{k} {n}" for k, n in sorted(Counter(lab[m]).items()))
            lines.append(f"| `{v}` | {count(sw.front)} | {count(sw.feasible)} |")
    return lines


def _stock_section(sw: _Sweep):
    """Which feasible designs beat the stock truck, on each objective and on the cycles' raw MPG, and by how much."""
    lines = ["## Against the stock truck", ""]
    if "conventional" not in sw.refs:
        return lines + ["The conventional truck is not in the results."]
    i = sw.refs["conventional"][0]
    n = int(sw.feasible.sum())
    rows = [(m, s) for m, s in zip(sw.metrics, sw.senses)]
    rows += [(m, "max") for m in ("udds.mpg_raw", "hwfet.mpg_raw") if m in sw.df.columns and m not in sw.metrics]
    lines += [f"Of the {n} feasible designs:", "", "| metric | stock truck | designs better | best design | best value | "
              "margin |", "|---|---|---|---|---|---|"]
    better_all = np.ones(len(sw.df), bool)
    for m, sense in rows:
        x = _numeric(sw.df[m])
        ref = x[i]
        sign = 1.0 if sense == "max" else -1.0
        better = sw.feasible & np.isfinite(x) & (sign * (x - ref) > 0.0)
        if m in sw.metrics:
            better_all &= better
        if not np.isfinite(ref):
            lines.append(f"| `{m}` | n/a | n/a | | | |")
            continue
        cand = np.flatnonzero(sw.feasible & np.isfinite(x))
        if len(cand):
            j = cand[int(np.argmax(sign * x[cand]))]
            lines.append(f"| `{m}` | {_fmt(ref)} | {int(better.sum())} | `{sw.ids[j]}` | {_fmt(x[j])} | "
                         f"{100 * (x[j] / ref - 1):+.1f} % |")
        else:
            lines.append(f"| `{m}` | {_fmt(ref)} | 0 | | | |")
    lines += ["", f"Designs better than the stock truck on every objective at once: **{int(better_all.sum())}**."]
    cats = [v for v in sw.varied if not sw.numeric_varied[v] or sw.df[v].nunique() <= 6]
    if cats and len(sw.metrics):
        m0, s0 = sw.metrics[0], sw.senses[0]
        x = _numeric(sw.df[m0])
        sign = 1.0 if s0 == "max" else -1.0
        better = sw.feasible & np.isfinite(x) & (sign * (x - x[i]) > 0.0)
        lines += ["", f"Designs better than the stock truck on `{m0}`, by input:", "",
                  "| input | value | feasible | better on " + f"`{m0}` |", "|---|---|---|---|"]
        for v in cats:
            lab = sw.df[v].astype(str).to_numpy()
            for val in sorted(set(lab[sw.is_design])):
                sel = lab == val
                lines.append(f"| `{v}` | {val} | {int((sw.feasible & sel).sum())} | {int((better & sel).sum())} |")
    return lines


def render_md(sw: _Sweep, figures: list[str], extra=()) -> str:
    objs = ", ".join(f"`{m}` ({s})" for m, s in zip(sw.metrics, sw.senses))
    lines = [f"# Design sweep `{sw.name}`", "",
             f"Generated by `python -m hydrojax.sweep`; every number below comes from `results.csv` of the same run. "
             f"{int(sw.is_design.sum())} designs varying {', '.join(f'`{v}`' for v in sw.varied) or 'nothing'}, "
             f"with the paper design and the conventional truck run beside them as references. Objectives: {objs}. "
             f"The Pareto front is the non-dominated set among the feasible designs: status ok, every constraint "
             f"met, every objective finite (SPEC §9).", ""]
    if sw.missing_varied:
        lines += [f"Varied inputs missing from the results: {', '.join(sw.missing_varied)}.", ""]
    lines += _status_section(sw) + [""] + _screen_section(sw) + _objectives_section(sw) + [""]
    lines += _front_section(sw) + [""]
    lines += _reference_section(sw) + [""] + _stock_section(sw) + [""] + _where_section(sw) + [""] + list(extra)
    lines += ["## Figures", ""]
    captions = {"pareto.png": "Pareto front: ok designs coloured by "
                + (f"`{sw.color_by}`" if sw.color_by else "one colour")
                + "; crosses violate a constraint, grey points did not run ok (designs without a value are not "
                  "drawn)" + ("; light grey: designs the screen did not re-run, at their quasi-static values"
                              if sw.screen else "")
                + "; the front is circled in red, the references are the star (paper) and the square "
                  "(conventional).",
                "effects.png": "Each objective against each varied input (ok designs; categorical inputs jittered); "
                               "the front circled in red, the paper design's value dashed.",
                "sensitivity.png": "Global sensitivity of each objective: the inputs ranked, with bootstrap "
                                   "intervals (section \"Global sensitivity\").",
                "pareto_dp.png": "The second front: the designs on their DP bounds (section \"The DP bound\"), "
                                 "coloured as above.",
                "control_gap.png": "The control gap of each cycle against each varied input: where the heuristic "
                                   "controller serves the hardware badly."}
    for f in figures:
        lines += [f"![{f[:-4]}]({f})", "", captions.get(f, ""), ""]
    return "\n".join(lines).rstrip() + "\n"




def _dp_sweep(results: pd.DataFrame, config: dict):
    """The sweep ranked on its DP bounds (:func:`dp_config`; scenarios.optimal), or ``None``."""
    dp_cfg = dp_config(config, results.columns)
    return None if dp_cfg is None else _Sweep(results, dp_cfg, None)


def write_page(out_dir, results: pd.DataFrame, config: dict, pareto_mask=None, indices=None) -> str:
    """Write ``report.html`` alone (as :func:`write_report` does; ``show --front`` re-writes it to link the front's
    histories once drawn)."""
    return write_html(out_dir, _Sweep(results, config, pareto_mask), indices, config.get("sensitivity"),
                      _dp_sweep(results, config))


def write_report(out_dir, results: pd.DataFrame, config: dict, pareto_mask=None, indices=None) -> list[str]:
    """Write ``pareto.png``, ``effects.png`` (when something is varied), ``sensitivity.png`` (with ``indices``),
    ``report.md`` and ``report.html`` (:mod:`hydrojax.sweep.html`) into ``out_dir``; return their file names
    (figures first). ``pareto_mask``: bool per row of
    ``results`` (front rows), or ``None`` to compute it here with :func:`hydrojax.sweep.pareto.non_dominated` over
    the feasible designs. ``indices``: :func:`hydrojax.sweep.sensitivity.analyze`'s table, with ``config``'s
    ``sensitivity`` (its kind) and ``confidence``."""
    os.makedirs(out_dir, exist_ok=True)
    sw = _Sweep(results, config, pareto_mask)
    figures = [_pareto_figure(out_dir, sw)]
    if sw.varied:
        figures.append(_effects_figure(out_dir, sw))
    extra = []
    dp = _dp_sweep(results, config)
    if dp is not None:                                          # scenarios.optimal: the DP bound's front and gap
        figures.append(_pareto_figure(out_dir, dp, "pareto_dp.png", " (DP bound)"))
        if _gap_columns(sw):
            figures.append(_control_gap_figure(out_dir, sw))
        extra = _dp_section(sw, dp) + [""]
    if indices is not None:
        kind, level = config["sensitivity"], config["confidence"]
        figures.append(sensitivity.figure(out_dir, indices, kind, sw.name, level))
        extra = extra + sensitivity.section(indices, kind, level)
    _write_atomic(os.path.join(out_dir, "report.md"), render_md(sw, figures, extra))
    page = write_html(out_dir, sw, indices, config.get("sensitivity"), dp)
    return figures + ["report.md", page]
