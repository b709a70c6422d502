"""NHTSA sine-with-dwell (FMVSS No. 126) inputs and criteria (SPEC §5), as functions of time and logged signals.

The handwheel input, for a first steer of amplitude ``A_s`` (deg, sign = first direction: > 0 left):
``delta = A_s*sin(2*pi*0.7*t)`` for ``0 <= t < 1.0714 s`` (three quarters of a 0.7 Hz period, ending at -A_s),
held at ``-A_s`` until ``1.5714 s`` (0.5 s dwell), then ``A_s*sin(2*pi*0.7*(t - 0.5))`` until the completion of
steer (COS) at ``1.9286 s``, zero after. BOS (beginning of steer) is when the handwheel first reaches 5 deg.

Criteria: the yaw rate 1.00 s after COS is at most 35 % of the first yaw-rate peak after the steering reversal, and
1.75 s after COS at most 20 % (ratios are signed: a yaw rate that has crossed zero counts negative); from 5A up,
the lateral displacement of the CG 1.07 s after BOS is at least 1.83 m for GVWR <= 3500 kg, 1.52 m above. These are
pure numpy functions of a run's logs (no gradient: the tuning loss uses smooth surrogates instead).

The limits are named once here (``YAW_RATIO_*``, ``DISPLACEMENT_*``, ``GVWR_LIGHT_KG``, ``DISPLACEMENT_FROM_A``) and
read by the numpy criteria, the in-scan monitor (:class:`ManeuverMonitor`: the same samples taken during the
``lax.scan``, in JAX, so the tuning loss can differentiate its running integrals and interpolated samples), the
maneuver metrics (:func:`maneuver_metrics`), the tuning loss and the reports.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from .params import pytree_dataclass, state

__all__ = ["FREQ_HZ", "T_DWELL_START", "T_DWELL_END", "T_COS", "T_REVERSAL", "BOS_DEG", "YAW_RATIO_1S_MAX",
           "YAW_RATIO_175S_MAX", "T_RATIO_1S", "T_RATIO_175S", "DISPLACEMENT_DELAY_S", "DISPLACEMENT_LIGHT_M",
           "DISPLACEMENT_HEAVY_M", "GVWR_LIGHT_KG", "DISPLACEMENT_FROM_A", "handwheel_deg", "amplitudes_deg",
           "beginning_of_steer", "yaw_ratios", "lateral_displacement_at", "criteria", "displacement_needed",
           "MANEUVER_METRICS", "ManeuverMonitor", "ManeuverTimes", "initial_monitor", "maneuver_times", "maneuver_step",
           "maneuver_metrics"]

FREQ_HZ = 0.7
T_DWELL_START = 0.75 / FREQ_HZ               # 1.0714 s: the handwheel reaches -A_s
T_DWELL_END = T_DWELL_START + 0.5            # 1.5714 s
T_COS = 1.0 / FREQ_HZ + 0.5                  # 1.9286 s: completion of steer
T_REVERSAL = 0.5 / FREQ_HZ                   # 0.7143 s: the handwheel crosses zero towards -A_s
BOS_DEG = 5.0

# The criteria (S5.2), each limit once: yaw-rate ratios (signed, of the first peak after the reversal) at COS + 1.00 s
# and COS + 1.75 s; from 5A up, the lateral displacement of the CG at BOS + 1.07 s by GVWR.
YAW_RATIO_1S_MAX = 0.35
YAW_RATIO_175S_MAX = 0.20
T_RATIO_1S = 1.0                             # s after COS
T_RATIO_175S = 1.75                          # s after COS
DISPLACEMENT_DELAY_S = 1.07                  # s after BOS
DISPLACEMENT_LIGHT_M = 1.83                  # GVWR <= GVWR_LIGHT_KG
DISPLACEMENT_HEAVY_M = 1.52                  # GVWR above
_AMPLITUDE_FLOOR_DEG = 1e-3                 # the BOS time's arcsin ratio at a zero amplitude (no BOS then anyway)
GVWR_LIGHT_KG = 3500.0
DISPLACEMENT_FROM_A = 5.0                    # the displacement criterion applies from 5A up
MZ_FILTER_HZ = 6.0                           # the yaw-moment peak is taken low-passed at the cut-off FMVSS 126 data
                                             # processing uses (6 Hz; our first-order variant of its Butterworth)


def displacement_needed(gvwr_kg, xp=np):
    """The lateral displacement criterion (m) for a GVWR (kg); ``xp`` = numpy or jax.numpy."""
    return xp.where(gvwr_kg <= GVWR_LIGHT_KG, DISPLACEMENT_LIGHT_M, DISPLACEMENT_HEAVY_M)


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
    window = after & (t <= t_steer0 + T_COS + T_RATIO_1S)
    idx = np.flatnonzero(window)
    peak = float("nan")
    for j in idx[1:-1]:
        if s[j] > 0.0 and s[j] >= s[j - 1] and s[j] >= s[j + 1]:
            peak = float(r[j])
            break
    if math.isnan(peak) and idx.size:
        j = idx[np.argmax(s[idx])]
        peak = float(r[j]) if s[j] > 0.0 else float("nan")
    r1 = _interp(t, r, t_steer0 + T_COS + T_RATIO_1S)
    r175 = _interp(t, r, t_steer0 + T_COS + T_RATIO_175S)
    return peak, r1 / peak, r175 / peak


def lateral_displacement_at(t, y_lateral, t_bos: float, direction: float, delay_s: float = DISPLACEMENT_DELAY_S):
    """Lateral displacement of the CG (m, positive in the first steer direction) ``delay_s`` after BOS, relative to
    its position at BOS; ``y_lateral`` is the CG's position across the initial path (ISO: left positive)."""
    y0 = _interp(t, y_lateral, t_bos)
    return float(np.sign(direction) * (_interp(t, y_lateral, t_bos + delay_s) - y0))


def criteria(yaw_ratio_1s, yaw_ratio_175s, lateral_disp_m, amplitude_deg, a_ref_deg, gvwr_kg):
    """(yaw_stable, pass): the two yaw-rate ratio criteria, and those plus the displacement criterion from 5A up."""
    yaw_stable = bool(yaw_ratio_1s <= YAW_RATIO_1S_MAX and yaw_ratio_175s <= YAW_RATIO_175S_MAX)
    need = float(displacement_needed(gvwr_kg))
    disp_ok = amplitude_deg < DISPLACEMENT_FROM_A * a_ref_deg - 1e-9 or lateral_disp_m >= need
    return yaw_stable, bool(yaw_stable and disp_ok)


# --------------------------------------------------------------------------------- the in-scan monitor (JAX)

MANEUVER_METRICS = {
    "amplitude_deg": "handwheel amplitude of the run, deg", "direction": "first steer direction, +1 left / -1 right",
    "yaw_peak_rad_s": "first yaw-rate peak after the steering reversal (signed), rad/s",
    "yaw_ratio_1s": f"yaw rate at COS + {T_RATIO_1S:.2f} s over the peak (criterion <= {YAW_RATIO_1S_MAX:.2f})",
    "yaw_ratio_175s": f"yaw rate at COS + {T_RATIO_175S:.2f} s over the peak (criterion <= {YAW_RATIO_175S_MAX:.2f})",
    "lateral_disp_m": f"lateral displacement of the CG at BOS + {DISPLACEMENT_DELAY_S} s in the first steer "
                      f"direction, m",
    "yaw_stable": "both yaw-rate ratio criteria met",
    "pass": f"yaw_stable and, from {DISPLACEMENT_FROM_A:.0f}A up, the displacement criterion by GVWR "
            f"({DISPLACEMENT_LIGHT_M} m <= {GVWR_LIGHT_KG:.0f} kg, else {DISPLACEMENT_HEAVY_M} m)",
    "peak_side_slip_deg": "peak |side-slip angle|, deg", "speed_loss_kmh": "entry speed minus the lowest speed, km/h",
    "wheel_lift_s": "wheel-seconds with a wheel lifted", "wheel_lift": "any wheel lifted during the run",
    "mz_cmd_max_knm": "peak |corrective yaw moment command|, kN m",
    "mz_wheel_max_knm": "peak |actuator yaw moment: wheel torques (P/M gear minus friction brakes) over the tyre "
                        "radius, wheel-spin inertia torque included|, kN m",
    "mz_tyre_peak_knm": "peak |yaw moment of the longitudinal tyre forces on the body (through the wheel angles)|, "
                        f"low-passed at {MZ_FILTER_HZ:g} Hz (first order), kN m",
    "int_yaw_error2": "integral of (r_ref - r)^2, rad^2/s", "int_side_slip2": "integral of side-slip^2, rad^2 s",
    "int_mz2": "integral of Mz_cmd^2, (kN m)^2 s", "int_speed_loss_m": "integral of max(v0 - v, 0), m",
}


@pytree_dataclass
class ManeuverMonitor:
    """In-graph FMVSS 126 sampling and the running integrals of a maneuver (the tuning loss reads them too)."""
    s_prev: jnp.ndarray = state("previous sample of the yaw rate in the reversed direction", "rad/s")
    rising: jnp.ndarray = state("1 while that signal was not falling at the previous sample", "-")
    peak: jnp.ndarray = state("first yaw-rate peak after the steering reversal (signed); 0 until found", "rad/s")
    found: jnp.ndarray = state("1 once the first peak is found", "-")
    s_max: jnp.ndarray = state("largest reversed-direction yaw rate in the window (fallback peak)", "rad/s")
    r_max: jnp.ndarray = state("the signed yaw rate at s_max", "rad/s")
    r_1s: jnp.ndarray = state("yaw rate at COS + 1.00 s", "rad/s")
    r_175s: jnp.ndarray = state("yaw rate at COS + 1.75 s", "rad/s")
    y_bos: jnp.ndarray = state("lateral position at BOS", "m")
    y_107: jnp.ndarray = state("lateral position at BOS + 1.07 s", "m")
    beta_max: jnp.ndarray = state("peak |side-slip|", "rad")
    lifted_s: jnp.ndarray = state("wheel-seconds with a wheel lifted", "s")
    err2: jnp.ndarray = state("integral of (r_ref - r)^2", "rad^2/s")
    beta2: jnp.ndarray = state("integral of side-slip^2", "rad^2 s")
    mz2: jnp.ndarray = state("integral of Mz_cmd^2", "N^2 m^2 s")
    speed_loss: jnp.ndarray = state("integral of max(v0 - v, 0)", "m")
    mz_abs_max: jnp.ndarray = state("peak |Mz_cmd|", "N m")
    mz_wheel_max: jnp.ndarray = state("peak |actuator yaw moment of the wheel torques|", "N m")
    mz_tyre_f: jnp.ndarray = state("yaw moment of the longitudinal tyre forces, low-passed at MZ_FILTER_HZ", "N m")
    mz_tyre_max: jnp.ndarray = state("peak |mz_tyre_f|", "N m")


@pytree_dataclass
class ManeuverTimes:
    """The sampling times of one run, s of simulated time."""
    reversal: jnp.ndarray = state("steering reversal", "s")
    ratio_1s: jnp.ndarray = state("COS + 1.00 s", "s")
    ratio_175s: jnp.ndarray = state("COS + 1.75 s", "s")
    bos: jnp.ndarray = state("BOS (inf when the handwheel stays below 5 deg)", "s")
    displacement: jnp.ndarray = state("BOS + 1.07 s", "s")


def initial_monitor(dtype) -> ManeuverMonitor:
    z = jnp.zeros((), dtype)
    return ManeuverMonitor(s_prev=z, rising=z + 1.0, peak=z, found=z, s_max=z, r_max=z, r_1s=z, r_175s=z, y_bos=z,
                           y_107=z, beta_max=z, lifted_s=z, err2=z, beta2=z, mz2=z, speed_loss=z, mz_abs_max=z,
                           mz_wheel_max=z, mz_tyre_f=z, mz_tyre_max=z)


def maneuver_times(steer_start_s: float, steer_amp, dtype) -> ManeuverTimes:
    """The sampling times for a sine with dwell starting at ``steer_start_s``; BOS = when the handwheel first
    reaches 5 deg on the sine (per design, from its amplitude ``steer_amp``, rad; never when it stays below)."""
    t0 = steer_start_s
    a_deg = jnp.abs(steer_amp) * (180.0 / math.pi)
    ratio = jnp.clip(BOS_DEG / jnp.maximum(a_deg, _AMPLITUDE_FLOOR_DEG), 0.0, 1.0)
    bos = jnp.where(a_deg > BOS_DEG, t0 + jnp.arcsin(ratio) / (2.0 * math.pi * FREQ_HZ), jnp.inf)
    c = lambda x: jnp.asarray(x, dtype)
    return ManeuverTimes(reversal=c(t0 + T_REVERSAL), ratio_1s=c(t0 + T_COS + T_RATIO_1S),
                         ratio_175s=c(t0 + T_COS + T_RATIO_175S), bos=bos.astype(dtype),
                         displacement=(bos + DISPLACEMENT_DELAY_S).astype(dtype))


def _sample(value, t_star, t1, dt, x0, x1):
    """Linear interpolation of x at t_star if it falls in (t1 - dt, t1], else the value kept."""
    inside = (t_star > t1 - dt) & (t_star <= t1)
    f = (t_star - (t1 - dt)) / dt
    return jnp.where(inside, x0 + f * (x1 - x0), value)


def maneuver_step(m: ManeuverMonitor, k, dt, times: ManeuverTimes, steer_amp, v0, *, r_prev, y_prev, r, y, vx,
                  side_slip, yaw_ref, lifted, mz_cmd, mz_wheel, mz_tyre) -> ManeuverMonitor:
    """The monitor after step ``k`` (``r_prev``, ``y_prev``: yaw rate and lateral position before it; the rest
    after it). First-peak rule as :func:`yaw_ratios`: the first local maximum of the reversed-direction yaw rate in
    [reversal, COS + 1 s], the window maximum if none."""
    t1 = (k + 1).astype(r.dtype) * dt
    direction = jnp.where(steer_amp >= 0.0, 1.0, -1.0)
    sig = -direction * r
    in_window = (t1 >= times.reversal) & (t1 <= times.ratio_1s)
    # the previous sample is a local maximum if it was rising into it and this one is not above it
    is_peak = in_window & (m.found < 0.5) & (m.s_prev > 0.0) & (m.rising > 0.5) & (sig <= m.s_prev) & (
        t1 - dt >= times.reversal)
    peak = jnp.where(is_peak, -direction * m.s_prev, m.peak)
    found = jnp.where(is_peak, 1.0, m.found)
    better = in_window & (sig > m.s_max)
    err = yaw_ref - r
    # single-step jumps of a tyre's longitudinal force (a wheel lifting or touching down) carry no yaw impulse to
    # speak of; the peak is taken of the moment low-passed as measured data would be (exact first-order hold)
    mz_f = m.mz_tyre_f - jnp.expm1(-2.0 * jnp.pi * MZ_FILTER_HZ * dt) * (mz_tyre - m.mz_tyre_f)
    return ManeuverMonitor(
        s_prev=sig, rising=(sig >= m.s_prev).astype(sig.dtype), peak=peak, found=found,
        s_max=jnp.where(better, sig, m.s_max), r_max=jnp.where(better, r, m.r_max),
        r_1s=_sample(m.r_1s, times.ratio_1s, t1, dt, r_prev, r),
        r_175s=_sample(m.r_175s, times.ratio_175s, t1, dt, r_prev, r),
        y_bos=_sample(m.y_bos, times.bos, t1, dt, y_prev, y),
        y_107=_sample(m.y_107, times.displacement, t1, dt, y_prev, y),
        beta_max=jnp.maximum(m.beta_max, jnp.abs(side_slip)), lifted_s=m.lifted_s + jnp.sum(lifted) * dt,
        err2=m.err2 + err * err * dt, beta2=m.beta2 + side_slip * side_slip * dt, mz2=m.mz2 + mz_cmd ** 2 * dt,
        speed_loss=m.speed_loss + jnp.maximum(v0 - vx, 0.0) * dt,
        mz_abs_max=jnp.maximum(m.mz_abs_max, jnp.abs(mz_cmd)),
        mz_wheel_max=jnp.maximum(m.mz_wheel_max, jnp.abs(mz_wheel)),
        mz_tyre_f=mz_f, mz_tyre_max=jnp.maximum(m.mz_tyre_max, jnp.abs(mz_f)))


def maneuver_metrics(m: ManeuverMonitor, *, steer_amp, ref_amp, v0, v_min, gvwr) -> dict:
    """The :data:`MANEUVER_METRICS` (numpy) of one or a batch of runs from the monitor (numpy leaves), the signed
    steer amplitude and the reference A (rad), the entry and lowest speeds (m/s) and the GVWR (kg)."""
    peak = np.where(m.found > 0.5, m.peak, np.where(m.s_max > 0.0, m.r_max, np.nan))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1, r175 = m.r_1s / peak, m.r_175s / peak
    direction = np.where(steer_amp >= 0.0, 1.0, -1.0)
    amp = np.abs(steer_amp) * 180.0 / np.pi
    ref = ref_amp * 180.0 / np.pi
    disp = direction * (m.y_107 - m.y_bos)
    stable = (r1 <= YAW_RATIO_1S_MAX) & (r175 <= YAW_RATIO_175S_MAX)
    need = displacement_needed(gvwr)
    disp_rule = np.isfinite(ref) & (amp >= DISPLACEMENT_FROM_A * ref - 1e-6)
    passed = stable & (~disp_rule | (disp >= need))
    return {"amplitude_deg": amp, "direction": direction, "yaw_peak_rad_s": peak, "yaw_ratio_1s": r1,
            "yaw_ratio_175s": r175, "lateral_disp_m": disp, "yaw_stable": stable, "pass": passed,
            "peak_side_slip_deg": np.degrees(m.beta_max), "speed_loss_kmh": (v0 - v_min) * 3.6,
            "wheel_lift_s": m.lifted_s, "wheel_lift": m.lifted_s > 0.0, "mz_cmd_max_knm": m.mz_abs_max / 1e3,
            "mz_wheel_max_knm": m.mz_wheel_max / 1e3, "mz_tyre_peak_knm": m.mz_tyre_max / 1e3,
            "int_yaw_error2": m.err2, "int_side_slip2": m.beta2, "int_mz2": m.mz2 / 1e6,
            "int_speed_loss_m": m.speed_loss}
