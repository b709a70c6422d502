"""The DP fuel bound (hydrojax.optimal): on tiny problems it equals brute-force enumeration of every control
sequence; on the truck it is never above the heuristic's charge-sustaining corrected fuel, converges on its grid,
its forward pass reproduces its backward pass, and it ends charge-sustaining (reports/optimal.md: the full cycles).
"""
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from hydrojax import optimal as op
from hydrojax.design import paper_design
from hydrojax.models import QUASI_STATIC
from hydrojax.reports.optimal import _below
from hydrojax.scenarios import drive_cycle
from hydrojax.simulate import simulate


def _tables(dv, limited, q_pump, fuel_rate, *, n=5, y0=0.5, start_fuel=3e-3, fire_start=1.0, n_on=2, n_off=1,
            q_aux=0.0, start_dv=0.0):
    """A hand-made problem: oil_max 1 m^3, stages of 1 s, the grid 0..1 in n points; ``dv``/``limited`` (K, Nw),
    ``q_pump``/``fuel_rate`` (C-1,) per level or (C-1, n) per level and grid point."""
    f = jnp.float64
    q = np.broadcast_to(np.asarray(q_pump, float).reshape(len(q_pump), -1), (len(q_pump), n))
    r = np.broadcast_to(np.asarray(fuel_rate, float).reshape(len(fuel_rate), -1), (len(fuel_rate), n))
    zero = np.zeros((1, n))
    rows = op.stack_rows(jnp.asarray(np.vstack([zero, q])), jnp.asarray(np.vstack([zero, r])),
                         jnp.full(n, q_aux), jnp.full(n, start_dv))
    k = np.asarray(dv).shape[0]
    return op.Tables(dv_wheel=jnp.asarray(dv, f), shortfall=jnp.asarray(limited, f), short_best=jnp.zeros(k, f),
                     rows=rows,
                     power=jnp.arange(len(q_pump) + 1, dtype=f), start_fuel=jnp.asarray(start_fuel, f),
                     fire_start=jnp.asarray(fire_start, f), n_on=jnp.asarray(n_on, f), n_off=jnp.asarray(n_off, f),
                     oil_max=jnp.asarray(1.0, f), y0=jnp.asarray(y0, f), lo=jnp.asarray(0.0, f),
                     h=jnp.asarray(1.0 / (n - 1), f), dt=jnp.asarray(1.0, f), active=jnp.ones(k, f))


def _brute_force(t: op.Tables, m: int, step, y_start=None):
    """The least fuel over every control sequence (latch rules enforced here, independently of the DP's machine),
    ``step(y, k, control, started) -> (y_next, fuel, ok)`` the plant; the engine starts off for long, from oil
    ``y_start`` (default ``t.y0``), and ends at ``t.y0`` or above."""
    k_n, n_c = t.dv_wheel.shape[0], t.rows.shape[0]
    best, best_seq = np.inf, None
    for seq in itertools.product(range(n_c), repeat=k_n):
        y, on, tau, fuel, ok = float(t.y0 if y_start is None else y_start), False, 10 ** 6, 0.0, True
        for k, c in enumerate(seq):
            if on and c == 0 and tau < float(t.n_on) or not on and c > 0 and tau < float(t.n_off):
                ok = False
                break
            started = (not on) and c > 0
            y, f, good = step(y, k, c, started)
            fuel += f
            if not good:
                ok = False
                break
            tau = tau + 1 if (c > 0) == on else 1
            on = c > 0
        if ok and y >= float(t.y0) - 1e-12 and fuel < best:
            best, best_seq = fuel, seq
    return best, best_seq


def _solve(t, m, seg):
    path, y_end, j_start = jax.jit(op.solve, static_argnums=(1, 2))(t, m, seg)
    return float(jnp.sum(path.fuel)), float(op.start_cost(t, j_start)), path, float(y_end)


def test_dp_equals_brute_force_on_a_grid_aligned_problem():
    # every transition lands on a grid point (steps of 0.25 on a grid of 0.25), so the DP is exact: a discharge
    # the engine must make up, a stage the truck cannot follow below 0.5 (it forces the oil up before it), the
    # minimum on time of 2 stages, a start's fuel, and the end at least at the start's oil
    dv = np.array([[-0.25] * 5, [0.0] * 5, [-0.5] * 5, [0.25] * 5, [-0.25] * 5, [0.0] * 5])
    limited = np.zeros_like(dv)
    limited[2, :3] = 1.0                                    # stage 2: the truck loses 1 m/s at oil <= 0.5
    q_pump, fuel_rate = [0.25, 0.5], [1.0e-3, 1.7e-3]
    t = _tables(dv, limited, q_pump, fuel_rate)
    grid_fuel = np.concatenate([[0.0], fuel_rate])
    grid_q = np.concatenate([[0.0], q_pump])

    def step(y, k, c, started):
        # the DP reads the wheel side at the stage's midpoint oil fraction, its shortfall (1 m/s at 0.5, 0 at 0.75)
        # interpolated: stage 2 is followed only where its midpoint is within 0.09 m/s of free, at 0.75 or above
        y1 = y + dv[k, 0] + grid_q[c]
        ok = 0.0 <= y1 <= 1.0 and not (limited[k, 0] and 0.5 * (y + y1) < 0.75 - 1e-9)
        return y1, started * 3e-3 + grid_fuel[c], ok

    best, seq = _brute_force(t, 2, step)
    for seg in (6, 2, 3):                                   # one segment, and checkpoints inside the cycle
        fuel, j0, path, y_end = _solve(t, 2, seg)
        assert fuel == pytest.approx(best, rel=1e-9) and j0 == pytest.approx(best, rel=1e-9), (seg, seq)
        assert y_end >= 0.5 - 1e-12
    assert np.isfinite(best) and best > 0.0
    # a stage no oil fraction follows (0.5 m/s short everywhere beyond the hardware's best): the soft constraint
    # charges its lag beyond the tolerance once, on every path alike, so the commands and the fuel are unchanged
    forced = limited.copy()
    forced[0] += 0.5
    fuel, j0, path, _ = _solve(_tables(dv, forced, q_pump, fuel_rate), 2, 2)
    lag = 0.5 - op.STAGE_TOLERANCE
    assert fuel == pytest.approx(best, rel=1e-9) and j0 == pytest.approx(best + op.LAG_COST * lag, rel=1e-9)
    assert float(path.lag[0]) == pytest.approx(lag) and float(jnp.sum(path.lag)) == pytest.approx(lag)


def test_dp_matches_brute_force_on_a_smooth_problem():
    # rows that vary with the oil fraction (the pump's delivery falling, its fuel rising with pressure), a crank
    # delay, the accessory motor off the accumulator and a start's oil: the DP's transition is the plant, and its
    # sequence is never below the enumeration's optimum; it comes within 1 % of it on a fine grid
    rng = np.random.default_rng(3)
    k_n, n = 6, 41
    ys = np.linspace(0.0, 1.0, n)
    dv = np.repeat(rng.uniform(-0.18, 0.06, (k_n, 1)), 9, axis=1) * np.linspace(1.1, 0.9, 9)
    limited = np.zeros_like(dv)
    q_pump = np.stack([0.12 * (1.0 - 0.3 * ys), 0.21 * (1.0 - 0.3 * ys)])
    fuel_rate = np.stack([1.0e-3 * (1.0 + 0.2 * ys), 1.6e-3 * (1.0 + 0.2 * ys)])
    t = _tables(dv, limited, q_pump, fuel_rate, n=n, y0=0.45, fire_start=0.7, q_aux=0.01, start_dv=0.005)
    tr = jax.jit(op.transition)

    def step(y, k, c, started):
        y1, f, ok, lag = tr(t, jnp.stack([t.dv_wheel[k], t.shortfall[k]], -1), t.active[k], jnp.asarray(y),
                            jnp.asarray(float(started)), jnp.asarray(float(c > 0)), jnp.asarray(c))
        return float(y1), float(f), bool(ok) and float(lag) == 0.0

    best, seq = _brute_force(t, 2, step)
    fuel, j0, path, y_end = _solve(t, 2, 3)
    assert np.isfinite(best)
    # the forward pass's controls, re-simulated through the plant, give its fuel and end state
    y, total, on = float(t.y0), 0.0, False
    for k, c in enumerate(np.asarray(path.control)):
        y, f, ok = step(y, k, int(c), (not on) and c > 0)
        total, on = total + f, c > 0
        assert ok
    assert total == pytest.approx(fuel, rel=1e-9) and y == pytest.approx(y_end, abs=1e-12)
    assert y_end >= float(t.y0) - 1e-12
    assert best - 1e-12 <= fuel <= 1.01 * best, (seq, np.asarray(path.control))
    assert j0 == pytest.approx(fuel, rel=0.02)


def test_a_forced_end_surplus_is_credited_at_what_it_saves_from_the_start():
    # the last stage's braking (+0.75) fills the accumulator from the lowest charge the path can reach (0) to 0.75,
    # above the start's 0.5, whatever the engine does before: the end's surplus of 0.25 is forced. What it is worth
    # is what a start with it saves: the enumeration from 0.75 needs the engine one stage fewer than from 0.5
    dv = np.array([[-0.5] * 5, [-0.25] * 5, [-0.25] * 5, [0.75] * 5])
    t = _tables(dv, np.zeros_like(dv), [0.25], [1.0e-3], n_on=1)
    grid_q, grid_fuel = [0.0, 0.25], [0.0, 1.0e-3]

    def step(y, k, c, started):
        y1 = y + dv[k, 0] + grid_q[c]
        return y1, started * 3e-3 + grid_fuel[c], 0.0 <= y1 <= 1.0

    best, _ = _brute_force(t, 1, step)
    from_end, _ = _brute_force(t, 1, step, y_start=0.75)
    path, y_end, j_start = jax.jit(op.solve, static_argnums=(1, 2))(t, 1, 2)
    assert float(jnp.sum(path.fuel)) == pytest.approx(best, rel=1e-9) and float(y_end) == pytest.approx(0.75)
    assert float(op.start_cost(t, j_start, jnp.asarray(0.75))) == pytest.approx(from_end, rel=1e-9)
    credit = float(op.surplus_credit(t, j_start, y_end))
    assert credit == pytest.approx(best - from_end, rel=1e-9) and credit == pytest.approx(1.0e-3, rel=1e-9)


def test_latch_machine_counts_and_forbids():
    nxt, started, firing, tau, on = op.engine_states(3, 2)
    assert list(tau) == [1, 2, 3, 1, 2, 3] and list(on) == [False] * 3 + [True] * 3
    assert nxt[0, 0] == 1 and nxt[2, 0] == 2 and nxt[2, 1] == 3 and nxt[5, 1] == 5 and nxt[4, 0] == 0
    assert started[2, 1] and not started[3, 1] and not started[2, 0] and firing[3, 1] and not firing[3, 0]


# ------------------------------------------------------------------------------------------------ the truck

SETTINGS = op.Settings(wheel_points=11, levels=8)
FINE = op.Settings(wheel_points=11, levels=8, soc_points=201)


@pytest.fixture(scope="module")
def udds_excerpt():
    # the first hill of UDDS and the next, ending at a stop (the excerpt's last speed is 0)
    return drive_cycle("udds", duration_s=340.0)


@pytest.fixture(scope="module")
def truck_designs():
    base = paper_design()
    acc = base.accumulator
    return [base, base.replace(accumulator=acc.replace(volume=1.4 * acc.volume)),
            base.replace(accumulator=acc.replace(volume=0.7 * acc.volume)),
            base.replace(pump=base.pump.replace(displacement=1.3 * base.pump.displacement))]


@pytest.fixture(scope="module")
def dp(udds_excerpt, truck_designs):
    return op.bound(udds_excerpt, truck_designs, SETTINGS)


@pytest.mark.slow
def test_dp_is_below_the_heuristic_and_ends_charge_sustaining(dp, udds_excerpt, truck_designs):
    m, _ = simulate(udds_excerpt, truck_designs, dt=0.25, model=QUASI_STATIC)
    valid = m["flags"] == 0
    assert valid.sum() >= 3, m["flags"]
    assert np.all(dp["dp_feasible"] == 1.0)
    # no controller burns less than the bound: a heuristic run below it is a bug in one of them
    assert np.all(dp["fuel_kg_dp"][valid] <= m["fuel_kg_corrected"][valid]), (dp["fuel_kg_dp"], m["fuel_kg_corrected"])
    # the end holds at least the start's oil (the terminal constraint), no correction applied
    assert np.all(dp["soc_error_dp"] >= -1e-6)
    # the surplus above it credited at the bound's own cost of oil: defined where the path keeps up, never a debit
    # beyond the half grid step the end may sit below y0, and a credited bound is at least the bound
    keeps_up = dp["dp_lag_s"] == 0.0
    assert keeps_up.any() and np.all(np.isfinite(dp["dp_surplus_kg"][keeps_up]))
    assert np.all(np.isnan(dp["dp_surplus_kg"][~keeps_up]))
    surplus = keeps_up & (dp["soc_error_dp"] >= 0.0)
    assert np.all(dp["dp_surplus_kg"][surplus] >= 0.0)
    assert np.all(dp["mpg_dp_credited"][surplus] >= dp["mpg_dp"][surplus])
    assert np.all(dp["engine_starts_dp"] >= 1.0)
    # the forward pass follows the backward pass's cost-to-go: its fuel is what the backward pass promised
    assert np.allclose(dp["fuel_kg_dp"], dp["dp_backward_kg"], rtol=0.01)
    # the DP's engine commands replayed in the quasi-static model itself follow the trace and burn about the same
    assert np.all(dp["lag_dp_replay_mps"] < 2.0)
    assert np.allclose(dp["mpg_dp_replay"], dp["mpg_dp"], rtol=0.05)


@pytest.mark.slow
def test_dp_grid_convergence(dp, udds_excerpt, truck_designs):
    fine = op.bound(udds_excerpt, truck_designs[:1], FINE, replay=False)
    # the SOC grid doubled moves the fuel by less than 0.5 %, and the forward pass comes closer to the backward one
    assert fine["fuel_kg_dp"][0] == pytest.approx(dp["fuel_kg_dp"][0], rel=0.005)
    assert fine["fuel_kg_dp"][0] == pytest.approx(fine["dp_backward_kg"][0], rel=0.005)


def test_prescribed_engine_power_overrides_the_power_management():
    from hydrojax.control.power_management import prescribed
    req, p = prescribed(jnp.asarray(1.0), jnp.asarray(3e4), jnp.asarray(jnp.nan), 5e4)
    assert float(req) == 1.0 and float(p) == 3e4
    req, p = prescribed(jnp.asarray(1.0), jnp.asarray(3e4), jnp.asarray(0.0), 5e4)
    assert float(req) == 0.0 and float(p) == 0.0
    req, p = prescribed(jnp.asarray(0.0), jnp.asarray(0.0), jnp.asarray(8e4), 5e4)
    assert float(req) == 1.0 and float(p) == 5e4


def test_bound_refuses_a_maneuver_and_a_stage_shorter_than_the_crank():
    from hydrojax.scenarios import acceleration
    with pytest.raises(ValueError, match="drive cycles"):
        op.bound(acceleration(), [paper_design()])
    with pytest.raises(ValueError, match="crank_time"):
        op.bound(drive_cycle("udds", duration_s=20.0), [paper_design()], op.Settings(dt=0.1, substeps=1))
    with pytest.raises(ValueError, match="soc_points"):
        op.Settings(soc_points=2)


def test_the_report_rechecks_exactly_the_full_distance_valid_designs_below_their_heuristic():
    """reports.optimal re-bounds on finer grids the designs whose bound lies under the heuristic: those that drove
    at least GAP_MIN_DISTANCE of the trace and are valid; a design that fell behind answers another task."""
    full = op.trace_distance(drive_cycle("hwfet"))
    df = pd.DataFrame({"hwfet.distance_m": [full, full, 0.9 * full, full, full],
                       "hwfet.mpg_dp": [10.0, 9.9, 9.0, 9.0, np.nan],
                       "hwfet.mpg_raw": [9.0, 10.0, 10.0, 10.0, 10.0],
                       "valid": [True, True, True, False, True]})
    assert list(_below(df, "hwfet")) == [1]
