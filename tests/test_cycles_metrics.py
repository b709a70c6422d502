import numpy as np
import pytest

from hydrojax.io.cycles import CycleError, load_cycle
from hydrojax.metrics import combined, label_city, label_highway, mpg, trace_errors, trace_tolerance_band
from hydrojax.units import MILE, MPH


def test_shipped_cycles_match_their_documented_length_and_distance():
    # hydrojax/data/cycles/README.md: UDDS 1370 rows, 11.990 km; HWFET 766 rows, 16.507 km (trapezoid = rectangle)
    for name, n, km, vmax_kmh in (("udds", 1370, 11.990, 91.25), ("hwfet", 766, 16.507, 96.40)):
        _, t, v = load_cycle(name)
        assert len(t) == n
        assert np.trapezoid(v, t) / 1000 == pytest.approx(km, abs=5e-4)
        assert v.max() * 3.6 == pytest.approx(vmax_kmh, abs=0.01)


@pytest.mark.parametrize("text, msg", [
    ("t,v\n0,0\n1,1\n", "header"),
    ("time_s,speed_mps\n0,0\n1,-1\n", "speed must be >= 0"),
    ("time_s,speed_mps\n0,0\n0,1\n", "increase strictly"),
    ("time_s,speed_mps\n0,0\n1,nan\n", "non-finite"),
    ("time_s,speed_mps\n0,0\n1,abc\n", "two numbers"),
    ("time_s,speed_mps\n1,0\n2,1\n", "start at 0"),
])
def test_bad_cycle_csv_is_rejected_with_a_clear_message(tmp_path, text, msg):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(CycleError, match=msg) as e:
        load_cycle(str(p))
    assert "bad.csv" in str(e.value)


def test_missing_file_names_the_shipped_cycles():
    with pytest.raises(CycleError, match="hwfet"):
        load_cycle("no_such_cycle.csv")


def test_label_formulas_and_combination():
    # SPEC §6: EPA raw 17.3 city / 24.9 hwy correspond to the 14 / 18 label
    assert label_city(17.3) == pytest.approx(14.0, abs=0.1)
    assert label_highway(24.9) == pytest.approx(18.0, abs=0.15)
    assert combined(14.0, 18.0) == pytest.approx(1 / (0.55 / 14 + 0.45 / 18))
    assert mpg(MILE, 3.785411784e-3 * 745.0) == pytest.approx(1.0)


def test_trace_band_counts_seconds_outside():
    t = np.arange(10.0)
    v = np.where(t < 5, 0.0, 10.0)
    lo, hi = trace_tolerance_band(t, v)
    # the +-1 s window widens the band around the step at t = 5
    assert lo[5] == pytest.approx(-2 * MPH) and hi[4] == pytest.approx(10 + 2 * MPH)
    follow = v.copy()
    follow[7] += 3 * MPH                     # one second 1 mph beyond the band
    outside, worst = trace_errors(lo, hi, follow)
    assert outside == 1.0 and worst == pytest.approx(1 * MPH)
