"""Gain tuning (issue #8): the gradient against finite differences, the smoke command end to end (batched over two
designs), the parameterisation, and config errors that name the key and write nothing.

Cost: two compilations of the truck's gradient (float64 for the check, float32 for the smoke run) dominate; about
2.5 min of CPU in all.
"""
import json
import os
import tomllib

import jax.numpy as jnp
import numpy as np
import pytest

import hydrojax as hj
from hydrojax.tune import GainBox, maneuver_grid
from hydrojax.sweep.__main__ import main as sweep
from hydrojax.sweep.config import load_config as load_sweep
from hydrojax.sweep.runner import run_sweep
from hydrojax.tune.__main__ import main
from hydrojax.tune.config import load_config
from tests.helpers import excerpt_cycles, write_sweep_cfg as write_cfg

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VSC = os.path.join(ROOT, "sweeps", "tune_vsc.toml")
SMOKE = os.path.join(ROOT, "sweeps", "tune_smoke.toml")


def test_gain_box_keeps_every_z_inside_the_box_and_round_trips():
    box = GainBox(("vsc.kp", "vsc.kd", "vsc.dead_band"), (1e4, 10.0, 0.0), (1e6, 1e5, 0.2), (True, True, False))
    z = jnp.array([[-40.0, 0.0, 40.0], [3.0, -3.0, 0.5]], jnp.float64)
    g = np.asarray(box.from_z(z))
    assert np.all(g >= np.array(box.lo)) and np.all(g <= np.array(box.hi))
    g0 = np.array([71000.0, 7100.0, 0.035])
    np.testing.assert_allclose(np.asarray(box.from_z(box.to_z(g0, jnp.float64))), g0, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(box.from_unit(jnp.array([0.5, 0.5, 0.5], jnp.float64), jnp.float64)),
                               [1e5, np.sqrt(1e6), 0.1], rtol=1e-10)     # log midpoints, linear midpoint


def test_maneuver_grid_crosses_every_list_and_pads_to_a_fixed_batch():
    m = maneuver_grid([57.0, 85.0, 114.0], (1.0, -1.0), (0.5, 0.9), (70.0, 90.0))
    assert len(m) == 24 and len({tuple(r.values()) for r in m.rows()}) == 24
    parts = list(m.chunks(10))
    assert [n for _, n in parts] == [10, 10, 4] and all(len(p) == 10 for p, _ in parts)


@pytest.mark.slow
def test_smoke_command_tunes_two_designs_at_once_and_writes_an_includable_gains_toml(tmp_path, capsys):
    out = tmp_path / "smoke"
    assert main([SMOKE, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert sum(line.startswith("iter ") for line in err.splitlines()) == 3          # progress per iteration
    for f in ("gains.toml", "criteria.csv", "loss_curve.csv", "loss_curve.png", "responses.png", "report.md",
              "run.json", "random_search.csv"):
        assert (out / f).exists(), f
    run = json.loads((out / "run.json").read_text())
    curve = np.array(run["loss_curve"])                                          # (iterations, designs)
    assert curve.shape == (3, 2) and np.all(np.isfinite(curve))
    assert np.all(curve.min(axis=0) < curve[0])                                  # both designs improved
    assert run["simulation_counts"]["gradient_runs"] >= 3 * 2 * 2
    assert all(v == 0 for v in run["nonfinite_gradients"].values())
    assert run["cost"]["gradient_over_forward"] > 1.0
    tuned = np.array(run["gains_tuned"])
    assert not np.allclose(tuned[0], tuned[1])                                   # each design its own gains

    # a sweep config includes gains.toml: its [base] carries the first design's tuned gains
    with open(out / "gains.toml", "rb") as f:
        g = tomllib.load(f)
    assert set(g["base"]) == {"vsc.kp", "vsc.ki", "vsc.kd"} and "tuned" in g
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'name = "t"\ninclude = ["{out / "gains.toml"}"]\n[scenarios]\ncycles = []\n'
                     '[[objectives]]\nmetric = "accel.t_0_60_s"\nsense = "min"\n')
    base = load_sweep(str(sweep)).base
    np.testing.assert_allclose([base[p] for p in ("vsc.kp", "vsc.ki", "vsc.kd")], tuned[0], rtol=1e-5)

    # the batched gradient has no cross-talk between designs: swapping them swaps the rows (same compiled program)
    from hydrojax.design import stack_designs
    from hydrojax.tune import Tuner
    from hydrojax.tune.config import build_designs
    cfg = load_config(SMOKE)
    d = build_designs(cfg)
    tn = Tuner(cfg.box, cfg.run, cfg.loss, cfg.optimizer)
    g0 = np.array([[71000.0, 35500.0, 7100.0], [90000.0, 30000.0, 9000.0]])
    l1, gr1, _ = tn.gradients(g0, stack_designs(d), [28.5, 28.5], cfg.maneuvers)
    l2, gr2, _ = tn.gradients(g0[::-1], stack_designs(d[::-1]), [28.5, 28.5], cfg.maneuvers)
    np.testing.assert_allclose(l1, l2[::-1], rtol=1e-6)
    np.testing.assert_allclose(gr1, gr2[::-1], rtol=1e-5, atol=1e-12)

    # the library entry a sweep would call per chunk gives the command's gains again (deterministic)
    from hydrojax.tune import tune_designs
    df = tune_designs(cfg, d)
    np.testing.assert_allclose(df[list(cfg.box.paths)].to_numpy(), tuned, rtol=1e-5)


@pytest.mark.slow
def test_sweep_tunes_each_design_when_asked(tmp_path, capsys):
    """[tune] config: every valid design gets its own gains from hydrojax.tune before it runs; the row records them.
    Uses the shipped smoke tuning config (two designs, three Adam steps); after the smoke run in this file, so the
    tuner's programs are this process's already."""
    cycles = excerpt_cycles(tmp_path)
    bad = write_cfg(tmp_path, cycles, name="bad.toml", **{"[run]": "[tune]\nconfig = \"nope.toml\"\n[run]"})
    assert sweep([bad, "--out", str(tmp_path / "bad")]) == 2 and "tune.config" in capsys.readouterr().err
    cfg = write_cfg(tmp_path, cycles, **{"[run]": f"[tune]\nconfig = \"{SMOKE}\"\n[run]",
                                         "samples = 3": "samples = 1"})
    df, _ = run_sweep(load_sweep(cfg), str(tmp_path / "out"), progress=None)
    designs = df[df["kind"] == "design"]
    assert len(designs) == 2 and set(designs["status"]) == {"ok"}
    assert np.all(designs["tune.loss_tuned"] <= designs["tune.loss_start"] + 1e-9)
    assert np.all(designs["tune.vsc.kp"].between(1e4, 1e6)) and designs["tune.vsc.kp"].nunique() >= 1


@pytest.mark.slow
def test_gradient_matches_central_differences_in_float64_on_a_full_sine_with_dwell():
    """The shipped loss (every term, the log-sum-exp peak and softplus margins) w.r.t. the five tuned VSC leaves, on
    a whole 120 deg sine with dwell (4.93 s, 493 steps, mu 0.9): reverse mode through the checkpointed scan against
    central differences with a relative step of 1e-4. Tolerance 1e-3 relative (measured ~1e-6 on the integrals;
    the soft peak's max over samples adds a little curvature)."""
    from hydrojax.tune.run import gradient_check
    cfg = load_config(VSC)
    check = gradient_check(cfg, hj.paper_design(), 28.5, amplitude_deg=120.0, mu_road=0.9, rel_step=1e-4)
    assert np.all(np.isfinite(check["autodiff"])) and np.all(np.abs(check["autodiff"]) > 0.0)
    assert check["max_rel_error"] < 1e-3, check


BAD = [
    ('unknown_top = 1\n', "unknown_top: unknown top-level key"),
    ('[gains]\n"vsc.kq" = [1.0, 2.0]\n', "gains.'vsc.kq': unknown parameter path"),
    ('[gains]\n"vsc.kp" = [1e4, 1e7]\n', "gains.'vsc.kp' = 10000000.0: expected a number in [0, 1e+06]"),
    ('[gains]\n"vsc.kp" = [2e5, 1e6]\n', "the start value 71000 of design 0 lies outside the box"),
    ('[maneuvers]\namplitude_deg = [100.0]\ndirection = [0.5]\n', "maneuvers.direction = [0.5]"),
    ('[loss.weights]\nyaw_eror = 1.0\n', "loss.weights.yaw_eror: unknown key"),
    ('[run]\nafter_cos_s = 1.0\n', "run.after_cos_s = 1.0"),
    ('[optimizer]\nmax_iter = 0\n', "optimizer.max_iter = 0: expected an integer >= 1"),
]


@pytest.mark.parametrize("snippet,message", BAD)
def test_a_bad_config_names_the_key_exits_2_and_writes_nothing(tmp_path, capsys, snippet, message):
    base = {"gains": '[gains]\n"vsc.kp" = [1e4, 1e6]\n',
            "maneuvers": '[maneuvers]\namplitude_deg = [100.0]\n'}
    for k in list(base):
        if snippet.startswith(f"[{k}]"):
            del base[k]
    text = 'name = "bad"\n' + snippet + "".join(base.values())
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert main([str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert not out.exists()
