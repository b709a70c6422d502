"""Pareto dominance (hydrojax.sweep.pareto) against a brute-force O(n^2) Python reference: random points (several
seeds, k = 2 and 3, mixed senses), ties (duplicated points, equal values in one objective), feasibility masks, NaN
and inf, dominance ranks and the distance to the front. Exact comparisons: both sides compare the same floats."""
import math

import numpy as np
import pytest

from hydrojax.sweep.pareto import distance_to_front, dominance_rank, dominated_by, non_dominated, rank_of


def _dominates(a, b, senses):
    better = [(x > y) if s == "max" else (x < y) for x, y, s in zip(a, b, senses)]
    worse = [(x < y) if s == "max" else (x > y) for x, y, s in zip(a, b, senses)]
    return not any(worse) and any(better)


def _eligible(values, feasible):
    return [(feasible is None or bool(feasible[i])) and all(math.isfinite(x) for x in values[i])
            for i in range(len(values))]


def brute_front(values, senses, feasible=None, among=None):
    values = [list(map(float, r)) for r in values]
    ok = _eligible(values, feasible)
    pool = [i for i in range(len(values)) if ok[i] and (among is None or among[i])]
    return np.array([i in pool and not any(_dominates(values[j], values[i], senses) for j in pool if j != i)
                     for i in range(len(values))])


def brute_rank(values, senses, feasible=None):
    ok = _eligible([list(map(float, r)) for r in values], feasible)
    rank = np.full(len(values), -1)
    left = np.array(ok)
    r = 0
    while left.any():
        f = brute_front(values, senses, None, among=left)
        rank[f] = r
        left &= ~f
        r += 1
    return rank


def _points(seed, n, k, ties):
    rng = np.random.default_rng(seed)
    if ties:        # few distinct levels: many equal values per objective and many duplicated points
        v = rng.integers(0, 6, size=(n, k)).astype(float)
    else:
        v = rng.normal(size=(n, k))
        v[:, 1] += 0.8 * v[:, 0]       # correlated objectives, so fronts are neither trivial nor everything
    dup = rng.choice(n, size=n // 10, replace=False)
    v[dup[: len(dup) // 2]] = v[dup[len(dup) // 2: 2 * (len(dup) // 2)]]    # exact duplicates
    return v


SENSES = {2: [("max", "min"), ("min", "min"), ("max", "max")], 3: [("max", "min", "min"), ("min", "max", "max")]}
CASES = [(seed, k, senses, ties) for seed in range(4) for k in (2, 3) for senses in SENSES[k] for ties in (False, True)]


@pytest.mark.parametrize("seed,k,senses,ties", CASES)
def test_front_matches_brute_force(seed, k, senses, ties):
    v = _points(seed, 150, k, ties)
    np.testing.assert_array_equal(non_dominated(v, senses), brute_front(v, senses))


@pytest.mark.parametrize("seed,k", [(s, k) for s in range(4) for k in (1, 2, 3, 4)])
def test_front_with_feasibility_and_nan(seed, k):
    rng = np.random.default_rng(100 + seed)
    v = rng.integers(0, 8, size=(200, k)).astype(float)
    v[rng.choice(200, 12, replace=False), rng.integers(0, k, 12)] = np.nan
    v[rng.choice(200, 4, replace=False), 0] = np.inf
    v[rng.choice(200, 4, replace=False), -1] = -np.inf
    feasible = rng.random(200) > 0.3
    senses = ["max", "min", "max", "min"][:k]
    front = non_dominated(v, senses, feasible)
    np.testing.assert_array_equal(front, brute_front(v, senses, feasible))
    assert not front[~feasible].any()
    assert not front[~np.all(np.isfinite(v), axis=1)].any()
    # an infeasible point never dominates: making every infeasible point the best possible changes nothing
    v2 = v.copy()
    v2[~feasible] = np.where(np.array(senses) == "max", 1e9, -1e9)
    np.testing.assert_array_equal(non_dominated(v2, senses, feasible), front)


def test_ties_by_hand():
    # (max, min): identical points are all on the front; equal in one objective, better in the other dominates
    v = np.array([[10, 5], [10, 5], [10, 6], [9, 5], [11, 7], [11, 7], [8, 1], [8, 1.0]])
    np.testing.assert_array_equal(non_dominated(v, ["max", "min"]),
                                  [True, True, False, False, True, True, True, True])
    np.testing.assert_array_equal(dominance_rank(v, ["max", "min"]), [0, 0, 1, 1, 0, 0, 0, 0])
    # all points identical: all on the front
    assert non_dominated(np.ones((5, 3)), ["min"] * 3).all()
    # -0.0 and 0.0 are the same value
    assert non_dominated(np.array([[0.0, 1.0], [-0.0, 1.0]]), ["min", "min"]).all()


def test_edge_shapes_and_errors():
    assert non_dominated(np.empty((0, 2)), ["max", "min"]).shape == (0,)
    assert (dominance_rank(np.full((3, 2), np.nan), ["max", "min"]) == -1).all()
    np.testing.assert_array_equal(non_dominated([3.0, 1.0, 3.0], ["max"]), [True, False, True])
    with pytest.raises(ValueError, match="sense"):
        non_dominated(np.zeros((2, 2)), ["max", "up"])
    with pytest.raises(ValueError, match="senses"):
        non_dominated(np.zeros((2, 2)), ["max"])
    with pytest.raises(ValueError, match="feasible"):
        non_dominated(np.zeros((2, 2)), ["max", "min"], feasible=[True])


@pytest.mark.parametrize("seed,k,ties", [(s, k, t) for s in range(3) for k in (2, 3) for t in (False, True)])
def test_dominance_rank(seed, k, ties):
    senses = SENSES[k][seed % len(SENSES[k])]
    v = _points(seed, 120, k, ties)
    v[::17, 0] = np.nan
    feasible = np.random.default_rng(seed).random(len(v)) > 0.2
    rank = dominance_rank(v, senses, feasible)
    np.testing.assert_array_equal(rank, brute_rank(v, senses, feasible))
    np.testing.assert_array_equal(rank == 0, non_dominated(v, senses, feasible))
    # consistency: nothing dominates within a rank, every rank r > 0 point has a dominator of rank r - 1, and no
    # point is dominated by one of its own or a higher rank
    for i in np.flatnonzero(rank >= 0):
        dom = dominated_by(v[i], v, senses, feasible)
        assert (rank[dom] < rank[i]).all()
        if rank[i] > 0:
            assert (rank[dom] == rank[i] - 1).any()
        else:
            assert not dom.any()
        # rank_of a copy of the point equals its rank (a duplicate never dominates it)
        assert rank_of(v[i], v, senses, feasible) == rank[i]


def test_rank_of_new_point():
    v = np.array([[3.0, 3.0], [1.0, 1.0], [2.0, 3.0]])       # (max, min): a two-point front, [2, 3] has rank 1
    np.testing.assert_array_equal(dominance_rank(v, ["max", "min"]), [0, 0, 1])
    assert rank_of([1.0, 4.0], v, ["max", "min"]) == 2
    assert rank_of([2.0, 2.0], v, ["max", "min"]) == 0
    assert rank_of([4.0, 0.0], v, ["max", "min"]) == 0
    assert rank_of([np.nan, 0.0], v, ["max", "min"]) == -1
    assert rank_of([1.0, 4.0], v, ["max", "min"], feasible=[True, True, False]) == 1


def test_distance_to_front():
    front = np.array([[10.0, 20.0], [20.0, 10.0]])      # ranges 10 and 10
    assert distance_to_front([10.0, 20.0], front, ["max", "min"]) == 0.0
    assert distance_to_front([10.0, 25.0], front, ["max", "min"]) == pytest.approx(0.5)
    assert distance_to_front([10.0, 25.0], front, ["max", "min"], scale=[1.0, 5.0]) == pytest.approx(1.0)
    # a zero scale counts as 1; a single-point front has zero ranges
    assert distance_to_front([13.0, 24.0], front[:1], ["max", "min"]) == pytest.approx(5.0)
    assert math.isnan(distance_to_front([1.0, 1.0], np.empty((0, 2)), ["max", "min"]))
    assert math.isnan(distance_to_front([np.nan, 1.0], front, ["max", "min"]))
    # against brute force on random points
    rng = np.random.default_rng(3)
    pts, f, s = rng.normal(size=(20, 3)), rng.normal(size=(30, 3)), np.array([0.5, 2.0, 1.0])
    for p in pts:
        want = min(math.sqrt(sum(((a - b) / c) ** 2 for a, b, c in zip(p, q, s))) for q in f)
        assert distance_to_front(p, f, ["max", "min", "min"], s) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("k,shape", [(2, "cloud"), (3, "cloud"), (3, "sphere"), (4, "sphere")])
def test_large_front_agrees_with_blockwise_reference(k, shape):
    """Several internal blocks and front chunks (a sphere puts most points on the front) against a vectorised
    all-pairs reference."""
    rng = np.random.default_rng(7)
    n = 3000
    v = np.round(rng.normal(size=(n, k)), 1)          # rounded: many ties
    if shape == "sphere":                             # the max-min orthant of a sphere: mutually non-dominated
        v = np.abs(v) + 0.01
        v /= np.linalg.norm(v, axis=1)[:, None]
        v[:, 1:] *= -1.0
        v[::7] *= 0.9                                 # ... and some points inside it, dominated
    senses = ["max"] + ["min"] * (k - 1)
    m = v * np.where(np.array(senses) == "max", -1.0, 1.0)
    le = np.all(m[None, :, :] <= m[:, None, :], axis=2)
    lt = np.any(m[None, :, :] < m[:, None, :], axis=2)
    want = ~np.any(le & lt, axis=1)
    if shape == "sphere":
        assert want.sum() > 2000
    np.testing.assert_array_equal(non_dominated(v, senses), want)


def test_screen_selection_is_the_front_and_its_nearest_eligible_rows():
    from hydrojax.sweep.pareto import screen_selection
    # maximise both; front = rows 0, 1; row 2 is next to the front, row 3 far, row 4 nearer but infeasible, row 5 NaN
    v = np.array([[1.0, 0.0], [0.0, 1.0], [0.4, -0.1], [-3.0, -3.0], [0.9, -0.01], [np.nan, 0.9]])
    feas = np.array([True, True, True, True, False, True])
    np.testing.assert_array_equal(screen_selection(v, ["max", "max"], feas, 0), [1, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(screen_selection(v, ["max", "max"], feas, 1), [1, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(screen_selection(v, ["max", "max"], feas, 10), [1, 1, 1, 1, 0, 0])
    assert not screen_selection(v, ["max", "max"], np.zeros(6, bool), 3).any()     # no front, nothing to screen


def test_the_neighbours_are_the_rows_nearest_to_being_on_the_front_not_nearest_to_a_front_row():
    """The additive epsilon gap: row 1 trails the front row by 0.001 in the first objective only (5 away from it in
    the second), row 2 trails by 0.3 in both (0.42 away): a 0.1 % model error can put row 1 on the front, so it is
    the one re-run. The gap is max over front rows of min over objectives of the shortfall, 0 on the front."""
    from hydrojax.sweep.pareto import dominance_gap, screen_selection
    v = np.array([[1.0, 1.0], [0.999, -4.0], [0.7, 0.7]])
    np.testing.assert_allclose(dominance_gap(v, v[:1], ["max", "max"]), [0.0, 0.001, 0.3], atol=1e-12)
    np.testing.assert_array_equal(screen_selection(v, ["max", "max"], None, 1), [1, 1, 0])
    # two front rows (ranges 1 and 2): a row dominated by both needs the larger of its two escapes
    f = np.array([[0.0, 2.0], [1.0, 0.0]])                             # minimise both
    np.testing.assert_allclose(dominance_gap([[1.5, 2.5]], f, ["min", "min"]), [max(min(1.5, 0.25), min(0.5, 1.25))])
