"""The engine's own audit: the fuel counted against the fuel map integrated independently plus the start fuel. It
is ~0 on the model as built (``tests/test_truck.py``, 400 s of UDDS) and must see a deliberately wrong fuel rate: it
is not a remainder of the counted fuel."""
import jax.numpy as jnp
import pytest

import hydrojax as hj
from hydrojax.components import engine as eng
from hydrojax.models import hybrid
from hydrojax.models.base import STRAIGHT, TruckInputs


def _firing_step():
    """One step of the paper truck cruising with its engine on past the crank (fuel from the map only)."""
    pp = hybrid.prepare(hj.paper_design(), STRAIGHT)
    s = hybrid.initial_state(pp, STRAIGHT, 0.2, v0=20.0, dtype=jnp.float64)      # low SOC: the engine runs
    e = pp.design.engine
    s = s.replace(engine=eng.initial_state(e, on=1.0, dtype=jnp.float64))
    u = TruckInputs(v_ref=20.0, v_ref_ahead=20.0, pedal=0.0, use_pedal=0.0, steer=0.0)
    return hybrid.step(pp, s, u, 0.01, STRAIGHT)[1]


def _residual(en):
    return float((en.fuel - en.fuel_map - en.start_fuel) / en.fuel)


@pytest.mark.slow
def test_the_engine_audit_closes_and_catches_a_wrong_fuel_rate(monkeypatch):
    en = _firing_step()
    assert float(en.fuel) > 0.0 and float(en.starts) == 0.0
    assert abs(_residual(en)) < 1e-12
    right = eng.fuel_rate
    monkeypatch.setattr(eng, "fuel_rate", lambda *a, **k: 1.05 * right(*a, **k))
    bad = _firing_step()
    assert _residual(bad) == pytest.approx(0.05 / 1.05, rel=1e-9)        # 5 % too much, seen as its own residual
    # and the whole audit sees it: the engine loss does not absorb it
    assert float(bad.engine_loss) == pytest.approx(float(en.engine_loss), rel=1e-9)
