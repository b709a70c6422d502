"""Global sensitivity of a sweep's objectives (``[analysis] sensitivity``), sampled and analysed by SALib.

Every varied input is a factor, uniform over its range: a ``variations.ranges`` entry over ``[lo, hi]``, a ``grid`` or
``choices`` entry over its listed values with equal weight (the unit coordinate ``u`` picks value
``floor(u * n)``). Factors are not crossed as in an ordinary sweep: the sample is SALib's, in the unit cube, and
``variations.samples`` is its base size.

- ``"sobol"``: Saltelli's scheme (``SALib.sample.sobol``, a scrambled Sobol' sequence): N base samples, each a block
  of k + 2 designs for k factors (no second-order indices). ``SALib.analyze.sobol`` gives the
  first-order index S1 (the share of the output's variance the factor explains alone) and the total index ST (alone
  and in every interaction) with bootstrap confidence intervals. Sobol' (2001), Saltelli et al. (2010).
- ``"morris"``: N one-at-a-time trajectories of k + 1 designs on a ``levels``-level grid (``SALib.sample.morris``);
  mu* (the mean absolute elementary effect: the output change per whole range of the factor, its values' positions
  in [0, 1]), mu (signed) and sigma (their spread: interaction or curvature), with a bootstrap interval on mu*,
  computed as ``SALib.analyze.morris`` does but over each step's real change of position (:func:`_morris`).
  Morris (1991), Campolongo et al. (2007).

A design without a value of a metric (:func:`valid`: not finite, diverged or out of bounds in that metric's
scenarios) drops its whole block (sobol) or trajectory (morris) from that metric's analysis, so the estimators keep
their structure; the indices are then those of the kept blocks' region, and the report says how many were dropped.
A metric that is infinite over part of the space (0-60 where a design's top speed is under 60 mph) is better
analysed through one defined everywhere (0-30). Indices are of each objective's value
over the whole sampled space, constraints ignored: filtering on a constraint would make the factors dependent.
"""
from __future__ import annotations

import functools
import os

import numpy as np
import pandas as pd

from ..fileio import pyplot, save_figure
from ..metrics import FLAGS

KINDS = ("sobol", "morris")
SOBOL_COLUMNS = ("metric", "input", "rank", "S1", "S1_conf", "ST", "ST_conf", "used", "total")
MORRIS_COLUMNS = ("metric", "input", "rank", "mu_star", "mu_star_conf", "mu", "sigma", "used", "total")


def factors(cfg) -> list[str]:
    """The factors in sample-column order: the ranges, the grid, then the choices (each sorted by key)."""
    return sorted(cfg.ranges) + sorted(cfg.grid) + sorted(cfg.choices)


def _problem(k: int) -> dict:
    return dict(num_vars=k, names=[f"x{i}" for i in range(k)], bounds=[[0.0, 1.0]] * k)


def block(cfg) -> int:
    """Designs per sobol base sample or morris trajectory."""
    k = len(factors(cfg))
    return k + 1 if cfg.sensitivity == "morris" else k + 2


def count(cfg) -> int:
    return cfg.samples * block(cfg)


@functools.lru_cache(maxsize=2)
def _unit(kind, n, k, levels, seed):
    from SALib.sample import morris, sobol  # heavy: SALib only for a sensitivity sweep
    p = _problem(k)
    u = (morris.sample(p, n, num_levels=levels, seed=seed) if kind == "morris"
         else sobol.sample(p, n, calc_second_order=False, seed=seed))
    u.flags.writeable = False
    return u


def unit_sample(cfg) -> np.ndarray:
    """The whole sample in [0, 1]^k, one row per design (cached per process, like the qmc samples)."""
    return _unit(cfg.sensitivity, cfg.samples, len(factors(cfg)), cfg.levels, cfg.seed)


def variations(cfg, lo: int, hi: int) -> list[dict]:
    """Designs lo..hi of a sensitivity sweep as variation dicts (dotted path or choice -> value)."""
    names = factors(cfg)
    out = []
    for row in unit_sample(cfg)[lo:hi]:
        v = {}
        for name, u in zip(names, row):
            if name in cfg.ranges:
                a, b = cfg.ranges[name]
                v[name] = a + float(u) * (b - a)
            else:
                values = cfg.grid.get(name, cfg.choices.get(name))
                v[name] = values[min(int(u * len(values)), len(values) - 1)]      # u = 1 (morris) is the last
        out.append(v)
    return out


def positions(cfg) -> np.ndarray:
    """Each design's factor values as positions in their ranges, in [0, 1]: a range's unit coordinate, a listed
    value's index over (count - 1)."""
    u = np.array(unit_sample(cfg), float)
    for j, name in enumerate(factors(cfg)):
        if name not in cfg.ranges:
            n = len(cfg.grid.get(name, cfg.choices.get(name)))
            u[:, j] = np.minimum(np.floor(u[:, j] * n), n - 1) / max(n - 1, 1)
    return u


def _morris(x, y, size, resamples, confidence, seed) -> dict:
    """Morris's statistics of trajectories of ``size`` rows: each step's elementary effect is the output change over
    the moved factor's change *of position* (:func:`positions`). SALib's ``morris.analyze`` divides by the lattice
    step instead, which is the position change of a range but not of a listed value (a two-valued choice moves a
    whole range on a step of 2/3); its statistics otherwise (sigma with ddof 1, mu*'s interval from the normal
    quantile times the bootstrap spread of the resampled mean)."""
    from scipy.stats import norm  # heavy: scipy.stats only for mu*'s interval
    dx, dy = np.diff(x.reshape(-1, size, x.shape[1]), axis=1), np.diff(y.reshape(-1, size), axis=1)
    moved = np.argmax(np.abs(dx), axis=2)                              # one factor per step
    step = np.take_along_axis(dx, moved[..., None], axis=2)[..., 0]
    ee = [(dy / step)[moved == j] for j in range(x.shape[1])]         # each factor's effects, one per trajectory
    rng = np.random.default_rng(seed)
    boot = [np.abs(e)[rng.integers(0, len(e), (resamples, len(e)))].mean(axis=1) for e in ee]
    return dict(mu_star=np.array([np.abs(e).mean() for e in ee]),
                mu_star_conf=norm.ppf(0.5 + confidence / 2) * np.array([b.std(ddof=1) for b in boot]),
                mu=np.array([e.mean() for e in ee]), sigma=np.array([e.std(ddof=1) if len(e) > 1 else np.nan
                                                                        for e in ee]))


def valid(designs: pd.DataFrame, metric: str) -> np.ndarray:
    """Rows whose ``metric`` is a result: finite, and every scenario it comes from (``combined``: udds and hwfet)
    neither diverged nor left the physical bounds (``<scenario>.flags``). A design that could not follow a trace or
    reach 60 mph keeps its other scenarios' values; a rule-breaking design has none."""
    y = pd.to_numeric(designs[metric], errors="coerce").to_numpy(float)
    ok = np.isfinite(y) & (designs["status"] != "invalid").to_numpy()
    scen = metric.split(".")[0]
    for s in ("udds", "hwfet") if scen == "combined" else (scen,):
        if f"{s}.flags" in designs:
            flags = pd.to_numeric(designs[f"{s}.flags"], errors="coerce").fillna(FLAGS["nan_inf"]).astype(int)
            ok &= (flags.to_numpy() & (FLAGS["nan_inf"] | FLAGS["out_of_bounds"])) == 0
    return ok


def analyze(cfg, results: pd.DataFrame, metrics=None, resamples=None) -> pd.DataFrame:
    """The indices of each metric (default: the objectives) from a finished sweep's rows (``results.csv``: the
    ``design`` rows, by ``design_id``), one row per metric and factor, ranked by ST (sobol) or mu* (morris)
    within each metric. Columns :data:`SOBOL_COLUMNS` or :data:`MORRIS_COLUMNS`; ``used`` / ``total`` count the
    blocks or trajectories with a value for every design."""
    from SALib.analyze import sobol  # heavy: SALib only for a sensitivity sweep
    metrics = metrics or cfg.analysis_metrics or [o["metric"] for o in cfg.objectives]
    names, n, size = factors(cfg), count(cfg), block(cfg)
    designs = results[results["kind"] == "design"]
    index = designs["design_id"].astype(str).str[1:].astype(int)          # runner.design_id's inverse
    designs = designs.set_index(index.to_numpy())
    missing = sorted(set(range(n)) - set(designs.index))
    if missing:
        raise ValueError(f"sensitivity: {len(missing)} of the {n} designs have no row (e.g. design {missing[0]}): "
                         f"the sweep is not finished")
    ids = np.arange(n)
    designs = designs.loc[ids]
    rows = []
    for m in metrics:
        y = pd.to_numeric(designs[m], errors="coerce").to_numpy(float)
        good = valid(designs, m).reshape(-1, size).all(axis=1)
        keep = np.repeat(good, size)
        used = int(good.sum())
        base = dict(metric=m, used=used, total=cfg.samples)
        p = _problem(len(names))
        if used < 2 or np.ptp(y[keep]) == 0.0:     # no variance to share out
            rows += [dict(base, input=f) for f in names]
            continue
        opts = dict(num_resamples=resamples or cfg.resamples, conf_level=cfg.confidence, seed=cfg.seed)
        if cfg.sensitivity == "sobol":
            s = sobol.analyze(p, y[keep], calc_second_order=False, **opts)
            rows += [dict(base, input=f, S1=s["S1"][j], S1_conf=s["S1_conf"][j], ST=s["ST"][j],
                          ST_conf=s["ST_conf"][j]) for j, f in enumerate(names)]
        else:
            s = _morris(positions(cfg)[keep], y[keep], size, opts["num_resamples"], cfg.confidence, cfg.seed)
            rows += [dict(base, input=f, **{c: s[c][j] for c in s}) for j, f in enumerate(names)]
    cols = list(SOBOL_COLUMNS if cfg.sensitivity == "sobol" else MORRIS_COLUMNS)
    table = pd.DataFrame(rows).reindex(columns=cols)
    key = "ST" if cfg.sensitivity == "sobol" else "mu_star"
    table["rank"] = table.groupby("metric", sort=False)[key].rank(ascending=False, method="first")
    table = table.sort_values(["metric", "rank"], key=lambda c: c.map({m: i for i, m in enumerate(metrics)})
                              if c.name == "metric" else c, kind="stable")
    return table.astype({"rank": "Int64"}).reset_index(drop=True)


def _fmt(x) -> str:
    return "-" if not np.isfinite(x) else f"{x:.3f}" if abs(x) >= 1e-3 or x == 0 else f"{x:.2e}"


def figure(out_dir: str, table: pd.DataFrame, kind: str, name: str, confidence: float) -> str:
    """``sensitivity.png``: per metric, the factors ranked by ST (sobol: ST and S1 bars) or mu* (morris: mu* and
    sigma bars), with the bootstrap intervals."""
    plt = pyplot()
    metrics = list(dict.fromkeys(table["metric"]))
    k = int(table["input"].nunique())
    ncols = min(3, len(metrics))
    nrows = -(-len(metrics) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.6 * ncols, (0.9 + 0.38 * k) * nrows), squeeze=False)
    for ax in axes.flat[len(metrics):]:
        ax.axis("off")
    a, b = (("ST", "S1"), ("mu_star", "sigma"))[kind == "morris"]
    labels = dict(ST="total index ST", S1="first-order index S1", mu_star="mu* (per whole range)", sigma="sigma")
    for ax, m in zip(axes.flat, metrics):
        t = table[table["metric"] == m].sort_values("rank", ascending=False)    # the most important on top
        pos = np.arange(len(t))
        ax.barh(pos + 0.2, t[a].astype(float), 0.4, xerr=t[f"{a}_conf"].astype(float), color="C0",
                label=labels[a], error_kw=dict(lw=0.8, capsize=2))
        ax.barh(pos - 0.2, t[b].astype(float), 0.4, xerr=t[f"{b}_conf"].astype(float) if f"{b}_conf" in t else None,
                color="C1", label=labels[b], error_kw=dict(lw=0.8, capsize=2))
        ax.set_yticks(pos)
        ax.set_yticklabels(t["input"], fontsize=8)
        ax.set_title(m, fontsize=9)
        ax.axvline(0.0, color="0.3", lw=0.6)
        ax.grid(axis="x", alpha=0.3)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{name}: global sensitivity ({'Sobol' if kind == 'sobol' else 'Morris'}, SALib; bars "
                 f"{confidence:.0%} bootstrap intervals)", fontsize=10)
    fig.tight_layout()
    path = os.path.join(out_dir, "sensitivity.png")
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return os.path.basename(path)


def section(table: pd.DataFrame, kind: str, confidence: float) -> list[str]:
    """The report's "Global sensitivity" section: per metric the ranked table and what it says, from ``table``."""
    sobol = kind == "sobol"
    lines = ["## Global sensitivity", "",
             ("Sobol' indices (SALib, Saltelli sampling): S1 is the share of the metric's variance an input explains "
              "alone, ST alone and through every interaction; ST - S1 is the interaction share. " if sobol else
              "Morris elementary effects (SALib's trajectories; each effect over the step's change of the input's "
              "position in its range): mu* is the mean absolute change of the metric per whole range of the input; "
              "sigma is the effects' spread (interactions or curvature); mu is signed. ")
             + f"Intervals: {confidence:.0%} bootstrap half-widths (`sensitivity.csv` has every value). Every varied "
               "input is a factor, uniform over its range or its listed values; constraints are ignored (the "
               "indices describe the metric over the whole sampled space). The indices are shares of the variance "
               "over these ranges: widening an input's range raises its share.", ""]
    for m, t in table.groupby("metric", sort=False):
        used, total = int(t["used"].iloc[0]), int(t["total"].iloc[0])
        unit = "base samples" if sobol else "trajectories"
        lines += [f"### `{m}`", ""]
        if used < total:
            lines += [f"{total - used} of {total} {unit} dropped: a design in each has no value of this metric "
                      f"(not finite, diverged or out of bounds). The indices are those of the kept {unit}' region"
                      + (", which is not the whole sampled space: read them with care." if total - used > 0.1 * total
                         else "."), ""]
        key = "ST" if sobol else "mu_star"
        vals = t[key].astype(float).to_numpy()
        if not np.isfinite(vals).any():
            lines += ["No index: the metric does not vary over the sample (or too few designs ran ok).", ""]
            continue
        if sobol:
            s1 = float(np.nansum(t["S1"].astype(float)))
            lines += [f"The first-order indices sum to {s1:.2f}"
                      + (" (over 1 by the estimators' error: the inputs act mostly alone)" if s1 > 1.0 else
                         " (the inputs act mostly alone)" if s1 >= 0.8 else
                         f" (interactions carry about {1 - s1:.0%} of the variance)")
                      + f"; the largest total index is `{t['input'].iloc[0]}`'s ({t['ST'].iloc[0]:.3f}). "
                      "Inputs whose ST interval reaches zero are not distinguishable from "
                      f"no effect at this sample size: "
                      + (", ".join(f"`{i}`" for i, s, c in zip(t["input"], t["ST"], t["ST_conf"]) if s - c <= 0)
                         or "none") + ".", "",
                      "| rank | input | S1 | ± | ST | ± |", "|---:|---|---:|---:|---:|---:|"]
            lines += [f"| {r} | `{i}` | {_fmt(a)} | {_fmt(b)} | {_fmt(c)} | {_fmt(d)} |"
                      for r, i, a, b, c, d in zip(t["rank"], t["input"], t["S1"], t["S1_conf"], t["ST"], t["ST_conf"])]
        else:
            lines += [f"The largest mu* is `{t['input'].iloc[0]}`'s ({_fmt(t['mu_star'].iloc[0])} per whole range).",
                      "", "| rank | input | mu* | ± | mu | sigma |", "|---:|---|---:|---:|---:|---:|"]
            lines += [f"| {r} | `{i}` | {_fmt(a)} | {_fmt(b)} | {_fmt(c)} | {_fmt(d)} |"
                      for r, i, a, b, c, d in zip(t["rank"], t["input"], t["mu_star"], t["mu_star_conf"], t["mu"],
                                                  t["sigma"])]
        lines += [""]
    return lines
