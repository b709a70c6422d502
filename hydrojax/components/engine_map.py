"""The engine's maps prepared for the hot path (numpy, once per design): checks that the fuel map and WOT curve
suit the operating point (WOT power unimodal, the ranges nested), the min-BSFC line (:func:`derive_line`), the
engine's parameters from its maps (:func:`engine_params`), and the map's figures (:func:`min_bsfc`,
:func:`iso_power_defect`). The traced functions are :mod:`hydrojax.components.engine`'s; reading the CSV files is
:mod:`hydrojax.io.engine_maps`'."""
from __future__ import annotations

import math
import warnings

import numpy as np

from ..tables import RegularTable, make_table
from ..units import RPM
from .engine import EngineParams

__all__ = ["engine_params", "rederive", "derive_line", "min_bsfc", "iso_power_defect"]


def _interp_np(table: RegularTable, *coords):
    """numpy float64 twin of :func:`hydrojax.tables.interp` (construction-time brute force)."""
    values = np.asarray(table.values, dtype=np.float64)
    coords = np.broadcast_arrays(*[np.asarray(c, dtype=np.float64) for c in coords])
    idx, frac = [], []
    for k, c in enumerate(coords):
        n = values.shape[k]
        s = np.clip((c - table.origin[k]) / table.step[k], 0.0, n - 1.0)
        i = np.clip(np.floor(s), 0, n - 2).astype(np.int64)
        idx.append(i)
        frac.append(s - i)
    out = np.zeros(coords[0].shape)
    for corner in np.ndindex(*(2,) * len(coords)):
        w = 1.0
        for k, bit in enumerate(corner):
            w = w * (frac[k] if bit else 1.0 - frac[k])
        out = out + w * values[tuple(i + bit for i, bit in zip(idx, corner))]
    return out


def _speed_end(wot: RegularTable) -> float:
    """Highest engine speed (rad/s): the end of the WOT curve (checked to lie inside the map)."""
    return float(wot.axis(0)[-1])


def _check_maps(fuel_map: RegularTable, wot: RegularTable, omega_idle: float):
    ms, mt, ws = fuel_map.axis(0), fuel_map.axis(1), wot.axis(0)
    tol = 1e-9 * ms[-1]
    if ws[-1] > ms[-1] + tol or omega_idle < ms[0] - tol:
        raise ValueError(f"engine maps: the WOT speed range up to {ws[-1] / RPM:.0f} rpm and idle "
                         f"{omega_idle / RPM:.0f} rpm must lie inside the fuel map's {ms[0] / RPM:.0f}-"
                         f"{ms[-1] / RPM:.0f} rpm")
    if np.max(np.asarray(wot.values)) > mt[-1] + 1e-9:
        raise ValueError(f"engine maps: WOT torque peak {np.max(np.asarray(wot.values)):.1f} N m exceeds the fuel "
                         f"map's top torque {mt[-1]:.1f} N m")
    if omega_idle >= ws[-1]:
        raise ValueError(f"engine maps: idle {omega_idle / RPM:.0f} rpm is not below the WOT end {ws[-1] / RPM:.0f}")
    w = np.linspace(max(omega_idle, ws[0]), ws[-1], 4001)
    pw = w * _interp_np(wot, w)
    k = int(np.argmax(pw))
    rise, fall = np.diff(pw[:k + 1]), np.diff(pw[k:])
    scale = 1e-9 * pw[k]
    if (rise < -scale).any() or (fall > scale).any():
        raise ValueError("engine maps: WOT power omega*T_wot(omega) must rise to one maximum and fall after it "
                         "(the operating point relies on it)")


def derive_line(fuel_map: RegularTable, wot: RegularTable, omega_idle: float, power_step: float = 1.0e3,
                speed_step: float = 1.0 * RPM):
    """Min-BSFC line as three 1-D tables over brake power (speed rad/s, torque N m, fuel kg/s).

    Power nodes: 0 to the maximum WOT power, spaced <= ``power_step``. At each node, brute force over speeds from
    idle to the WOT end every ``speed_step`` (fuel from the same bilinear map the simulation uses), keeping
    ``T = P/omega <= WOT(omega)``.
    """
    omega_idle = float(omega_idle)
    _check_maps(fuel_map, wot, omega_idle)
    w_end = _speed_end(wot)
    w = np.arange(omega_idle, w_end + 0.5 * speed_step, speed_step)
    w = np.minimum(w, w_end)
    t_wot = _interp_np(wot, w)
    p_top = float(np.max(w * t_wot))
    n = int(math.ceil(p_top / power_step - 1e-9)) + 1
    powers = np.linspace(0.0, p_top, n)
    line_w, line_t, line_f = np.empty(n), np.empty(n), np.empty(n)
    for k, pk in enumerate(powers):
        t = pk / w
        ok = t <= t_wot * (1.0 + 1e-12)
        if not ok.any():                      # only at the top node, by rounding: take the WOT power peak
            ok = w * t_wot >= np.max(w * t_wot)
        f = np.where(ok, _interp_np(fuel_map, w, np.minimum(t, t_wot)), np.inf)
        i = int(np.argmin(f))
        line_w[k], line_t[k], line_f[k] = w[i], min(t[i], t_wot[i]), f[i]
    return (make_table([powers], line_w), make_table([powers], line_t), make_table([powers], line_f))


def engine_params(fuel_map: RegularTable, wot: RegularTable, *, power_step: float = 1.0e3,
                  **overrides) -> EngineParams:
    """Engine parameters from a fuel map and WOT curve (tables in SI, as :mod:`hydrojax.io.engine_maps` reads them)
    and their derived min-BSFC line. ``overrides`` set the scalar parameters (``j_eq=0.3``, ...)."""
    idle = overrides.get("omega_idle", EngineParams.__dataclass_fields__["omega_idle"].default)
    ls, lt, lf = derive_line(fuel_map, wot, float(idle), power_step=power_step)
    p = EngineParams(fuel_map=fuel_map, wot=wot, line_speed=ls, line_torque=lt, line_fuel=lf, **overrides)
    defect = iso_power_defect(p)
    if defect > 1e-3:
        warnings.warn(f"engine map: fuel along iso-power curves is not unimodal in speed (defect {defect:.1e}); "
                      f"operating_point may miss the least-fuel feasible point", stacklevel=2)
    return p


def rederive(p: EngineParams, power_step: float = 1.0e3) -> EngineParams:
    """``p`` with the min-BSFC line recomputed from its map, WOT and idle speed (after changing any of them)."""
    ls, lt, lf = derive_line(p.fuel_map, p.wot, float(p.omega_idle), power_step=power_step)
    return p.replace(line_speed=ls, line_torque=lt, line_fuel=lf)


def min_bsfc(p: EngineParams, n_speed: int = 2001, n_torque: int = 1601):
    """Minimum BSFC over the map under WOT and above idle (numpy brute force on a fine grid).

    Returns ``(bsfc kg/J, omega rad/s, torque N m)``; multiply kg/J by 3.6e9 for g/kWh.
    """
    w = np.linspace(float(p.omega_idle), _speed_end(p.wot), n_speed)
    t = np.linspace(1.0, float(np.max(np.asarray(p.wot.values))), n_torque)
    W, T = np.meshgrid(w, t, indexing="ij")
    ok = T <= _interp_np(p.wot, W)
    bsfc = np.where(ok, _interp_np(p.fuel_map, W, T) / (W * T), np.inf)
    i = np.unravel_index(np.argmin(bsfc), bsfc.shape)
    return float(bsfc[i]), float(W[i]), float(T[i])


def iso_power_defect(p: EngineParams, powers=None, n_speed: int = 2001) -> float:
    """Largest violation of unimodality of fuel rate along iso-power curves, relative to the minimum fuel there.

    For each power (default: 2 % to 99 % of the line's top power), the fuel rate over the WOT-feasible speeds above
    idle should fall to one minimum and rise after it; the result is the largest rise before, or fall after, the
    minimum (0 for a perfectly unimodal map). :func:`operating_point` is exact when this is ~0.
    """
    p_top = float(p.line_speed.axis(0)[-1])
    powers = np.linspace(0.02, 0.99, 50) * p_top if powers is None else np.asarray(powers, dtype=np.float64)
    w = np.linspace(float(p.omega_idle), _speed_end(p.wot), n_speed)
    t_wot = _interp_np(p.wot, w)
    worst = 0.0
    for pk in powers:
        t = pk / w
        ok = t <= t_wot
        if ok.sum() < 3:
            continue
        f = _interp_np(p.fuel_map, w[ok], t[ok])
        i = int(np.argmin(f))
        bad = max(np.max(np.diff(f[:i + 1]), initial=0.0), -np.min(np.diff(f[i:]), initial=0.0))
        worst = max(worst, bad / f[i])
    return worst
