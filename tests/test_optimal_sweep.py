"""A sweep with scenarios.optimal (issue #18): every design's DP bound beside its heuristic run, the gap, the report's
second front, and show's trajectory. Its own file so that the test runner can put it on another worker than the rest
of the sweep tests (files stay whole on one worker)."""
import numpy as np
import pandas as pd
import pytest

from hydrojax.sweep.__main__ import main
from tests.test_sweep import cycles, write_cfg  # noqa: F401  (cycles: the 60 s excerpts, a fixture)


@pytest.mark.slow
def test_an_optimal_sweep_bounds_every_design_and_reports_the_second_front(tmp_path, cycles):  # noqa: F811
    # one cycle (each compiles the bound twice: the chunk's shape and the paper design's)
    cfg = write_cfg(tmp_path, cycles, **{"chunk = 4": "chunk = 4\nfidelity = \"quasi_static\"",
                                         "acceleration = false": "acceleration = false\noptimal = true",
                                         f'"{cycles[0]}", "{cycles[1]}"': f'"{cycles[0]}"'})
    out = tmp_path / "dp"
    assert main([cfg, "--out", str(out)]) == 0
    df = pd.read_csv(out / "results.csv")
    designs = df[df.kind != "conventional"]
    assert (designs.status == "ok").all()
    assert "hwfet60.mpg_raw" not in df
    for cyc in ("udds60",):
        assert np.all(designs[f"{cyc}.dp_feasible"] == 1.0)
        # no controller burns less than the bound (the heuristic's fuel charge-sustaining corrected)
        assert np.all(designs[f"{cyc}.fuel_kg_dp"] <= designs[f"{cyc}.fuel_kg_corrected"] * (1 + 1e-6))
        # the gap where the heuristic drove the trace (else NaN: it fell behind at full pedal, a different task)
        from hydrojax import optimal as op
        from hydrojax.scenarios import drive_cycle
        drove = designs[f"{cyc}.distance_m"] >= op.GAP_MIN_DISTANCE * op.trace_distance(drive_cycle(cycles[0]))
        gap = designs[f"{cyc}.mpg_dp"] / designs[f"{cyc}.mpg_raw"] - 1.0
        assert drove.sum() >= 4 and designs.loc[~drove, f"{cyc}.control_gap"].isna().all()
        assert np.allclose(designs.loc[drove, f"{cyc}.control_gap"], gap[drove])
        assert np.all(designs.loc[drove, f"{cyc}.control_gap"] >= 0.0)
        # the conventional truck has no engine controller to bound: its row has no value
        assert df.loc[df.kind == "conventional", f"{cyc}.mpg_dp"].isna().all()
    report = (out / "report.md").read_text()
    assert "## The DP bound" in report and "(`udds60.mpg_dp` (max), `udds60.fuel_kg_dp` (min))" in report
    assert (out / "pareto_dp.png").stat().st_size > 0 and (out / "control_gap.png").stat().st_size > 0
    # show draws the design's DP trajectory beside its heuristic run
    from hydrojax.sweep import show
    from hydrojax.sweep.config import load_config as load
    traj = show._optimal(load(cfg), drive_cycle(cycles[0]), show._design(load(cfg), "d00001"))
    assert traj["y"].shape == traj["power"].shape == (60,) and abs(traj["y"][0] - traj["y"][-1]) < 0.2
    assert traj["mpg"] == pytest.approx(designs.set_index("design_id").loc["d00001", "udds60.mpg_dp"], rel=1e-6)
