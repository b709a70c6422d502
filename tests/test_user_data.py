"""The user's own data (issue #19 item 4): a supplier's pump/motor map (CSV) into the table loss model, a PAC2002
``.tir`` tyre file into TireParams, both through a sweep's ``[data]``; every bad-file case names the file and the
line or entry. Test files in tests/data/: ``pm107_motor_efficiency.csv`` (a 107 cc/rev motoring efficiency map
computed from the analytic model, 5 digits) and ``suv_pac2002.tir`` (the shipped JSON's coefficients in .tir
layout)."""
import os

import numpy as np
import pytest

from hydrojax.components import pump_motor as pm
from hydrojax.components import tire as ty
from hydrojax.design import loss_table_from_file, tire_from_file
from hydrojax.io.pump_motor_maps import parse_map_csv
from hydrojax.io import tires
from hydrojax.sweep.config import ConfigError, load_config
from hydrojax.sweep.runner import build_design
from hydrojax.units import BAR, CC, RPM

DATA = os.path.join(os.path.dirname(__file__), "data")
MAP = os.path.join(DATA, "pm107_motor_efficiency.csv")
TIR = os.path.join(DATA, "suv_pac2002.tir")


def rows(path=MAP):
    """The map's (x, rpm, bar, eta_vol, eta_mech) rows."""
    out = []
    for line in open(path):
        if line[0].isdigit():
            rpm, bar, x, ev, em = map(float, line.split(","))
            out.append((x, rpm, bar, ev, em))
    return np.array(out)


def machine(table, displacement=107 * CC):
    return pm.pump_motor_params(loss_model="table", table=table).replace(displacement=displacement)


def test_an_efficiency_map_gives_its_efficiencies_back_at_its_nodes_and_the_source_model_between_them():
    table = loss_table_from_file(MAP)
    assert table.displacement == pytest.approx(107 * CC)
    r = rows()
    e = pm.efficiencies(machine(table), r[:, 0], r[:, 1] * RPM, r[:, 2] * BAR)
    assert bool(np.all(e.motoring))
    # the smooth |x| and |omega| of the loss model (eps_x, eps_omega) move the lookup off the node by ~1e-6
    np.testing.assert_allclose(e.eta_v, r[:, 3], rtol=2e-5)
    np.testing.assert_allclose(e.eta_m, r[:, 4], rtol=2e-5)
    # between the nodes the trilinear table follows the analytic model the map was computed from: that loss set's
    # losses are linear in |x| and |omega| and nearly so in dp (no churning), so only the 5 digits and the leakage's
    # sqrt(dp) curvature remain (measured 1.0e-5 of efficiency)
    source = pm.pump_motor_params("pourmovahed_uw").replace(displacement=107 * CC)
    x, rpm, bar = np.meshgrid([0.5, 0.7, 0.9], [750.0, 1750.0, 2750.0], [125.0, 225.0, 325.0], indexing="ij")
    args = (x.ravel(), rpm.ravel() * RPM, bar.ravel() * BAR)
    got, ref = pm.efficiencies(machine(table), *args), pm.efficiencies(source, *args)
    assert np.max(np.abs(np.asarray(got.eta) - np.asarray(ref.eta))) < 1e-4


def test_a_map_scales_to_the_design_displacement_as_the_shipped_table_does():
    table = loss_table_from_file(MAP)
    big, small = machine(table), machine(table, 55 * CC)
    for args in ((0.5, 150.0, 2e7), (1.0, 300.0, 3e7)):
        qb, tb = pm.losses(big, *args)
        qs, ts = pm.losses(small, *args)
        np.testing.assert_allclose([qs, ts], np.array([qb, tb]) * 55 / 107, rtol=1e-6)


def test_a_loss_map_of_the_shipped_table_loads_to_the_shipped_table(tmp_path):
    shipped = loss_table_from_file()
    ax = [shipped.q_loss.axis(k) for k in range(3)]
    lines = [f"# displacement_cc_rev: {shipped.displacement / CC:.6g}", "speed_rpm,dp_bar,x,q_loss_lpm,t_loss_nm"]
    for i, x in enumerate(ax[0]):
        for j, w in enumerate(ax[1]):
            for k, p in enumerate(ax[2]):
                lines.append(f"{float(w / RPM)!r},{float(p / BAR)!r},{float(x)!r},"
                             f"{float(shipped.q_loss.values[i, j, k]) * 6e4!r},"
                             f"{float(shipped.t_loss.values[i, j, k])!r}")
    f = tmp_path / "loss.csv"
    f.write_text("\n".join(lines[:2] + lines[:1:-1]) + "\n")           # rows in any order
    got = loss_table_from_file(str(f))
    for a, b in ((got.q_loss, shipped.q_loss), (got.t_loss, shipped.t_loss)):
        assert a.shape == b.shape
        np.testing.assert_allclose(a.origin, b.origin, atol=1e-9)
        np.testing.assert_allclose(a.step, b.step, rtol=1e-12)
        np.testing.assert_allclose(a.values, b.values, rtol=1e-6, atol=1e-12)


def test_uneven_axes_are_resampled_exactly_at_the_nodes_and_a_pump_map_inverts_its_own_definitions(tmp_path):
    text = open(MAP).read().splitlines()
    keep = [ln for ln in text if not ln[0].isdigit() or ln.split(",")[0] not in ("1500", "2500")]
    f = tmp_path / "uneven.csv"
    f.write_text("\n".join(keep) + "\n")                               # speeds 500, 1000, 2000, 3000
    table = loss_table_from_file(str(f))
    np.testing.assert_allclose(table.q_loss.axis(1) / RPM, np.arange(500.0, 3001.0, 500.0))
    r = rows(str(f))
    e = pm.efficiencies(machine(table), r[:, 0], r[:, 1] * RPM, r[:, 2] * BAR)
    np.testing.assert_allclose(e.eta_v, r[:, 3], rtol=2e-5)
    np.testing.assert_allclose(e.eta_m, r[:, 4], rtol=2e-5)
    # the same efficiencies read as a pump's: evaluated pumping (x < 0 at omega > 0) they come back
    pump = tmp_path / "pump.csv"
    pump.write_text(open(MAP).read().replace("# mode: motor", "# mode: pump"))
    r = rows()
    e = pm.efficiencies(machine(loss_table_from_file(str(pump))), -r[:, 0], r[:, 1] * RPM, r[:, 2] * BAR)
    assert not bool(np.any(e.motoring))
    np.testing.assert_allclose(e.eta_v, r[:, 3], rtol=2e-5)
    np.testing.assert_allclose(e.eta_m, r[:, 4], rtol=2e-5)


GOOD = "# displacement_cc_rev: 55\n# mode: motor\nspeed_rpm,dp_bar,x,eta_vol,eta_mech\n" + "".join(
    f"{w},{p},{x},0.95,0.9\n" for x in (0.5, 1.0) for w in (1000, 2000) for p in (100, 200))


@pytest.mark.parametrize("edit, message", [
    (("# displacement_cc_rev: 55\n", ""), "no '# displacement_cc_rev: <D>' line"),
    (("displacement_cc_rev: 55", "displacement_cc_rev: big"), "line 1: displacement_cc_rev = 'big' is not a number"),
    (("# mode: motor\n", ""), "needs '# mode: motor' or '# mode: pump'"),
    (("eta_mech\n", "eta_m\n"), "line 3: columns speed_rpm, dp_bar, x, eta_vol, eta_m"),
    (("1000,100,0.5,0.95,0.9", "1000,100,0.5,0.95,abc"), "line 4: 'abc' is not a number"),
    (("1000,200,0.5,0.95,0.9", "1000,200,0.5,1.2,0.9"), "line 5: eta_vol = 1.2"),
    (("2000,100,0.5,0.95,0.9", "2000,100,0.5,0.95"), "line 6: 4 values, expected 5"),
    (("1000,100,1.0,0.95,0.9", "1000,100,0.0,0.95,0.9"), "line 8: x = 0: expected a displacement fraction in (0, 1]"),
    (("1000,100,1.0,0.95,0.9\n", ""), "x = 1, speed_rpm = 1000, dp_bar = 100 is missing"),
    (("2000,200,1.0,0.95,0.9", "1000,100,0.5,0.95,0.9"), "line 11: the node x = 0.5, speed_rpm = 1000, dp_bar = 100 "
                                                         "appears again (first on line 4)"),
    (("1000,100,0.5,0.95,0.9", "0,100,0.5,0.95,0.9"), "line 4: speed_rpm and dp_bar must be > 0"),
])
def test_a_bad_map_is_refused_with_the_file_and_the_line(edit, message):
    parse_map_csv(GOOD, "ok.csv")                                       # the unedited file loads
    with pytest.raises(ValueError) as e:
        parse_map_csv(GOOD.replace(*edit), "my_map.csv")
    assert str(e.value).startswith("my_map.csv: ") and message in str(e.value), str(e.value)


def test_a_tir_file_gives_the_shipped_coefficients():
    got, ref = tire_from_file(TIR), tire_from_file()
    for name in ty.FILE_FIELDS:
        assert getattr(got, name) == pytest.approx(getattr(ref, name), rel=1e-12), name
    assert tires.parse_tir(open(TIR).read())["MODEL"]["PROPERTY_FILE_FORMAT"] == "PAC2002"


@pytest.mark.parametrize("edit, message", [
    (("='PAC2002'", "='MF_61'"), "PROPERTY_FILE_FORMAT = 'MF_61': expected PAC2002 or MF_52"),
    (("PKY1                     = -19.797\n", ""), "no PKY1"),
    (("PCX1                     = 1.839", "PCX1                     = one"), "PCX1 = 'one' is not a number"),
    (("PDX1                     = 1.1387", "PDX1                     = 7.0"),
     "PDX1 = 7 is outside the physical range [0.5, 2] of vehicle.tire.PDX1"),
    (("[UNITS]", "[UNITS]\nthis line is wrong"), "is not a [SECTION] nor a KEY = value entry"),
    (("LENGTH                   ='meter'", "LENGTH                   ='inch'"), "[UNITS] LENGTH = 'inch'"),
])
def test_a_bad_tir_file_is_refused_with_the_file_and_the_entry(tmp_path, edit, message):
    f = tmp_path / "supplier.tir"
    f.write_text(open(TIR).read().replace(*edit))
    with pytest.raises(ValueError) as e:
        tire_from_file(str(f))
    assert str(e.value).startswith(str(f)) and message in str(e.value), str(e.value)


def test_a_tir_in_millimetres_is_converted(tmp_path):
    f = tmp_path / "mm.tir"
    f.write_text(open(TIR).read().replace("='meter'", "='mm'").replace("= 0.409", "= 409.0"))
    assert tire_from_file(str(f)).unloaded_radius == pytest.approx(0.409)


def test_a_sweep_designs_with_the_users_files_and_names_a_bad_one(tmp_path):
    (tmp_path / "pm.csv").write_text(open(MAP).read())
    (tmp_path / "t.tir").write_text(open(TIR).read().replace("PDX1                     = 1.1387",
                                                             "PDX1                     = 1.05"))
    text = ('name = "u"\n[data]\nwheel_pm_map = "pm.csv"\npump_map = "pm.csv"\ntire = "t.tir"\n[variations]\n'
            'samples = 2\n[variations.ranges]\n"wheel_pm.displacement" = [40e-6, 80e-6]\n')
    cfg_path = tmp_path / "u.toml"
    cfg_path.write_text(text)
    cfg = load_config(str(cfg_path))
    d = build_design(cfg, {"wheel_pm.displacement": 60e-6})
    assert d.wheel_pm.loss_model == "table" and d.pump.loss_model == "table"
    assert d.wheel_pm.table.displacement == pytest.approx(107 * CC) and float(d.wheel_pm.displacement) == 60e-6
    assert float(d.vehicle.tire.PDX1) == 1.05 and float(d.vehicle.tire.fz_nominal) > 0     # the truck's load kept
    # the machine's losses are the map's scaled to 60 cc/rev
    q, t = pm.losses(d.wheel_pm, 0.5, 150.0, 2e7)
    q0, t0 = pm.losses(machine(loss_table_from_file(MAP)), 0.5, 150.0, 2e7)
    np.testing.assert_allclose([q, t], np.array([q0, t0]) * 60 / 107, rtol=1e-5)
    lines = open(MAP).read().splitlines()
    first = next(i for i, ln in enumerate(lines) if ln[0].isdigit())
    lines[first] = lines[first].rsplit(",", 2)[0] + ",1.5,0.9"
    (tmp_path / "pm.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=rf"data.pump_map: .*pm.csv: line {first + 1}: eta_vol = 1.5"):
        load_config(str(cfg_path))
