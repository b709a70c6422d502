import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax.control.allocation import AllocationParams, blend_braking, drive_weights
from hydrojax.control import power_management
from hydrojax.control.power_management import PowerManagementParams

FRONT4 = jnp.array([1.0, 1.0, 0.0, 0.0])
ONE4 = jnp.ones(4)


def test_drive_weights_4wd_fwd_and_axle_groups():
    w4 = drive_weights(0.55, FRONT4, ONE4, ONE4)
    np.testing.assert_allclose(w4, [0.275, 0.275, 0.225, 0.225])
    wf = drive_weights(0.55, FRONT4, FRONT4, ONE4)          # FWD: the rear share moves to the front
    np.testing.assert_allclose(wf, [0.5, 0.5, 0.0, 0.0])
    wa = drive_weights(0.55, jnp.array([1.0, 0.0]), jnp.ones(2), 2 * jnp.ones(2))   # per-axle groups of 2
    np.testing.assert_allclose(wa, [0.275, 0.225])
    assert float(jnp.sum(wa * 2)) == pytest.approx(1.0)


def test_braking_is_hydraulic_first_and_conserves_the_demand():
    p = AllocationParams()
    cap = jnp.array([500.0, 500.0, 400.0, 400.0])
    regen, fric = blend_braking(p, -1000.0, cap, FRONT4, ONE4, 1.0)
    np.testing.assert_allclose(regen.sum(), -1000.0)
    np.testing.assert_allclose(fric, 0.0)
    regen, fric = blend_braking(p, -3000.0, cap, FRONT4, ONE4, 1.0)
    np.testing.assert_allclose(regen.sum(), -1800.0)
    np.testing.assert_allclose(fric.sum(), 1200.0)
    np.testing.assert_allclose(fric, [360.0, 360.0, 240.0, 240.0])
    regen, fric = blend_braking(p, -3000.0, cap, FRONT4, ONE4, 0.0)      # full accumulator: all friction
    np.testing.assert_allclose(regen, 0.0)
    np.testing.assert_allclose(fric.sum(), 3000.0)
    regen, fric = blend_braking(p, 500.0, cap, FRONT4, ONE4, 1.0)        # propulsion: nothing to brake
    np.testing.assert_allclose(regen, 0.0)
    np.testing.assert_allclose(fric, 0.0)


def test_thermostat_latch_dead_band_progression_and_kickdown():
    p = PowerManagementParams()
    s = power_management.initial_state(0.40, p)
    pmax = 120e3

    def run(s, soc, pedal=0.0, demand=0.0):
        return power_management.step(p, s, jnp.float32(soc), jnp.float32(pedal), jnp.float32(demand), jnp.float32(pmax))

    s, on, power = run(s, 0.35)               # inside the band, coming from above: off
    assert float(on) == 0.0 and float(power) == 0.0
    s, on, power = run(s, 0.30)               # reaches the bottom: on at threshold power
    assert float(on) == 1.0 and float(power) == pytest.approx(45e3)
    s, on, power = run(s, 0.36)               # back inside the band: still on (latched)
    assert float(on) == 1.0 and float(power) == pytest.approx(45e3)
    s, on, power = run(s, 0.25)               # half the span below the band: half-way to the maximum
    assert float(power) == pytest.approx(45e3 + 0.5 * (pmax - 45e3), rel=1e-5)
    s, on, power = run(s, 0.40)               # back at the top: off
    assert float(on) == 0.0 and float(power) == 0.0
    s, on, power = run(s, 0.60, pedal=1.0)    # kick-down: maximum at once, latch untouched
    assert float(on) == 1.0 and float(power) == pytest.approx(pmax)
    assert float(s.request_on) == 0.0
