"""Scenario metrics that are functions of logged outputs: fuel economy (raw, EPA label), trace following, the energy
audit, the run's bounds and acceleration times (:data:`METRICS`, :data:`FLAGS`).

The formulas are numpy functions of a run's results (:func:`run_metrics`); what they need from inside the scan is
sampled by the run monitor (:class:`RunMonitor`, :func:`initial_monitor`, :func:`monitor_step`,
:func:`trace_monitor_step`), written here beside the metrics that read it. The FMVSS 126 criteria and their monitor
live in :mod:`hydrojax.fmvss126`.

Trace following (drive cycles) is EPA's speed tolerance as written, 40 CFR 86.115-78(b)(1)-(2) for the UDDS/FTP
(paragraph not verified; the same text is in 40 CFR 86.515-78(b) for motorcycles) and 40 CFR 600.109-08(b)(2) for the
HWFET (the text and the (2) verified, the letter (b) not verified): the tolerance at any given time is the band
[lowest point of the trace within 1 s of that time - 2 mph, highest point within 1 s + 2 mph]; speed variations beyond
it are acceptable provided they last less than 2 s on any occasion; speeds below it are acceptable provided the vehicle
is operated at maximum available power. Here the band is evaluated at the end of every step
(:func:`trace_band_at_steps`; the trace being piecewise linear between its samples, its extremes within +-1 s are at
the window's ends or at samples inside it), the speed at the step's end is compared with it in the scan
(:func:`trace_monitor_step`), a shortfall is excused while the logged pedal is at least :data:`FULL_POWER_PEDAL`
(our reading of "maximum available power"), and an excursion is a maximal run of consecutive unexcused steps outside
the band, lasting (steps) x dt: ``trace_ok`` holds iff every excursion lasts less than :data:`TRACE_MAX_EXCURSION_S`.
:func:`trace_tolerance_band` and :func:`trace_errors` are the same band and error on sampled speeds (offline checks).
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import lax

from .params import pytree_dataclass, state
from .units import MILE, MPH, US_GAL

__all__ = ["mpg", "label_city", "label_highway", "combined", "trace_tolerance_band", "trace_errors",
           "trace_band_at_steps", "trace_monitor_step", "trace_rule_metrics", "TRACE_TOLERANCE_MPS", "TRACE_WINDOW_S",
           "TRACE_MAX_EXCURSION_S", "FULL_POWER_PEDAL", "FLAGS", "METRICS", "AUDIT_LOSSES", "decode_flags",
           "RunMonitor", "initial_monitor", "monitor_step", "run_metrics", "corrected_fuel"]

# The EPA speed tolerance (module docstring): +-2 mph around the trace's extremes within +-1 s, excursions beyond it
# shorter than 2 s, shortfalls at maximum available power excused.
TRACE_TOLERANCE_MPS = 2.0 * MPH
TRACE_WINDOW_S = 1.0
TRACE_MAX_EXCURSION_S = 2.0
FULL_POWER_PEDAL = 0.999        # logged pedal at or above this is "maximum available power" (pedal in [-1, 1])
_DURATION_EPS_S = 1e-9          # an excursion of n steps lasts n*dt; "< 2 s" is n*dt < 2 s - this
_TIME_EPS_S = 1e-9              # a trace sample exactly +-1 s away is inside the window despite float rounding
_ENERGY_FLOOR_J = 1.0           # an audit term's scale floor: 1 J, far below any run's terms (a zero-length run)
_PUMP_ENERGY_FLOOR_J = 1e-9     # the pump's input energy where it never ran (its efficiency then defaults)
_FUEL_FLOOR_KG = 1e-12          # a run's fuel floor in the engine audit's ratio (the where keeps fuel > 0 anyway)

FLAGS = {"nan_inf": 1, "out_of_bounds": 2, "not_followed": 4, "target_not_reached": 8}

AUDIT_LOSSES = ("engine_loss", "accessories", "start_loss", "engagement_loss", "pump_loss", "pm_loss", "line_loss",
                "relief_loss", "driveline_loss", "gear_loss", "brake", "tyre_slip", "rolling", "aero", "grade",
                "heat_wall")
# parts of pm_loss (by mechanism, and the front machines' share): reported, not added again
PM_LOSS_PARTS = ("pm_viscous", "pm_coulomb", "pm_churning", "pm_leakage", "pm_compressibility", "pm_loss_front")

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
    "trace_ok": "EPA speed tolerance met: every excursion beyond the band (+-2 mph around the trace's extremes within "
                "+-1 s, evaluated at every step; shortfalls at full pedal excused) lasts less than 2 s",
    "trace_longest_excursion_s": "longest excursion beyond the EPA band (consecutive unexcused steps outside), s",
    "trace_excursions": "number of excursions beyond the EPA band (distinct occasions, unexcused)",
    "trace_s_outside": "total time outside the EPA band, unexcused, at step resolution, s",
    "trace_s_excused": "time below the EPA band excused because the pedal was at maximum ('maximum available "
                       "power'), s: how far the truck fell behind where it could",
    "trace_max_err_mph": "worst unexcused excess beyond the EPA band, mph",
    "t_0_30_s": "0-30 mph time, s (inf: not reached; NaN: not an acceleration run)",
    "t_0_60_s": "0-60 mph time, s (inf: not reached; NaN: not an acceleration run)",
    "engine_starts": "engine starts", "engine_on_s": "engine on-time, s",
    "mean_s_between_starts": "run duration over engine starts, s (inf: no start)",
    "engagements": "axle engagements of the wheel machines (clutch or valve closures; allocation.engagement)",
    "front_engaged_s": "time with the front machines engaged, s", "rear_engaged_s": "time with the rear machines "
                                                                                  "engaged, s",
    "regen_kj": "hydraulic energy into the HP node from pumping wheel P/Ms, kJ",
    "brake_kj": "friction-brake energy, kJ", "fuel_energy_kj": "fuel energy (LHV), kJ",
    "audit_residual_pct": "energy audit residual, % of fuel energy (or of the throughput without fuel)",
    "audit_mismatch_pct": "of which the explicit machine-speed timing, %",
    "engine_audit_residual_pct": "engine audit: fuel counted minus the fuel map integrated independently at the "
                                 "operating points minus the start fuel, % of the fuel counted",
    "audit_residual_powertrain_pct": "the energy audit residual against the crank work plus the regenerated energy "
                                     "(what the powertrain handles), %",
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
        sel = (t >= ti - window_s - _TIME_EPS_S) & (t <= ti + window_s + _TIME_EPS_S)
        lo[i], hi[i] = v[sel].min() - tol_mps, v[sel].max() + tol_mps
    return lo, hi


def trace_errors(band_lo, band_hi, speed_at_trace_times, dt_trace_s=1.0):
    """Seconds outside the band and the largest excursion beyond it (m/s), per design (last axis = trace time)."""
    s = np.asarray(speed_at_trace_times)
    excess = np.maximum(s - band_hi, band_lo - s)
    outside = np.sum(excess > 0.0, axis=-1) * dt_trace_s
    return outside, np.maximum(np.max(excess, axis=-1), 0.0)


def trace_band_at_steps(trace, trace_dt: float, dt: float, n_steps: int, tol_mps=TRACE_TOLERANCE_MPS,
                        window_s: float = TRACE_WINDOW_S, n_valid=None):
    """The EPA band at every step's end, ``(n_steps, 2)`` [lower, upper] at t = (k+1) dt, k = 0 .. n_steps-1: the
    lowest / highest point of ``trace`` (samples from t = 0 at ``trace_dt``, linear between them, clamped beyond its
    ends like the driver's reference) within ``t +- window_s``, minus / plus ``tol_mps``.

    The trace is piecewise linear, so its extremes over [t - w, t + w] are at the window's ends or at the samples
    strictly inside it. An open interval 2w/trace_dt samples long holds W or W+1 samples, W = ceil(2w/trace_dt) - 1;
    when W >= 1 their extreme is that of two overlapping W-sample windows (the first and the last W of them) of a
    sliding maximum (minimum) over the trace padded with its end values (trace_dt >= 2w: at most one sample, masked
    when none). jnp, once per run (outside the step loop), O(n_steps) and in the trace's dtype; ``trace_dt``, ``dt``,
    ``n_steps`` and ``window_s`` are static, the trace's values traced (no recompile per cycle of one length).
    ``n_valid``: how many samples are the trace (a traced count) when ``trace`` is padded with its last value to a
    program's shape, so the band is the unpadded trace's (default: all of them).
    """
    trace = jnp.asarray(trace)
    dtype = trace.dtype
    n = trace.shape[0]
    r = 2.0 * window_s / trace_dt
    w = max(int(np.ceil(r)) - 1, 1)                                 # samples per sliding window
    pad = int(np.ceil(r)) + w + 2                                   # virtual samples beyond each end (clamped)
    padded = jnp.concatenate([jnp.full((pad,), trace[0], dtype), trace, jnp.full((pad,), trace[-1], dtype)])
    big = jnp.asarray(jnp.inf, dtype)
    run_max = lax.reduce_window(padded, -big, lax.max, (w,), (1,), "VALID")    # [j] = max padded[j .. j+w-1]
    run_min = lax.reduce_window(padded, big, lax.min, (w,), (1,), "VALID")
    t = (jnp.arange(n_steps, dtype=dtype) + 1.0) * jnp.asarray(dt, dtype)
    ends = jnp.stack([t - window_s, t + window_s]) / jnp.asarray(trace_dt, dtype)    # (2, n_steps), in samples
    last_i = n - 1 if n_valid is None else n_valid - 1                # the trace's last sample
    s = jnp.clip(ends, 0.0, jnp.asarray(last_i, dtype))
    i = jnp.clip(jnp.floor(s), 0, jnp.maximum(jnp.asarray(last_i, dtype) - 1.0, 0.0)).astype(jnp.int32)
    f = s - i
    at_ends = trace[i] * (1.0 - f) + trace[jnp.minimum(i + 1, last_i)] * f             # trace at t - w, t + w
    # Rounding may take in or leave out a sample on the window's edge (its value is then the end's, to rounding);
    # it cannot make the count exceed 2W (W = 1 only for trace_dt in [w, 2w); at trace_dt = w the two ends cannot
    # both round outward across a sample, rounding being monotonic). A W one too large (2w/trace_dt within rounding
    # of an integer) only takes in a sample within rounding of an end.
    first = jnp.floor(ends[0]).astype(jnp.int32) + 1                # first sample strictly after t - w
    last = jnp.ceil(ends[1]).astype(jnp.int32) - 1                  # last sample strictly before t + w
    inside = last >= first
    lim = run_max.shape[0] - 1
    j0, j1 = jnp.clip(first + pad, 0, lim), jnp.clip(last - w + 1 + pad, 0, lim)
    hi = jnp.maximum(jnp.max(at_ends, axis=0), jnp.where(inside, jnp.maximum(run_max[j0], run_max[j1]), -jnp.inf))
    lo = jnp.minimum(jnp.min(at_ends, axis=0), jnp.where(inside, jnp.minimum(run_min[j0], run_min[j1]), jnp.inf))
    return jnp.stack([lo - tol_mps, hi + tol_mps], axis=-1)


# ------------------------------------------------------------------------------------------- the run monitor

@pytree_dataclass
class RunMonitor:
    """What the metrics need from inside the scan: target crossings, the extremes of the bounds checks and, on
    drive cycles, the EPA trace rule's excursion counters (:func:`trace_monitor_step`; zero elsewhere)."""
    t_cross: jnp.ndarray = state("first crossing times of the targets", "s")
    p_acc_max: jnp.ndarray = state("highest HP pressure", "Pa")
    soc_volume_min: jnp.ndarray = state("lowest HP oil fraction (< 0: accumulator ran dry)", "-")
    p_res_min: jnp.ndarray = state("lowest reservoir pressure", "Pa")
    t_gas_min: jnp.ndarray = state("lowest HP gas temperature", "K")
    t_gas_max: jnp.ndarray = state("highest HP gas temperature", "K")
    v_min: jnp.ndarray = state("lowest speed", "m/s")
    trace_run: jnp.ndarray = state("steps of the current excursion beyond the EPA band (0: inside; cycles)", "steps")
    trace_longest: jnp.ndarray = state("steps of the longest excursion beyond the EPA band (cycles)", "steps")
    trace_excursions: jnp.ndarray = state("excursions beyond the EPA band so far (cycles)", "-")
    trace_outside: jnp.ndarray = state("steps outside the EPA band, unexcused (cycles)", "steps")
    trace_worst: jnp.ndarray = state("worst unexcused excess beyond the EPA band (cycles)", "m/s")
    trace_excused: jnp.ndarray = state("steps below the EPA band excused at full pedal (cycles)", "steps")


def initial_monitor(targets, p_acc, oil_fraction, v0, dtype) -> RunMonitor:
    """At the start of a run: no target crossed, the start pressure and oil fraction, the entry speed, no excursion
    beyond the EPA band (step counters int32, the rest ``dtype``)."""
    big = jnp.asarray(jnp.inf, dtype)
    none = jnp.zeros((), jnp.int32)
    return RunMonitor(t_cross=jnp.full(targets.shape, jnp.inf, dtype), p_acc_max=p_acc, soc_volume_min=oil_fraction,
                      p_res_min=big, t_gas_min=big, t_gas_max=-big, v_min=jnp.asarray(v0, dtype),
                      trace_run=none, trace_longest=none, trace_excursions=none, trace_outside=none,
                      trace_worst=jnp.zeros((), dtype), trace_excused=none)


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


def trace_monitor_step(mon: RunMonitor, band, v, pedal) -> RunMonitor:
    """After a step of a drive cycle: the speed ``v`` at the step's end against the EPA band ``band`` = [lower,
    upper] there (a row of :func:`trace_band_at_steps`); a shortfall is excused while ``pedal`` (the step's logged
    pedal) >= :data:`FULL_POWER_PEDAL`. Counts the current and longest excursion (consecutive unexcused steps
    outside), the excursions, the steps outside and the worst excess. No branches: batched and traced alike."""
    over = v - band[..., 1]
    full = pedal >= FULL_POWER_PEDAL
    short = jnp.where(full, jnp.zeros_like(over), band[..., 0] - v)
    excused = full & (v < band[..., 0]) & (over <= 0.0)
    excess = jnp.maximum(over, short)
    out = excess > 0.0
    run = jnp.where(out, mon.trace_run + 1, 0).astype(mon.trace_run.dtype)
    started = out & (mon.trace_run == 0)
    return mon.replace(trace_run=run, trace_longest=jnp.maximum(mon.trace_longest, run),
                       trace_excursions=mon.trace_excursions + started.astype(mon.trace_excursions.dtype),
                       trace_outside=mon.trace_outside + out.astype(mon.trace_outside.dtype),
                       trace_excused=mon.trace_excused + excused.astype(mon.trace_excused.dtype),
                       trace_worst=jnp.maximum(mon.trace_worst,
                                               jnp.where(out, excess, 0.0).astype(mon.trace_worst.dtype)))


# ----------------------------------------------------------------------------------------------- the formulas

def _fields(tree) -> dict:
    return {f: getattr(tree, f) for f in tree.__dataclass_fields__}


def corrected_fuel(fuel, d_available, lhv, eta_engine, pump_out, pump_loss):
    """Charge-sustaining corrected fuel (kg): ``d_available`` (J, the change of the energy available from both
    vessels) bought back at the engine's efficiency ``eta_engine`` times the run's average pump efficiency (0.9 if
    the pump never ran)."""
    pump_in = pump_out + pump_loss
    eta_pump = np.where(pump_in > 0.0, pump_out / np.maximum(pump_in, _PUMP_ENERGY_FLOOR_J), 0.9)
    return fuel - d_available / (lhv * np.clip(eta_engine * eta_pump, 0.05, 1.0))


def _energy_metrics(r, label: str, n: int) -> dict:
    """Fuel, MPG (charge-sustaining corrected), SOC and pressure ends, the audit."""
    t = _fields(r.totals)
    fuel, dist, fuel_energy = t["fuel"], t["distance"], t["fuel_energy"]
    # Charge-sustaining correction: the change of the energy available from both vessels against the wall
    # (U - T_w S), bought back at the marginal engine-to-accumulator efficiency: the engine at the threshold power
    # on its min-BSFC line times the run's average pump efficiency (0.9 if the pump never ran).
    d_avail = r.available_energy_change
    fuel_cs = corrected_fuel(fuel, d_avail, r.lhv, r.eta_engine, t["pump_out"], t["pump_loss"])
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
    scale = np.maximum(fuel_energy, np.maximum(losses, _ENERGY_FLOOR_J))
    m = {
        "mpg_raw": mpg_cs, "mpg_raw_uncorrected": mpg_unc, "mpg_label": mpg_label, "fuel_kg": fuel,
        "fuel_kg_corrected": fuel_cs, "distance_m": dist, "soc_start": r.soc_start, "soc_end": r.soc_end,
        "soc_change": r.soc_end - r.soc_start, "p_acc_start_pa": r.p_acc_start, "p_acc_end_pa": r.p_acc_end,
        "p_acc_max_pa": r.monitor.p_acc_max, "available_energy_change_kj": d_avail / 1e3,
        "engine_starts": t["starts"], "engine_on_s": t["engine_on_time"], "regen_kj": t["regen"] / 1e3,
        "brake_kj": t["brake"] / 1e3, "fuel_energy_kj": fuel_energy / 1e3,
        "audit_residual_pct": 100.0 * residual / scale, "audit_mismatch_pct": 100.0 * t["mismatch"] / scale,
        "engine_audit_residual_pct": np.where(fuel > 0.0, 100.0 * (fuel - t["fuel_map"] - t["start_fuel"])
                                              / np.maximum(fuel, _FUEL_FLOOR_KG), 0.0),
        "audit_residual_powertrain_pct": 100.0 * residual / np.maximum(t["crank_work"] + t["regen"], _ENERGY_FLOOR_J),
    }
    for k in AUDIT_LOSSES + PM_LOSS_PARTS + ("regen", "mismatch", "pump_out", "crank_work"):
        m[f"audit_{k}_kj"] = t[k] / 1e3
    m["engagements"] = t["engagements"]
    m["front_engaged_s"], m["rear_engaged_s"] = t["front_engaged_time"], t["rear_engaged_time"]
    m["audit_stored_change_kj"] = d_stored / 1e3
    return m


def _bounds_flags(r, has_storage: bool, maneuver: bool):
    mon, lim = r.monitor, r.limits
    flags = np.where(r.finite > 0.5, 0, FLAGS["nan_inf"])
    oob = ((mon.p_acc_max > 1.05 * lim.p_max) | (mon.soc_volume_min < 0.0)
           | (mon.p_res_min < 0.98 * lim.p_lp_precharge) | (mon.t_gas_min < 150.0) | (mon.t_gas_max > 600.0)
           | ((mon.v_min < -0.5) & (not maneuver)))       # a spun-out maneuver is a result, not a fault
    return flags | np.where(oob & has_storage, FLAGS["out_of_bounds"], 0)


def trace_rule_metrics(mon, dt: float) -> dict:
    """The EPA trace metrics from a (batch of) :class:`RunMonitor` (numpy or JAX leaves) of runs at step ``dt``:
    ``trace_ok`` iff the longest excursion, (steps) x dt, is shorter than :data:`TRACE_MAX_EXCURSION_S`."""
    longest = np.asarray(mon.trace_longest, np.float64) * dt
    return dict(trace_ok=longest < TRACE_MAX_EXCURSION_S - _DURATION_EPS_S, trace_longest_excursion_s=longest,
                trace_excursions=np.asarray(mon.trace_excursions).astype(np.int64),
                trace_s_outside=np.asarray(mon.trace_outside, np.float64) * dt,
                trace_s_excused=np.asarray(mon.trace_excused, np.float64) * dt,
                trace_max_err_mph=np.asarray(mon.trace_worst, np.float64) / MPH)


def _target_metrics(t_cross, targets_mps, n):
    m = dict(t_0_30_s=np.full(n, np.nan), t_0_60_s=np.full(n, np.nan))
    names = {round(30 * MPH, 6): "t_0_30_s", round(60 * MPH, 6): "t_0_60_s"}
    for j, target in enumerate(targets_mps):
        if round(target, 6) in names:
            m[names[round(target, 6)]] = t_cross[:, j]
    return m


def run_metrics(r, speeds_per_s=None, *, kind: str, label: str, trace, trace_dt: float, duration_s: float,
                targets_mps: tuple, has_storage: bool, extra: dict | None = None, dt: float | None = None) -> dict:
    """The :data:`METRICS` (plus ``audit_<term>_kj``) of a batch of ``n`` runs: ``r`` a
    :class:`hydrojax.simulate.Trajectory` with numpy leaves (float64), ``dt`` the runs' step (cycles: the trace rule's
    durations are steps x dt); ``extra`` more metrics (the maneuver ones, :mod:`hydrojax.fmvss126`) placed before
    ``flags``. ``speeds_per_s``, ``trace`` and ``trace_dt`` are no longer read (the trace rule is evaluated in the
    scan, :func:`trace_monitor_step`); kept for callers. ``duration_s`` sets ``mean_s_between_starts``."""
    n = np.shape(r.finite)[0]
    m = _energy_metrics(r, label, n)
    flags = _bounds_flags(r, has_storage, kind == "maneuver")
    nan = np.full(n, np.nan)
    if kind == "cycle":
        if dt is None:
            raise ValueError("run_metrics: a cycle needs the step dt (the trace rule counts steps)")
        tm = trace_rule_metrics(r.monitor, dt)
        m.update(tm)
        flags = flags | np.where(tm["trace_ok"], 0, FLAGS["not_followed"])
        m.update(t_0_30_s=nan, t_0_60_s=nan)
    else:
        m.update(trace_ok=np.ones(n, bool), trace_longest_excursion_s=nan, trace_excursions=nan, trace_s_outside=nan,
                 trace_s_excused=nan, trace_max_err_mph=nan)
        tc = np.asarray(r.monitor.t_cross)
        m.update(_target_metrics(tc, targets_mps, n))
        if targets_mps:
            flags = flags | np.where(np.all(np.isfinite(tc), axis=1), 0, FLAGS["target_not_reached"])
    starts = np.asarray(r.totals.starts, np.float64)
    with np.errstate(divide="ignore"):
        m["mean_s_between_starts"] = np.where(starts > 0.0, duration_s / np.maximum(starts, 1.0), np.inf)
    m.update(extra or {})
    m["flags"] = flags.astype(np.int64)
    return m
