"""Sweep configuration: TOML schema, validation with messages that name the key, and design generation.

Schema (README "Sweep configs" has an example)::

    name = "paper"                     # required; output folder reports/sweeps/<name>/ unless --out
    include = ["gains.toml"]           # optional TOML files whose [base] tables merge into base (paths relative to
                                       # this file; later files and this file's own [base] win; an included file's
                                       # own includes merge under its [base]; a file reached twice is an error)
    [base]                             # overrides of the paper design by dotted path, SI units as docs/parameters.md
    "accumulator.p_max" = 40e6
    layout = "4WD"                     # categorical base choices: layout (4WD | FWD | FWD-110), loss_set, chassis
    [data]                             # optional user data files
    engine_map = "my_map.csv"          # speed_rpm,torque_nm,fuel_gps grid; engine_wot = "wot.csv"
    wheel_pm_map = "pm.csv"            # a supplier's pump/motor efficiency or loss map for the wheel machines
    pump_map = "pump.csv"              # ... and for the engine pump (hydrojax.components.pump_motor_maps; they
                                       # then use the table loss model, scaled to each design's displacement)
    tire = "supplier.tir"              # a PAC2002 tyre property file (hydrojax.components.tire.tire_params_from_tir)
    [variations]
    method = "lhs"                     # lhs | sobol | halton | random | grid (grid: only explicit lists);
                                       # lhs, sobol, halton: scipy.stats.qmc, scrambled; random: uniform
    samples = 1024                     # continuous samples (sobol: a power of two)
    seed = 0
    scramble = true                    # lhs: random point in its stratum (false: the stratum's centre);
                                       # sobol, halton: Owen / permutation scrambling (false: the bare sequence)
    optimization = "random-cd"         # optional, lhs / sobol / halton: scipy's "random-cd" or "lloyd"
    [variations.ranges]                # continuous ranges [lo, hi] by dotted path
    "wheel_pm.displacement" = [40e-6, 80e-6]
    [variations.grid]                  # explicit lists, crossed with the samples
    "power.soc_high" = [0.35, 0.45]
    [variations.choices]               # categorical lists, crossed with everything
    layout = ["4WD", "FWD-110"]
    [scenarios]
    cycles = ["udds", "hwfet"]         # shipped names or CSV paths (relative to this file)
    acceleration = true                # 0-30 / 0-60 run
    handling = true                    # SIS -> A -> the FMVSS 126 sine-with-dwell series per design (metrics
                                       # handling.*: pass_fraction, max_pass_amplitude_deg, ...); or a table
                                       # {driver = "coast" (FMVSS, default) | "hold" | "speed_pi"}; default
                                       # false (it adds ~20-40 %)
    optimal = true                     # the DP fuel bound of every design on every cycle (hydrojax.optimal: metrics
                                       # <cycle>.mpg_dp, .mpg_label_dp, .engine_starts_dp, .control_gap, ...,
                                       # combined.mpg_label_dp; the report's second front); default false (about
                                       # 0.24-0.28 s per design and UDDS on 2 cores)
    [[objectives]]                     # metric names <scenario>.<metric>; combined.* = 55/45 harmonic of udds, hwfet
    metric = "combined.mpg_label"
    sense = "max"
    [[constraints]]
    metric = "udds.trace_ok"
    op = "=="                          # == != < <= > >=
    value = true
    [analysis]                         # optional: global sensitivity of every objective (SALib)
    sensitivity = "sobol"              # or "morris". Every varied input becomes a factor, uniform over its range or
                                       # its listed values (grid and choices are sampled, not crossed); the sample
                                       # is SALib's (no variations.method) and variations.samples its base size N:
                                       # sobol N (k + 2) designs for k factors (N a power of two), morris N (k + 1).
                                       # Writes sensitivity.csv and sensitivity.png; run.fidelity not "screen"
    metrics = ["combined.mpg_label"]   # the metrics analysed (default: the objectives)
    levels = 4                         # morris: grid levels
    resamples = 1000                   # bootstrap resamples of the confidence intervals
    confidence = 0.95
    [tune]                             # optional: tune each design's gains before it runs (hydrojax.tune config:
    config = "tune_vsc.toml"           # its gains, maneuvers, loss, optimizer; its [designs] are ignored); costly
    [run]
    chunk = 256                        # designs per compiled chunk (the last is padded)
    dt = 0.01                          # the dynamic model's step (maneuvers always, cycles when dynamic)
    dtype = "float32"
    color_by = "wheel_pm.displacement"
    fidelity = "dynamic"               # or "quasi_static": cycles and 0-60 on the quasi-static model at its own
                                       # steps (hydrojax.models.quasi_static.DT; reports/fidelity.md), ~20x faster;
                                       # or "screen": every design quasi-static, then the quasi-static front and
                                       # the screen_neighbours designs nearest to being on it re-run dynamic (the front
                                       # from those)
    screen_neighbours = 32             # "screen": designs re-run beside the quasi-static front
"""
from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field

import numpy as np

from ..components import engine as eng
from ..components import tire as ty
from ..components.pump_motor_maps import load_map_csv
from ..configs import CATEGORICAL, ConfigError, config_files, divides_second, read_header  # the shared grammar
from ..configs import fail as _fail, number as _number, table as _table
from ..cycles import SHIPPED_CYCLES, CycleError, load_cycle
from ..design import parameters
from ..handling import SUMMARY_METRICS
from ..optimal import COMBINED_METRICS, CYCLE_METRICS
from ..simulate import METRICS
from ..tune.config import ConfigError as TuneError
from ..tune.config import load_config as load_tune
from . import sensitivity

__all__ = ["ConfigError", "SweepConfig", "load_config", "generate", "variations", "config_files", "CATEGORICAL",
           "METRIC_SCENARIOS"]

TOP_KEYS = {"name", "include", "base", "data", "variations", "scenarios", "objectives", "constraints", "run",
            "tune", "analysis"}
ANALYSIS_KEYS = {"sensitivity", "metrics", "levels", "resamples", "confidence"}
VAR_KEYS = {"method", "samples", "seed", "scramble", "optimization", "ranges", "grid", "choices"}
METHODS = ("lhs", "sobol", "halton", "random", "grid")
QMC = {"lhs": "LatinHypercube", "sobol": "Sobol", "halton": "Halton"}     # method -> scipy.stats.qmc engine
OPTIMIZATIONS = ("random-cd", "lloyd")
DISCREPANCY_MAX = 16384     # samples up to which run.json's centred L2 discrepancy is computed (O(n^2 k))
SCEN_KEYS = {"cycles", "acceleration", "handling", "optimal"}
RUN_KEYS = {"chunk", "dt", "dtype", "color_by", "fidelity", "screen_neighbours"}
FIDELITIES = ("dynamic", "quasi_static", "screen")
DATA_KEYS = {"engine_map", "engine_wot", "wheel_pm_map", "pump_map", "tire"}
OPS = ("==", "!=", "<", "<=", ">", ">=")
METRIC_SCENARIOS = ("combined",)


@dataclass
class SweepConfig:
    name: str
    path: str
    base: dict
    data: dict
    method: str
    samples: int
    seed: int
    ranges: dict
    grid: dict
    choices: dict
    cycles: list
    acceleration: bool
    objectives: list
    constraints: list
    chunk: int = 256
    handling: str = ""                 # "" off, else the maneuver driver ("hold", "coast", "speed_pi")
    tune: str = ""                     # "" off, else the hydrojax.tune config tuning each design's gains
    optimal: bool = False              # the DP fuel bound on every cycle (hydrojax.optimal)
    dt: float = 0.01
    dtype: str = "float32"
    color_by: str | None = None
    fidelity: str = "dynamic"          # the model of the cycles and acceleration runs (handling: always dynamic)
    screen_neighbours: int = 32        # "screen": non-front designs re-run beside the quasi-static front
    scramble: bool = True              # lhs / sobol / halton: scipy.stats.qmc's scramble
    optimization: str | None = None    # lhs / sobol / halton: scipy.stats.qmc's optimization
    sensitivity: str = ""              # "" off, else "sobol" or "morris" (hydrojax.sweep.sensitivity)
    levels: int = 4                    # morris: grid levels
    resamples: int = 1000              # bootstrap resamples of the confidence intervals
    confidence: float = 0.95           # their level
    analysis_metrics: list = field(default_factory=list)   # the metrics analysed (empty: the objectives)
    raw: dict = field(default_factory=dict)

    @property
    def varied(self) -> list[str]:
        return list(self.ranges) + list(self.grid) + list(self.choices)

    @property
    def scenario_names(self) -> list[str]:
        names = [_cycle_name(c) for c in self.cycles]
        return names + (["accel"] if self.acceleration else []) + (["handling"] if self.handling else [])

    def count(self) -> int:
        if self.sensitivity:
            return sensitivity.count(self)
        n = self.samples if self.ranges else 1
        for v in list(self.grid.values()) + list(self.choices.values()):
            n *= len(v)
        return n


def _cycle_name(c: str) -> str:
    return c.lower() if c.lower() in SHIPPED_CYCLES else os.path.splitext(os.path.basename(c))[0]


def load_config(path: str) -> SweepConfig:
    """Read and validate a sweep config (no simulation, nothing written). Raises ConfigError."""
    cfg, here, name, base = read_header(path, TOP_KEYS)
    table = parameters().set_index("path")
    for key, value in base.items():
        _check_value(key, value, table, "base")

    data = _table(cfg, "data", DATA_KEYS)
    for key, value in data.items():
        if not isinstance(value, str):
            _fail(f"data.{key} = {value!r}: expected a file path")
        p = value if os.path.isabs(value) else os.path.join(here, value)
        if not os.path.isfile(p):
            _fail(f"data.{key} = {value!r}: no such file ({p})")
        data[key] = p
    if data:
        _check_data(data)

    analysis = _analysis(cfg)
    var = _table(cfg, "variations", VAR_KEYS)
    if analysis["sensitivity"]:
        for key in ("method", "scramble", "optimization"):
            if key in var:
                _fail(f"variations.{key}: not with analysis.sensitivity = {analysis['sensitivity']!r}, whose sample "
                      f"is SALib's (variations.samples is its base size)")
    method = "salib" if analysis["sensitivity"] else var.get("method", "lhs")
    if method not in METHODS + ("salib",):
        _fail(f"variations.method = {method!r}: expected one of {', '.join(map(repr, METHODS))}")
    samples = var.get("samples", 1)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        _fail(f"variations.samples = {samples!r}: expected a positive integer")
    if (method == "sobol" or analysis["sensitivity"] == "sobol") and samples & (samples - 1):
        what = "analysis.sensitivity 'sobol'" if analysis["sensitivity"] else "method 'sobol'"
        _fail(f"variations.samples = {samples}: {what} keeps its balance only at a power of two "
              f"(e.g. {1 << (samples - 1).bit_length()}); 'lhs' and 'halton' take any count")
    scramble = var.get("scramble", True)
    if not isinstance(scramble, bool):
        _fail(f"variations.scramble = {scramble!r}: expected true or false")
    optimization = var.get("optimization")
    if optimization is not None and (method not in QMC or optimization not in OPTIMIZATIONS):
        _fail(f"variations.optimization = {optimization!r}: expected {' or '.join(map(repr, OPTIMIZATIONS))}, "
              f"with method 'lhs', 'sobol' or 'halton'")
    if "scramble" in var and method not in QMC:
        _fail(f"variations.scramble: only with method 'lhs', 'sobol' or 'halton' (method is {method!r})")
    seed = var.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        _fail(f"variations.seed = {seed!r}: expected an integer")
    ranges = _table(var, "ranges", where="variations.")
    grid = _table(var, "grid", where="variations.")
    choices = _table(var, "choices", where="variations.")
    if method == "grid" and ranges:
        _fail("variations.ranges: method 'grid' takes explicit lists only (use variations.grid)")
    for key, r in ranges.items():
        k = f"variations.ranges.{key!r}"
        if key in CATEGORICAL or key not in table.index:
            _fail(f"{k}: unknown parameter path (see docs/parameters.md)")
        if not isinstance(r, list) or len(r) != 2:
            _fail(f"{k} = {r!r}: expected [lo, hi]")
        lo, hi = _number(r[0], k), _number(r[1], k)
        if not lo < hi:
            _fail(f"{k} = {r!r}: expected lo < hi")
        row = table.loc[key]
        if lo < row["min"] or hi > row["max"]:
            _fail(f"{k} = {r!r}: outside the physical range [{row['min']:g}, {row['max']:g}] {row['unit']}")
        ranges[key] = (lo, hi)
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            _fail(f"variations.grid.{key!r} = {values!r}: expected a non-empty list")
        for v in values:
            _check_value(key, v, table, "variations.grid")
    for key, values in choices.items():
        if key not in CATEGORICAL:
            _fail(f"variations.choices.{key!r}: unknown choice (expected one of {', '.join(CATEGORICAL)})")
        if not isinstance(values, list) or not values:
            _fail(f"variations.choices.{key!r} = {values!r}: expected a non-empty list")
        for v in values:
            if v not in CATEGORICAL[key]:
                _fail(f"variations.choices.{key!r}: {v!r} is not one of {', '.join(CATEGORICAL[key])}")
    overlap = (set(ranges) & set(grid)) | (set(ranges) & set(choices)) | (set(grid) & set(choices))
    if overlap:
        _fail(f"variations: {', '.join(sorted(overlap))} varied twice")
    if analysis["sensitivity"] and not (ranges or grid or choices):
        _fail("analysis.sensitivity: nothing is varied (variations.ranges, grid or choices)")
    for where, listed in (("grid", grid), ("choices", choices)):
        for key, values in listed.items():
            if analysis["sensitivity"] and len(values) < 2:
                _fail(f"variations.{where}.{key!r} = {values!r}: one value is not a factor of "
                      f"analysis.sensitivity (set it in [base])")

    scen = _table(cfg, "scenarios", SCEN_KEYS)
    cycles = scen.get("cycles", ["udds", "hwfet"])
    if not isinstance(cycles, list) or not all(isinstance(c, str) for c in cycles):
        _fail(f"scenarios.cycles = {cycles!r}: expected a list of cycle names or CSV paths")
    resolved = []
    for c in cycles:
        c2 = c if c.lower() in SHIPPED_CYCLES or os.path.isabs(c) else os.path.join(here, c)
        try:
            load_cycle(c2)
        except CycleError as e:
            _fail(f"scenarios.cycles: {e}")
        except OSError as e:
            _fail(f"scenarios.cycles: drive cycle {c!r}: cannot read it ({e.strerror or e})")
        resolved.append(c2)
    acceleration = scen.get("acceleration", True)
    if not isinstance(acceleration, bool):
        _fail(f"scenarios.acceleration = {acceleration!r}: expected true or false")
    handling = scen.get("handling", False)
    if isinstance(handling, dict):
        extra = set(handling) - {"driver"}
        if extra:
            _fail(f"scenarios.handling: unknown key(s) {', '.join(sorted(extra))} (expected: driver)")
        handling = handling.get("driver", "coast")
        if handling not in ("hold", "coast", "speed_pi"):
            _fail(f"scenarios.handling.driver = {handling!r}: expected 'hold', 'coast' or 'speed_pi'")
    elif isinstance(handling, bool):
        handling = "coast" if handling else ""
    else:
        _fail(f"scenarios.handling = {handling!r}: expected true, false or a table {{driver = ...}}")
    if not resolved and not acceleration and not handling:
        _fail("scenarios: no scenario to run (empty cycles, acceleration = false, no handling)")
    optimal = scen.get("optimal", False)
    if not isinstance(optimal, bool):
        _fail(f"scenarios.optimal = {optimal!r}: expected true or false")
    if optimal and not resolved:
        _fail("scenarios.optimal = true but scenarios.cycles is empty: the DP bound is defined on drive cycles")

    scen_names = ([_cycle_name(c) for c in resolved] + (["accel"] if acceleration else [])
                  + (["handling"] if handling else []))
    objectives = cfg.get("objectives", [{"metric": "combined.mpg_label", "sense": "max"},
                                        {"metric": "accel.t_0_60_s", "sense": "min"}])
    if not isinstance(objectives, list) or not objectives:
        _fail("objectives: expected a non-empty list of {metric, sense} tables")
    for i, o in enumerate(objectives):
        if not isinstance(o, dict) or set(o) != {"metric", "sense"}:
            _fail(f"objectives[{i}] = {o!r}: expected a table with exactly metric and sense")
        _check_metric(o["metric"], scen_names, f"objectives[{i}].metric", optimal)
        if o["sense"] not in ("max", "min"):
            _fail(f"objectives[{i}].sense = {o['sense']!r}: expected 'max' or 'min'")
    constraints = cfg.get("constraints", [])
    if not isinstance(constraints, list):
        _fail("constraints: expected a list of {metric, op, value} tables")
    for i, c in enumerate(constraints):
        if not isinstance(c, dict) or set(c) != {"metric", "op", "value"}:
            _fail(f"constraints[{i}] = {c!r}: expected a table with exactly metric, op and value")
        _check_metric(c["metric"], scen_names, f"constraints[{i}].metric", optimal)
        if c["op"] not in OPS:
            _fail(f"constraints[{i}].op = {c['op']!r}: expected one of {' '.join(OPS)}")
        if not isinstance(c["value"], (bool, int, float)):
            _fail(f"constraints[{i}].value = {c['value']!r}: expected a number or a boolean")

    run = _table(cfg, "run", RUN_KEYS)
    chunk = run.get("chunk", 256)
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        _fail(f"run.chunk = {chunk!r}: expected a positive integer")
    dt = _number(run.get("dt", 0.01), "run.dt")
    if not (dt <= 0.05 and divides_second(dt)):
        _fail(f"run.dt = {dt!r}: expected a step in (0, 0.05] s that divides one second")
    dtype = run.get("dtype", "float32")
    if dtype not in ("float32", "float64"):
        _fail(f"run.dtype = {dtype!r}: expected 'float32' or 'float64'")
    fidelity = run.get("fidelity", "dynamic")
    if fidelity not in FIDELITIES:
        _fail(f"run.fidelity = {fidelity!r}: expected one of {', '.join(FIDELITIES)}")
    neighbours = run.get("screen_neighbours", 32)
    if isinstance(neighbours, bool) or not isinstance(neighbours, int) or neighbours < 0:
        _fail(f"run.screen_neighbours = {neighbours!r}: expected a non-negative integer")
    for i, m in enumerate(analysis["analysis_metrics"]):
        _check_metric(m, scen_names, f"analysis.metrics[{i}]", optimal)
    if analysis["sensitivity"] and fidelity == "screen":
        _fail("analysis.sensitivity with run.fidelity = \"screen\": the indices need every design on one model "
              "(\"quasi_static\" or \"dynamic\")")
    if "screen_neighbours" in run and fidelity != "screen":
        _fail(f"run.screen_neighbours is set but run.fidelity = {fidelity!r}: it only applies to \"screen\"")
    color_by = run.get("color_by")
    varied = list(ranges) + list(grid) + list(choices)
    if color_by is not None and color_by not in varied:
        _fail(f"run.color_by = {color_by!r}: expected one of the varied inputs ({', '.join(varied) or 'none'})")
    if color_by is None and varied:
        color_by = varied[0]

    tune = _table(cfg, "tune", {"config"})
    tune_path = ""
    if tune:
        if not isinstance(tune.get("config"), str):
            _fail(f"tune.config = {tune.get('config')!r}: expected the path of a hydrojax.tune config")
        tune_path = tune["config"] if os.path.isabs(tune["config"]) else os.path.join(here, tune["config"])
        try:
            load_tune(tune_path)
        except (TuneError, OSError) as e:
            _fail(f"tune.config = {tune['config']!r}: {e}")

    sc = SweepConfig(name=name, path=os.path.abspath(path), base=base, data=data, method=method, samples=samples,
                     scramble=scramble, optimization=optimization,
                     seed=seed, ranges=ranges, grid=grid, choices=choices, cycles=resolved,
                     acceleration=acceleration, objectives=objectives, constraints=constraints, chunk=chunk,
                     handling=handling, optimal=optimal, tune=tune_path, dt=dt, dtype=dtype, color_by=color_by, fidelity=fidelity,
                     screen_neighbours=neighbours, **analysis, raw=cfg)
    return sc


def _analysis(cfg) -> dict:
    """The [analysis] table, validated, as SweepConfig fields (the defaults where it is absent)."""
    a = _table(cfg, "analysis", ANALYSIS_KEYS)
    kind = a.get("sensitivity", "")
    if "sensitivity" in a and kind not in sensitivity.KINDS:
        _fail(f"analysis.sensitivity = {kind!r}: expected one of {', '.join(map(repr, sensitivity.KINDS))}")
    only = dict(levels="morris")
    for key in sorted(set(a) - {"sensitivity"}):
        if only.get(key, kind) != kind or not kind:
            _fail(f"analysis.{key}: only with analysis.sensitivity = {only.get(key, 'sobol or morris')!r}")
    levels, resamples = a.get("levels", 4), a.get("resamples", 1000)
    if isinstance(levels, bool) or not isinstance(levels, int) or levels < 2:
        _fail(f"analysis.levels = {levels!r}: expected an integer of at least 2 (SALib suggests an even count)")
    if isinstance(resamples, bool) or not isinstance(resamples, int) or resamples < 10:
        _fail(f"analysis.resamples = {resamples!r}: expected an integer of at least 10 (bootstrap resamples)")
    confidence = _number(a.get("confidence", 0.95), "analysis.confidence")
    if not 0.0 < confidence < 1.0:
        _fail(f"analysis.confidence = {confidence!r}: expected a level in (0, 1), e.g. 0.95")
    metrics = a.get("metrics", [])
    if (not isinstance(metrics, list) or not all(isinstance(m, str) for m in metrics)
            or len(set(metrics)) < len(metrics)):
        _fail(f"analysis.metrics = {metrics!r}: expected a list of distinct metric names ('<scenario>.<metric>')")
    return dict(sensitivity=kind, analysis_metrics=metrics, levels=levels, resamples=resamples,
                confidence=confidence)


def _check_value(key, value, table, where):
    if key in CATEGORICAL:
        if value not in CATEGORICAL[key]:
            _fail(f"{where}.{key} = {value!r}: expected one of {', '.join(CATEGORICAL[key])}")
        return
    if key not in table.index:
        _fail(f"{where}.{key!r}: unknown parameter path (see docs/parameters.md)")
    v = _number(value, f"{where}.{key!r}")
    row = table.loc[key]
    if not row["min"] <= v <= row["max"]:
        _fail(f"{where}.{key!r} = {v:g} {row['unit']}: outside the physical range [{row['min']:g}, {row['max']:g}]")


def _check_metric(metric, scen_names, key, optimal=False):
    if not isinstance(metric, str) or metric.count(".") != 1:
        _fail(f"{key} = {metric!r}: expected '<scenario>.<metric>'")
    scen, name = metric.split(".")
    allowed = set(scen_names) | (set(METRIC_SCENARIOS) if {"udds", "hwfet"} <= set(scen_names) else set())
    if scen not in allowed:
        _fail(f"{key} = {metric!r}: scenario {scen!r} is not run (run: {', '.join(sorted(allowed))})")
    valid = ({"mpg_raw", "mpg_label"} if scen == "combined" else set(SUMMARY_METRICS) if scen == "handling"
             else set(METRICS))
    if optimal and scen not in ("accel", "handling"):          # the DP bound's metrics (scenarios.optimal)
        valid = valid | set(COMBINED_METRICS if scen == "combined" else CYCLE_METRICS)
    if name not in valid:
        _fail(f"{key} = {metric!r}: unknown metric {name!r} (expected one of {', '.join(sorted(valid))})")


def _check_data(data):
    loaders = dict(engine_map=eng.load_map_csv, engine_wot=eng.load_wot_csv, wheel_pm_map=load_map_csv,
                   pump_map=load_map_csv, tire=ty.tire_params_from_tir)
    for key in sorted(data):
        try:
            loaders[key](data[key])
        except (ValueError, KeyError, OSError) as e:
            _fail(f"data.{key}: {e}")


@functools.lru_cache(maxsize=2)
def _qmc_unit(method, n, k, seed, scramble, optimization):
    """The whole quasi-random sample of a sweep in [0, 1)^k (scipy.stats.qmc, seeded), once per process: a Latin
    hypercube's strata and a sequence's scrambling span all ``n`` samples, so it holds n x k floats (8 bytes per
    sample and range), never the designs."""
    from scipy.stats import qmc  # heavy: scipy.stats only for a QMC sample
    engine = getattr(qmc, QMC[method])(d=k, scramble=scramble, optimization=optimization,
                                       rng=np.random.default_rng(seed))
    u = engine.random(n)
    u.flags.writeable = False
    return u


def _unit_rows(cfg, k, lo, hi):
    """Rows lo..hi of the continuous samples in [0, 1)^k."""
    if cfg.method in QMC:
        return _qmc_unit(cfg.method, cfg.samples, k, cfg.seed, cfg.scramble, cfg.optimization)[lo:hi]
    rng = np.random.default_rng(cfg.seed)
    rng.bit_generator.advance(lo * k)          # as if rows 0..lo had been drawn: random streams chunk by chunk
    return rng.random((hi - lo, k))


def sample_quality(cfg: SweepConfig) -> dict:
    """The continuous sample's centred L2 discrepancy (scipy.stats.qmc.discrepancy, "CD"; lower is more uniform;
    a Latin hypercube or a scrambled Sobol' sequence of the same size is well below a uniform random draw), for
    run.json. Computed up to :data:`DISCREPANCY_MAX` samples (its cost grows with n^2)."""
    k = len(sensitivity.factors(cfg) if cfg.sensitivity else cfg.ranges)
    out = dict(method=f"salib-{cfg.sensitivity}" if cfg.sensitivity else cfg.method,
               samples=(cfg.count() if cfg.sensitivity else cfg.samples) if k else 0, dimensions=k,
               scramble=cfg.scramble if cfg.method in QMC else None, optimization=cfg.optimization,
               discrepancy_kind="CD (centred L2), scipy.stats.qmc.discrepancy", discrepancy=None)
    if k == 0:
        out["discrepancy_note"] = "no continuous ranges"
    elif cfg.sensitivity:           # every factor, the discrete ones at their unit coordinates
        u = sensitivity.unit_sample(cfg)
        if len(u) <= DISCREPANCY_MAX:
            from scipy.stats import qmc  # heavy: scipy.stats only for the discrepancy
            out["discrepancy"] = float(qmc.discrepancy(np.clip(u, 0.0, 1.0), method="CD"))
    elif cfg.samples > DISCREPANCY_MAX:
        out["discrepancy_note"] = f"not computed above {DISCREPANCY_MAX} samples (its cost grows with n^2)"
    else:
        from scipy.stats import qmc  # heavy: scipy.stats only for the discrepancy
        out["discrepancy"] = float(qmc.discrepancy(_unit_rows(cfg, k, 0, cfg.samples), method="CD"))
    return out


def variations(cfg: SweepConfig, lo: int = 0, hi: int | None = None) -> list[dict]:
    """Designs ``lo`` .. ``hi`` of the sweep (variation dicts: dotted path or choice -> value), built without the
    others, so that a chunk's designs are generated where the chunk runs. A sensitivity sweep's designs are the
    rows of SALib's sample (:func:`hydrojax.sweep.sensitivity.variations`), nothing crossed. Deterministic for a
    seed and independent of the order the keys are written in (sorted: a config read back from JSON gives the same
    designs). Order: the discrete combinations (grid, then choices, the last key fastest), each with every
    continuous sample."""
    n = cfg.count()
    hi = n if hi is None else min(hi, n)
    if cfg.sensitivity:
        return sensitivity.variations(cfg, lo, hi)
    keys = sorted(cfg.ranges)
    n_cont = cfg.samples if keys else 1
    discrete = [(k, cfg.grid[k]) for k in sorted(cfg.grid)] + [(k, cfg.choices[k]) for k in sorted(cfg.choices)]
    out, i = [], lo
    while i < hi:
        combo, r0 = divmod(i, n_cont)
        r1 = min(n_cont, r0 + hi - i)
        digits = np.unravel_index(combo, [len(v) for _, v in discrete]) if discrete else ()   # itertools.product's
        d = {k: values[int(j)] for (k, values), j in zip(discrete, digits)}                  # order
        if keys:
            cont = [{k: cfg.ranges[k][0] + float(x) * (cfg.ranges[k][1] - cfg.ranges[k][0]) for k, x in zip(keys, row)}
                    for row in _unit_rows(cfg, len(keys), r0, r1)]
        else:
            cont = [{}]
        out += [{**c, **d} for c in cont]
        i += r1 - r0
    return out


def generate(cfg: SweepConfig) -> list[dict]:
    """Every design's variation dict (:func:`variations` of the whole sweep)."""
    return variations(cfg)
