"""Sine-with-dwell inputs and FMVSS 126 criteria (SPEC §5) on synthetic signals (groundwork for issue #6)."""
import math

import numpy as np
import pytest

import hydrojax as hj
from hydrojax import fmvss126 as fm
from hydrojax.reports.fmvss126 import authority


def test_handwheel_profile_matches_the_definition():
    a = 100.0
    assert fm.handwheel_deg(0.0, a) == pytest.approx(0.0)
    assert fm.handwheel_deg(1.0 / (4 * 0.7), a) == pytest.approx(a)             # first peak at a quarter period
    assert fm.handwheel_deg(fm.T_DWELL_START - 1e-9, a) == pytest.approx(-a, abs=1e-6)
    assert fm.handwheel_deg(1.3, a) == pytest.approx(-a)                         # the dwell
    assert fm.T_DWELL_END == pytest.approx(1.5714, abs=1e-4) and fm.T_COS == pytest.approx(1.9286, abs=1e-4)
    assert fm.handwheel_deg(fm.T_COS - 1e-9, a) == pytest.approx(0.0, abs=1e-5)  # continuous into zero at COS
    assert fm.handwheel_deg(fm.T_DWELL_END + 1e-9, a) == pytest.approx(-a, abs=1e-5)   # continuous out of the dwell
    assert fm.handwheel_deg(3.0, a) == 0.0 and fm.handwheel_deg(-0.1, a) == 0.0


def test_amplitude_series():
    s = fm.amplitudes_deg(27.0)                      # 6.5A = 175.5 < 270: runs up to 270 deg
    assert s[0] == pytest.approx(40.5) and s[-1] == pytest.approx(270.0) and len(s) == 18
    assert np.allclose(np.diff(s), 13.5)
    big = fm.amplitudes_deg(50.0)                    # 6.5A = 325 > 300: capped
    assert big[-1] == 300.0 and big[-2] == pytest.approx(275.0)
    mid = fm.amplitudes_deg(44.0)                    # 6.5A = 286 > 270: the last run at 6.5A
    assert mid[-1] == pytest.approx(286.0)
    with pytest.raises(ValueError):
        fm.amplitudes_deg(0.0)


def test_bos_yaw_ratios_and_displacement_on_a_synthetic_response():
    t = np.arange(0.0, 5.0, 0.001)
    hw = fm.handwheel_deg(t, 100.0)
    bos = fm.beginning_of_steer(t, hw)
    assert bos == pytest.approx(math.asin(0.05) / (2 * math.pi * 0.7), abs=2e-3)
    # yaw rate: the handwheel lagged by 0.2 s, then from COS + 0.2 s a tail in the reversed direction decaying
    # with a 0.5 s time constant (an under-damped recovery would cross zero instead)
    t_d = fm.T_COS + 0.2
    r = np.where(t < t_d, 0.004 * fm.handwheel_deg(t - 0.2, 100.0), -0.3 * np.exp(-(t - t_d) / 0.5))
    peak, r1, r175 = fm.yaw_ratios(t, r, direction=+1.0)
    assert peak == pytest.approx(-0.4, rel=1e-3)                 # the dwell's yaw rate, opposite to the first steer
    assert r1 == pytest.approx(0.75 * math.exp(-0.8 / 0.5), rel=1e-3)
    assert r175 == pytest.approx(0.75 * math.exp(-1.55 / 0.5), rel=1e-3)
    y = np.where(t > bos, 0.5 * (t - bos) ** 2, 0.0)             # 1 m/s^2 towards the first steer direction
    assert fm.lateral_displacement_at(t, y, bos, +1.0) == pytest.approx(0.5 * 1.07 ** 2, rel=1e-3)
    assert fm.lateral_displacement_at(t, -y, bos, -1.0) == pytest.approx(0.5 * 1.07 ** 2, rel=1e-3)


def test_criteria():
    assert fm.criteria(0.2, 0.1, 2.0, 150, 27, 3629) == (True, True)
    assert fm.criteria(0.4, 0.1, 2.0, 150, 27, 3629) == (False, False)
    assert fm.criteria(0.2, 0.1, 1.6, 150, 27, 3629) == (True, True)         # 1.52 m above 3500 kg GVWR
    assert fm.criteria(0.2, 0.1, 1.6, 150, 27, 3000) == (True, False)        # 1.83 m at or below
    assert fm.criteria(0.2, 0.1, 0.5, 100, 27, 3000) == (True, True)         # below 5A: no displacement criterion


def test_the_report_authority_is_the_models_machine_and_friction_circle():
    """reports.fmvss126.authority reads the model's own functions: with the P/M loss coefficients zeroed its one-side
    figure is the ideal G D dp / (2 pi eta_g) through both wheels of a side at arm T/2 (to the smooth signs' 1e-6);
    with the shipped losses a pumping machine absorbs more (its loss torque adds, a few per cent at 80 km/h); the
    brake figure is the friction circle at the wheel's load, and more once it gives up its cornering force."""
    d = hj.paper_design()
    lossless = d.replace(**{f"wheel_pm.{k}": 0.0 for k in ("c_s", "c_st", "c_v", "c_f", "c_h")})
    a0, a = authority(lossless), authority(d)
    dp = (a0["p_hp_mpa"] - a0["p_lp_mpa"]) * 1e6
    w, c = d.vehicle.wheel, d.vehicle.chassis
    ideal = (w.gear_ratio * d.wheel_pm.displacement / (2 * math.pi) * dp / w.gear_efficiency / d.vehicle.tire.radius
             * 0.5 * (c.track_front + c.track_rear) / 1e3)                    # 2 wheels x F x T/2, kN m
    assert a0["one_side_knm"] == pytest.approx(ideal, rel=1e-5)
    assert 1.0 < a["one_side_knm"] / ideal < 1.10 and a["both_sides_knm"] == pytest.approx(2 * a["one_side_knm"])
    assert a["one_side_40mpa_knm"] > a["one_side_knm"]
    assert 0.0 < a["esc_outer_front_knm"] < a["esc_outer_front_no_cornering_knm"]
    mu, fz = d.vehicle.tire.mu_road, a["fz_outer_front_n"]
    arm = 0.5 * (c.track_front + c.track_rear) / 2.0                           # T/2
    assert a["esc_outer_front_no_cornering_knm"] == pytest.approx(mu * fz * arm / 1e3, rel=3e-4)   # safe_sqrt's 1 N
