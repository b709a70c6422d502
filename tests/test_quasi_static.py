"""The quasi-static model (hydrojax.models.quasi_static): its audit closes, a trace it cannot follow is flagged, one
program per scenario shape, and it agrees with the dynamic model on excerpts (the full agreement: reports/fidelity.md).
"""
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from hydrojax.design import paper_design
from hydrojax.models import QUASI_STATIC
from hydrojax.reports.fidelity import misses, sweep_designs
from hydrojax.scenarios import acceleration, drive_cycle, sine_with_dwell
from hydrojax.simulate import TRACE_COUNT, simulate
from hydrojax.units import MPH

DT = 0.5


@pytest.fixture(scope="module")
def designs():
    base = paper_design()
    big = base.replace(accumulator=base.accumulator.replace(volume=1.3 * base.accumulator.volume))
    return [base, big]


@pytest.fixture(scope="module")
def udds400():
    return drive_cycle("udds", duration_s=400.0)


@pytest.fixture(scope="module")
def qs_udds(designs, udds400):
    before = TRACE_COUNT["n"]
    m, _ = simulate(udds400, designs, dt=DT, model=QUASI_STATIC)
    return m, TRACE_COUNT["n"] - before


@pytest.mark.slow
def test_audit_closes_and_the_trace_is_followed(qs_udds):
    m, _ = qs_udds
    assert np.all(m["flags"] == 0)
    assert np.all(m["trace_ok"] == 1.0)
    assert np.all(np.abs(m["audit_residual_pct"]) < 0.1)
    assert np.all(np.abs(m["audit_residual_powertrain_pct"]) < 0.1)
    # the prediction terms (shaft power at the predicted vs the achieved speed) stay small where the truck is on trace
    assert np.all(np.abs(m["audit_mismatch_kj"]) < 1e-3 * m["fuel_energy_kj"])
    assert np.all(m["audit_tyre_slip_kj"] > 0.0) and np.all(m["engine_starts"] >= 1)


@pytest.mark.slow
def test_one_compile_per_scenario_shape_and_a_missed_trace_is_flagged(designs, udds400, qs_udds):
    _, traces = qs_udds
    assert traces == 1
    # same shape, a trace no truck follows: 0 to 80 mph in 10 s, then held
    t = np.arange(udds400.trace.shape[0], dtype=float)
    fast = np.clip(t - 20.0, 0.0, 10.0) * (8.0 * MPH)
    before = TRACE_COUNT["n"]
    m, _ = simulate(udds400.replace(trace=jnp.asarray(fast)), designs, dt=DT, model=QUASI_STATIC)
    assert TRACE_COUNT["n"] == before, "changed trace values must not recompile"
    # the speed falls behind from the ramp on (it never reaches 80 mph) at full pedal: every second below the band
    # is reported as excused (40 CFR 86.115-78(b)(1)), none outside it unexcused
    assert np.all(m["trace_s_excused"] > 350.0) and np.all(m["trace_s_outside"] == 0.0)
    assert np.all(m["trace_ok"])
    assert np.all(np.isfinite(m["fuel_kg"])) and np.all((m["flags"] & 1) == 0)
    # minutes at full pedal with the accumulator drained: the pressure-timing error (second order in dt) is larger
    assert np.all(np.abs(m["audit_residual_pct"]) < 0.25)


def test_maneuvers_need_the_dynamic_model(designs):
    with pytest.raises(ValueError, match="dynamic model"):
        simulate(sine_with_dwell(), designs[0], dt=DT,
                 model=QUASI_STATIC)


@pytest.mark.slow
def test_agrees_with_the_dynamic_model_on_excerpts(designs, udds400):
    qs, _ = simulate(udds400, designs, dt=DT, model=QUASI_STATIC)
    dyn, _ = simulate(udds400, designs)
    err = qs["fuel_kg_corrected"] / dyn["fuel_kg_corrected"] - 1.0
    assert np.all(np.abs(err) < 0.02), err
    acc = acceleration(duration_s=14.0)
    qs, _ = simulate(acc, designs, dt=0.1, model=QUASI_STATIC)
    dyn, _ = simulate(acc, designs)
    err = qs["t_0_60_s"] / dyn["t_0_60_s"] - 1.0
    assert np.all(np.abs(err) < 0.02), err


def test_the_fidelity_sample_spans_every_engagement_mode_and_layout():
    # sweeps/paper.toml orders its LHS fastest: its first designs hold one engagement mode and one layout (and a
    # stride repeats a few continuous points in every mode), so the fidelity report draws its designs at random
    _, first, _ = sweep_designs("sweeps/paper.toml", 64)
    _, drawn, designs = sweep_designs("sweeps/paper.toml", 64, of=1024)
    assert {(v["allocation.engagement"], v["layout"]) for v in first} == {(0, "4WD")}
    assert len({(v["allocation.engagement"], v["layout"]) for v in drawn}) == 8 and len(designs) == 64
    assert len({v["pump.displacement"] for v in drawn}) >= 48                   # mostly distinct continuous points


def test_the_fidelity_misses_split_trace_excursions_from_the_rest():
    cols = {f"{c}.{k}.{m}": [0.0] * 4 for c in ("udds", "hwfet") for k in ("trace_s_excused", "engine_starts")
            for m in ("dynamic", "quasi_static")}
    df = pd.DataFrame(cols).assign(**{f"{c}.mpg_label.{m}": 10.0 for c in ("udds", "hwfet")
                                      for m in ("dynamic", "quasi_static")})
    df["layout"], df["allocation.engagement"] = "4WD", 0
    df["combined_mpg_err_pct"] = [1.5, -0.2, -2.0, 0.4]
    df.loc[0, "udds.trace_s_excused.dynamic"] = 30.0            # behind in one model only
    df.loc[2, "hwfet.engine_starts.quasi_static"] = 3.0         # follows in both, another start count
    lines, s = misses(df)
    assert s["beyond"] == 2 and s["beyond_behind"] == 1 and s["followed"] == 3
    assert s["followed_max_abs_pct"] == pytest.approx(2.0) and s["followed_within"] == pytest.approx(2 / 3)
    table = [line for line in "\n".join(lines).splitlines() if line.startswith(("| 2 ", "| 0 "))]
    assert [t.split(" | ")[0] for t in table] == ["| 2", "| 0"]               # the largest miss first
    assert "The other 1 starts its engine a different number of times" in " ".join(lines)
