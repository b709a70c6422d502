"""The whole hybrid truck through the public interface (issue #4): design handling, rules, and simulations on cycle
excerpts (full cycles are for reports; the closing note gives their numbers)."""
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hydrojax as hj
from hydrojax.devices import CPU_FLAGS
from hydrojax.simulate import TRACE_COUNT
from hydrojax.io.cycles import CycleError
from hydrojax.design import resolve
from hydrojax.units import CC


@pytest.fixture(scope="module")
def paper():
    return hj.paper_design()


@pytest.fixture(scope="module")
def udds400(paper):
    """First 400 s of UDDS (the paper's Fig. 6 window), logged at 1 s."""
    return hj.simulate(hj.drive_cycle("udds", duration_s=400), paper, log_every=1.0)


# ------------------------------------------------------------------------------------------------ the design

def test_dotted_paths_and_derived_defaults_follow_their_parents(paper):
    assert paper.get("accumulator.volume") == pytest.approx(20 * 3.785411784e-3)
    heavy = resolve(hj.paper_design().replace(**{"vehicle.chassis.mass": 4000.0, "vehicle.chassis.izz": None,
                                                 "vehicle.chassis.maneuver_mass": None,
                                                 "vehicle.tire.fz_nominal": None, "reservoir.volume": None,
                                                 "accumulator.volume": 0.1}))
    # an explicit mass is every test's load; Izz = 0.88 m l_f l_r follows it; the reservoir follows the accumulator
    assert float(heavy.get("vehicle.chassis.maneuver_mass")) == 4000.0
    assert float(heavy.get("vehicle.chassis.izz")) == pytest.approx(0.88 * 4000 * 3.67 * 0.45 * 3.67 * 0.55)
    # the tyre's nominal load follows the rating it is sized for (GVWR), not the test mass
    assert float(heavy.get("vehicle.tire.fz_nominal")) == pytest.approx(3629.0 * 9.80665 / 4)
    rated = resolve(heavy.replace(**{"vehicle.chassis.gvwr": 4000.0, "vehicle.tire.fz_nominal": None}))
    assert float(rated.get("vehicle.tire.fz_nominal")) == pytest.approx(4000 * 9.80665 / 4)
    assert float(heavy.reservoir.volume) > float(paper.reservoir.volume) * 1.2
    kept = resolve(paper.replace(**{"vehicle.chassis.izz": 9000.0, "vehicle.chassis.mass": 4000.0}))
    assert float(kept.get("vehicle.chassis.izz")) == 9000.0          # set explicitly: kept
    with pytest.raises(KeyError, match="volum"):
        paper.get("accumulator.volum")


def test_a_design_is_the_same_whatever_the_x64_mode_it_was_built_in():
    """Tables keep their host float64 values, so the grids derived from them (the min-BSFC line's power step) do
    not depend on JAX's x64 mode: a design built where float64 is enabled (this suite) and one built where it is
    not (the command-line tools) have one tree structure, hence one compiled program. Before, the line's step
    differed at float32 rounding (994.21965 against 994.21968 W) and the tuner traced its gradient twice."""
    with jax.enable_x64(False):
        d32 = hj.paper_design("FWD")
    d64 = hj.paper_design("FWD")
    assert jax.tree_util.tree_structure(d32) == jax.tree_util.tree_structure(d64)
    assert d32.engine.line_speed.step == d64.engine.line_speed.step
    np.testing.assert_array_equal(np.asarray(d32.engine.line_torque.values), np.asarray(d64.engine.line_torque.values))


def test_layouts_and_loss_sets():
    fwd, fwd110 = hj.paper_design("FWD"), hj.paper_design("FWD-110", "manufacturer")
    assert float(fwd.layout.rear_driven) == 0.0 and float(fwd.wheel_pm.displacement) == pytest.approx(55 * CC)
    assert float(fwd110.wheel_pm.displacement) == pytest.approx(110 * CC)
    assert float(fwd110.wheel_pm.c_h) == pytest.approx(53.6) and float(fwd110.pump.c_f) == pytest.approx(0.0537)
    with pytest.raises(ValueError, match="4WD"):
        hj.paper_design("RWD")
    with pytest.raises(ValueError, match="pourmovahed_uw"):
        hj.paper_design("4WD", "nope")


def test_parameter_table_and_generated_doc_are_in_step():
    df = hj.parameters()
    assert {"path", "unit", "default", "min", "max", "description", "derived_from"} <= set(df.columns)
    assert df.path.is_unique and (df["min"] <= df["default"]).all() and (df["default"] <= df["max"]).all()
    row = df.set_index("path").loc["reservoir.volume"]
    assert row.unit == "m^3" and "accumulator" in row.derived_from
    from hydrojax.reports.parameters import render
    with open("docs/parameters.md", encoding="utf-8") as f:
        assert f.read() == render(), "docs/parameters.md is stale: run python -m hydrojax.reports.parameters"


def test_rules_name_the_parameter_and_the_values(paper):
    assert hj.check_rules(paper) == [[]]
    bad = paper.replace(**{"accumulator.p_precharge": 41e6, "power.dead_band": 0.5,
                           "vehicle.chassis.roll_stiffness": 12e3, "vehicle.wheel.gear_ratio": 9.0})
    msgs = " | ".join(hj.check_rules(bad)[0])
    assert "accumulator.p_precharge" in msgs and "power.soc_high - power.dead_band" in msgs
    assert "K_phi" in msgs or "m*g*(h_cg" in msgs, msgs
    assert "speed_rated" in msgs
    assert len(hj.check_rules(hj.stack_designs([paper, bad]))) == 2


def test_user_cycle_csv_is_validated(tmp_path):
    p = tmp_path / "mine.csv"
    p.write_text("time_s,speed_mps\n0,0\n1,2\n2,1\n")
    s = hj.drive_cycle(str(p))
    assert s.name == "mine" and s.label == "" and s.duration_s == 2.0
    p.write_text("time_s,speed_mps\n0,0\n1,-2\n")
    with pytest.raises(CycleError, match="mine.csv"):
        hj.drive_cycle(str(p))


# ------------------------------------------------------------------------------------------------ simulations

@pytest.mark.slow
def test_udds_excerpt_follows_the_trace_closes_the_audit_and_stays_finite(udds400):
    m, h = udds400
    assert bool(m["trace_ok"][0]) and m["trace_s_outside"][0] == 0.0
    assert m["flags"][0] == 0
    # SPEC §8: audit residual within 1 % of the fuel energy (measured ~0.03 %)
    assert abs(m["audit_residual_pct"][0]) < 1.0
    # the engine's own audit: fuel counted = fuel map integrated independently + start fuel
    assert abs(m["engine_audit_residual_pct"][0]) < 1e-3
    assert all(np.all(np.isfinite(v)) for v in h.values())
    assert m["engine_starts"][0] >= 5 and 0.0 < m["mpg_raw"][0] < 100.0
    assert m["brake_kj"][0] < 0.05 * m["regen_kj"][0]            # hydraulic-first braking: friction only at the end


@pytest.mark.slow
def test_fig6_behaviour_in_the_first_400_s(udds400):
    """SPEC §7 Fig. 6: engine cycling while SOC sits in the 30-40 % band; the braking near 125 s lifts SOC well
    above the band with the engine off; the hard acceleration near 190-205 s pushes SOC under the band and the
    engine power above the threshold power."""
    _, h = udds400
    soc, on, p_cmd = h["soc"][0], h["engine_on"][0], h["engine_power_cmd"][0]
    t = h["time_s"]
    band = (t > 30) & (t < 115)
    # the thermostat keeps SOC near 30-40 %; small decelerations regenerate a few points above the band
    assert np.all((soc[band] > 0.27) & (soc[band] < 0.48)) and np.mean((soc[band] > 0.28) & (soc[band] < 0.41)) > 0.8
    assert np.sum(np.diff(on[band]) > 0.5) >= 2                   # engine starts inside the band window
    after_brake = (t >= 130) & (t <= 160)
    assert soc[after_brake].max() > 0.55 and on[(t >= 135) & (t <= 160)].max() == 0.0
    hard = (t >= 185) & (t <= 215)
    assert soc[hard].min() < 0.30 and p_cmd[hard].max() > 45e3 * 1.1


@pytest.mark.slow
def test_hwfet_excerpt_and_acceleration(paper):
    m, _ = hj.simulate(hj.drive_cycle("hwfet", duration_s=300), paper)
    assert bool(m["trace_ok"][0]) and abs(m["audit_residual_pct"][0]) < 1.0 and m["flags"][0] == 0
    a, _ = hj.simulate(hj.acceleration(20.0), paper)
    assert 4.0 < a["t_0_30_s"][0] < a["t_0_60_s"][0] < 20.0
    assert a["flags"][0] == 0 and abs(a["audit_residual_pct"][0]) < 1.0
    slow, _ = hj.simulate(hj.acceleration(5.0), paper)               # 60 mph is not reached in 5 s
    assert np.isinf(slow["t_0_60_s"][0]) and "target_not_reached" in hj.decode_flags(slow["flags"][0])


@pytest.mark.slow
def test_dt_convergence_at_the_default_dt(paper):
    """SPEC §8: halving dt changes MPG by < 0.5 % and 0-60 by < 1 % (measured on full cycles: 0.04 % UDDS,
    0.01 % HWFET). Here on a 150 s UDDS excerpt (the float32/float64 test's: its dt = 0.01 program is shared) and the
    acceleration run."""
    sc = hj.drive_cycle("udds", duration_s=150)
    m1, _ = hj.simulate(sc, paper, dt=0.01)
    m2, _ = hj.simulate(sc, paper, dt=0.005)
    assert m2["mpg_raw"][0] == pytest.approx(m1["mpg_raw"][0], rel=5e-3)
    a1, _ = hj.simulate(hj.acceleration(16.0), paper, dt=0.01)
    a2, _ = hj.simulate(hj.acceleration(16.0), paper, dt=0.005)
    assert a2["t_0_60_s"][0] == pytest.approx(a1["t_0_60_s"][0], rel=1e-2)


@pytest.mark.slow
def test_float32_and_float64_agree_on_every_metric(paper):
    sc = hj.drive_cycle("udds", duration_s=150)
    m32, _ = hj.simulate(sc, paper, dtype=jnp.float32)
    m64, _ = hj.simulate(sc, paper, dtype=jnp.float64)
    for k in m32:
        a, b = np.asarray(m32[k], np.float64), np.asarray(m64[k], np.float64)
        if k == "flags" or k.startswith("trace_ok"):
            assert np.array_equal(a, b), k
            continue
        # 0.5 % relative; absolute floors where a metric sits near zero (percentages, small energies, SOC changes)
        atol = {"audit_residual_pct": 0.05, "audit_mismatch_pct": 0.05, "soc_change": 2e-3,
                "engine_audit_residual_pct": 1e-3, "audit_residual_powertrain_pct": 0.15}.get(k, 0.0)
        if k.endswith("_kj"):
            atol = 1.0
        np.testing.assert_allclose(a, b, rtol=5e-3, atol=atol, err_msg=k)


@pytest.mark.slow
def test_batched_equals_single_and_compiles_once(paper):
    designs = [paper, paper.replace(**{"accumulator.volume": 0.09, "reservoir.volume": None}),
               hj.paper_design("FWD-110")]
    sc = hj.drive_cycle("udds", duration_s=60)
    before = TRACE_COUNT["n"]
    mb, _ = hj.simulate(sc, hj.stack_designs(designs), dtype=jnp.float64)
    mb2, _ = hj.simulate(sc, hj.stack_designs([d.replace(**{"power.p_threshold": 50e3}) for d in designs]),
                         dtype=jnp.float64)
    assert TRACE_COUNT["n"] - before == 1, "a changed parameter value must not recompile"
    assert not np.allclose(mb["fuel_kg"], mb2["fuel_kg"])
    for i, d in enumerate(designs):
        ms, _ = hj.simulate(sc, d, dtype=jnp.float64)
        for k in ("fuel_kg", "distance_m", "soc_end", "audit_residual_pct", "regen_kj"):
            np.testing.assert_allclose(mb[k][i], ms[k][0], rtol=1e-9, atol=1e-12, err_msg=k)


@pytest.mark.slow
def test_fwd_rear_wheels_carry_no_torque_and_per_design_start_soc():
    fwd = hj.paper_design("FWD")
    sc = hj.drive_cycle("udds", duration_s=60).replace(soc0=jnp.asarray([0.4, 0.6]))
    m, h = hj.simulate(sc, [fwd, fwd], log_every=1.0)
    assert np.all(h["pm_torque"][:, :, 1] == 0.0) and np.abs(h["pm_torque"][:, :, 0]).max() > 10.0
    assert m["soc_start"] == pytest.approx([0.4, 0.6], abs=1e-5)


@pytest.mark.slow
def test_loss_minimising_engagement_lowers_the_machine_losses(paper):
    """At light load fewer machines at higher displacement lose less, and idle machines off their wheels lose
    nothing (engagement mode 3, hydrojax.control.engagement)."""
    lm = paper.replace(**{"allocation.engagement": 3.0})
    sc = hj.drive_cycle("udds", duration_s=120)
    base, _ = hj.simulate(sc, paper)
    opt, _ = hj.simulate(sc, lm)
    assert bool(opt["trace_ok"][0]) and abs(opt["audit_residual_pct"][0]) < 1.0
    assert opt["audit_pm_loss_kj"][0] < 0.9 * base["audit_pm_loss_kj"][0]


def test_paper_designs_built_in_either_precision_stack_together():
    """A float32 sweep task (x64 off) that built a paper design first must not keep it out of a float64 batch: the
    cached design is per precision (the derived defaults resolve computes are in that precision; the tables are
    host float64 either way)."""
    with jax.enable_x64(False):
        hj.paper_design("FWD")
    assert len(hj.check_rules(hj.stack_designs([hj.paper_design("FWD"), hj.paper_design("FWD-110")]))) == 2


@pytest.mark.slow
def test_the_suites_xla_codegen_gives_the_default_codegens_results(paper):
    """tests/conftest.py compiles with XLA's loop emitters (half the compile time), and ``use_host_devices`` sets
    :data:`hydrojax.devices.CPU_FLAGS` (YNNPACK reductions off); a library user who calls neither runs XLA's
    defaults. The same 60 s of UDDS in a process on the defaults agrees with this process to float32 rounding: rtol
    1e-4 (the largest difference measured, 4e-4, is on the audit residual, compared here against the scale of its
    terms; the residuals, in %, to 1e-3 points)."""
    ours = ("fusion_emitters",) + tuple(CPU_FLAGS)
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if not any(k in f for k in ours))
    code = ("import json, hydrojax as hj\n"
            "m, _ = hj.simulate(hj.drive_cycle('udds', duration_s=60), [hj.paper_design()])\n"
            "print(json.dumps({k: float(v[0]) for k, v in m.items()}))")
    r = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, XLA_FLAGS=flags), capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    default = json.loads(r.stdout.strip().splitlines()[-1])
    here, _ = hj.simulate(hj.drive_cycle("udds", duration_s=60), [paper])
    scale = max(abs(default[k]) for k in default if k.startswith("audit_") and k.endswith("_kj"))
    assert set(default) == set(here)
    for k, v in default.items():
        # audit terms to 1e-4 of the largest term; the residuals (%, float32 rounding noise of ~1e-5 %) absolutely
        atol = 1e-3 if "residual" in k else 1e-4 * scale if k.startswith("audit_") else 1e-6
        assert float(here[k][0]) == pytest.approx(v, rel=1e-4, abs=atol, nan_ok=True), k
