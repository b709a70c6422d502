import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax.numerics import safe_pow, safe_sqrt, smooth_abs, smooth_max, smooth_sign
from hydrojax.tables import interp, make_table


def test_multilinear_is_exact_for_multilinear_data():
    x, y, z = np.linspace(0, 1, 5), np.linspace(-2, 2, 7), np.linspace(10, 20, 4)
    f = lambda a, b, c: 1.0 + 2 * a - 3 * b + 0.5 * c + a * b - 0.1 * b * c + 0.2 * a * b * c
    X, Y, Z = np.meshgrid(x, y, z, indexing="ij")
    t = make_table([x, y, z], f(X, Y, Z))
    rng = np.random.default_rng(0)
    q = [rng.uniform(0, 1, 50), rng.uniform(-2, 2, 50), rng.uniform(10, 20, 50)]
    np.testing.assert_allclose(interp(t, *q), f(*q), rtol=1e-12, atol=1e-12)


def test_1d_2d_and_clamping():
    x = np.linspace(0.0, 4.0, 5)
    t1 = make_table([x], x ** 2)
    np.testing.assert_allclose(interp(t1, jnp.array([0.5, 2.0, -1.0, 9.0])), [0.5, 4.0, 0.0, 16.0])
    y = np.linspace(0.0, 1.0, 3)
    t2 = make_table([x, y], x[:, None] + 10 * y[None, :])
    np.testing.assert_allclose(interp(t2, 1.5, 0.25), 4.0)
    np.testing.assert_allclose(interp(t2, 10.0, 10.0), 14.0)   # clamped to the corner


def test_gradients_finite_and_correct():
    x = np.linspace(0.0, 4.0, 5)
    t = make_table([x], 3.0 * x)
    g = jax.grad(lambda c: interp(t, c))(1.3)
    assert np.isclose(g, 3.0)
    gv = jax.grad(lambda v: interp(t.replace(values=v), 1.25))(t.values)
    np.testing.assert_allclose(gv, [0, 0.75, 0.25, 0, 0])
    assert np.isfinite(jax.grad(lambda c: interp(t, c))(10.0))   # clamped: zero slope, finite


def test_uneven_axis_rejected():
    with pytest.raises(ValueError, match="evenly spaced"):
        make_table([np.array([0.0, 1.0, 3.0])], np.zeros(3))


def test_safe_functions_have_finite_gradients_at_zero():
    for fn in (lambda v: safe_sqrt(v), lambda v: safe_pow(v, 0.75), lambda v: safe_pow(v, -0.25),
               lambda v: smooth_abs(v, 1e-3), lambda v: smooth_sign(v, 1e-3), lambda v: smooth_max(v, 0.0, 1e-3)):
        assert np.isfinite(fn(0.0)) and np.isfinite(jax.grad(fn)(0.0))
    assert safe_sqrt(4.0) == pytest.approx(2.0, abs=1e-6)


def test_dotted_paths_and_param_rows():
    from hydrojax.params import get_path, param, param_rows, pytree_dataclass, replace_paths, static

    @pytree_dataclass
    class Inner:
        volume: float = param(0.0757, "m^3", 0.001, 1.0, "shell volume")
        n: int = static(3)

    @pytree_dataclass
    class Outer:
        acc: Inner = Inner()
        mass: float = param(3629.0, "kg", 500.0, 20000.0, "vehicle mass")

    d = Outer()
    assert get_path(d, "acc.volume") == 0.0757
    d2 = replace_paths(d, **{"acc.volume": 0.1, "mass": 3000.0})
    assert d2.acc.volume == 0.1 and d2.mass == 3000.0 and d.acc.volume == 0.0757
    with pytest.raises(KeyError, match="'volum'"):
        get_path(d, "acc.volum")
    rows = param_rows(d)
    assert [r["path"] for r in rows] == ["acc.volume", "mass"] and rows[0]["unit"] == "m^3"
    leaves = jax.tree_util.tree_leaves(d)
    assert len(leaves) == 2     # the static count is not a leaf


def test_every_data_file_is_package_data_and_readable_through_importlib_resources():
    """A plain `pip install .` ships hydrojax/data through the package-data globs of pyproject.toml; every file
    there must match one, and be found through importlib.resources."""
    import fnmatch
    import pathlib
    import tomllib

    from hydrojax.io.package import data_file

    root = pathlib.Path(__file__).resolve().parents[1]
    globs = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["hydrojax"]
    files = [p.relative_to(root / "hydrojax") for p in (root / "hydrojax" / "data").rglob("*")
             if p.is_file() and p.suffix != ".py" and "__pycache__" not in p.parts]
    assert len(files) >= 8
    for f in files:
        assert any(fnmatch.fnmatch(str(f), g) for g in globs), f"{f} is not package data"
        assert data_file(str(f.relative_to("data"))).read_bytes() == (root / "hydrojax" / f).read_bytes()
