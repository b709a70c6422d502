"""Pareto dominance over a sweep's objectives: the non-dominated front, dominance ranks, distance to the front.

Conventions shared by every function here:

- ``values`` is an ``(n, k)`` array, one row per design and one column per objective; ``senses`` gives ``"max"`` or
  ``"min"`` per column. Internally every column is turned into a minimisation (``"max"`` columns negated).
- Row ``j`` *dominates* row ``i`` when it is at least as good in every objective and strictly better in at least one.
  Identical rows never dominate each other, so duplicates share their fate (all on the front, or all off it).
- ``feasible`` is an optional boolean ``(n,)`` mask (the constraints). A row that is infeasible, or has NaN or +-inf in
  any objective, is *ineligible*: it is never on the front, never dominates, and gets rank -1.

Cost: k = 2 uses a sort-and-sweep, O(n log n); k != 2 a blockwise cull in lexicographic order against the front found
so far, O(n |front| k) vectorised: 0.05 s for 50 000 random points in 3 objectives, about 7 s in the worst case where
all 50 000 are on the front. ``dominance_rank`` is O(n log n) for k = 2 (0.1 s at 50 000) and peels fronts for k != 2
(about 5 s for 50 000 random points in 3 objectives); ``rank_of`` ranks one point from its dominators alone.
"""
from __future__ import annotations

import bisect
from typing import Sequence

import numpy as np

_BLOCK = 512          # rows per block in the k != 2 cull
_CHUNK = 1024         # front rows compared at once: (block x chunk) boolean work arrays stay under 1 MB


def _as_min(values, senses):
    """``values`` as a float ``(n, k)`` minimisation problem (``"max"`` columns negated, -0.0 folded to 0.0)."""
    v = np.asarray(values, dtype=float)
    if v.ndim == 1:
        v = v[:, None]
    if v.ndim != 2:
        raise ValueError(f"values must be an (n, k) array, got shape {v.shape}")
    senses = [senses] if isinstance(senses, str) else list(senses)
    if len(senses) != v.shape[1]:
        raise ValueError(f"{len(senses)} senses for {v.shape[1]} objective columns")
    sign = np.empty(len(senses))
    for c, s in enumerate(senses):
        if s not in ("max", "min"):
            raise ValueError(f"sense {c} is {s!r}; expected 'max' or 'min'")
        sign[c] = -1.0 if s == "max" else 1.0
    return v * sign + 0.0


def _eligible(v, feasible):
    ok = np.all(np.isfinite(v), axis=1)
    if feasible is not None:
        f = np.asarray(feasible, dtype=bool).reshape(-1)
        if f.shape[0] != v.shape[0]:
            raise ValueError(f"feasible has {f.shape[0]} entries for {v.shape[0]} rows")
        ok &= f
    return ok


def _dominated_by_any(x, f):
    """(len(x),) bool: row i of ``x`` is dominated by some row of ``f`` (both minimisation arrays). ``f`` is taken in
    chunks, and rows already found dominated drop out of the later chunks."""
    out = np.zeros(len(x), dtype=bool)
    left = np.arange(len(x))
    for lo in range(0, len(f), _CHUNK):
        if not len(left):
            break
        fc, xs = f[lo:lo + _CHUNK], x[left]
        le = np.ones((len(xs), len(fc)), dtype=bool)
        lt = np.zeros((len(xs), len(fc)), dtype=bool)
        for c in range(x.shape[1]):
            a, b = xs[:, c][:, None], fc[:, c][None, :]
            le &= b <= a
            lt |= b < a
        hit = np.any(le & lt, axis=1)
        out[left[hit]] = True
        left = left[~hit]
    return out


def _lex_order(v):
    """Lexicographic order of the rows (first column primary): a dominating row always sorts before the row it
    dominates."""
    return np.lexsort(tuple(v[:, c] for c in range(v.shape[1] - 1, -1, -1)))


def _front_2d(v):
    order = _lex_order(v)
    a, b = v[order, 0], v[order, 1]
    m = len(a)
    new = np.ones(m, dtype=bool)
    new[1:] = (a[1:] != a[:-1]) | (b[1:] != b[:-1])
    start = np.maximum.accumulate(np.where(new, np.arange(m), 0))      # first index of each run of identical rows
    run_min = np.minimum.accumulate(b)
    before = np.where(start > 0, run_min[np.maximum(start - 1, 0)], np.inf)
    # any earlier distinct row has a <= a_i and, if a ties, b < b_i; so it dominates i exactly when its b <= b_i
    out = np.empty(m, dtype=bool)
    out[order] = ~(before <= b)
    return out


def _front_cull(v):
    order = _lex_order(v)
    s = v[order]
    keep = np.zeros(len(s), dtype=bool)
    front = np.empty((0, v.shape[1]))
    for lo in range(0, len(s), _BLOCK):
        x = s[lo:lo + _BLOCK]
        # every dominator of a row sorts before it, and every dominated earlier row has a dominator on the front found
        # so far (transitivity): the earlier front, then the block's survivors among themselves, are all that need
        # checking (a block row the front dominates only dominates rows the front dominates too)
        k = ~_dominated_by_any(x, front)
        k[k] = ~_dominated_by_any(x[k], x[k])
        keep[lo:lo + len(x)] = k
        front = np.concatenate([front, x[k]])
    out = np.empty(len(s), dtype=bool)
    out[order] = keep
    return out


def _front(v):
    if len(v) == 0:
        return np.zeros(0, dtype=bool)
    return _front_2d(v) if v.shape[1] == 2 else _front_cull(v)


def non_dominated(values, senses: Sequence[str], feasible=None) -> np.ndarray:
    """Boolean ``(n,)`` mask of the Pareto front: eligible rows that no eligible row dominates.

    values: ``(n, k)`` objective values; senses: ``"max"`` / ``"min"`` per column; feasible: optional ``(n,)`` mask.
    Rows that are infeasible or hold NaN / inf in an objective are never on the front and never dominate.
    """
    v = _as_min(values, senses)
    ok = _eligible(v, feasible)
    out = np.zeros(len(v), dtype=bool)
    out[ok] = _front(v[ok])
    return out


def _rank_2d(v):
    order = _lex_order(v)
    a, b = v[order, 0], v[order, 1]
    ranks = np.empty(len(a), dtype=np.int64)
    best = []       # best[r]: smallest b among the rows of rank r so far; non-decreasing in r
    i = 0
    while i < len(a):
        j = i + 1
        while j < len(a) and a[j] == a[i] and b[j] == b[i]:
            j += 1                                   # identical rows: same rank, and they must not see each other
        r = bisect.bisect_right(best, b[i])          # ranks whose best row has b <= b_i all hold a dominator of i
        if r == len(best):
            best.append(b[i])
        else:
            best[r] = b[i]
        ranks[i:j] = r
        i = j
    out = np.empty(len(a), dtype=np.int64)
    out[order] = ranks
    return out


def _rank_peel(v):
    ranks = np.full(len(v), -1, dtype=np.int64)
    left = np.arange(len(v))
    r = 0
    while len(left):
        f = _front(v[left])
        ranks[left[f]] = r
        left = left[~f]
        r += 1
    return ranks


def dominance_rank(values, senses: Sequence[str], feasible=None) -> np.ndarray:
    """Integer ``(n,)`` non-dominated-sorting rank: 0 = the front, 1 = the front once rank 0 is removed, ...;
    -1 for ineligible rows (infeasible, NaN or inf). Equivalently, the length of the longest chain of eligible rows
    dominating each row."""
    v = _as_min(values, senses)
    ok = _eligible(v, feasible)
    out = np.full(len(v), -1, dtype=np.int64)
    if ok.any():
        out[ok] = _rank_2d(v[ok]) if v.shape[1] == 2 else _rank_peel(v[ok])
    return out


def dominated_by(point, values, senses: Sequence[str], feasible=None) -> np.ndarray:
    """Boolean ``(n,)`` mask of the eligible rows of ``values`` that dominate ``point`` (a ``(k,)`` objective
    vector; none do when it holds NaN)."""
    v = _as_min(values, senses)
    p = _as_min(np.reshape(np.asarray(point, dtype=float), (1, -1)), senses)
    ok = _eligible(v, feasible)
    out = np.zeros(len(v), dtype=bool)
    if np.all(np.isfinite(p)):
        le = np.all(v[ok] <= p, axis=1)
        lt = np.any(v[ok] < p, axis=1)
        out[ok] = le & lt
    return out


def rank_of(point, values, senses: Sequence[str], feasible=None) -> int:
    """The rank ``point`` would get if added to the eligible rows of ``values`` (0: it would be on the front).
    Only the rows dominating it matter, so this is cheap even when ranking all of ``values`` is not. -1 when the
    point holds NaN or inf."""
    p = np.asarray(point, dtype=float).reshape(-1)
    if not np.all(np.isfinite(p)):
        return -1
    dom = dominated_by(p, values, senses, feasible)
    if not dom.any():
        return 0
    v = np.asarray(values, dtype=float)
    v = v[:, None] if v.ndim == 1 else v
    return int(dominance_rank(v[dom], senses).max()) + 1


def distance_to_front(point, front_values, senses: Sequence[str], scale=None) -> float:
    """Smallest Euclidean distance from ``point`` to the rows of ``front_values``, every objective divided by
    ``scale`` (``(k,)``; default: the front's range per objective). Scale entries that are zero or not finite count
    as 1, so a single-point front still gives a distance in the objectives' own units. 0 for a point on the front;
    NaN for an empty front or a point holding NaN / inf. ``senses`` only checks the column count: the distance does
    not depend on the direction of improvement."""
    f = _as_min(front_values, senses)
    p = _as_min(np.reshape(np.asarray(point, dtype=float), (1, -1)), senses)[0]
    f = f[np.all(np.isfinite(f), axis=1)]
    if len(f) == 0 or not np.all(np.isfinite(p)):
        return float("nan")
    s = np.ptp(f, axis=0) if scale is None else np.abs(np.asarray(scale, dtype=float).reshape(-1))
    if s.shape != p.shape:
        raise ValueError(f"scale has {s.size} entries for {p.size} objectives")
    s = np.where(np.isfinite(s) & (s > 0), s, 1.0)
    return float(np.sqrt(np.min(np.sum(((f - p) / s) ** 2, axis=1))))


def dominance_gap(points, front_values, senses: Sequence[str]) -> np.ndarray:
    """``(n,)``: how far each row of ``points`` is from being on the front of ``front_values``, as the smallest
    improvement of every objective at once (each divided by the front's range; a zero or non-finite range counts
    as 1) that leaves it dominated by no front row: the additive epsilon indicator of the point against the front
    (Zitzler et al., IEEE TEC 7(2), 2003), ``max over front rows f of min over objectives (p - f)``, 0 on the
    front. Unlike :func:`distance_to_front` it is small for a point that trails a front row in one objective only,
    however far it lies from that row in the others: a model error of a few tenths of a per cent in that one
    objective can put it on the front."""
    f = _as_min(front_values, senses)
    p = _as_min(np.atleast_2d(np.asarray(points, dtype=float)), senses)
    f = f[np.all(np.isfinite(f), axis=1)]
    s = np.ptp(f, axis=0) if len(f) else np.ones(p.shape[1])
    s = np.where(np.isfinite(s) & (s > 0), s, 1.0)
    gap = np.max(np.min((p[:, None, :] - f[None, :, :]) / s, axis=2), axis=1, initial=-np.inf)
    return np.maximum(gap, 0.0)


def screen_selection(values, senses: Sequence[str], feasible=None, neighbours: int = 0) -> np.ndarray:
    """Boolean ``(n,)`` mask of what a screen re-runs at full fidelity: the front of ``values`` plus the
    ``neighbours`` eligible rows off the front nearest to being on it (:func:`dominance_gap`; ties by row order).
    Rows that cannot be on the front (ineligible) are never picked."""
    front = non_dominated(values, senses, feasible)
    chosen = front.copy()
    if neighbours > 0 and front.any():
        v = np.asarray(values, dtype=float)
        rows = np.flatnonzero(_eligible(_as_min(v, senses), feasible) & ~front)
        gap = dominance_gap(v[rows], v[front], senses)
        chosen[rows[np.argsort(gap, kind="stable")[:neighbours]]] = True
    return chosen
