"""Scenario metrics that are functions of logged outputs: fuel economy (raw, EPA label), trace following, the energy
audit, the run's bounds and acceleration times (:data:`METRICS`, :data:`FLAGS`).

The formulas are numpy functions of a run's results (:func:`run_metrics`); what they need from inside the scan is
sampled by the run monitor (:class:`RunMonitor`, :func:`monitor_init`, :func:`monitor_step`), written here beside
the metrics that read it. The FMVSS 126 criteria and their monitor live in :mod:`hydrojax.fmvss126`.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .params import pytree_dataclass, state
from .units import MILE, MPH, US_GAL

__all__ = ["mpg", "label_city", "label_highway", "combined", "trace_tolerance_band", "trace_errors", "FLAGS",
           "METRICS", "AUDIT_LOSSES", "decode_flags", "RunMonitor", "monitor_init", "monitor_step", "run_metrics"]

FLAGS = {"nan_inf": 1, "out_of_bounds": 2, "not_followed": 4, "target_not_reached": 8}

AUDIT_LOSSES = ("engine_loss", "accessories", "start_loss", "pump_loss", "pm_loss", "line_loss", "relief_loss",
                "driveline_loss", "gear_loss", "brake", "tyre_slip", "rolling", "aero", "grade", "heat_wall")

METRICS = {
    "mpg_raw": "MPG on the cycle, charge-sustaining corrected (fuel for the change of the accumulators' available "
               "energy at the marginal engine-to-accumulator efficiency)",
    "mpg_raw_uncorrected": "MPG on the cycle from the fuel burnt",
    "mpg_label": "EPA label-adjusted MPG (2008 city or highway formula on mpg_raw; NaN for unlabelled cycles)",
    "fuel_kg": "fuel burnt, kg", "fuel_kg_corrected": "charge-sustaining corrected fuel, kg",
    "distance_m": "distance travelled, m",
    "soc_start": "HP SOC at the start", "soc_end": "HP SOC at the end", "soc_change": "soc_end - soc_start",
    "p_acc_start_pa": "HP pressure at the start, Pa", "p_acc_end_pa": "HP pressure at the end, Pa",
    "p_acc_max_pa": "highest HP pressure, Pa",
    "available_energy_change_kj": "change of the energy available from both vessels against the wall, U - T_w S",
    "trace_s_outside": "seconds outside +-2 mph of the trace within +-1 s", "trace_max_err_mph": "worst excursion",
    "trace_ok": "at most 1 % of the trace's seconds outside the band (EPA tolerance)",
    "t_0_30_s": "0-30 mph time, s (inf: not reached; NaN: not an acceleration run)",
    "t_0_60_s": "0-60 mph time, s (inf: not reached; NaN: not an acceleration run)",
    "engine_starts": "engine starts", "engine_on_s": "engine on-time, s",
    "regen_kj": "hydraulic energy into the HP node from pumping wheel P/Ms, kJ",
    "brake_kj": "friction-brake energy, kJ", "fuel_energy_kj": "fuel energy (LHV), kJ",
    "audit_residual_pct": "energy audit residual, % of fuel energy (or of the throughput without fuel)",
    "audit_mismatch_pct": "of which the explicit machine-speed timing, %",
    "flags": "bitmask: 1 nan_inf, 2 out_of_bounds, 4 not_followed, 8 target_not_reached",
}


def decode_flags(flags: int) -> list[str]:
    return [name for name, bit in FLAGS.items() if int(flags) & bit]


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


# ------------------------------------------------------------------------------------------- the run monitor

@pytree_dataclass
class RunMonitor:
    """What the metrics need from inside the scan: target crossings and the extremes of the bounds checks."""
    t_cross: jnp.ndarray = state("first crossing times of the targets", "s")
    p_acc_max: jnp.ndarray = state("highest HP pressure", "Pa")
    soc_volume_min: jnp.ndarray = state("lowest HP oil fraction (< 0: accumulator ran dry)", "-")
    p_res_min: jnp.ndarray = state("lowest reservoir pressure", "Pa")
    t_gas_min: jnp.ndarray = state("lowest HP gas temperature", "K")
    t_gas_max: jnp.ndarray = state("highest HP gas temperature", "K")
    v_min: jnp.ndarray = state("lowest speed", "m/s")


def monitor_init(targets, p_acc, oil_fraction, v0, dtype) -> RunMonitor:
    """At the start of a run: no target crossed, the start pressure and oil fraction, the entry speed."""
    big = jnp.asarray(jnp.inf, dtype)
    return RunMonitor(t_cross=jnp.full(targets.shape, jnp.inf, dtype), p_acc_max=p_acc, soc_volume_min=oil_fraction,
                      p_res_min=big, t_gas_min=big, t_gas_max=-big, v_min=jnp.asarray(v0, dtype))


def monitor_step(mon: RunMonitor, targets, t0, dt, v_before, v_after, log, oil_fraction) -> RunMonitor:
    """After the step from ``t0``: the first crossing of each target speed (interpolated within the step) and the
    extremes of the log's pressures, gas temperature, HP oil fraction and speed."""
    frac = jnp.clip((targets - v_before) / jnp.where(v_after > v_before, v_after - v_before, 1.0), 0.0, 1.0)
    crossed = (v_before < targets) & (v_after >= targets) & jnp.isinf(mon.t_cross)
    return mon.replace(t_cross=jnp.where(crossed, t0 + frac * dt, mon.t_cross),
                       p_acc_max=jnp.maximum(mon.p_acc_max, log.p_acc),
                       soc_volume_min=jnp.minimum(mon.soc_volume_min, oil_fraction),
                       p_res_min=jnp.minimum(mon.p_res_min, log.p_res),
                       t_gas_min=jnp.minimum(mon.t_gas_min, log.t_gas), t_gas_max=jnp.maximum(mon.t_gas_max, log.t_gas),
                       v_min=jnp.minimum(mon.v_min, v_after))


# ----------------------------------------------------------------------------------------------- the formulas

def _fields(tree) -> dict:
    return {f: getattr(tree, f) for f in tree.__dataclass_fields__}


def _energy_metrics(r, label: str, n: int) -> dict:
    """Fuel, MPG (charge-sustaining corrected), SOC and pressure ends, the audit."""
    t = _fields(r.totals)
    fuel, dist, fuel_energy = t["fuel"], t["distance"], t["fuel_energy"]
    # Charge-sustaining correction: the change of the energy available from both vessels against the wall
    # (U - T_w S), bought back at the marginal engine-to-accumulator efficiency: the engine at the threshold power
    # on its min-BSFC line times the run's average pump efficiency (0.9 if the pump never ran).
    d_avail = r.available_energy_change
    pump_in = t["pump_out"] + t["pump_loss"]
    eta_pump = np.where(pump_in > 0.0, t["pump_out"] / np.maximum(pump_in, 1e-9), 0.9)
    eta_charge = np.clip(r.eta_engine * eta_pump, 0.05, 1.0)
    fuel_cs = fuel - d_avail / (r.lhv * eta_charge)
    with np.errstate(divide="ignore", invalid="ignore"):
        mpg_unc = np.where(fuel > 0.0, mpg(dist, fuel, r.fuel_density), np.inf)
        mpg_cs = np.where(fuel_cs > 0.0, mpg(dist, fuel_cs, r.fuel_density), np.inf)
    if label == "city":
        mpg_label = label_city(mpg_cs)
    elif label == "highway":
        mpg_label = label_highway(mpg_cs)
    else:
        mpg_label = np.full(n, np.nan)
    losses = sum(t[k] for k in AUDIT_LOSSES)
    d_stored = r.stored_end - r.stored_start
    residual = fuel_energy - d_stored - losses
    scale = np.maximum(fuel_energy, np.maximum(losses, 1.0))
    m = {
        "mpg_raw": mpg_cs, "mpg_raw_uncorrected": mpg_unc, "mpg_label": mpg_label, "fuel_kg": fuel,
        "fuel_kg_corrected": fuel_cs, "distance_m": dist, "soc_start": r.soc_start, "soc_end": r.soc_end,
        "soc_change": r.soc_end - r.soc_start, "p_acc_start_pa": r.p_acc_start, "p_acc_end_pa": r.p_acc_end,
        "p_acc_max_pa": r.monitor.p_acc_max, "available_energy_change_kj": d_avail / 1e3,
        "engine_starts": t["starts"], "engine_on_s": t["engine_on_time"], "regen_kj": t["regen"] / 1e3,
        "brake_kj": t["brake"] / 1e3, "fuel_energy_kj": fuel_energy / 1e3,
        "audit_residual_pct": 100.0 * residual / scale, "audit_mismatch_pct": 100.0 * t["mismatch"] / scale,
    }
    for k in AUDIT_LOSSES + ("regen", "mismatch", "pump_out"):
        m[f"audit_{k}_kj"] = t[k] / 1e3
    m["audit_stored_change_kj"] = d_stored / 1e3
    return m


def _bounds_flags(r, has_storage: bool, maneuver: bool):
    mon, lim = r.monitor, r.limits
    flags = np.where(r.finite > 0.5, 0, FLAGS["nan_inf"])
    oob = ((mon.p_acc_max > 1.05 * lim.p_max) | (mon.soc_volume_min < 0.0)
           | (mon.p_res_min < 0.98 * lim.p_lp_precharge) | (mon.t_gas_min < 150.0) | (mon.t_gas_max > 600.0)
           | ((mon.v_min < -0.5) & (not maneuver)))       # a spun-out maneuver is a result, not a fault
    return flags | np.where(oob & has_storage, FLAGS["out_of_bounds"], 0)


def _trace_metrics(speeds, v0, trace, trace_dt, duration_s):
    """EPA trace following from the speeds at t = 1, 2, ... s."""
    speeds = np.concatenate([v0[:, None], speeds], axis=1)
    grid = np.arange(speeds.shape[1], dtype=np.float64)
    ref = np.interp(grid, np.arange(len(trace)) * trace_dt, np.asarray(trace, np.float64))
    lo, hi = trace_tolerance_band(grid, ref)
    outside, worst = trace_errors(lo, hi, speeds)
    return dict(trace_s_outside=outside, trace_max_err_mph=worst / MPH, trace_ok=outside <= 0.01 * duration_s)


def _target_metrics(t_cross, targets_mps, n):
    m = dict(t_0_30_s=np.full(n, np.nan), t_0_60_s=np.full(n, np.nan))
    names = {round(30 * MPH, 6): "t_0_30_s", round(60 * MPH, 6): "t_0_60_s"}
    for j, target in enumerate(targets_mps):
        if round(target, 6) in names:
            m[names[round(target, 6)]] = t_cross[:, j]
    return m


def run_metrics(r, speeds_per_s, *, kind: str, label: str, trace, trace_dt: float, duration_s: float,
                targets_mps: tuple, has_storage: bool, extra: dict | None = None) -> dict:
    """The :data:`METRICS` (plus ``audit_<term>_kj``) of a batch of ``n`` runs: ``r`` a
    :class:`hydrojax.simulate.Trajectory` with numpy leaves (float64), ``speeds_per_s`` (n, seconds) the logged
    speed at t = 1, 2, ... s (cycles); ``extra`` more metrics (the maneuver ones, :mod:`hydrojax.fmvss126`) placed
    before ``flags``."""
    n = np.shape(r.finite)[0]
    m = _energy_metrics(r, label, n)
    flags = _bounds_flags(r, has_storage, kind == "maneuver")
    nan = np.full(n, np.nan)
    if kind == "cycle":
        tm = _trace_metrics(speeds_per_s, r.v0, trace, trace_dt, duration_s)
        m.update(tm)
        flags = flags | np.where(tm["trace_ok"], 0, FLAGS["not_followed"])
        m.update(t_0_30_s=nan, t_0_60_s=nan)
    else:
        m.update(trace_s_outside=nan, trace_max_err_mph=nan, trace_ok=np.ones(n, bool))
        tc = np.asarray(r.monitor.t_cross)
        m.update(_target_metrics(tc, targets_mps, n))
        if targets_mps:
            flags = flags | np.where(np.all(np.isfinite(tc), axis=1), 0, FLAGS["target_not_reached"])
    m.update(extra or {})
    m["flags"] = flags.astype(np.int64)
    return m
