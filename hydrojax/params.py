"""Parameter and state containers: frozen dataclasses registered as JAX pytrees.

Every float a user may sweep is a *leaf* (declared with :func:`param`); grids, counts and names are *static*
(declared with :func:`static`) and become part of the compiled program. Each parameter carries its unit, its
default and its physical range, so that one table of all parameters can be assembled from the containers
(:func:`param_rows`).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax

__all__ = ["pytree_dataclass", "param", "static", "state", "param_rows", "is_pytree_dataclass"]


def param(default: Any, unit: str, lo: float, hi: float, doc: str, derived_from: str | None = None):
    """A sweepable float leaf with its unit, physical range [lo, hi] and a one-line description.

    ``derived_from`` names the parameters a derived default is computed from (the default is then ``None``
    until the design resolves it).
    """
    meta = dict(kind="param", unit=unit, lo=lo, hi=hi, doc=doc, derived_from=derived_from)
    return dataclasses.field(default=default, metadata=meta)


def static(default: Any, doc: str = ""):
    """A static (compile-time) field: grids, counts, names, choices that change the program."""
    return dataclasses.field(default=default, metadata=dict(kind="static", doc=doc))


def state(doc: str = "", unit: str = ""):
    """A traced state or output field (no default): documented, not part of the parameter table."""
    return dataclasses.field(metadata=dict(kind="state", unit=unit, doc=doc))


def pytree_dataclass(cls):
    """Make ``cls`` a frozen dataclass and register it with JAX: static fields as meta, the rest as leaves."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = [f.name for f in fields if f.metadata.get("kind") != "static"]
    meta = [f.name for f in fields if f.metadata.get("kind") == "static"]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)
    if "replace" not in cls.__dict__:
        cls.replace = lambda self, **kw: dataclasses.replace(self, **kw)
    return cls


def is_pytree_dataclass(obj) -> bool:
    return dataclasses.is_dataclass(obj) and not isinstance(obj, type)


def param_rows(obj, prefix: str = "") -> list[dict]:
    """Flatten the ``param`` fields of a (nested) parameter container into table rows.

    Each row: path (dotted), unit, default (the value held by ``obj``), min, max, description, derived_from.
    """
    rows = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        path = f"{prefix}{f.name}"
        if is_pytree_dataclass(value):
            rows.extend(param_rows(value, prefix=path + "."))
        elif f.metadata.get("kind") == "param":
            m = f.metadata
            rows.append(dict(path=path, unit=m["unit"], default=value, min=m["lo"], max=m["hi"],
                             description=m["doc"], derived_from=m["derived_from"]))
    return rows


def get_path(obj, path: str):
    """The value at a dotted path (``"accumulator.volume"``); KeyError naming the first unknown part."""
    cur = obj
    for i, part in enumerate(path.split(".")):
        if not is_pytree_dataclass(cur) or part not in {f.name for f in dataclasses.fields(cur)}:
            raise KeyError(f"unknown parameter path {path!r} (no {part!r} under {'.'.join(path.split('.')[:i]) or 'the design'})")
        cur = getattr(cur, part)
    return cur


def replace_paths(obj, **updates):
    """A copy of ``obj`` with each dotted path replaced: ``replace_paths(d, **{"accumulator.volume": 0.1})``."""
    for path, value in updates.items():
        get_path(obj, path)  # validates the whole path first
        obj = _replace_one(obj, path.split("."), value)
    return obj


def _replace_one(obj, parts, value):
    head, rest = parts[0], parts[1:]
    new = value if not rest else _replace_one(getattr(obj, head), rest, value)
    return dataclasses.replace(obj, **{head: new})
