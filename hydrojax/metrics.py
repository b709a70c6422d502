"""Scenario metrics that are functions of logged outputs: fuel economy (raw, EPA label), trace following."""
from __future__ import annotations

import numpy as np

from .units import MILE, MPH, US_GAL

__all__ = ["mpg", "label_city", "label_highway", "combined", "trace_tolerance_band", "trace_errors"]


def mpg(distance_m, fuel_kg, fuel_density_kg_m3=745.0):
    """Miles per US gallon from distance (m) and fuel mass (kg)."""
    return (distance_m / MILE) / (fuel_kg / fuel_density_kg_m3 / US_GAL)


def label_city(mpg_raw):
    """EPA 2008 label approximation for the city cycle: 1/(0.003259 + 1.1805/raw)."""
    return 1.0 / (0.003259 + 1.1805 / mpg_raw)


def label_highway(mpg_raw):
    """EPA 2008 label approximation for the highway cycle: 1/(0.001376 + 1.3466/raw)."""
    return 1.0 / (0.001376 + 1.3466 / mpg_raw)


def combined(city, highway):
    """55/45 harmonic combination of city and highway MPG."""
    return 1.0 / (0.55 / city + 0.45 / highway)


def trace_tolerance_band(time_s, speed_mps, tol_mps=2.0 * MPH, window_s=1.0):
    """The EPA band around a trace: [min over t +- window - tol, max over t +- window + tol] at each trace time."""
    t = np.asarray(time_s, np.float64)
    v = np.asarray(speed_mps, np.float64)
    lo, hi = np.empty_like(v), np.empty_like(v)
    for i, ti in enumerate(t):
        sel = (t >= ti - window_s - 1e-9) & (t <= ti + window_s + 1e-9)
        lo[i], hi[i] = v[sel].min() - tol_mps, v[sel].max() + tol_mps
    return lo, hi


def trace_errors(band_lo, band_hi, speed_at_trace_times, dt_trace_s=1.0):
    """Seconds outside the band and the largest excursion beyond it (m/s), per design (last axis = trace time)."""
    s = np.asarray(speed_at_trace_times)
    excess = np.maximum(s - band_hi, band_lo - s)
    outside = np.sum(excess > 0.0, axis=-1) * dt_trace_s
    return outside, np.maximum(np.max(excess, axis=-1), 0.0)
