"""Differentiable interpolation on regular grids (1-D, 2-D, 3-D), clamped at the edges.

A table's values are leaves (differentiable, batchable); its grid (origin, step, size) is static, so a table of a
given shape compiles once. Multilinear interpolation: exact for data linear in each axis, continuous everywhere,
gradients w.r.t. coordinates and values finite (zero w.r.t. a coordinate outside the grid, where it is clamped).
"""
from __future__ import annotations

import itertools

import jax.numpy as jnp
import numpy as np

from .params import pytree_dataclass, static

__all__ = ["RegularTable", "make_table", "interp", "grid_axis"]


@pytree_dataclass
class RegularTable:
    """Values on a regular grid: ``values[i, j, ...]`` at ``origin[k] + i*step[k]`` along axis k."""
    values: jnp.ndarray
    origin: tuple = static((), "grid origin per axis")
    step: tuple = static((), "grid step per axis")

    @property
    def shape(self):
        return tuple(np.shape(self.values))

    def axis(self, k):
        """The grid coordinates of axis ``k`` (numpy, float64)."""
        return grid_axis(self.origin[k], self.step[k], self.shape[k])


def grid_axis(origin, step, n):
    return origin + step * np.arange(n, dtype=np.float64)


def make_table(axes, values) -> RegularTable:
    """Build a table from coordinate vectors (each evenly spaced, increasing) and values of matching shape."""
    axes = [np.asarray(a, dtype=np.float64) for a in axes]
    # the values stay host float64 arrays (a run casts them to its dtype): a table, and every grid derived from its
    # values (the engine's min-BSFC line), is then the same whatever JAX's x64 mode when it was built
    values = np.asarray(values, dtype=np.float64)
    if values.shape != tuple(len(a) for a in axes):
        raise ValueError(f"table values shape {values.shape} does not match axes {[len(a) for a in axes]}")
    origin, step = [], []
    for k, a in enumerate(axes):
        if len(a) < 2:
            raise ValueError(f"table axis {k} needs at least 2 points, got {len(a)}")
        d = np.diff(a)
        if np.any(d <= 0) or not np.allclose(d, d[0], rtol=1e-9, atol=0.0):
            raise ValueError(f"table axis {k} is not evenly spaced and increasing")
        origin.append(float(a[0]))
        step.append(float(d[0]))
    return RegularTable(values=values, origin=tuple(origin), step=tuple(step))


def interp(table: RegularTable, *coords):
    """Multilinear interpolation of ``table`` at ``coords`` (one array per axis, broadcast together)."""
    ndim = len(table.origin)
    if len(coords) != ndim:
        raise ValueError(f"table has {ndim} axes, got {len(coords)} coordinates")
    values = jnp.asarray(table.values)          # host tables (numpy) index with traced indices too
    coords = jnp.broadcast_arrays(*[jnp.asarray(c) for c in coords])
    dtype = jnp.result_type(values.dtype, *[c.dtype for c in coords])
    idx, frac = [], []
    for k, c in enumerate(coords):
        n = values.shape[k]
        s = (c - table.origin[k]) / table.step[k]
        s = jnp.clip(s, 0.0, n - 1.0)
        i = jnp.clip(jnp.floor(s), 0, n - 2).astype(jnp.int32)
        idx.append(i)
        frac.append((s - i).astype(dtype))
    out = jnp.zeros(coords[0].shape, dtype)
    for corner in itertools.product((0, 1), repeat=ndim):
        w = 1.0
        for k, bit in enumerate(corner):
            w = w * (frac[k] if bit else 1.0 - frac[k])
        out = out + w * values[tuple(i + bit for i, bit in zip(idx, corner))]
    return out
