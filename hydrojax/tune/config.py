"""Tuning configuration: the tables of a ``hydrojax.tune`` config (dataclasses read by
:func:`hydrojax.configs.read`, listed in ``docs/configs.md``), the checks across keys and against the parameter
table, with messages that name the key, and the designs it tunes. ``sweeps/tune_vsc.toml`` is a full example;
``docs/tune.md`` explains each part.
"""
from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from ..configs import CATEGORICAL, ConfigError, divides_second, option, read, read_header, read_table
from ..configs import table as _table
from ..design import from_values, parameters
from .loss import TERMS, GainBox, LossSpec, Maneuvers, RunSpec, maneuver_grid
from .optimize import OptimSpec

__all__ = ["ConfigError", "TuneConfig", "load_config", "build_designs", "CATEGORICAL"]

TOP_KEYS = {"name", "include", "base", "designs", "gains", "maneuvers", "holdout", "loss", "optimizer",
            "random_search", "memory", "gradient_check", "run"}
MAX_DESIGNS = 64


# ------------------------------------------------------------------------------- the tables (docs/configs.md)

def _non_empty(v):
    return len(v) > 0


@dataclasses.dataclass(frozen=True)
class ManeuverTable:
    """``[maneuvers]`` (required) and ``[holdout]`` (optional, maneuvers never in a gradient step, evaluated before
    and after): sine-with-dwell runs, every combination of the lists."""
    amplitude_deg: list[float] = option(doc="handwheel amplitudes", lo=1.0, hi=300.0, unit="deg",
                                        rule=(_non_empty, "a non-empty list"))
    direction: list[float] = option([1.0, -1.0], "+1 (left first) and/or -1 (right first)",
                                    rule=(lambda v: _non_empty(v) and all(x in (1.0, -1.0) for x in v),
                                          "+1 (left first) and/or -1 (right first)"))
    mu_road: list[float] = option([0.9], "road friction coefficients", lo=0.05, hi=1.2,
                                  rule=(_non_empty, "a non-empty list"))
    speed_kmh: list[float] = option([80.0], "entry speeds", lo=20.0, hi=150.0, unit="km/h",
                                    rule=(_non_empty, "a non-empty list"))


@dataclasses.dataclass(frozen=True)
class RandomSearch:
    """``[random_search]``: the baseline the gradient descent is compared with."""
    budget: int = option(0, "forward evaluations of the tuning batch (0: none)", lo=0)
    seed: int = option(0, "its seed", lo=0)


@dataclasses.dataclass(frozen=True)
class RunTable(RunSpec):
    """``[run]``: the simulated maneuvers' settings (hydrojax.tune.loss.RunSpec) and ``identify``."""
    identify: bool = option(False, "A and K_us from each design's own slowly increasing steer run (else "
                                   "reference_deg)")


@dataclasses.dataclass(frozen=True)
class Memory:
    """``[memory]``: the gradient step's memory measured at these maneuver lengths."""
    after_cos_s: list[float] = option([], "maneuver lengths after COS (each at least run.after_cos_s's minimum); []: "
                                          "none", hi=60.0, unit="s")


@dataclasses.dataclass(frozen=True)
class GradientCheck:
    """``[gradient_check]``: optional, float64 autodiff against central differences on one full run."""
    enabled: bool = option(False, "run the check")
    amplitude_deg: float = option(120.0, "its handwheel amplitude", lo=1.0, hi=300.0, unit="deg")
    mu_road: float = option(0.9, "its road friction", lo=0.05, hi=1.2)
    speed_kmh: float = option(80.0, "its entry speed", lo=20.0, hi=150.0, unit="km/h")
    rel_step: float = option(1e-4, "the differences' relative step", lo=1e-8, hi=1e-1)


TABLES = {"maneuvers": ManeuverTable, "loss": LossSpec, "optimizer": OptimSpec, "random_search": RandomSearch,
          "memory": Memory, "gradient_check": GradientCheck, "run": RunTable}


@dataclasses.dataclass
class TuneConfig:
    name: str
    path: str
    base: dict
    designs: dict                 # dotted path -> list (equal lengths); {} for the base design alone
    box: GainBox
    maneuvers: Maneuvers
    holdout: Maneuvers | None
    loss: LossSpec
    optimizer: OptimSpec
    run: RunSpec
    identify: bool
    rs_budget: int
    rs_seed: int
    memory_after_cos_s: list
    gradient_check: dict | None = None
    raw: dict = dataclasses.field(default_factory=dict)

    @property
    def n_designs(self) -> int:
        return len(next(iter(self.designs.values()))) if self.designs else 1


def _fail(msg):
    raise ConfigError(msg)


def _number(value, key, lo=-math.inf, hi=math.inf, what=""):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        _fail(f"{key} = {value!r}: expected a finite number{what}")
    v = float(value)
    if not lo <= v <= hi:
        _fail(f"{key} = {value!r}: expected a number in [{lo:g}, {hi:g}]{what}")
    return v


def _check_value(key, value, table, where):
    if key in CATEGORICAL:
        if value not in CATEGORICAL[key]:
            _fail(f"{where}.{key} = {value!r}: expected one of {', '.join(CATEGORICAL[key])}")
        return value
    if key not in table.index:
        _fail(f"{where}.{key!r}: unknown parameter path (see docs/parameters.md)")
    row = table.loc[key]
    return _number(value, f"{where}.{key!r}", row["min"], row["max"], f" (physical range, {row['unit']})")


def _maneuvers(cfg, name, required):
    if name not in cfg:
        if required:
            _fail(f"{name}: required table with amplitude_deg (and optionally direction, mu_road, speed_kmh)")
        return None
    t = read_table(ManeuverTable, cfg, name)
    return maneuver_grid(t.amplitude_deg, t.direction, t.mu_road, t.speed_kmh)


def _gains(cfg, table):
    t = _table(cfg, "gains")
    if not t:
        _fail("gains: required table of tuned parameters (dotted path = [lo, hi])")
    paths, lo, hi, log = [], [], [], []
    for path, spec in t.items():
        k = f"gains.{path!r}"
        if path in CATEGORICAL or path not in table.index:
            _fail(f"{k}: unknown parameter path (see docs/parameters.md)")
        if path == "vehicle.tire.mu_road":
            _fail(f"{k}: the road friction is a maneuver setting (maneuvers.mu_road), not a gain")
        scale = "log"
        if isinstance(spec, dict):
            for kk in spec:
                if kk not in ("range", "scale"):
                    _fail(f"{k}.{kk}: unknown key (expected range, scale)")
            scale = spec.get("scale", "log")
            spec = spec.get("range")
        if scale not in ("log", "linear"):
            _fail(f"{k}.scale = {scale!r}: expected 'log' or 'linear'")
        if not isinstance(spec, list) or len(spec) != 2:
            _fail(f"{k} = {spec!r}: expected [lo, hi]")
        row = table.loc[path]
        a = _number(spec[0], k, row["min"], row["max"], f" (physical range, {row['unit']})")
        b = _number(spec[1], k, row["min"], row["max"], f" (physical range, {row['unit']})")
        if not a < b:
            _fail(f"{k} = {spec!r}: expected lo < hi")
        if scale == "log" and a <= 0.0:
            _fail(f"{k} = {spec!r}: a log-scale box needs lo > 0 (or scale = 'linear')")
        paths.append(path), lo.append(a), hi.append(b), log.append(scale == "log")
    return GainBox(tuple(paths), tuple(lo), tuple(hi), tuple(log))


def load_config(path: str) -> TuneConfig:
    """Read and validate a tuning config (no simulation, nothing written). Raises ConfigError."""
    cfg, here, name, base = read_header(path, TOP_KEYS)
    table = parameters().set_index("path")
    base = {k: _check_value(k, v, table, "base") for k, v in base.items()}

    designs = {}
    for key, values in _table(cfg, "designs").items():
        if key in CATEGORICAL:
            _fail(f"designs.{key!r}: a categorical choice changes the compiled program; tune such designs in "
                  f"separate configs")
        if not isinstance(values, list) or not values:
            _fail(f"designs.{key!r} = {values!r}: expected a non-empty list")
        designs[key] = [_check_value(key, v, table, "designs") for v in values]
    lengths = {len(v) for v in designs.values()}
    if len(lengths) > 1:
        _fail(f"designs: the lists have different lengths ({', '.join(f'{k}: {len(v)}' for k, v in designs.items())})")
    if designs and max(lengths) > MAX_DESIGNS:
        _fail(f"designs: {max(lengths)} designs; at most {MAX_DESIGNS} are tuned at once (split the config)")

    box = _gains(cfg, table)
    for p in box.paths:
        if p in designs:
            _fail(f"designs.{p!r}: a tuned gain cannot also be varied across designs")
    maneuvers = _maneuvers(cfg, "maneuvers", True)
    holdout = _maneuvers(cfg, "holdout", False)

    loss_t = _table(cfg, "loss")
    weights = _table(loss_t, "weights", set(TERMS), where="loss.")
    weights = {k: _number(v, f"loss.weights.{k}", 0.0) for k, v in weights.items()}
    if "weights" not in loss_t:
        weights = dict(LossSpec().weights)
    if not any(v > 0.0 for v in weights.values()):
        _fail(f"loss.weights: at least one positive weight expected (terms: {', '.join(TERMS)})")
    loss = read(LossSpec, {k: v for k, v in loss_t.items() if k != "weights"}, "loss")
    loss = dataclasses.replace(loss, weights=tuple(weights.items()))

    opt = read_table(OptimSpec, cfg, "optimizer")
    rs = read_table(RandomSearch, cfg, "random_search")

    run_t = read_table(RunTable, cfg, "run")
    dt, log_every = run_t.dt, run_t.log_every
    if log_every < dt or abs(round(log_every / dt) * dt - log_every) > 1e-9 or not divides_second(log_every):
        _fail(f"run.log_every = {log_every!r}: expected a multiple of run.dt that divides one second")
    min_after = 1.75 + 2.0 * log_every          # the COS + 1.75 s sample must fall inside the logged run
    if run_t.after_cos_s < min_after:
        _fail(f"run.after_cos_s = {run_t.after_cos_s!r}: expected a number in [{min_after:g}, 30] (1.75 s + two "
              f"log intervals)")
    run = RunSpec(**{f.name: getattr(run_t, f.name) for f in dataclasses.fields(RunSpec)})

    lengths_s = list(read_table(Memory, cfg, "memory").after_cos_s)
    for x in lengths_s:
        if x < min_after:
            _fail(f"memory.after_cos_s = {lengths_s!r}: expected lengths in [{min_after:g}, 60] s")

    gc = read_table(GradientCheck, cfg, "gradient_check")
    gradient_check = None
    if gc.enabled:
        gradient_check = {k: v for k, v in vars(gc).items() if k != "enabled"}

    return TuneConfig(name=name, path=os.path.abspath(path), base=base, designs=designs, box=box,
                      maneuvers=maneuvers, holdout=holdout, loss=loss, optimizer=opt, run=run,
                      identify=run_t.identify, rs_budget=rs.budget, rs_seed=rs.seed, memory_after_cos_s=lengths_s,
                      gradient_check=gradient_check, raw=cfg)


def build_designs(cfg: TuneConfig) -> list:
    """The resolved designs (:func:`hydrojax.design.from_values`): the paper design of the base layout, loss set and
    chassis, the base overrides, then each design's values; derived defaults (yaw inertia, ...) follow their parents
    unless set explicitly (as sweep designs)."""
    return [from_values({**cfg.base, **{k: v[i] for k, v in cfg.designs.items()}}) for i in range(cfg.n_designs)]


def start_gains(cfg: TuneConfig, designs) -> np.ndarray:
    """Each design's own values of the tuned leaves (D, P); ConfigError if one lies outside the box."""
    g = np.array([[float(np.asarray(d.get(p))) for p in cfg.box.paths] for d in designs])
    for j, p in enumerate(cfg.box.paths):
        bad = (g[:, j] < cfg.box.lo[j]) | (g[:, j] > cfg.box.hi[j])
        if bad.any():
            _fail(f"gains.{p!r} = [{cfg.box.lo[j]:g}, {cfg.box.hi[j]:g}]: the start value {g[bad, j][0]:g} of "
                  f"design {int(np.flatnonzero(bad)[0])} lies outside the box")
    return g
