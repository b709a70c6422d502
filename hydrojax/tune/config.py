"""Tuning configuration: TOML schema, validation with messages that name the key, and the designs it tunes.

Schema (``sweeps/tune_vsc.toml`` is a full example; docs/tune.md explains each part)::

    name = "vsc"                       # required; output folder reports/tune/<name>/ unless --out
    include = ["gains.toml"]           # optional TOML files whose [base] tables merge into base (as sweep configs)
    [base]                             # overrides of the paper design by dotted path (and layout, loss_set, chassis)
    "vsc.strategy" = 0
    [designs]                          # optional: designs tuned at once (vmapped), one list per dotted path
    "vehicle.chassis.mass" = [2903.0, 3300.0]
    [gains]                            # tuned leaves and their box: [lo, hi] (log scale) or a table
    "vsc.kp" = [1e4, 1e6]
    "vsc.kd" = { range = [10.0, 1e5], scale = "log" }
    [maneuvers]                        # the tuning batch: every combination of the lists
    amplitude_deg = [57.0, 85.5, 114.0]
    direction = [1.0, -1.0]
    mu_road = [0.5, 0.9]
    speed_kmh = [80.0]
    [holdout]                          # maneuvers never in a gradient step (same keys), evaluated before/after
    [loss]                             # surrogate widths (LossSpec fields) and the weights of the terms
    tau_ratio = 0.03
    [loss.weights]
    yaw_error = 1.0
    [optimizer]                        # method adam|sgd, learning_rate, max_iter, rtol, patience, clip, seed,
    max_iter = 40                      # init_jitter
    [random_search]                    # the baseline: budget forward evaluations of the tuning batch (0: none)
    budget = 256
    seed = 0
    [memory]                           # gradient-step memory at these maneuver lengths (s after COS); [] none
    after_cos_s = [2.0, 6.0]
    [gradient_check]                   # optional: float64 autodiff vs central differences on one full run
    enabled = true                     # (amplitude_deg, mu_road, speed_kmh, rel_step)
    [run]                              # dt, dtype, log_every, after_cos_s, lead_s, driver, soc0, checkpoint,
    dt = 0.01                          # reference_deg (A), identify (A and K_us from each design's own SIS run)
"""
from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from ..configs import CATEGORICAL, ConfigError, divides_second, read_header  # one grammar for every config
from ..configs import table as _table
from ..design import from_values, parameters
from .loss import TERMS, GainBox, LossSpec, Maneuvers, RunSpec, maneuver_grid
from .optimize import OptimSpec

__all__ = ["ConfigError", "TuneConfig", "load_config", "build_designs", "CATEGORICAL"]

TOP_KEYS = {"name", "include", "base", "designs", "gains", "maneuvers", "holdout", "loss", "optimizer",
            "random_search", "memory", "gradient_check", "run"}
MANEUVER_KEYS = {"amplitude_deg": (1.0, 300.0), "direction": (-1.0, 1.0), "mu_road": (0.05, 1.2),
                 "speed_kmh": (20.0, 150.0)}
LOSS_KEYS = {f.name for f in dataclasses.fields(LossSpec)} - {"weights"}
OPT_KEYS = {f.name for f in dataclasses.fields(OptimSpec)}
RUN_KEYS = {f.name for f in dataclasses.fields(RunSpec)} | {"identify"}
MAX_DESIGNS = 64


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


def _integer(value, key, lo):
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        _fail(f"{key} = {value!r}: expected an integer >= {lo}")
    return int(value)


def _check_value(key, value, table, where):
    if key in CATEGORICAL:
        if value not in CATEGORICAL[key]:
            _fail(f"{where}.{key} = {value!r}: expected one of {', '.join(CATEGORICAL[key])}")
        return value
    if key not in table.index:
        _fail(f"{where}.{key!r}: unknown parameter path (see docs/parameters.md)")
    row = table.loc[key]
    return _number(value, f"{where}.{key!r}", row["min"], row["max"], f" (physical range, {row['unit']})")


def _maneuvers(cfg, key, required):
    t = _table(cfg, key, set(MANEUVER_KEYS))
    if not t:
        if required:
            _fail(f"{key}: required table with amplitude_deg (and optionally direction, mu_road, speed_kmh)")
        return None
    if "amplitude_deg" not in t:
        _fail(f"{key}.amplitude_deg: required (handwheel amplitudes, deg)")
    lists = {}
    defaults = dict(direction=[1.0, -1.0], mu_road=[0.9], speed_kmh=[80.0])
    for k, (lo, hi) in MANEUVER_KEYS.items():
        v = t.get(k, defaults.get(k))
        if not isinstance(v, list) or not v:
            _fail(f"{key}.{k} = {v!r}: expected a non-empty list of numbers")
        vals = [_number(x, f"{key}.{k}", lo, hi) for x in v]
        if k == "direction" and any(x not in (1.0, -1.0) for x in vals):
            _fail(f"{key}.direction = {v!r}: expected +1 (left first) and/or -1 (right first)")
        lists[k] = vals
    return maneuver_grid(lists["amplitude_deg"], lists["direction"], lists["mu_road"], lists["speed_kmh"])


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

    loss_t = _table(cfg, "loss", LOSS_KEYS | {"weights"})
    weights = _table(loss_t, "weights", set(TERMS), where="loss.")
    weights = {k: _number(v, f"loss.weights.{k}", 0.0) for k, v in weights.items()}
    if "weights" not in loss_t:
        weights = dict(LossSpec().weights)
    if not any(v > 0.0 for v in weights.values()):
        _fail(f"loss.weights: at least one positive weight expected (terms: {', '.join(TERMS)})")
    surrogate = {k: _number(v, f"loss.{k}", 0.0) for k, v in loss_t.items() if k != "weights"}
    for k in ("tau_peak", "tau_ratio", "tau_disp", "tau_beta", "peak_floor"):
        if k in surrogate and surrogate[k] <= 0.0:
            _fail(f"loss.{k} = {surrogate[k]!r}: expected > 0")
    loss = LossSpec(weights=tuple(weights.items()), **surrogate)

    opt_t = _table(cfg, "optimizer", OPT_KEYS)
    method = opt_t.get("method", "adam")
    if method not in ("adam", "sgd"):
        _fail(f"optimizer.method = {method!r}: expected 'adam' or 'sgd'")
    opt = OptimSpec(
        method=method,
        learning_rate=_number(opt_t.get("learning_rate", 0.1), "optimizer.learning_rate", 1e-6, 10.0),
        max_iter=_integer(opt_t.get("max_iter", 40), "optimizer.max_iter", 1),
        rtol=_number(opt_t.get("rtol", 1e-3), "optimizer.rtol", 0.0, 1.0),
        patience=_integer(opt_t.get("patience", 5), "optimizer.patience", 1),
        clip=_number(opt_t.get("clip", 1.0), "optimizer.clip", 0.0),
        seed=_integer(opt_t.get("seed", 0), "optimizer.seed", 0),
        init_jitter=_number(opt_t.get("init_jitter", 0.0), "optimizer.init_jitter", 0.0, 10.0),
        screen=_integer(opt_t.get("screen", 0), "optimizer.screen", 0))

    rs = _table(cfg, "random_search", {"budget", "seed"})
    rs_budget = _integer(rs.get("budget", 0), "random_search.budget", 0)
    rs_seed = _integer(rs.get("seed", 0), "random_search.seed", 0)

    run_t = _table(cfg, "run", RUN_KEYS)
    dt = _number(run_t.get("dt", 0.01), "run.dt", 1e-4, 0.05)
    if not divides_second(dt):
        _fail(f"run.dt = {dt!r}: expected a step that divides one second")
    log_every = _number(run_t.get("log_every", 0.05), "run.log_every", dt, 1.0)
    steps = round(log_every / dt)
    if abs(steps * dt - log_every) > 1e-9 or not divides_second(log_every):
        _fail(f"run.log_every = {log_every!r}: expected a multiple of run.dt that divides one second")
    dtype = run_t.get("dtype", "float32")
    if dtype not in ("float32", "float64"):
        _fail(f"run.dtype = {dtype!r}: expected 'float32' or 'float64'")
    driver = run_t.get("driver", "coast")
    if driver not in ("hold", "speed_pi", "coast"):
        _fail(f"run.driver = {driver!r}: expected 'hold', 'speed_pi' or 'coast'")
    identify = run_t.get("identify", False)
    checkpoint = run_t.get("checkpoint", True)
    for k, v in (("identify", identify), ("checkpoint", checkpoint)):
        if not isinstance(v, bool):
            _fail(f"run.{k} = {v!r}: expected true or false")
    min_after = 1.75 + 2.0 * log_every          # the COS + 1.75 s sample must fall inside the logged run
    run = RunSpec(dt=dt, log_every=log_every,
                  after_cos_s=_number(run_t.get("after_cos_s", 2.0), "run.after_cos_s", min_after, 30.0),
                  lead_s=_number(run_t.get("lead_s", 1.0), "run.lead_s", 0.2, 5.0), driver=driver,
                  soc0=_number(run_t.get("soc0", 0.6), "run.soc0", 0.0, 1.0),
                  reference_deg=_number(run_t.get("reference_deg", 28.5), "run.reference_deg", 1.0, 100.0),
                  dtype=dtype, checkpoint=checkpoint)

    mem = _table(cfg, "memory", {"after_cos_s"})
    lengths_s = mem.get("after_cos_s", [])
    if not isinstance(lengths_s, list):
        _fail(f"memory.after_cos_s = {lengths_s!r}: expected a list of maneuver lengths after COS, s")
    lengths_s = [_number(x, "memory.after_cos_s", min_after, 60.0) for x in lengths_s]

    gc = _table(cfg, "gradient_check", {"enabled", "amplitude_deg", "mu_road", "speed_kmh", "rel_step"})
    gradient_check = None
    if gc.get("enabled", False) is not False:
        if gc["enabled"] is not True:
            _fail(f"gradient_check.enabled = {gc['enabled']!r}: expected true or false")
        gradient_check = dict(
            amplitude_deg=_number(gc.get("amplitude_deg", 120.0), "gradient_check.amplitude_deg", 1.0, 300.0),
            mu_road=_number(gc.get("mu_road", 0.9), "gradient_check.mu_road", 0.05, 1.2),
            speed_kmh=_number(gc.get("speed_kmh", 80.0), "gradient_check.speed_kmh", 20.0, 150.0),
            rel_step=_number(gc.get("rel_step", 1e-4), "gradient_check.rel_step", 1e-8, 1e-1))

    return TuneConfig(name=name, path=os.path.abspath(path), base=base, designs=designs, box=box,
                      maneuvers=maneuvers, holdout=holdout, loss=loss, optimizer=opt, run=run, identify=identify,
                      rs_budget=rs_budget, rs_seed=rs_seed, memory_after_cos_s=lengths_s,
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
