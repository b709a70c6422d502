"""The tuning report: gains.toml, the criteria table before/after, the loss curve, the responses and report.md.

Everything here is numpy/pandas/matplotlib on results already computed (no simulation), so a report can be
rewritten from them.
"""
from __future__ import annotations

import json

import jax
import numpy as np
import pandas as pd

from ..fileio import pyplot, save_figure, write_atomic
from ..simulate import maneuver_metrics

__all__ = ["criteria_frame", "gains_toml", "write_loss_curve", "write_responses", "write_report_md", "dump_json"]


def dump_json(path, obj):
    write_atomic(path, json.dumps(obj, indent=1, sort_keys=True, default=_json_default))


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def criteria_frame(loss, aux, rows, design_ids, which: str, tuning: bool) -> pd.DataFrame:
    """One row per (design, run): the run's inputs, its loss and terms, and the exact FMVSS 126 criteria from the
    in-graph monitor (the same definitions and numbers as ``simulate``'s maneuver metrics)."""
    frames = []
    for i, d in enumerate(design_ids):
        result = jax.tree_util.tree_map(lambda x: np.asarray(x)[i], aux["result"])
        result = result.replace(**{k: np.asarray(getattr(result, k), np.float64)      # the monitors keep their dtype
                                   for k in ("steer_amp", "ref_amp", "v0", "gvwr", "finite")})
        m = maneuver_metrics(result)
        f = pd.DataFrame(rows)
        f.insert(0, "design", d)
        f["set"] = "tuning" if tuning else "holdout"
        f["gains"] = which
        f["loss"] = loss[i]
        for k, v in aux["terms"].items():
            f[f"term_{k}"] = np.asarray(v[i], np.float64)
        for k in ("yaw_ratio_1s", "yaw_ratio_175s", "lateral_disp_m", "yaw_stable", "pass", "peak_side_slip_deg",
                  "speed_loss_kmh", "mz_cmd_max_knm", "yaw_peak_rad_s"):
            f[k] = np.asarray(m[k])
        f["finite"] = np.asarray(result.finite) > 0.5
        frames.append(f)
    return pd.concat(frames, ignore_index=True)


def gains_toml(paths, gains, header_lines, per_design=None) -> str:
    """A TOML file a sweep config can ``include``: ``[base]`` holds the (first) design's tuned gains; with several
    designs, ``[tuned]`` lists every design's (ignored by includes, for reference and per-design use)."""
    lines = [f"# {h}" for h in header_lines]
    lines += ["[base]"]
    lines += [f'"{p}" = {_num(g)}' for p, g in zip(paths, gains[0])]
    if per_design is not None and len(gains) > 1:
        lines += ["", "# every design's tuned gains (design order of the tuning config's [designs] lists)", "[tuned]"]
        for k, v in per_design.items():
            lines.append(f'"{k}" = [{", ".join(_num(x) for x in v)}]')
        for j, p in enumerate(paths):
            lines.append(f'"{p}" = [{", ".join(_num(x) for x in gains[:, j])}]')
    return "\n".join(lines) + "\n"


def _num(x):
    x = float(x)
    return repr(round(x, 6 - int(np.floor(np.log10(abs(x)))) if x != 0 else 0)) if np.isfinite(x) else "nan"


def write_loss_curve(path, result, search, cost_ratio, k_runs):
    """Loss per iteration (left) and best loss against compute in forward-run equivalents (right: gradient steps
    at ``cost_ratio`` forward batches each, the random search at one per sample)."""
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    n_it, n_d = result.loss.shape
    for d in range(n_d):
        ax[0].plot(np.arange(n_it), result.loss[:, d], "o-", ms=3, label=f"design {d}")
        best = np.fmin.accumulate(result.loss[:, d])
        ax[1].plot((np.arange(n_it) + 1) * cost_ratio * k_runs, best, "-", label=f"gradient, design {d}")
        if search is not None:
            ax[1].plot((np.arange(search.loss.shape[0]) + 1) * k_runs, search.best_so_far[:, d], "--",
                       label=f"random search, design {d}")
    ax[0].set_xlabel("iteration")
    ax[0].set_ylabel("tuning-batch loss")
    ax[0].set_title("Adam on the tuning batch")
    ax[1].set_xscale("log")
    ax[1].set_xlabel("compute, forward-run equivalents (maneuvers)")
    ax[1].set_ylabel("best loss so far")
    ax[1].set_title(f"gradient step = {cost_ratio:.1f} forward runs per maneuver")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def write_responses(path, t, before, after, labels, t_cos):
    """Yaw rate (and its reference) before/after tuning for a few runs: ``before``/``after`` are dicts of logged
    arrays (n_runs, n_samples)."""
    plt = pyplot()
    n = len(labels)
    cols = min(n, 3)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    for j, lab in enumerate(labels):
        a = axes[j // cols][j % cols]
        a.plot(t, before["yaw_ref"][j], color="0.6", lw=0.8, label="reference")
        a.plot(t, before["yaw_rate"][j], "--", color="tab:red", lw=1.2, label="default gains")
        a.plot(t, after["yaw_rate"][j], color="tab:blue", lw=1.2, label="tuned gains")
        for dt_ in (1.0, 1.75):
            a.axvline(t_cos + dt_, color="0.8", lw=0.6)
        a.set_title(lab, fontsize=8)
        a.set_xlabel("t, s")
        a.set_ylabel("yaw rate, rad/s")
        a.grid(alpha=0.3)
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def _md_table(df: pd.DataFrame, floatfmt="{:.4g}") -> str:
    cols = list(df.columns)
    out = ["| " + " | ".join(str(c) for c in cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        cells = []
        for c in cols:
            v = r[c]
            if isinstance(v, (float, np.floating)):
                cells.append(floatfmt.format(v))
            else:
                cells.append(str(v))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def write_report_md(path, sections: list[tuple[str, str | pd.DataFrame]]):
    parts = []
    for title, body in sections:
        parts.append(f"## {title}\n" if title else "")
        parts.append(_md_table(body) if isinstance(body, pd.DataFrame) else body)
        parts.append("")
    write_atomic(path, "\n".join(parts).strip() + "\n")
