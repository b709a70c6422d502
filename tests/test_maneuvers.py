"""The full 7-DOF truck through simulate: an uncontrolled sine with dwell (groundwork for issue #6)."""
import numpy as np
import pytest

import hydrojax as hj
from hydrojax import fmvss126 as fm
from hydrojax.scenarios import sine_with_dwell
from hydrojax.units import DEG


@pytest.mark.slow
def test_sine_with_dwell_left_and_right_mirror_each_other_and_close_the_audit():
    d = hj.paper_design()
    sc = sine_with_dwell(40.0, 1.0, after_cos_s=2.0)
    sc = sc.replace(steer_amplitude=np.array([40.0, -40.0]) * DEG)          # per design: left first, right first
    m, h = hj.simulate(sc, [d, d], log_every=0.01)
    assert np.all(m["flags"] == 0) and np.all(np.abs(m["audit_residual_pct"]) < 1.0)
    assert np.all(m["trace_ok"])                                             # the driver holds 80 km/h
    t, r, y = h["time_s"], h["yaw_rate"], h["y"]
    assert np.abs(r).max() > 0.1                                             # it turns (rad/s)
    np.testing.assert_allclose(r[0], -r[1], atol=1e-5)                       # mirror symmetry of the 7-DOF step
    np.testing.assert_allclose(y[0], -y[1], atol=1e-4)
    for i, direction in enumerate((1.0, -1.0)):
        hw = 40.0 * direction * fm.handwheel_deg(t - 1.0, 1.0)
        bos = fm.beginning_of_steer(t, hw)
        peak, r1, _ = fm.yaw_ratios(t, r[i], direction, t_steer0=1.0)
        assert np.sign(peak) == -direction and abs(r1) < 0.35
        assert fm.lateral_displacement_at(t, y[i], bos, direction) == pytest.approx(
            fm.lateral_displacement_at(t, y[0], bos, 1.0), rel=1e-4)
