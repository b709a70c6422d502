"""Test helpers: dtype casting, pytree comparison, vmap-vs-loop and finite-difference gradient checks."""
import jax
import jax.numpy as jnp
import numpy as np

from hydrojax.io.cycles import load_cycle
from hydrojax.numerics import cast_floats as cast  # noqa: F401  (every floating leaf as dtype; ints, bools kept)


def tree_allclose(a, b, rtol, atol=0.0):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


def stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def unstack(tree, n):
    return [jax.tree_util.tree_map(lambda x: x[i], tree) for i in range(n)]


def assert_vmap_equals_loop(fn, batched_args, n, rtol=1e-5, atol=0.0):
    """``jax.vmap(fn)`` over the leading axis of every arg equals a Python loop of ``jax.jit(fn)``."""
    out_v = jax.jit(jax.vmap(fn))(*batched_args)
    jf = jax.jit(fn)
    outs = [jf(*[jax.tree_util.tree_map(lambda x: x[i], a) for a in batched_args]) for i in range(n)]
    tree_allclose(out_v, stack(outs), rtol=rtol, atol=atol)


def central_fd(f, x, rel_step=1e-4):
    """Central finite difference of scalar f at scalar x (float64)."""
    h = rel_step * max(abs(float(x)), 1e-12)
    return (float(f(x + h)) - float(f(x - h))) / (2.0 * h)


# ---- a small sweep (tests/test_sweep.py, and the tuned sweep of tests/test_tune.py)

SWEEP_BASE = """
name = "t"
[variations]
method = "lhs"
samples = 3
seed = 3
[variations.ranges]
"accumulator.volume" = [0.06, 0.10]
[variations.grid]
"power.p_threshold" = [40e3, 50e3]
[scenarios]
cycles = ["{u}", "{h}"]
acceleration = false
[[objectives]]
metric = "{un}.mpg_raw"
sense = "max"
[[objectives]]
metric = "{un}.fuel_kg"
sense = "min"
[[constraints]]
metric = "{un}.trace_ok"
op = "=="
value = true
[run]
chunk = 4
dtype = "float32"
"""


def excerpt_cycles(d):
    """The first 60 s of UDDS and HWFET as CSV files in folder ``d`` (a sweep's short cycles): their paths."""
    paths = []
    for name in ("udds", "hwfet"):
        _, t, v = load_cycle(name)
        p = d / f"{name}60.csv"
        lines = ["time_s,speed_mps"] + [f"{a:g},{b:.6f}" for a, b in zip(t[:61], v[:61])]
        p.write_text("\n".join(lines) + "\n")
        paths.append(str(p))
    return paths


def write_sweep_cfg(tmp_path, cycles, extra="", name="cfg.toml", **subs):
    """:data:`SWEEP_BASE` on the ``cycles`` excerpts, plus ``extra``, with each ``subs`` key replaced by its value, as
    ``tmp_path/name``: its path."""
    text = SWEEP_BASE.format(u=cycles[0], h=cycles[1], un="udds60") + extra
    for k, v in subs.items():
        text = text.replace(k, v)
    p = tmp_path / name
    p.write_text(text)
    return str(p)
