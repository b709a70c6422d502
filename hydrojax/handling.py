"""Handling studies on the full 7-DOF truck (SPEC §5): the slowly-increasing-steer identification of A and K_us, and
the FMVSS 126 sine-with-dwell series over every amplitude and both directions, for a batch of designs at once.

The amplitude series depends on each design's A (1.5A, 2A, ... up to max(6.5A, 270 deg), capped at 300 deg), so
the runs of a batch are padded to the longest series (a static count: one compiled program) and the padding is
masked out of the results. Every run of every design is one entry of one batched simulation.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from . import fmvss126 as fm
from . import vehicle as veh
from .components import chassis as ch
from .design import Design, stack_designs, unstack_designs
from .scenarios import sine_with_dwell, slowly_increasing_steer
from .simulate import at_test_load, simulate
from .vehicle import DEFAULT_DT

__all__ = ["identify", "with_reference", "amplitude_table", "fmvss_series", "max_pass_amplitude", "summarize",
           "SUMMARY_METRICS", "SIS_FIT_G"]

SIS_FIT_G = (0.1, 0.375)       # NHTSA: linear regression of lateral acceleration over 0.1-0.375 g
A_AT_G = 0.3


def _as_list(designs) -> list[Design]:
    if isinstance(designs, Design):
        return unstack_designs(designs) if np.ndim(designs.vehicle.chassis.mass) else [designs]
    return list(designs)


def identify(designs, speed_kmh: float = 80.0, dt: float = DEFAULT_DT, rate_deg_s: float = 13.5,
             max_deg: float = 70.0) -> pd.DataFrame:
    """Slowly increasing steer with the VSC off (left, the driver holding ``speed_kmh``); per design:

    ``a_ref_deg``: handwheel angle at 0.3 g on the least-squares line of lateral acceleration vs handwheel angle over
    0.1-0.375 g (NHTSA); ``k_us_rad_per_g``: understeer gradient from the same points, the slope of the road-wheel
    angle against a_y/g less the kinematic ``L g/Vx^2`` (steady state ``delta = L a_y/Vx^2 + K_us a_y/g``), signed
    (< 0: oversteer; the reference model clamps it at ``vsc.k_us_min``); ``max_ay_g`` the largest a_y reached;
    ``lift_g`` the a_y/g at which a wheel first lifted on the ramp (NaN: none did), beside ``lift_g_static``, the
    quasi-static first lift of the chassis' load transfer
    (:func:`hydrojax.components.chassis.lift_lateral_acceleration`).
    """
    ds = [d.replace(**{"vsc.controller": 0.0}) for d in _as_list(designs)]
    sc = slowly_increasing_steer(speed_kmh=speed_kmh, rate_deg_s=rate_deg_s, max_deg=max_deg)
    _, h = simulate(sc, ds, dt=dt, log_every=0.05)
    t = h["time_s"]
    rows = []
    for i, d in enumerate(ds):
        g = float(d.vehicle.chassis.g)
        ratio = float(d.vehicle.chassis.steering_ratio)
        hw = np.clip(rate_deg_s * (t - 0.5 * dt - sc.steer_start_s), 0.0, max_deg)     # input at the logged step
        ay = h["lateral_acceleration"][i] / g
        vx = h["speed"][i]
        lifted = np.flatnonzero(h["lifted"][i].max(axis=1) > 0.5)
        lift = dict(lift_g=float(np.abs(ay[lifted[0]])) if len(lifted) else math.nan,
                    lift_g_static=float(ch.lift_lateral_acceleration(
                        veh.prepare(at_test_load(d, sc).vehicle).chassis)) / g)
        sel = (ay >= SIS_FIT_G[0]) & (ay <= SIS_FIT_G[1]) & (hw > 0.0)
        sel &= np.cumsum(ay > SIS_FIT_G[1] + 0.05) == 0            # the ramp up, not a later pass through the band
        if sel.sum() < 3:
            rows.append(dict(a_ref_deg=math.nan, k_us_rad_per_g=math.nan, max_ay_g=float(np.nanmax(ay)), **lift))
            continue
        slope, icpt = np.polyfit(hw[sel], ay[sel], 1)             # a_y/g per handwheel degree
        a_ref = (A_AT_G - icpt) / slope
        delta = np.radians(hw[sel]) / ratio
        k_slope = np.polyfit(ay[sel], delta, 1)[0]                # road-wheel rad per g
        v2 = float(np.mean(vx[sel] ** 2))
        k_us = k_slope - float(d.vehicle.chassis.wheelbase) * g / v2
        rows.append(dict(a_ref_deg=float(a_ref), k_us_rad_per_g=float(k_us), max_ay_g=float(np.nanmax(ay)), **lift))
    return pd.DataFrame(rows)


def with_reference(designs, ident: pd.DataFrame) -> list[Design]:
    """Designs with their identified K_us in the VSC reference model (``vsc.k_us``; the clamp stays in force)."""
    return [d.replace(**{"vsc.k_us": float(k)}) for d, k in zip(_as_list(designs), ident["k_us_rad_per_g"])]


def amplitude_table(a_ref_deg) -> tuple[np.ndarray, np.ndarray]:
    """(amplitudes (n_designs, n_max) deg, mask) for each design's series, padded with its last amplitude."""
    series = [fm.amplitudes_deg(float(a)) for a in np.atleast_1d(a_ref_deg)]
    n_max = max(len(s) for s in series)
    amps = np.array([s + [s[-1]] * (n_max - len(s)) for s in series])
    mask = np.array([[1.0] * len(s) + [0.0] * (n_max - len(s)) for s in series]) > 0.5
    return amps, mask


def fmvss_series(designs, a_ref_deg, directions=(1.0, -1.0), driver: str = "coast", speed_kmh: float = 80.0,
                 soc0: float = 0.6, dt: float = DEFAULT_DT, after_cos_s: float = 3.0, log_every=None,
                 chunk: int = 512):
    """Every sine-with-dwell run of every design: its amplitude series from ``a_ref_deg`` (one per design) times
    ``directions``, all in batched simulations of at most ``chunk`` runs. Returns ``(frame, history)``: one row per
    unmasked run with ``design`` (index), the simulate metrics (``simulate.MANEUVER_METRICS`` among them), and the
    history dict (``log_every`` given) with the same row order."""
    ds = _as_list(designs)
    a_ref = np.broadcast_to(np.asarray(a_ref_deg, np.float64), (len(ds),))
    amps, mask = amplitude_table(a_ref)
    runs = [(i, amps[i, j], s, mask[i, j]) for i in range(len(ds)) for s in directions for j in range(amps.shape[1])]
    sc = sine_with_dwell(40.0, 1.0, speed_kmh=speed_kmh, soc0=soc0, after_cos_s=after_cos_s, driver=driver)
    frames, hists = [], []
    for k in range(0, len(runs), chunk):
        part = runs[k:k + chunk]
        batch = stack_designs([ds[i] for i, *_ in part])
        scen = sc.replace(steer_amplitude=np.radians([a * s for _, a, s, _ in part]),
                          reference_amplitude=np.radians([a_ref[i] for i, *_ in part]))
        m, h = simulate(scen, batch, dt=dt, log_every=log_every)
        f = pd.DataFrame({key: np.asarray(v) for key, v in m.items()})
        f.insert(0, "design", [i for i, *_ in part])
        f["masked"] = [not ok for *_, ok in part]
        frames.append(f)
        hists.append(h)
    frame = pd.concat(frames, ignore_index=True)
    keep = ~frame["masked"].to_numpy()
    history = None
    if log_every is not None:
        history = {key: np.concatenate([h[key] for h in hists])[keep] if key != "time_s" else hists[0][key]
                   for key in hists[0]}
    return frame[keep].drop(columns="masked").reset_index(drop=True), history



SUMMARY_METRICS = {
    "a_ref_deg": "FMVSS reference angle A from the slowly increasing steer, deg",
    "k_us_rad_per_g": "identified understeer gradient (used by the VSC reference unless identify_k_us = false), rad/g",
    "lift_g": "lateral acceleration at which a wheel first lifts in the slowly increasing steer (NaN: none), g",
    "runs": "sine-with-dwell runs (amplitude series x directions)",
    "pass_fraction": "fraction of the runs meeting every FMVSS 126 criterion",
    "yaw_stable_fraction": "fraction of the runs meeting both yaw-rate ratio criteria",
    "all_pass": "every run passes", "max_pass_amplitude_deg": "largest amplitude up to which every run passes, deg",
    "energy_recovered_kj": "mean accumulator energy recovered per run, kJ",
    "brake_energy_kj": "mean friction-brake energy per run, kJ", "speed_loss_kmh": "mean speed loss per run, km/h",
    "peak_side_slip_deg": "largest side-slip over the runs, deg", "flags": "bitwise OR of the runs' flags",
}


def max_pass_amplitude(runs: pd.DataFrame) -> float:
    """The largest amplitude (deg) up to which every run of ``runs`` (columns amplitude_deg, pass) passes; NaN if
    the smallest one already fails."""
    ok = runs.groupby("amplitude_deg")["pass"].all().sort_index()
    fails = ok.index[~ok.to_numpy()]
    below = ok.index[ok.index < fails.min()] if len(fails) else ok.index
    return float(below.max()) if len(below) else float("nan")


def summarize(designs, dt: float = DEFAULT_DT, driver: str = "coast", directions=(1.0, -1.0),
              identify_k_us: bool = True) -> dict:
    """The handling verdict per design for a sweep: SIS (A, K_us), then the whole sine-with-dwell series; one value
    per design for each of :data:`SUMMARY_METRICS` (numpy arrays). With ``identify_k_us`` the VSC reference of each
    design uses its own identified K_us (SPEC §4); otherwise the design's ``vsc.k_us``."""
    ds = _as_list(designs)
    ident = identify(ds, dt=dt)
    a_ref = ident["a_ref_deg"].to_numpy()
    ok = np.isfinite(a_ref)
    a_run = np.where(ok, a_ref, np.nanmedian(a_ref) if ok.any() else 28.0)      # a design without A still runs
    runs_ds = with_reference(ds, ident.fillna({"k_us_rad_per_g": 0.0})) if identify_k_us else ds
    f, _ = fmvss_series(runs_ds, a_run, directions=directions, driver=driver, dt=dt)
    n = len(ds)
    out = {k: np.full(n, np.nan) for k in SUMMARY_METRICS}
    out["a_ref_deg"], out["k_us_rad_per_g"] = a_ref, ident["k_us_rad_per_g"].to_numpy()
    out["lift_g"] = ident["lift_g"].to_numpy()
    out["flags"] = np.zeros(n, np.int64)
    for i, g in f.groupby("design"):
        out["runs"][i] = len(g)
        out["pass_fraction"][i] = g["pass"].mean()
        out["yaw_stable_fraction"][i] = g["yaw_stable"].mean()
        out["all_pass"][i] = float(g["pass"].all())
        out["max_pass_amplitude_deg"][i] = np.nan_to_num(max_pass_amplitude(g), nan=0.0)
        out["energy_recovered_kj"][i] = g["regen_kj"].mean()
        out["brake_energy_kj"][i] = g["brake_kj"].mean()
        out["speed_loss_kmh"][i] = g["speed_loss_kmh"].mean()
        out["peak_side_slip_deg"][i] = g["peak_side_slip_deg"].max()
        out["flags"][i] = int(np.bitwise_or.reduce(g["flags"].to_numpy().astype(np.int64)))
    out["flags"] = np.where(ok, out["flags"], out["flags"] | 1)                  # no A: mark it, never score it
    return out
