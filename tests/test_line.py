import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax.components import line
from hydrojax.units import MPA
from tests.helpers import assert_vmap_equals_loop, cast, central_fd, stack

P = line.LineParams()
# jitted once per shape: eager evaluation compiles primitive by primitive, which dominates the test time
drop = jax.jit(line.pressure_drop)
ddrop_dq = jax.jit(jax.grad(line.pressure_drop, argnums=1))
ddrop_dparams = jax.jit(jax.grad(line.pressure_drop))        # LineParams of d(dp)/d(leaf)


def q_at_re(p, re):
    """Flow (m^3/s) giving Reynolds number re."""
    return np.asarray(re) * math.pi * p.diameter * p.nu / 4.0


def hagen_poiseuille(p, q):
    return 128.0 * p.rho * p.nu * p.length * q / (math.pi * p.diameter ** 4)


def blasius(p, q):
    v = 4.0 * q / (math.pi * p.diameter ** 2)
    re = np.abs(v) * p.diameter / p.nu
    return 0.316 * re ** -0.25 * (p.length / p.diameter) * p.rho * v * np.abs(v) / 2.0


def test_defaults():
    assert (P.diameter, P.length, P.rho, P.nu) == (19e-3, 2.0, 870.0, 32e-6)
    pl = line.pump_line_params()
    assert (pl.diameter, pl.length) == (25.4e-3, 1.0)


@pytest.mark.parametrize("p", [P, line.pump_line_params()])
def test_laminar_and_turbulent_limits(p):
    """Below Re 2000 the drop is Hagen-Poiseuille, above 4000 Darcy-Weisbach/Blasius, both signs of q (rtol 1e-12:
    the same formula in float64, differently arranged)."""
    re_lam, re_turb = np.array([1.0, 100.0, 1189.0, 1999.0]), np.array([4001.0, 1e4, 5e4, 2e5])
    for s in (1.0, -1.0):
        q = s * q_at_re(p, re_lam)
        np.testing.assert_allclose(drop(p, q), hagen_poiseuille(p, q), rtol=1e-12)
        q = s * q_at_re(p, re_turb)
        np.testing.assert_allclose(drop(p, q), blasius(p, q), rtol=1e-12)
    np.testing.assert_allclose(line.reynolds(p, q_at_re(p, re_turb)), re_turb, rtol=1e-12)


def test_blend_is_continuous_c1_and_monotonic():
    """Across Re 2000-4000: no jumps (neighbour differences bounded by max slope * spacing), finite slopes, slope
    continuous at both ends (left/right slopes of the blend equal the pure laminar/turbulent slopes to 1e-6: the
    smoothstep weight has zero slope there), and the drop rises monotonically with flow."""
    re = np.linspace(1500.0, 4500.0, 6001)
    q = q_at_re(P, re)
    dp = np.asarray(drop(P, q))
    slope = np.asarray(jax.jit(jax.vmap(jax.grad(lambda v: line.pressure_drop(P, v))))(jnp.asarray(q)))
    assert np.all(np.isfinite(slope)) and np.all(slope > 0) and np.all(np.diff(dp) > 0)
    assert np.max(np.abs(np.diff(dp))) <= slope.max() * (q[1] - q[0]) * 1.0001
    g = lambda v: ddrop_dq(P, v)
    for re0, pure in ((2000.0, lambda v: hagen_poiseuille(P, v)), (4000.0, lambda v: blasius(P, v))):
        q0 = float(q_at_re(P, re0))
        pure_slope = central_fd(pure, q0, 1e-6)
        for side in (1 - 1e-9, 1 + 1e-9):
            assert float(g(q0 * side)) == pytest.approx(pure_slope, rel=1e-6)
    # in the blend the drop sits between the two curves (turbulent > laminar above Re ~1190)
    mid = (re > 2000) & (re < 4000)
    lo, hi = hagen_poiseuille(P, q[mid]), blasius(P, q[mid])
    assert np.all((dp[mid] >= lo) & (dp[mid] <= hi))


def test_zero_flow_odd_and_dissipative():
    assert float(drop(P, 0.0)) == 0.0
    g0 = float(ddrop_dq(P, 0.0))
    r_lam = 128.0 * P.rho * P.nu * P.length / (math.pi * P.diameter ** 4)
    assert g0 == pytest.approx(r_lam, rel=1e-12)                       # the laminar resistance, finite
    gp = ddrop_dparams(P, 0.0)
    assert all(np.isfinite(float(v)) for v in jax.tree_util.tree_leaves(gp))
    q = np.linspace(-5e-3, 5e-3, 1001)                                # up to ~Re 10000 both ways
    dp = np.asarray(drop(P, q))
    np.testing.assert_array_equal(dp, -np.asarray(drop(P, -q)))     # odd in q, bit for bit
    assert np.all(np.asarray(jax.jit(line.power_loss)(P, q)) >= 0.0)
    # port pressure = source - drop in the flow's direction
    assert float(line.port_pressure(P, 20 * MPA, 1e-3)) < 20 * MPA < float(line.port_pressure(P, 20 * MPA, -1e-3))


def test_gradient_wrt_diameter_matches_fd():
    """d(dp)/d(diameter, length, rho, nu) in laminar, blend and turbulent flow vs central differences (float64, rel
    step 1e-4: truncation ~1e-8 relative; 1e-6 tolerance)."""
    for re in (800.0, 3000.0, 9000.0):
        q = float(q_at_re(P, re))
        gp = ddrop_dparams(P, q)
        for name in ("diameter", "length", "rho", "nu"):
            f = lambda v: drop(P.replace(**{name: v}), q)
            assert float(getattr(gp, name)) == pytest.approx(central_fd(f, getattr(P, name)), rel=1e-6), (re, name)


def test_vmap_over_designs_equals_loop_float32():
    """8 line designs, flows spanning laminar, blend and turbulent, float32: vmap == loop within rtol 1e-5."""
    rng = np.random.default_rng(0)
    n = 8
    designs = [line.LineParams(diameter=float(rng.uniform(10e-3, 30e-3)), length=float(rng.uniform(0.5, 4.0)),
                               rho=float(rng.uniform(840, 890)), nu=float(rng.uniform(20e-6, 46e-6)))
               for _ in range(n)]
    re = np.array([300.0, 1500.0, 2100.0, 2900.0, 3700.0, 4200.0, 12000.0, 30000.0])
    q = np.array([q_at_re(d, r) for d, r in zip(designs, re)]) * rng.choice([-1, 1], n)
    batch = cast(stack(designs), jnp.float32)
    qs = cast(q, jnp.float32)
    assert drop(cast(designs[0], jnp.float32), qs[0]).dtype == jnp.float32
    # jit around the vmapped function: eager vmap would compile primitive by primitive (slow, same result)
    assert_vmap_equals_loop(jax.jit(lambda p, v: (line.pressure_drop(p, v), line.power_loss(p, v))), (batch, qs), n,
                            rtol=1e-5)
    g = jax.jit(jax.vmap(jax.grad(lambda p, v: line.pressure_drop(p, v))))(batch, qs)
    assert np.all(np.isfinite(np.asarray(g.diameter)))
