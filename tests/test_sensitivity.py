"""Global sensitivity (issue #19 item 2, `[analysis] sensitivity`): the sample and the analysis the sweep runs, checked
on functions with known indices (the Ishigami function, a linear function) through the same config, design
generation and analysis code; the config's errors. No simulation here: test_sweep runs a sensitivity sweep end to
end."""
import dataclasses

import numpy as np
import pandas as pd
import pytest

from hydrojax.metrics import FLAGS
from hydrojax.sweep import sensitivity
from hydrojax.sweep.config import ConfigError, load_config, variations

RANGES = {"wheel_pm.displacement": (40e-6, 80e-6), "pump.displacement": (90e-6, 160e-6),
          "accumulator.volume": (0.05, 0.12)}


def write(tmp_path, analysis, samples, grid="", choices=""):
    ranges = "\n".join(f'"{k}" = [{a!r}, {b!r}]' for k, (a, b) in RANGES.items())
    text = (f'name = "s"\n[analysis]\n{analysis}\n[variations]\nsamples = {samples}\nseed = 7\n'
            f'[variations.ranges]\n{ranges}\n' + (f"[variations.grid]\n{grid}\n" if grid else "")
            + (f"[variations.choices]\n{choices}\n" if choices else "")
            + '[scenarios]\ncycles = ["udds", "hwfet"]\nacceleration = true\n')
    p = tmp_path / "s.toml"
    p.write_text(text)
    return load_config(str(p))


def frame(cfg, **metrics):
    """A finished sweep's rows as results.csv has them: one ok design per sample row, by design_id."""
    n = cfg.count()
    return pd.DataFrame(dict(design_id=[f"d{i:05d}" for i in range(n)], kind="design", status="ok", **metrics))


def unit_inputs(cfg):
    """Each generated design's range values mapped back to [0, 1] (what the sweep's designs hold)."""
    designs = variations(cfg)
    return np.array([[(v[k] - cfg.ranges[k][0]) / (cfg.ranges[k][1] - cfg.ranges[k][0])
                      for k in sensitivity.factors(cfg) if k in cfg.ranges] for v in designs])


def test_sobol_indices_of_the_ishigami_function_match_the_analytic_ones(tmp_path):
    # Ishigami & Homma (1990), a = 7, b = 0.1 on [-pi, pi]^3: S1 = (0.3139, 0.4424, 0), ST = (0.5576, 0.4424,
    # 0.2437) (Saltelli et al. 2008, "Global Sensitivity Analysis: The Primer", §1.2.8 / §4.6)
    cfg = write(tmp_path, 'sensitivity = "sobol"\nresamples = 200', 1024)
    assert cfg.count() == 1024 * (3 + 2)
    names = sensitivity.factors(cfg)
    x = -np.pi + 2 * np.pi * unit_inputs(cfg)
    a, b = 7.0, 0.1
    y = np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])
    v = a ** 2 / 8 + b * np.pi ** 4 / 5 + b ** 2 * np.pi ** 8 / 18 + 0.5
    s1 = [(0.5 * (1 + b * np.pi ** 4 / 5) ** 2) / v, (a ** 2 / 8) / v, 0.0]
    st = [(0.5 * (1 + b * np.pi ** 4 / 5) ** 2 + 8 * b ** 2 * np.pi ** 8 / 225) / v, (a ** 2 / 8) / v,
          (8 * b ** 2 * np.pi ** 8 / 225) / v]
    exact = pd.DataFrame(dict(input=names, S1=s1, ST=st)).set_index("input")
    t = sensitivity.analyze(cfg, frame(cfg, **{"combined.mpg_label": y, "accel.t_0_60_s": x[:, 1]}))
    got = t[t.metric == "combined.mpg_label"].set_index("input")
    for col in ("S1", "ST"):
        err = (got[col] - exact.loc[got.index, col]).abs()
        # N = 1024 base samples: the estimators' error is a few hundredths at most (here < 0.01); each analytic
        # value also lies inside its bootstrap interval
        assert (err < 0.03).all() and (err <= got[f"{col}_conf"]).all(), (col, got[col], exact[col])
    assert list(got["rank"]) == [1, 2, 3] and got["ST"].is_monotonic_decreasing
    # the second metric depends on one input only: all its variance is that input's
    one = t[t.metric == "accel.t_0_60_s"].set_index("input")
    assert one.loc["pump.displacement", "ST"] == pytest.approx(1.0, abs=0.02)
    assert one.drop("pump.displacement")[["S1", "ST"]].abs().max().max() < 1e-12


def test_each_sobol_block_moves_one_factor_from_a_to_b_including_listed_values(tmp_path):
    cfg = write(tmp_path, 'sensitivity = "sobol"', 8, grid='"power.p_threshold" = [30e3, 45e3, 60e3]',
                choices='layout = ["4WD", "FWD"]')
    names, k = sensitivity.factors(cfg), 5
    assert names[-2:] == ["power.p_threshold", "layout"] and cfg.count() == 8 * (k + 2)
    designs = variations(cfg)
    assert variations(cfg, 10, 17) == designs[10:17]            # chunk by chunk as the tasks build them
    assert {d["layout"] for d in designs} == {"4WD", "FWD"}
    assert {d["power.p_threshold"] for d in designs} == {30e3, 45e3, 60e3}
    for blk in range(8):
        rows = designs[blk * (k + 2):(blk + 1) * (k + 2)]
        a, b = rows[0], rows[-1]
        for j, name in enumerate(names):                       # row j + 1: A with factor j taken from B
            assert rows[j + 1] == {**a, name: b[name]}


def test_morris_effects_are_exact_for_a_linear_function_and_match_salib_on_ranges(tmp_path):
    cfg = write(tmp_path, 'sensitivity = "morris"\nresamples = 300', 40, choices='layout = ["4WD", "FWD"]')
    assert cfg.count() == 40 * 5
    names = sensitivity.factors(cfg)
    pos = sensitivity.positions(cfg)
    u = unit_inputs(cfg)
    np.testing.assert_allclose(pos[:, :3], u, atol=1e-12)       # the designs hold the positions' values
    layout = np.array([d["layout"] == "FWD" for d in variations(cfg)], float)
    np.testing.assert_array_equal(pos[:, 3], layout)
    coef = np.array([3.0, -2.0, 0.5, 5.0])
    y = np.column_stack([u, layout]) @ coef                     # the output change per whole range is the coefficient
    t = sensitivity.analyze(cfg, frame(cfg, **{"combined.mpg_label": y, "accel.t_0_60_s": y ** 2}))
    lin = t[t.metric == "combined.mpg_label"].set_index("input").loc[names]
    np.testing.assert_allclose(lin["mu"], coef, rtol=1e-9)
    np.testing.assert_allclose(lin["mu_star"], np.abs(coef), rtol=1e-9)
    np.testing.assert_allclose(lin["sigma"], 0.0, atol=1e-9)
    assert list(lin.sort_values("rank").index) == ["layout", names[0], names[1], names[2]]
    # on the ranges alone the statistics are SALib's own, bootstrap interval included
    from SALib.analyze import morris as salib_morris        # heavy: here, not in every test worker's collection
    x = np.array(sensitivity.unit_sample(cfg))
    ref = salib_morris.analyze(sensitivity._problem(4), x, y ** 2, num_resamples=300, seed=cfg.seed)
    sq = t[t.metric == "accel.t_0_60_s"].set_index("input").loc[names]
    for col in ("mu_star", "mu", "sigma", "mu_star_conf"):
        np.testing.assert_allclose(sq[col].to_numpy()[:3], np.asarray(ref[col])[:3], rtol=1e-9)


def test_a_design_without_a_value_drops_its_block_and_an_unfinished_sweep_is_refused(tmp_path):
    cfg = write(tmp_path, 'sensitivity = "sobol"', 16)
    y = unit_inputs(cfg) @ np.array([1.0, 2.0, 3.0])
    df = frame(cfg, **{"combined.mpg_label": y, "accel.t_0_30_s": y, "udds.flags": 0, "hwfet.flags": 0,
                       "accel.flags": 0})
    df.loc[7, "hwfet.flags"] = FLAGS["out_of_bounds"]           # block 1 (rows 5..9): combined from hwfet lost
    df.loc[12, "accel.t_0_30_s"] = np.inf                       # block 2: one metric only
    df.loc[3, "accel.flags"] = FLAGS["target_not_reached"]      # 60 mph not reached: its 0-30 still counts
    df.loc[17, "status"] = "invalid"                            # block 3: a rule-breaking design has no value
    t = sensitivity.analyze(cfg, df, metrics=["combined.mpg_label", "accel.t_0_30_s"]).set_index("metric")
    assert (t.loc["combined.mpg_label", "used"] == 14).all() and (t.loc["accel.t_0_30_s", "used"] == 14).all()
    t = sensitivity.analyze(cfg, df, metrics=["accel.t_0_30_s"])
    assert list(t.metric.unique()) == ["accel.t_0_30_s"]
    assert (t["total"] == 16).all()
    with pytest.raises(ValueError, match="not finished"):
        sensitivity.analyze(cfg, df.drop(index=3))


@pytest.mark.parametrize("analysis, extra, message", [
    ('sensitivity = "fast99"', "", "analysis.sensitivity = 'fast99'"),
    ('sensitivity = "sobol"', "", "variations.samples = 12: analysis.sensitivity 'sobol' keeps its balance"),
    ('sensitivity = "sobol"\nlevels = 4', "", "analysis.levels: only with analysis.sensitivity = 'morris'"),
    ('resamples = 100', "", "analysis.resamples: only with"),
    ('sensitivity = "morris"\nlevels = 1', "", "analysis.levels = 1"),
    ('sensitivity = "morris"\nresamples = 2', "", "analysis.resamples = 2"),
    ('sensitivity = "morris"\nconfidence = 1.5', "", "analysis.confidence = 1.5"),
    ('sensitivity = "morris"\nbogus = 1', "", "bogus"),
    ('sensitivity = "morris"\nmetrics = ["accel.t_0_90_s"]', "", "analysis.metrics[0] = 'accel.t_0_90_s'"),
    ('sensitivity = "morris"\nmetrics = "udds.mpg_raw"', "", "analysis.metrics = 'udds.mpg_raw'"),
    ('sensitivity = "morris"', 'method = "lhs"\n', "variations.method: not with analysis.sensitivity"),
    ('sensitivity = "morris"', "", "variations.grid.'power.p_threshold' = [40000.0]: one value is not a factor"),
    ('sensitivity = "morris"', "", 'run.fidelity = \\"screen\\"'),
])
def test_config_errors_name_the_key(tmp_path, analysis, extra, message):
    cfg = write(tmp_path, "", 12)                               # valid without the table
    text = open(cfg.path).read().replace("[analysis]\n", f"[analysis]\n{analysis}\n")
    text = text.replace("samples = 12\n", f"samples = 12\n{extra}")
    if "one value" in message:
        text += '[variations.grid]\n"power.p_threshold" = [40e3]\n'
    if "screen" in message:
        text += '[run]\nfidelity = "screen"\n'
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(ConfigError, match=None) as e:
        load_config(str(tmp_path / "s.toml"))
    assert message.replace("\\", "") in str(e.value), str(e.value)


def test_the_count_and_the_sample_follow_the_config(tmp_path):
    cfg = write(tmp_path, 'sensitivity = "morris"\nlevels = 6', 5)
    assert cfg.count() == 5 * 4 and len(variations(cfg)) == 20
    levels = np.unique(np.round(np.array(sensitivity.unit_sample(cfg)), 12))
    np.testing.assert_allclose(levels, np.linspace(0, 1, 6))    # a 6-level grid
    other = dataclasses.replace(cfg, seed=8)
    assert variations(other) != variations(cfg)


def test_an_oversized_sensitivity_sweep_is_refused_before_its_sample_is_drawn(tmp_path, capsys):
    from hydrojax.sweep.__main__ import main
    cfg = write(tmp_path, 'sensitivity = "sobol"', 1 << 18)           # 262,144 x 5 = 1,310,720 designs
    sensitivity._unit.cache_clear()
    assert main([cfg.path, "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "1310720 designs (262144 sobol base samples x 5 designs each)" in err and "--max-designs 1310720" in err
    assert "31.5 MB in every process for the salib sample" in err
    assert sensitivity._unit.cache_info().currsize == 0                # refused before SALib drew anything
