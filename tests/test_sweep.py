"""The sweep command (issue #7): config errors, a small sweep end to end, resume after an interruption, a forced
divergence, invalid designs, compile-once, show and dry-run. Short cycles (60 s excerpts) keep it fast."""
import json
import math
import os

import numpy as np
import pandas as pd
import pytest

from hydrojax import fmvss126 as fm
from hydrojax.simulate import TRACE_COUNT
from hydrojax.sweep import sensitivity
from hydrojax.sweep.__main__ import main
from hydrojax.sweep.config import generate, load_config
from hydrojax.sweep.runner import run_sweep
from tests.helpers import excerpt_cycles, write_sweep_cfg as write_cfg

@pytest.fixture(scope="module")
def cycles(tmp_path_factory):
    return excerpt_cycles(tmp_path_factory.mktemp("cycles"))


@pytest.mark.parametrize("edit, message", [
    (("name = \"t\"", "name = \"t\"\nbogus = 1"), "bogus: unknown top-level key"),
    (("[variations]", "[base]\n\"accumulator.volum\" = 0.1\n[variations]"), "accumulator.volum"),
    (("[variations]", "[base]\n\"accumulator.p_max\" = \"high\"\n[variations]"), "expected a number"),
    (("[variations]", "[base]\n\"accumulator.p_max\" = 90e6\n[variations]"), "outside the physical range"),
    (("[variations]", "[data]\nengine_map = \"nope.csv\"\n[variations]"), "data.engine_map"),
    (("[variations]", "[base]\n\"accumulator.p_precharge\" = 35e6\n\"accumulator.p_max\" = 30e6\n[variations]"),
     "no valid design"),
    (("sense = \"min\"", "sense = \"down\""), "objectives[1].sense"),
    (("metric = \"udds60.fuel_kg\"", "metric = \"udds60.fuel\""), "unknown metric"),
    (("samples = 3", "samples = -3"), "variations.samples"),
    (("method = \"lhs\"", "method = \"lhc\""), "variations.method = 'lhc'"),
    (("method = \"lhs\"", "method = \"sobol\""), "variations.samples = 3: method 'sobol' keeps its balance only"),
    (("seed = 3", "seed = 3\nscramble = 1"), "variations.scramble = 1"),
    (("seed = 3", "seed = 3\noptimization = \"annealing\""), "variations.optimization = 'annealing'"),
    (("method = \"lhs\"", "method = \"random\"\noptimization = \"lloyd\""), "with method 'lhs', 'sobol' or"),
    (("method = \"lhs\"", "method = \"random\"\nscramble = false"), "variations.scramble: only with"),
    (("chunk = 4", "chunk = 4\nfidelity = \"fast\""), "run.fidelity"),
    (("acceleration = false", "acceleration = false\noptimal = 1"), "scenarios.optimal = 1"),
    (("metric = \"udds60.fuel_kg\"", "metric = \"udds60.fuel_kg_dp\""), "unknown metric 'fuel_kg_dp'"),
    (("chunk = 4", "chunk = 4\nscreen_neighbours = 3"), "run.screen_neighbours is set but"),
    (("chunk = 4", "chunk = 4\nfidelity = \"screen\"\nscreen_neighbours = -1"), "run.screen_neighbours = -1"),
])
def test_config_errors_name_the_key_exit_2_and_write_nothing(tmp_path, cycles, capsys, edit, message):
    cfg = write_cfg(tmp_path, cycles, **{edit[0]: edit[1]})
    out = tmp_path / "out"
    assert main([cfg, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_each_sampling_method_is_its_scipy_qmc_design_and_fills_the_box_more_evenly_than_random(tmp_path, cycles):
    """lhs / sobol / halton are scipy.stats.qmc's, seeded: a Latin hypercube has exactly one point in each of the
    n strata of every range; each quasi-random sample's centred L2 discrepancy (what run.json reports) is below a
    uniform random draw's of the same size; the same seed gives the same designs, another seed others."""
    from scipy.stats import qmc
    from hydrojax.sweep.config import sample_quality
    ranges = ('"accumulator.volume" = [0.06, 0.10]\n"power.soc_high" = [0.3, 0.5]\n'
              '"wheel_pm.displacement" = [4e-5, 8e-5]')
    lo = np.array([0.06, 0.3, 4e-5])
    span = np.array([0.04, 0.2, 4e-5])

    def unit(method, seed=3, extra=""):
        c = load_config(write_cfg(tmp_path, cycles, **{"method = \"lhs\"": f"method = \"{method}\"{extra}",
                                                       "samples = 3": "samples = 64", "seed = 3": f"seed = {seed}",
                                                       '"accumulator.volume" = [0.06, 0.10]': ranges,
                                                       '[variations.grid]\n"power.p_threshold" = [40e3, 50e3]\n': ""}))
        keys = ("accumulator.volume", "power.soc_high", "wheel_pm.displacement")
        return c, (np.array([[v[k] for k in keys] for v in generate(c)]) - lo) / span

    cd = {}
    for method in ("lhs", "sobol", "halton", "random"):
        c, u = unit(method)
        assert u.shape == (64, 3) and np.all((u >= -1e-12) & (u < 1.0 + 1e-12))
        cd[method] = sample_quality(c)["discrepancy"]
        np.testing.assert_allclose(cd[method], qmc.discrepancy(np.clip(u, 0.0, 1.0)), rtol=1e-6)
        assert np.array_equal(unit(method)[1], u) and not np.allclose(unit(method, seed=4)[1], u)
    _, u = unit("lhs")
    assert all(sorted(np.floor(u[:, j] * 64).astype(int)) == list(range(64)) for j in range(3))
    assert max(cd["lhs"], cd["sobol"], cd["halton"]) < cd["random"], cd
    _, centred = unit("lhs", extra="\nscramble = false")
    np.testing.assert_allclose((centred * 64) % 1.0, 0.5, atol=1e-9)              # each stratum's centre
    c, _ = unit("lhs", extra="\noptimization = \"random-cd\"")
    assert sample_quality(c)["discrepancy"] < cd["lhs"]


def test_bad_engine_map_file_is_rejected(tmp_path, cycles, capsys):
    bad = tmp_path / "map.csv"
    bad.write_text("speed_rpm,torque_nm,fuel_gps\n1000,0,1\n1000,abc,2\n")
    cfg = write_cfg(tmp_path, cycles, **{"[variations]": f"[data]\nengine_map = \"{bad}\"\n[variations]"})
    assert main([cfg, "--out", str(tmp_path / "out")]) == 2
    assert "data.engine_map:" in capsys.readouterr().err and not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory, cycles):
    d = tmp_path_factory.mktemp("clean")
    cfg = write_cfg(d, cycles)
    before = TRACE_COUNT["n"]
    assert main([cfg, "--out", str(d / "out"), "--cache", str(d / "cache")]) == 0
    return cfg, d / "out", TRACE_COUNT["n"] - before


@pytest.mark.slow
def test_sweep_writes_the_report_and_traces_each_scenario_once(clean_run):
    cfg, out, traces = clean_run
    for f in ("results.csv", "pareto.csv", "report.md", "report.html", "pareto.png", "run.json"):
        assert (out / f).exists(), f
    df = pd.read_csv(out / "results.csv")
    assert len(df) == 6 + 2 and set(df.kind) == {"design", "paper", "conventional"}
    assert (df.status == "ok").all()
    assert {"accumulator.volume", "power.p_threshold", "udds60.mpg_raw", "hwfet60.audit_residual_pct"} <= set(df.columns)
    sample = json.loads((out / "run.json").read_text())["sample"]
    assert sample["method"] == "lhs" and sample["dimensions"] == 1 and 0.0 < sample["discrepancy"] < 1.0
    # 2 chunks of designs: one program for the chunk shape, plus the two reference runs (the paper design's shape
    # and the conventional model); the two 60 s cycles share each (simulate pads a run to its program's shape)
    assert traces == 3
    assert len(pd.read_csv(out / "pareto.csv")) >= 1


@pytest.mark.slow
def test_same_config_same_numbers_and_resume_after_an_interruption(tmp_path, cycles, clean_run):
    cfg, out_clean, _ = clean_run
    out = tmp_path / "out"
    c = load_config(cfg)

    def interrupt(i, d):
        if i == 4:
            raise KeyboardInterrupt
        return d

    with pytest.raises(KeyboardInterrupt):
        run_sweep(c, str(out), progress=None, designs_override=interrupt)
    assert len(os.listdir(out / "chunks")) == 1               # the finished chunk is kept
    before = TRACE_COUNT["n"]
    run_sweep(c, str(out), progress=None)                      # resume: only the missing chunk runs
    clean = pd.read_csv(out_clean / "results.csv").drop(columns=["pareto", "dominance_rank"])   # added by the CLI
    assert pd.read_csv(out / "results.csv").equals(clean)
    assert TRACE_COUNT["n"] == before                          # compiled programs reused


@pytest.mark.slow
def test_a_diverging_design_is_marked_and_its_chunk_mates_are_unchanged(tmp_path, cycles, clean_run):
    cfg, out_clean, _ = clean_run
    c = load_config(cfg)

    def poison(i, d):
        return d.replace(**{"engine.j_eq": float("nan")}) if i == 1 else d

    df, _ = run_sweep(c, str(tmp_path / "out"), progress=None, designs_override=poison)
    clean = pd.read_csv(out_clean / "results.csv").drop(columns=["pareto", "dominance_rank"])
    row = df[df.design_id == "d00001"].iloc[0]
    assert row.status in ("invalid", "diverged") and isinstance(row.reason, str) and row.reason
    mates = ["d00000", "d00002", "d00003"]
    a = df[df.design_id.isin(mates)].reset_index(drop=True)
    b = clean[clean.design_id.isin(mates)].reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b, check_dtype=False)   # a column with the invalid row is object-typed


@pytest.mark.slow
def test_nan_that_passes_validation_is_diverged(tmp_path, cycles, monkeypatch):
    """A design whose simulation produces NaN (rules cannot see it) gets status 'diverged'."""
    import jax.numpy as jnp
    c = load_config(write_cfg(tmp_path, cycles))

    def poison(i, d):   # a NaN pedal gain only shows up in the simulation
        return d.replace(**{"driver.kp": jnp.nan}) if i == 2 else d

    from hydrojax.sweep import runner
    monkeypatch.setattr(runner, "check_rules", lambda ds, **k: [[] for _ in ds])      # the runner's own lookup
    df, _ = run_sweep(c, str(tmp_path / "out"), progress=None, designs_override=poison)
    assert df[df.design_id == "d00002"].status.iloc[0] == "diverged"
    assert (df[df.design_id != "d00002"].status == "ok").all()


@pytest.mark.slow
def test_invalid_designs_are_reported_not_fatal(tmp_path, cycles, capsys):
    cfg = write_cfg(tmp_path, cycles, **{"\"power.p_threshold\" = [40e3, 50e3]":
                                         "\"accumulator.p_precharge\" = [13e6, 36e6]",
                                         "[variations]\n": "[base]\n\"accumulator.p_max\" = 35e6\n[variations]\n"})
    assert main([cfg, "--out", str(tmp_path / "out")]) == 0
    df = pd.read_csv(tmp_path / "out" / "results.csv")
    bad = df[df.status == "invalid"]
    assert len(bad) == 3 and bad.reason.str.contains("accumulator.p_precharge").all()
    assert main([cfg, "--out", str(tmp_path / "out")]) == 2          # existing folder needs --resume/--force
    assert "--resume" in capsys.readouterr().err


@pytest.mark.slow
def test_show_and_dry_run(clean_run, tmp_path, capsys):
    cfg, out, _ = clean_run
    assert main(["show", str(out), "--design", "d00001", "--out", str(tmp_path / "show")]) == 0
    assert sorted(os.listdir(tmp_path / "show")) == [".hydrojax-output", "hwfet60.png", "udds60.png"]
    assert main(["show", str(out), "--design", "d99999"]) == 2
    # --front: every front design's histories into the sweep folder (a copy here), report.html then links them
    import shutil
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    before = (copy / "report.html").read_text()
    front = sorted(pd.read_csv(copy / "pareto.csv").design_id)
    assert main(["show", str(copy), "--front", "--out", str(tmp_path / "x")]) == 2       # --out: one design only
    assert main(["show", str(copy), "--front"]) == 0
    page = (copy / "report.html").read_text()
    for i in front:
        assert sorted(os.listdir(copy / f"show_{i}")) == [".hydrojax-output", "hwfet60.png", "udds60.png"]
        assert f'href="show_{i}/udds60.png"' in page and f"--design {i}<" in before and f"--design {i}<" not in page
    assert main([cfg, "--dry-run"]) == 0
    assert "6 designs" in capsys.readouterr().out


def test_lhs_is_stratified_and_seeded(tmp_path, cycles):
    c = load_config(write_cfg(tmp_path, cycles, **{"samples = 3": "samples = 50"}))
    v = generate(c)
    x = np.array([d["accumulator.volume"] for d in v if d["power.p_threshold"] == 40e3])
    strata = np.floor((x - 0.06) / 0.04 * 50).astype(int)
    assert sorted(strata) == list(range(50))                  # one sample per stratum
    assert generate(c) == v                                    # same seed, same designs


@pytest.mark.parametrize("handling, message", [
    ("handling = 3", "scenarios.handling = 3"),
    ("handling = {driver = \"floor\"}", "scenarios.handling.driver"),
    ("handling = {speed = 80}", "scenarios.handling.speed: unknown key"),
])
def test_handling_config_errors_name_the_key(tmp_path, cycles, capsys, handling, message):
    cfg = write_cfg(tmp_path, cycles, **{"acceleration = false": "acceleration = false\n" + handling})
    assert main([cfg, "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "out").exists()


@pytest.mark.slow
def test_handling_scenario_gives_one_verdict_per_design(tmp_path, cycles):
    """SIS -> A -> the sine-with-dwell series per design, its metrics objectives can use; the conventional
    reference has no stability control (NaN, not a failure)."""
    cfg = write_cfg(tmp_path, cycles, **{
        "acceleration = false": "acceleration = false\nhandling = true", "samples = 3": "samples = 1",
        "chunk = 4": "chunk = 2", "metric = \"udds60.fuel_kg\"": "metric = \"handling.max_pass_amplitude_deg\"",
        "sense = \"min\"": "sense = \"max\""})
    df, _ = run_sweep(load_config(cfg), str(tmp_path / "out"), progress=None)
    designs = df[df["kind"] == "design"]
    assert len(designs) == 2 and set(designs["status"]) == {"ok"}
    assert np.all(designs["handling.a_ref_deg"].between(25.0, 32.0))
    runs = [2 * len(fm.amplitudes_deg(a)) for a in designs["handling.a_ref_deg"]]      # both directions
    assert np.all(designs["handling.runs"] == runs) and np.all(designs["handling.pass_fraction"].between(0.2, 0.8))
    conv = df[df["kind"] == "conventional"].iloc[0]
    assert conv["status"] == "ok" and math.isnan(conv["handling.pass_fraction"])


def test_designs_do_not_depend_on_the_order_keys_are_written_in(tmp_path, cycles):
    """A config and its JSON round trip (sorted keys, as tasks and `show` read it) generate the same designs."""
    import json
    from hydrojax.sweep.runner import config_from_json, spec_text
    cfg = load_config(write_cfg(tmp_path, cycles, **{
        "\"accumulator.volume\" = [0.06, 0.10]": "\"wheel_pm.displacement\" = [45e-6, 75e-6]\n"
                                                   "\"accumulator.volume\" = [0.06, 0.10]"}))
    assert generate(cfg) == generate(config_from_json(json.loads(spec_text(cfg))))


@pytest.mark.slow
def test_a_quasi_static_sweep_runs_its_cycles_on_that_model(tmp_path, cycles, clean_run, capsys):
    cfg = write_cfg(tmp_path, cycles, **{"chunk = 4": "chunk = 4\nfidelity = \"quasi_static\""})
    assert main([cfg, "--dry-run"]) == 0
    rate = lambda out: float(out.split(" design-s/s")[0].rsplit(" ", 1)[1])
    quick = rate(capsys.readouterr().out)
    assert main([clean_run[0], "--dry-run"]) == 0
    # the estimate knows the fidelity; on these 60 s excerpts each design's host time (HOST_S_PER_DESIGN, 6 ms)
    # weighs more than its quasi-static run (0.2 ms) and bounds the gain near 2x
    from hydrojax.sweep.__main__ import HOST_S_PER_DESIGN
    assert HOST_S_PER_DESIGN > 0 and quick > 1.5 * rate(capsys.readouterr().out)
    before = TRACE_COUNT["n"]
    assert main([cfg, "--out", str(tmp_path / "qs")]) == 0
    # the chunk shape and the paper reference on the quasi-static model, each serving both cycles; the conventional
    # reference runs the dynamic model, compiled already by clean_run
    assert TRACE_COUNT["n"] - before == 2
    df = pd.read_csv(tmp_path / "qs" / "results.csv")
    dyn = pd.read_csv(os.path.join(clean_run[1], "results.csv"))
    assert (df.status == "ok").all() and list(df.design_id) == list(dyn.design_id)
    # 60 s excerpts: engine starts and the end SOC weigh more than on a whole cycle; the fuel still agrees closely
    both = df.merge(dyn, on="design_id", suffixes=("_qs", "_dyn"))
    err = both["udds60.fuel_kg_qs"] / both["udds60.fuel_kg_dyn"] - 1.0
    assert np.all(np.abs(err[both.kind_qs == "design"]) < 0.1), err


@pytest.mark.slow
def test_a_sensitivity_sweep_writes_its_indices_from_its_own_results(tmp_path, cycles):
    # after the quasi-static test in this file: the same chunk shape and cycles, so no new program is compiled
    cfg = write_cfg(tmp_path, cycles, extra="[analysis]\nsensitivity = \"morris\"\nresamples = 50\n",
                    **{"method = \"lhs\"\n": "", "chunk = 4": "chunk = 4\nfidelity = \"quasi_static\""})
    out = tmp_path / "sens"
    assert main([cfg, "--out", str(out)]) == 0
    df = pd.read_csv(out / "results.csv")
    designs = df[df.kind == "design"].set_index("design_id")
    assert len(designs) == 3 * (2 + 1) and (designs.status == "ok").all()     # 3 trajectories of 2 factors
    t = pd.read_csv(out / "sensitivity.csv")
    assert list(t.columns) == list(sensitivity.MORRIS_COLUMNS)
    assert sorted(t.metric.unique()) == ["udds60.fuel_kg", "udds60.mpg_raw"] and (t.used == 3).all()
    # mu* of the fuel, recomputed by hand from results.csv: each step moves one input by a whole or a two-thirds
    # range; its effect is the fuel's change over the input's change of position in its range
    vol = (designs["accumulator.volume"] - 0.06) / 0.04
    thr = (designs["power.p_threshold"] - 40e3) / 10e3
    y = designs["udds60.fuel_kg"].to_numpy()
    effects = {"accumulator.volume": [], "power.p_threshold": []}
    for i in range(0, 9, 3):
        for j in (i, i + 1):
            dv, dp = vol.iloc[j + 1] - vol.iloc[j], thr.iloc[j + 1] - thr.iloc[j]
            name, dx = ("accumulator.volume", dv) if abs(dv) > abs(dp) else ("power.p_threshold", dp)
            effects[name].append((y[j + 1] - y[j]) / dx)
    got = t[t.metric == "udds60.fuel_kg"].set_index("input")
    for name, e in effects.items():
        assert got.loc[name, "mu_star"] == pytest.approx(np.mean(np.abs(e)), rel=1e-6)
    assert json.loads((out / "run.json").read_text())["sample"]["method"] == "salib-morris"
    report = (out / "report.md").read_text()
    assert "## Global sensitivity" in report and "![sensitivity](sensitivity.png)" in report
    assert (out / "sensitivity.png").stat().st_size > 0
    assert "id='sensitivity-json'" in (out / "report.html").read_text()


@pytest.mark.slow
def test_a_screen_sweep_reruns_the_quasi_static_front_dynamic(tmp_path, cycles, clean_run):
    cfg = write_cfg(tmp_path, cycles, **{"chunk = 4": "chunk = 4\nfidelity = \"screen\"\nscreen_neighbours = 1"})
    out = tmp_path / "screen"
    assert main([cfg, "--out", str(out)]) == 0
    df = pd.read_csv(out / "results.csv")
    dyn = pd.read_csv(os.path.join(clean_run[1], "results.csv")).set_index("design_id")
    designs = df[df.kind == "design"].set_index("design_id")
    sel = json.loads((out / "screen_selection.json").read_text())
    rerun = designs.fidelity == "dynamic"
    assert sorted(designs.index[rerun]) == [f"d{i:05d}" for i in sel["index"]]
    assert len(sel["quasi_static_front"]) + 1 == rerun.sum() < len(designs)     # the front and one neighbour
    assert set(sel["quasi_static_front"]) <= set(designs.index[rerun])
    # a re-run design's main columns are the dynamic model's (the dynamic sweep's values), its quasi-static ones kept
    for m in ("udds60.fuel_kg", "hwfet60.mpg_label"):
        np.testing.assert_allclose(designs.loc[rerun, m], dyn.loc[designs.index[rerun], m], rtol=1e-5)
        assert not np.allclose(designs.loc[rerun, m], designs.loc[rerun, f"quasi_static.{m}"], rtol=1e-7, atol=0)
        kept = designs.loc[~rerun]
        np.testing.assert_array_equal(kept[m], kept[f"quasi_static.{m}"])
    refs = df[df.kind != "design"]
    assert (refs.fidelity == "dynamic").all() and refs["quasi_static.udds60.fuel_kg"].isna().all()
    # the front only from dynamic values
    assert df.pareto.any() and (df.fidelity[df.pareto] == "dynamic").all()
    report = (out / "report.md").read_text()
    assert "## Screening" in report and f"{int(rerun.sum())} in all" in report
    # resume re-runs only a missing re-run chunk, with the same selection
    os.remove(out / "rerun" / "chunk_00000.csv")
    again, _ = run_sweep(load_config(cfg), str(out), progress=None)
    assert json.loads((out / "screen_selection.json").read_text()) == sel
    a = again[again.kind == "design"].set_index("design_id")
    np.testing.assert_allclose(a["udds60.fuel_kg"], designs["udds60.fuel_kg"], rtol=0, atol=0)
