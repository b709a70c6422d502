"""Test helpers: dtype casting, pytree comparison, vmap-vs-loop and finite-difference gradient checks."""
import jax
import jax.numpy as jnp
import numpy as np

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
