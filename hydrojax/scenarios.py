"""Scenario builders: the input traces and initial conditions of a simulation (SPEC §5).

A :class:`Scenario` is a pytree: the trace and the initial conditions a study may vary (start SOC, entry speed) are
leaves (batchable: give them one value per design); its kind, length and grids are static, so one scenario shape
compiles once. Builders only build inputs; :mod:`hydrojax.simulate` runs them.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from . import fmvss126 as fm
from .io.cycles import load_cycle
from .params import pytree_dataclass, state, static
from .models.base import FULL, STRAIGHT, Groups
from .units import DEG, KMH, MPH

__all__ = ["Scenario", "drive_cycle", "acceleration", "sine_with_dwell", "slowly_increasing_steer", "LABELS",
           "MANEUVER_DRIVERS"]

LABELS = {"udds": "city", "fuds": "city", "hwfet": "highway"}
MANEUVER_DRIVERS = ("coast", "hold", "speed_pi")     # the maneuvers' drivers (sine_with_dwell's driver=); coast first


@pytree_dataclass
class Scenario:
    trace: jnp.ndarray = state("speed trace at trace_dt steps (cycles); zeros otherwise", "m/s")
    soc0: jnp.ndarray = state("start SOC of the HP accumulator; NaN = the design's power.soc_high", "-")
    v0: jnp.ndarray = state("start speed", "m/s")
    pedal: jnp.ndarray = state("prescribed pedal (acceleration runs)", "-")
    steer_profile: jnp.ndarray = state("handwheel profile at steer_dt steps from t = 0 (unit amplitude; zeros: none)",
                                       "-")
    steer_amplitude: jnp.ndarray = state("handwheel amplitude multiplying the profile (per design; sign = direction)",
                                         "rad")
    reference_amplitude: jnp.ndarray = state("FMVSS 126 reference handwheel angle A (SIS at 0.3 g) for the 5A "
                                             "displacement rule; NaN: not a sine with dwell", "rad")
    name: str = static("cycle", "scenario name (metrics are reported under it)")
    kind: str = static("cycle", "'cycle' (driver follows the trace), 'acceleration' (prescribed pedal) or "
                                "'maneuver' (full 7-DOF steering run from v0; see driver)")
    driver: str = static("trace", "maneuvers: 'hold' (the driver holds the entry speed v0 up to the steer, then keeps "
                                  "that throttle through it), 'speed_pi' (the speed PI keeps chasing v0 throughout) "
                                  "or 'coast' (throttle released: pedal 0, no regeneration)")
    steer_start_s: float = static(0.0, "when the prescribed steer starts (the FMVSS timings count from it), s")
    duration_s: float = static(0.0, "simulated time, s")
    trace_dt: float = static(1.0, "trace sampling step, s")
    label: str = static("", "EPA label formula for mpg_label: 'city', 'highway' or '' (none)")
    targets_mps: tuple = static((), "speeds whose first crossing times are recorded (acceleration), m/s")
    groups: Groups = static(STRAIGHT, "wheel groups: straight-line reduction or the full 7-DOF vehicle")
    steer_dt: float = static(0.01, "handwheel profile sampling step, s")

    @property
    def use_pedal(self) -> float:
        if self.kind == "maneuver":
            return 1.0 if self.driver == "coast" else 0.0
        return 0.0 if self.kind == "cycle" else 1.0


def drive_cycle(name_or_csv_path: str = "udds", soc0=float("nan"), duration_s: float | None = None,
                label: str | None = None) -> Scenario:
    """A drive cycle: a shipped EPA cycle (udds/fuds, hwfet) or a CSV file ``time_s,speed_mps`` (validated; the
    trace is resampled to 1 s). Starts at rest, engine off, gas at wall temperature, SOC = ``soc0`` (default: the
    design's SOC_high). ``duration_s`` cuts an excerpt (tests); ``label`` picks the EPA label formula (city for
    UDDS, highway for HWFET, none for user cycles unless given)."""
    name, t, v = load_cycle(name_or_csv_path)
    grid = np.arange(0.0, math.floor(t[-1]) + 1.0)
    trace = np.interp(grid, t, v)
    total = float(grid[-1])
    duration = total if duration_s is None else float(duration_s)
    if not 0.0 < duration <= total:
        raise ValueError(f"drive_cycle duration_s = {duration_s}: must be in (0, {total}] for cycle {name!r}")
    if label is None:
        label = LABELS.get(name, "")
    if label not in ("city", "highway", ""):
        raise ValueError(f"drive_cycle label = {label!r}: expected 'city', 'highway' or ''")
    return Scenario(trace=jnp.asarray(trace), soc0=jnp.asarray(soc0), v0=jnp.asarray(0.0), pedal=jnp.asarray(0.0),
                    steer_profile=jnp.zeros((2,)), steer_amplitude=jnp.asarray(0.0),
                    reference_amplitude=jnp.asarray(float("nan")), name=name, kind="cycle", duration_s=duration, trace_dt=1.0, label=label)


def acceleration(duration_s: float = 30.0, soc0=float("nan"), pedal=1.0,
                 targets_mph=(30.0, 60.0)) -> Scenario:
    """Full-pedal acceleration from rest (0-30 and 0-60 mph times). ``soc0`` default: the design's SOC_high."""
    if not duration_s > 0.0:
        raise ValueError(f"acceleration duration_s = {duration_s}: must be > 0")
    return Scenario(trace=jnp.zeros((2,)), soc0=jnp.asarray(soc0), v0=jnp.asarray(0.0), pedal=jnp.asarray(pedal),
                    steer_profile=jnp.zeros((2,)), steer_amplitude=jnp.asarray(0.0),
                    reference_amplitude=jnp.asarray(float("nan")), name="accel", kind="acceleration",
                    duration_s=float(duration_s), trace_dt=1.0, label="",
                    targets_mps=tuple(float(s) * MPH for s in targets_mph))


def _check_driver(driver):
    if driver not in MANEUVER_DRIVERS:
        raise ValueError(f"driver = {driver!r}: expected 'hold' (entry throttle held), 'speed_pi' (closed-loop speed "
                         f"hold) or 'coast' (throttle released)")


def sine_with_dwell(amplitude_deg=40.0, direction=1.0, speed_kmh=80.0, soc0=0.6, lead_s=1.0, after_cos_s=3.0,
                    steer_dt=0.01, driver="coast", reference_deg=float("nan")) -> Scenario:
    """NHTSA sine with dwell (FMVSS 126, SPEC §5) on the full 7-DOF truck: straight at ``speed_kmh`` for ``lead_s``,
    then the handwheel profile of :func:`hydrojax.fmvss126.handwheel_deg`; the driver releases the throttle
    (``"coast"``, the default: FMVSS 126 S7.9 starts the steer with the vehicle coasting) or holds the entry throttle
    (``"hold"``, our reading of the paper's condition; a labelled variant). ``amplitude_deg``,
    ``direction`` (+1 left first, -1 right first), ``reference_deg`` (A, for the 5A rule) and the entry speed
    (``v0``) may be one value per design (``Scenario.replace`` with arrays; road friction is the design's
    ``vehicle.tire.mu_road``)."""
    _check_driver(driver)
    duration = lead_s + fm.T_COS + after_cos_s
    t = np.arange(0.0, duration + 2 * steer_dt, steer_dt)
    profile = fm.handwheel_deg(t - lead_s, 1.0)
    v = float(speed_kmh) * KMH
    return Scenario(trace=jnp.ones((int(math.ceil(duration)) + 2,)), soc0=jnp.asarray(soc0), v0=jnp.asarray(v),
                    pedal=jnp.asarray(0.0), steer_profile=jnp.asarray(profile),
                    steer_amplitude=jnp.asarray(np.asarray(amplitude_deg) * np.asarray(direction) * DEG),
                    reference_amplitude=jnp.asarray(np.asarray(reference_deg) * DEG),
                    name="sine_with_dwell", kind="maneuver", driver=driver, steer_start_s=float(lead_s),
                    duration_s=duration, trace_dt=1.0, label="", groups=FULL, steer_dt=steer_dt)


def slowly_increasing_steer(speed_kmh=80.0, rate_deg_s=13.5, max_deg=120.0, direction=1.0, soc0=0.6, lead_s=1.0,
                            steer_dt=0.05) -> Scenario:
    """NHTSA slowly increasing steer (SPEC §5): at ``speed_kmh``, the handwheel ramps at ``rate_deg_s`` from
    ``lead_s`` until ``max_deg`` (past 0.5 g for the paper truck), the driver holding the speed. Run it with the
    VSC off (:func:`hydrojax.handling.identify` does) to find A and K_us."""
    if not (rate_deg_s > 0.0 and max_deg > 0.0):
        raise ValueError(f"slowly_increasing_steer rate_deg_s = {rate_deg_s}, max_deg = {max_deg}: must be > 0")
    duration = lead_s + max_deg / rate_deg_s
    t = np.arange(0.0, duration + 2 * steer_dt, steer_dt)
    profile = np.clip(rate_deg_s * (t - lead_s), 0.0, max_deg)
    v = float(speed_kmh) * KMH
    return Scenario(trace=jnp.ones((int(math.ceil(duration)) + 2,)), soc0=jnp.asarray(soc0), v0=jnp.asarray(v),
                    pedal=jnp.asarray(0.0), steer_profile=jnp.asarray(profile),
                    steer_amplitude=jnp.asarray(np.asarray(direction) * DEG),
                    reference_amplitude=jnp.asarray(float("nan")), name="sis", kind="maneuver", driver="hold",
                    steer_start_s=float(lead_s), duration_s=float(math.floor(duration * 10.0) / 10.0), trace_dt=1.0,
                    label="", groups=FULL, steer_dt=steer_dt)
