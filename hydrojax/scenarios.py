"""Scenario builders: the input traces and initial conditions of a simulation (SPEC §5).

A :class:`Scenario` is a pytree: the trace and the initial conditions a study may vary (start SOC, entry speed) are
leaves (batchable: give them one value per design); its kind, length and grids are static, so one scenario shape
compiles once. Builders only build inputs; :mod:`hydrojax.simulate` runs them.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from .cycles import load_cycle
from .params import pytree_dataclass, state, static
from .truck import FULL, STRAIGHT, Groups
from .units import MPH

__all__ = ["Scenario", "drive_cycle", "acceleration", "sine_with_dwell", "LABELS"]

LABELS = {"udds": "city", "fuds": "city", "hwfet": "highway"}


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
    name: str = static("cycle", "scenario name (metrics are reported under it)")
    kind: str = static("cycle", "'cycle' (driver follows the trace) or 'acceleration' (prescribed pedal)")
    duration_s: float = static(0.0, "simulated time, s")
    trace_dt: float = static(1.0, "trace sampling step, s")
    label: str = static("", "EPA label formula for mpg_label: 'city', 'highway' or '' (none)")
    targets_mps: tuple = static((), "speeds whose first crossing times are recorded (acceleration), m/s")
    groups: Groups = static(STRAIGHT, "wheel groups: straight-line reduction or the full 7-DOF vehicle")
    steer_dt: float = static(0.01, "handwheel profile sampling step, s")

    @property
    def use_pedal(self) -> float:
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
                    name=name, kind="cycle", duration_s=duration, trace_dt=1.0, label=label)


def acceleration(duration_s: float = 30.0, soc0=float("nan"), pedal=1.0,
                 targets_mph=(30.0, 60.0)) -> Scenario:
    """Full-pedal acceleration from rest (0-30 and 0-60 mph times). ``soc0`` default: the design's SOC_high."""
    if not duration_s > 0.0:
        raise ValueError(f"acceleration duration_s = {duration_s}: must be > 0")
    return Scenario(trace=jnp.zeros((2,)), soc0=jnp.asarray(soc0), v0=jnp.asarray(0.0), pedal=jnp.asarray(pedal),
                    steer_profile=jnp.zeros((2,)), steer_amplitude=jnp.asarray(0.0), name="accel", kind="acceleration", duration_s=float(duration_s), trace_dt=1.0, label="",
                    targets_mps=tuple(float(s) * MPH for s in targets_mph))


def sine_with_dwell(amplitude_deg=40.0, direction=1.0, speed_kmh=80.0, soc0=0.6, lead_s=1.0, after_cos_s=3.0,
                    steer_dt=0.01) -> Scenario:
    """NHTSA sine with dwell (FMVSS 126, SPEC §5) on the full 7-DOF truck: straight at ``speed_kmh`` for ``lead_s``,
    then the handwheel profile of :func:`hydrojax.fmvss126.handwheel_deg`; the driver holds the entry speed (the
    paper's condition). ``amplitude_deg`` and ``direction`` (+1 left first, -1 right first) may be one value per
    design (give arrays to ``simulate`` through ``Scenario.replace``)."""
    from . import fmvss126 as fm
    from .units import DEG, KMH
    duration = lead_s + fm.T_COS + after_cos_s
    t = np.arange(0.0, duration + 2 * steer_dt, steer_dt)
    profile = fm.handwheel_deg(t - lead_s, 1.0)
    v = float(speed_kmh) * KMH
    return Scenario(trace=jnp.full((int(math.ceil(duration)) + 2,), v), soc0=jnp.asarray(soc0), v0=jnp.asarray(v),
                    pedal=jnp.asarray(0.0), steer_profile=jnp.asarray(profile),
                    steer_amplitude=jnp.asarray(np.asarray(amplitude_deg) * np.asarray(direction) * DEG),
                    name="sine_with_dwell", kind="cycle", duration_s=duration, trace_dt=1.0, label="",
                    groups=FULL, steer_dt=steer_dt)
