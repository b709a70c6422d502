"""The engine's file formats: a fuel map (``speed_rpm, torque_Nm, fuel_g_per_s`` on a full regular grid) and a
wide-open-throttle curve (``speed_rpm, torque_Nm`` on an even speed grid) as CSV, read into SI tables with every
error naming the file, the line and the problem; the shipped V8 maps (``hydrojax/data/engine/``). The min-BSFC line
derived from them is :mod:`hydrojax.components.engine_map`'s."""
from __future__ import annotations

import csv
import io
import os

import numpy as np

from ..tables import RegularTable, make_table
from ..units import RPM
from .package import data_file

__all__ = ["DEFAULT_MAP", "DEFAULT_WOT", "load_map_csv", "load_wot_csv", "load_maps"]

DEFAULT_MAP = "engine/v8_4p6_fuel_map.csv"
DEFAULT_WOT = "engine/v8_4p6_wot.csv"


def _read_rows(path, kind: str, columns: tuple[str, ...]) -> tuple[str, np.ndarray]:
    """Rows of the named numeric columns from a CSV (str/PathLike or importlib Traversable); errors name the file."""
    if hasattr(path, "read_text") and not isinstance(path, (str, os.PathLike)):
        text, label = path.read_text(encoding="utf-8"), str(path)
    else:
        with open(path, encoding="utf-8") as f:
            text, label = f.read(), os.fspath(path)
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise ValueError(f"{kind} {label}: file is empty") from None
    missing = [c for c in columns if c not in header]
    if missing:
        raise ValueError(f"{kind} {label}: missing column(s) {missing}; found {header}, expected {list(columns)}")
    idx = [header.index(c) for c in columns]
    rows = []
    for lineno, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            rows.append([float(row[i]) for i in idx])
        except (ValueError, IndexError):
            raise ValueError(f"{kind} {label}: line {lineno}: cannot read numbers from {row!r}") from None
    if not rows:
        raise ValueError(f"{kind} {label}: no data rows")
    data = np.asarray(rows, dtype=np.float64)
    bad = ~np.isfinite(data)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ValueError(f"{kind} {label}: non-finite value in column {columns[c]!r} at data row {r + 1} "
                         f"(line {r + 2})")
    return label, data


def _regular_axis(values, kind, label, name, min_points=2):
    axis = np.unique(values)
    if len(axis) < min_points:
        raise ValueError(f"{kind} {label}: {name} axis needs at least {min_points} distinct values, got {len(axis)}")
    d = np.diff(axis)
    if not np.allclose(d, d[0], rtol=1e-6, atol=0.0):
        raise ValueError(f"{kind} {label}: {name} axis is not evenly spaced (steps from {d.min():g} to {d.max():g}); "
                         f"a regular grid is required")
    return axis


def load_map_csv(path) -> RegularTable:
    """Fuel map from a CSV with columns ``speed_rpm, torque_Nm, fuel_g_per_s`` (one row per grid point, any order).

    Checks: a complete regular grid (every speed with every torque, once), finite values, nonnegative fuel; each error
    names the file and the problem. Returns the table in SI: kg/s over (rad/s, N m).
    """
    kind = "fuel map"
    label, data = _read_rows(path, kind, ("speed_rpm", "torque_Nm", "fuel_g_per_s"))
    speeds = _regular_axis(data[:, 0], kind, label, "speed_rpm")
    torques = _regular_axis(data[:, 1], kind, label, "torque_Nm")
    neg = data[:, 2] < 0.0
    if neg.any():
        r = int(np.argmax(neg))
        raise ValueError(f"{kind} {label}: negative fuel rate {data[r, 2]:g} g/s at {data[r, 0]:g} rpm, "
                         f"{data[r, 1]:g} N m (data row {r + 1})")
    i = np.searchsorted(speeds, data[:, 0])
    j = np.searchsorted(torques, data[:, 1])
    count = np.zeros((len(speeds), len(torques)), dtype=np.int64)
    np.add.at(count, (i, j), 1)
    if (count > 1).any():
        a, b = np.argwhere(count > 1)[0]
        raise ValueError(f"{kind} {label}: duplicate grid point ({speeds[a]:g} rpm, {torques[b]:g} N m)")
    if (count == 0).any():
        a, b = np.argwhere(count == 0)[0]
        raise ValueError(f"{kind} {label}: incomplete grid: {int((count == 0).sum())} of {count.size} "
                         f"(speed, torque) points missing, e.g. ({speeds[a]:g} rpm, {torques[b]:g} N m)")
    fuel = np.empty_like(count, dtype=np.float64)
    fuel[i, j] = data[:, 2] * 1e-3     # g/s -> kg/s
    return make_table([speeds * RPM, torques], fuel)


def load_wot_csv(path) -> RegularTable:
    """WOT curve from a CSV with columns ``speed_rpm, torque_Nm`` on an evenly spaced speed grid, torque > 0.

    Returns N m over rad/s.
    """
    kind = "WOT curve"
    label, data = _read_rows(path, kind, ("speed_rpm", "torque_Nm"))
    order = np.argsort(data[:, 0])
    data = data[order]
    if len(np.unique(data[:, 0])) != len(data):
        raise ValueError(f"{kind} {label}: duplicate speeds")
    _regular_axis(data[:, 0], kind, label, "speed_rpm")
    if (data[:, 1] <= 0.0).any():
        r = int(np.argmax(data[:, 1] <= 0.0))
        raise ValueError(f"{kind} {label}: torque must be > 0, got {data[r, 1]:g} N m at {data[r, 0]:g} rpm")
    return make_table([data[:, 0] * RPM], data[:, 1])


def load_maps(fuel_map=None, wot=None) -> tuple[RegularTable, RegularTable, str | None]:
    """``(fuel map, WOT curve, name)`` from CSV paths, the shipped maps where a path is None; ``name``: the user
    map file's stem (None for the shipped map)."""
    name = None if fuel_map is None else os.path.splitext(os.path.basename(os.fspath(fuel_map)))[0]
    return (load_map_csv(data_file(DEFAULT_MAP) if fuel_map is None else fuel_map),
            load_wot_csv(data_file(DEFAULT_WOT) if wot is None else wot), name)
