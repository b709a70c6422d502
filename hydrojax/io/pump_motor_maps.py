"""Pump/motor loss tables as files: a supplier's map (CSV; ``[data] wheel_pm_map`` / ``pump_map`` of a sweep) and
the shipped loss table (``hydrojax/data/pump_motor/``), each read into the :class:`LossGrid` (axes and loss grids)
from which :func:`hydrojax.components.pump_motor.loss_table_from_arrays` builds the table the loss model
interpolates (:func:`hydrojax.design.loss_table_from_file` does both). The map is scaled to each design's displacement
as the shipped table is (losses times D / D_map, :func:`hydrojax.components.pump_motor.prepare`).

File format: ``#`` comment lines, among them ``# displacement_cc_rev: <D>`` (required: the unit the data were measured
on) and, for an efficiency map, ``# mode: motor`` or ``# mode: pump``; then a header and one row per grid node, every
combination of the three axes once (any order):

- efficiency map: ``speed_rpm, dp_bar, x, eta_vol, eta_mech`` (speed, pressure difference, displacement fraction in
  (0, 1], volumetric and mechanical efficiency in (0, 1]; speed and dp > 0, where the efficiencies are defined);
- loss map: ``speed_rpm, dp_bar, x, q_loss_lpm, t_loss_nm`` (leakage flow HP -> LP in L/min and loss torque in N m,
  both >= 0; speed, dp and x from 0, where a spinning unit at zero displacement still has drag and leakage).

Efficiencies become losses with the ideal flow ``Q = x*D*omega/(2 pi)`` and torque ``T = x*D*dp/(2 pi)``: motoring,
``eta_vol = Q/(Q + q_loss)`` and ``eta_mech = (T - t_loss)/T``; pumping, ``eta_vol = (Q - q_loss)/Q`` and ``eta_mech =
T/(T + t_loss)`` (so that :func:`~hydrojax.components.pump_motor.efficiencies` gives the map back at its nodes in that
mode; the other mode then follows from the same losses, as in the loss model itself). The table's axes start at zero:
a plane dp = 0 is added with no leakage and the loss torque of the lowest measured dp, and below the lowest measured
speed and fraction the losses are held (clamped), since a map says nothing there. Unevenly spaced axes are resampled
linearly onto the even grid of their smallest step (exact at the map's nodes).
"""
from __future__ import annotations

import io
import math
from typing import NamedTuple

import numpy as np

from ..units import BAR, CC, RPM
from .package import read_text

__all__ = ["LossGrid", "load_map_csv", "parse_map_csv", "parse_loss_table_csv", "load_loss_table", "DEFAULT_TABLE",
           "EFFICIENCY_COLUMNS", "LOSS_COLUMNS", "MAX_AXIS_POINTS"]

DEFAULT_TABLE = "pump_motor/pm55_pourmovahed_uw.csv"

EFFICIENCY_COLUMNS = ("speed_rpm", "dp_bar", "x", "eta_vol", "eta_mech")
LOSS_COLUMNS = ("speed_rpm", "dp_bar", "x", "q_loss_lpm", "t_loss_nm")
MAX_AXIS_POINTS = 201       # an axis resampled finer than this is refused (a map with a tiny step somewhere)
LPM = 1e-3 / 60.0           # m^3/s per L/min


class LossGrid(NamedTuple):
    """A loss table's data: evenly spaced, increasing axes (|x|, |omega| rad/s, dp Pa), leakage (m^3/s) and loss torque
    (N m) on their grid (nx, nw, np), and the displacement (m^3/rev) it was measured on; the arguments of
    :func:`hydrojax.components.pump_motor.loss_table_from_arrays`, in order."""
    abs_x: np.ndarray
    abs_omega: np.ndarray
    dp: np.ndarray
    q_loss: np.ndarray
    t_loss: np.ndarray
    displacement: float


def load_map_csv(path: str) -> LossGrid:
    """Read a pump/motor map file (module docstring); ValueError naming the file and the row on bad data."""
    with open(path, encoding="utf-8") as f:
        return parse_map_csv(f.read(), path)


def parse_map_csv(text: str, source: str = "<map>") -> LossGrid:
    meta, rows, header = {}, [], None
    for n, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            key, sep, value = s[1:].partition(":")
            if sep:
                meta[key.strip()] = (value.strip(), n)
            continue
        cells = [c.strip() for c in s.split(",")]
        if header is None:
            header = tuple(cells)
            if header not in (EFFICIENCY_COLUMNS, LOSS_COLUMNS):
                raise ValueError(f"{source}: line {n}: columns {', '.join(header)}; expected "
                                 f"{', '.join(EFFICIENCY_COLUMNS)} (efficiency map) or {', '.join(LOSS_COLUMNS)} "
                                 f"(loss map)")
            continue
        if len(cells) != len(header):
            raise ValueError(f"{source}: line {n}: {len(cells)} values, expected {len(header)} ({', '.join(header)})")
        try:
            values = [float(c) for c in cells]
        except ValueError:
            bad = next(c for c in cells if not _is_number(c))
            raise ValueError(f"{source}: line {n}: {bad!r} is not a number") from None
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"{source}: line {n}: a value is not finite")
        rows.append((n, values))
    if header is None or not rows:
        raise ValueError(f"{source}: no data rows (a header {', '.join(EFFICIENCY_COLUMNS)} or "
                         f"{', '.join(LOSS_COLUMNS)}, then one row per grid node)")
    if "displacement_cc_rev" not in meta:
        raise ValueError(f"{source}: no '# displacement_cc_rev: <D>' line (the displacement the map was measured at)")
    d_cc = _meta_number(meta, "displacement_cc_rev", source)
    if not 1.0 <= d_cc <= 1000.0:
        raise ValueError(f"{source}: line {meta['displacement_cc_rev'][1]}: displacement_cc_rev = {d_cc:g} outside "
                         f"[1, 1000] cc/rev")
    efficiency = header == EFFICIENCY_COLUMNS
    mode = meta.get("mode", ("", 0))[0].lower()
    if efficiency and mode not in ("motor", "pump"):
        raise ValueError(f"{source}: an efficiency map needs '# mode: motor' or '# mode: pump' (the efficiencies' "
                         f"definitions differ), got {mode or 'none'!r}")
    for n, (rpm, bar, x, a, b) in rows:
        if not (0.0 < x <= 1.0 if efficiency else 0.0 <= x <= 1.0):
            raise ValueError(f"{source}: line {n}: x = {x:g}: expected a displacement fraction in "
                             f"{'(0, 1]' if efficiency else '[0, 1]'}")
        if efficiency:
            if rpm <= 0 or bar <= 0:
                raise ValueError(f"{source}: line {n}: speed_rpm and dp_bar must be > 0 in an efficiency map "
                                 f"(the efficiencies are undefined at zero)")
            for name, eta in (("eta_vol", a), ("eta_mech", b)):
                if not 0.0 < eta <= 1.0:
                    raise ValueError(f"{source}: line {n}: {name} = {eta:g}: expected an efficiency in (0, 1]")
        else:
            if rpm < 0 or bar < 0:
                raise ValueError(f"{source}: line {n}: speed_rpm and dp_bar must be >= 0")
            if a < 0 or b < 0:
                raise ValueError(f"{source}: line {n}: q_loss_lpm and t_loss_nm must be >= 0 (losses)")
    data = np.array([v for _, v in rows])
    axes = [np.unique(data[:, k]) for k in (2, 0, 1)]          # x, speed, dp: the LossTable's axis order
    index = {}
    for (n, _), key in zip(rows, map(tuple, data[:, [2, 0, 1]])):
        if key in index:
            raise ValueError(f"{source}: line {n}: the node x = {key[0]:g}, speed_rpm = {key[1]:g}, "
                             f"dp_bar = {key[2]:g} appears again (first on line {index[key]})")
        index[key] = n
    shape = tuple(len(a) for a in axes)
    if len(rows) != int(np.prod(shape)):
        missing = next((x, w, p) for x in axes[0] for w in axes[1] for p in axes[2] if (x, w, p) not in index)
        raise ValueError(f"{source}: {len(rows)} rows do not fill the grid of {shape[0]} x, {shape[1]} speeds and "
                         f"{shape[2]} pressures (x = {missing[0]:g}, speed_rpm = {missing[1]:g}, dp_bar = "
                         f"{missing[2]:g} is missing)")
    grid = np.empty(shape + (2,))
    for key, (_, v) in zip(map(tuple, data[:, [2, 0, 1]]), rows):
        grid[tuple(np.searchsorted(a, k) for a, k in zip(axes, key))] = v[3:]
    x, rpm, bar = np.meshgrid(*axes, indexing="ij")
    omega, dp, d = rpm * RPM, bar * BAR, d_cc * CC / (2.0 * math.pi)
    if efficiency:
        q, t, ev, em = x * d * omega, x * d * dp, grid[..., 0], grid[..., 1]
        q_loss = q * (1.0 / ev - 1.0) if mode == "motor" else q * (1.0 - ev)
        t_loss = t * (1.0 - em) if mode == "motor" else t * (1.0 / em - 1.0)
    else:
        q_loss, t_loss = grid[..., 0] * LPM, grid[..., 1]
    axes = [axes[0], axes[1] * RPM, axes[2] * BAR]
    if axes[2][0] > 0:                      # the dp = 0 plane: no leakage, the lowest dp's loss torque
        axes[2] = np.concatenate([[0.0], axes[2]])
        q_loss = np.concatenate([np.zeros_like(q_loss[..., :1]), q_loss], axis=2)
        t_loss = np.concatenate([t_loss[..., :1], t_loss], axis=2)
    return _even(axes, q_loss, t_loss, d_cc * CC, source)


def _even(axes, q_loss, t_loss, displacement, source) -> LossGrid:
    """The table on evenly spaced axes: as given where they are, else resampled linearly at the smallest step."""
    from scipy.interpolate import RegularGridInterpolator  # heavy: scipy only to resample an uneven map
    names = ("x", "speed", "dp")
    new = []
    for name, a in zip(names, axes):
        if len(a) < 2:
            raise ValueError(f"{source}: the map has one {name} value only; a table needs at least two per axis")
        step = np.diff(a)
        if np.allclose(step, step[0], rtol=1e-9, atol=0.0):
            new.append(a)
            continue
        n = int(round((a[-1] - a[0]) / step.min())) + 1
        if n > MAX_AXIS_POINTS:
            raise ValueError(f"{source}: the {name} axis would need {n} points on an even grid at its smallest step "
                             f"(at most {MAX_AXIS_POINTS}): space its values more evenly")
        new.append(np.linspace(a[0], a[-1], n))
    if all(len(a) == len(b) for a, b in zip(axes, new)):
        return LossGrid(*axes, q_loss, t_loss, float(displacement))
    points = np.stack(np.meshgrid(*new, indexing="ij"), axis=-1)
    q = RegularGridInterpolator(axes, q_loss)(points)
    t = RegularGridInterpolator(axes, t_loss)(points)
    return LossGrid(*new, q, t, float(displacement))


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _meta_number(meta, key, source) -> float:
    value, n = meta[key]
    try:
        return float(value)
    except ValueError:
        raise ValueError(f"{source}: line {n}: {key} = {value!r} is not a number") from None


# ---- the shipped loss-table format (hydrojax.datagen.pump_motor_tables writes it) ---------------------------------

def parse_loss_table_csv(text: str) -> LossGrid:
    """Parse the loss-table CSV format (``# key: value`` header lines, then columns
    abs_x, abs_omega_rad_s, dp_pa, q_loss_m3_s, t_loss_nm; one row per grid node)."""
    meta = {}
    lines = text.splitlines()
    for line in lines:
        if line.startswith("#"):
            key, _, value = line[1:].partition(":")
            meta[key.strip()] = value.strip()
    data_lines = [ln for ln in lines if ln and not ln.startswith("#")]
    header = [h.strip() for h in data_lines[0].split(",")]
    expected = ["abs_x", "abs_omega_rad_s", "dp_pa", "q_loss_m3_s", "t_loss_nm"]
    if header != expected:
        raise ValueError(f"loss table columns {header}, expected {expected}")
    rows = np.loadtxt(io.StringIO("\n".join(data_lines[1:])), delimiter=",", ndmin=2)
    if "displacement_m3_rev" not in meta:
        raise ValueError("loss table lacks the '# displacement_m3_rev: ...' header line")
    axes = [np.unique(rows[:, k]) for k in range(3)]
    shape = tuple(len(a) for a in axes)
    if rows.shape[0] != int(np.prod(shape)):
        raise ValueError(f"loss table has {rows.shape[0]} rows, expected a full grid {shape}")
    order = np.lexsort((rows[:, 2], rows[:, 1], rows[:, 0]))
    rows = rows[order]
    return LossGrid(*axes, rows[:, 3].reshape(shape), rows[:, 4].reshape(shape), float(meta["displacement_m3_rev"]))


def load_loss_table(relpath: str = DEFAULT_TABLE) -> LossGrid:
    """Load a shipped loss table (``hydrojax/data/<relpath>``, through importlib.resources)."""
    return parse_loss_table_csv(read_text(relpath))
