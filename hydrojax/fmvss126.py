"""NHTSA sine-with-dwell (FMVSS No. 126) inputs and criteria (SPEC §5), as functions of time and logged signals.

The handwheel input, for a first steer of amplitude ``A_s`` (deg, sign = first direction: > 0 left):
``delta = A_s*sin(2*pi*0.7*t)`` for ``0 <= t < 1.0714 s`` (three quarters of a 0.7 Hz period, ending at -A_s),
held at ``-A_s`` until ``1.5714 s`` (0.5 s dwell), then ``A_s*sin(2*pi*0.7*(t - 0.5))`` until the completion of
steer (COS) at ``1.9286 s``, zero after. BOS (beginning of steer) is when the handwheel first reaches 5 deg.

Criteria: the yaw rate 1.00 s after COS is at most 35 % of the first yaw-rate peak after the steering reversal, and
1.75 s after COS at most 20 % (ratios are signed: a yaw rate that has crossed zero counts negative); from 5A up,
the lateral displacement of the CG 1.07 s after BOS is at least 1.83 m for GVWR <= 3500 kg, 1.52 m above. These are
pure numpy functions of a run's logs (no gradient: the tuning loss uses smooth surrogates instead).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["FREQ_HZ", "T_DWELL_START", "T_DWELL_END", "T_COS", "handwheel_deg", "amplitudes_deg",
           "beginning_of_steer", "yaw_ratios", "lateral_displacement_at", "criteria"]

FREQ_HZ = 0.7
T_DWELL_START = 0.75 / FREQ_HZ               # 1.0714 s: the handwheel reaches -A_s
T_DWELL_END = T_DWELL_START + 0.5            # 1.5714 s
T_COS = 1.0 / FREQ_HZ + 0.5                  # 1.9286 s: completion of steer
T_REVERSAL = 0.5 / FREQ_HZ                   # 0.7143 s: the handwheel crosses zero towards -A_s
BOS_DEG = 5.0


def handwheel_deg(t, amplitude_deg):
    """Sine-with-dwell handwheel angle (deg) at times ``t`` (s from the start of the steer), any shape."""
    t = np.asarray(t, np.float64)
    a = np.asarray(amplitude_deg, np.float64)
    first = a * np.sin(2.0 * math.pi * FREQ_HZ * t)
    last = a * np.sin(2.0 * math.pi * FREQ_HZ * (t - 0.5))
    return np.where(t < 0.0, 0.0, np.where(t < T_DWELL_START, first, np.where(
        t < T_DWELL_END, -a, np.where(t < T_COS, last, 0.0))))


def amplitudes_deg(a_ref_deg: float, cap_deg: float = 300.0, floor_deg: float = 270.0) -> list[float]:
    """The amplitude series for a reference angle A (handwheel at 0.3 g in the slowly-increasing-steer test):
    1.5A, 2.0A, ... in steps of 0.5A up to the larger of 6.5A and 270 deg, capped at 300 deg (the last run is at
    that final amplitude)."""
    if not a_ref_deg > 0.0:
        raise ValueError(f"reference amplitude A = {a_ref_deg}: must be > 0 deg")
    final = min(max(6.5 * a_ref_deg, floor_deg), cap_deg)
    out, k = [], 3
    while 0.5 * k * a_ref_deg < final - 1e-9:
        out.append(0.5 * k * a_ref_deg)
        k += 1
    out.append(final)
    return out


def beginning_of_steer(t, handwheel):
    """First time |handwheel| reaches 5 deg (linear interpolation between samples); NaN if never."""
    t, h = np.asarray(t, np.float64), np.abs(np.asarray(handwheel, np.float64))
    idx = np.flatnonzero(h >= BOS_DEG)
    if idx.size == 0:
        return float("nan")
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    f = (BOS_DEG - h[i - 1]) / (h[i] - h[i - 1])
    return float(t[i - 1] + f * (t[i] - t[i - 1]))


def _interp(t, x, at):
    return float(np.interp(at, t, x, left=np.nan, right=np.nan))


def yaw_ratios(t, yaw_rate, direction: float, t_steer0: float = 0.0):
    """(peak, ratio at COS + 1.00 s, ratio at COS + 1.75 s). ``direction`` is the sign of the first steer
    (> 0 left); the peak is the first local extremum of the yaw rate in the reversed direction after the steering
    reversal; ratios are signed fractions of it."""
    t, r = np.asarray(t, np.float64), np.asarray(yaw_rate, np.float64)
    s = -np.sign(direction) * r                              # positive in the reversed direction
    after = t >= t_steer0 + T_REVERSAL
    window = after & (t <= t_steer0 + T_COS + 1.0)
    idx = np.flatnonzero(window)
    peak = float("nan")
    for j in idx[1:-1]:
        if s[j] > 0.0 and s[j] >= s[j - 1] and s[j] >= s[j + 1]:
            peak = float(r[j])
            break
    if math.isnan(peak) and idx.size:
        j = idx[np.argmax(s[idx])]
        peak = float(r[j]) if s[j] > 0.0 else float("nan")
    r1 = _interp(t, r, t_steer0 + T_COS + 1.0)
    r175 = _interp(t, r, t_steer0 + T_COS + 1.75)
    return peak, r1 / peak, r175 / peak


def lateral_displacement_at(t, y_lateral, t_bos: float, direction: float, delay_s: float = 1.07):
    """Lateral displacement of the CG (m, positive in the first steer direction) ``delay_s`` after BOS, relative to
    its position at BOS; ``y_lateral`` is the CG's position across the initial path (ISO: left positive)."""
    y0 = _interp(t, y_lateral, t_bos)
    return float(np.sign(direction) * (_interp(t, y_lateral, t_bos + delay_s) - y0))


def criteria(yaw_ratio_1s, yaw_ratio_175s, lateral_disp_m, amplitude_deg, a_ref_deg, gvwr_kg):
    """(yaw_stable, pass): the two yaw-rate ratio criteria, and those plus the displacement criterion from 5A up."""
    yaw_stable = bool(yaw_ratio_1s <= 0.35 and yaw_ratio_175s <= 0.20)
    need = 1.83 if gvwr_kg <= 3500.0 else 1.52
    disp_ok = amplitude_deg < 5.0 * a_ref_deg - 1e-9 or lateral_disp_m >= need
    return yaw_stable, bool(yaw_stable and disp_ok)
