"""Sweep configuration: the tables of a sweep config (dataclasses read by :func:`hydrojax.configs.read`: every
key's type, default, range and doc, listed in ``docs/configs.md``), the checks across keys and against the parameter
table, with messages that name the key, and design generation. ``sweeps/paper.toml`` and the README's "Sweeps"
section show a whole config.
"""
from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field

import numpy as np

from ..io.engine_maps import load_map_csv as load_engine_map, load_wot_csv
from ..configs import CATEGORICAL, ConfigError, config_files, divides_second, option, read, read_header, read_table
from ..configs import fail as _fail, number as _number, table as _table
from ..io.cycles import SHIPPED_CYCLES, CycleError, load_cycle
from ..design import loss_table_from_file, parameters, tire_from_file
from ..handling import SUMMARY_METRICS
from ..optimal import COMBINED_METRICS, CYCLE_METRICS
from ..scenarios import MANEUVER_DRIVERS
from ..simulate import METRICS
from ..tune.config import ConfigError as TuneError
from ..tune.config import load_config as load_tune
from . import sensitivity

__all__ = ["ConfigError", "SweepConfig", "load_config", "generate", "variations", "config_files", "CATEGORICAL",
           "METRIC_SCENARIOS"]

TOP_KEYS = {"name", "include", "base", "data", "variations", "scenarios", "objectives", "constraints", "run",
            "tune", "analysis"}
METHODS = ("lhs", "sobol", "halton", "random", "grid")
QMC = {"lhs": "LatinHypercube", "sobol": "Sobol", "halton": "Halton"}     # method -> scipy.stats.qmc engine
OPTIMIZATIONS = ("random-cd", "lloyd")
DISCREPANCY_MAX = 16384     # samples up to which run.json's centred L2 discrepancy is computed (O(n^2 k))
FIDELITIES = ("dynamic", "quasi_static", "screen")
OPS = ("==", "!=", "<", "<=", ">", ">=")
METRIC_SCENARIOS = ("combined",)


# ------------------------------------------------------------------------------- the tables (docs/configs.md)

@dataclass(frozen=True)
class Data:
    """``[data]``: optional user data files (paths relative to the config). A bad file stops the config with the
    file, the line and what is wrong."""
    engine_map: str | None = option(None, "engine fuel map, CSV speed_rpm,torque_nm,fuel_gps on a grid "
                                          "(hydrojax.components.engine)")
    engine_wot: str | None = option(None, "engine wide-open-throttle torque curve, CSV speed_rpm,torque_nm")
    wheel_pm_map: str | None = option(None, "a supplier's efficiency or loss map of the wheel pump/motors "
                                            "(hydrojax.io.pump_motor_maps; the machines then use the table loss "
                                            "model, scaled to each design's displacement)")
    pump_map: str | None = option(None, "... and of the engine pump")
    tire: str | None = option(None, "a PAC2002 tyre property file (.tir; its pure-slip coefficients and unloaded "
                                    "radius)")


@dataclass(frozen=True)
class Variations:
    """``[variations]``: how the designs are sampled. ``[variations.ranges]`` maps dotted parameter paths to
    continuous ranges ``[lo, hi]`` inside the parameter's physical range (docs/parameters.md);
    ``[variations.grid]`` to explicit lists of values, crossed with the samples; ``[variations.choices]`` the
    categorical choices (layout, loss_set, chassis) to lists, crossed with everything. The designs: every discrete
    combination (the last key fastest), each with every continuous sample."""
    method: str = option("lhs", "lhs, sobol, halton: scipy.stats.qmc's, seeded; random: uniform; grid: only explicit "
                                "lists. Not with [analysis] sensitivity, whose sample is SALib's", choices=METHODS)
    samples: int = option(1, "continuous samples (with [analysis] sensitivity: its base size N)", lo=1)
    seed: int = option(0, "the sample's seed", lo=0)
    scramble: bool = option(True, "lhs: a random point in its stratum (false: the stratum's centre); sobol, halton: "
                                  "Owen / permutation scrambling (false: the bare sequence)")
    optimization: str | None = option(None, "lhs, sobol, halton: scipy's space-filling optimization",
                                      choices=OPTIMIZATIONS)
    ranges: dict = option({}, "dotted path = [lo, hi]")
    grid: dict = option({}, "dotted path = [values]")
    choices: dict = option({}, "choice = [values] (layout, loss_set, chassis)")


@dataclass(frozen=True)
class Scenarios:
    """``[scenarios]``: what every design runs."""
    cycles: list[str] = option(["udds", "hwfet"], "shipped cycle names (udds, fuds, hwfet) or CSV paths "
                                                  "time_s,speed_mps (relative to the config)")
    acceleration: bool = option(True, "the 0-30 / 0-60 run (metrics accel.*)")
    handling: bool | dict = option(False, "SIS -> A -> the FMVSS 126 sine-with-dwell series per design (metrics "
                                          "handling.*: pass_fraction, max_pass_amplitude_deg, ...), coasting as FMVSS "
                                          "126 has it; or a table {driver = ...} ([scenarios.handling]); adds ~20-40 %")
    optimal: bool = option(False, "the DP fuel bound of every design on every cycle (hydrojax.optimal: <cycle>.mpg_dp, "
                                  ".mpg_label_dp, .engine_starts_dp, .control_gap, ..., combined.mpg_label_dp; the "
                                  "report's second front); about 0.24-0.28 s per design and UDDS on 2 cores")


@dataclass(frozen=True)
class Handling:
    """``[scenarios.handling]``: the handling series' driver."""
    driver: str = option("coast", "coast: the steer starts with the vehicle coasting (FMVSS 126 S7.9); hold: the "
                                  "paper's held throttle; speed_pi: a speed controller", choices=MANEUVER_DRIVERS)


@dataclass(frozen=True)
class Objective:
    """``[[objectives]]``: what the Pareto front trades (default: combined.mpg_label max, accel.t_0_60_s min)."""
    metric: str = option(doc="<scenario>.<metric> (hydrojax.METRICS; combined.* = the 55/45 harmonic of udds, hwfet)")
    sense: str = option(doc="whether more or less is better", choices=("max", "min"))


@dataclass(frozen=True)
class Constraint:
    """``[[constraints]]``: what a design must meet to be on the front."""
    metric: str = option(doc="<scenario>.<metric>")
    op: str = option(doc="the comparison", choices=OPS)
    value: bool | float = option(doc="the bound")


@dataclass(frozen=True)
class Analysis:
    """``[analysis]``: optional global sensitivity (SALib) of the objectives or of ``metrics``. Every varied input is
    a factor, uniform over its range or its listed values (grid and choices sampled, not crossed); the sample is
    SALib's: sobol N (k + 2) designs for k factors (N = variations.samples, a power of two), morris N (k + 1).
    Writes sensitivity.csv and sensitivity.png; run.fidelity not "screen"."""
    sensitivity: str = option("", "the method (none: no analysis)", choices=sensitivity.KINDS)
    metrics: list[str] = option([], "the distinct metrics analysed (none: the objectives)")
    levels: int = option(4, "morris only: grid levels (SALib suggests an even count)", lo=2)
    resamples: int = option(1000, "bootstrap resamples of the confidence intervals", lo=10)
    confidence: float = option(0.95, "the intervals' level", rule=(lambda c: 0.0 < c < 1.0, "a level in (0, 1)"))


@dataclass(frozen=True)
class TuneRef:
    """``[tune]``: optional, tune each design's gains before it runs (costly: a gradient tuning per chunk)."""
    config: str = option(doc="a hydrojax.tune config (its gains, maneuvers, loss, optimizer; its [designs] ignored)")


@dataclass(frozen=True)
class Run:
    """``[run]``: how the sweep runs."""
    chunk: int = option(256, "designs per compiled chunk (the last is padded); memory is bounded by it", lo=1)
    dt: float = option(0.01, "the dynamic model's step (maneuvers always, cycles and 0-60 when dynamic)", hi=0.05,
                       unit="s", rule=(divides_second, "a step in (0, 0.05] s that divides one second"))
    dtype: str = option("float32", "the floating-point type of the runs", choices=("float32", "float64"))
    color_by: str | None = option(None, "the varied input that colours the report's points (none: the first varied)")
    fidelity: str = option("dynamic", "quasi_static: cycles and 0-60 on the quasi-static model at its own steps "
                                      "(reports/fidelity.md), ~20x faster; screen: every design quasi-static, then the "
                                      "quasi-static front and the screen_neighbours designs nearest to being on it "
                                      "re-run dynamic (the front drawn from those)", choices=FIDELITIES)
    screen_neighbours: int = option(32, "screen only: designs re-run beside the quasi-static front", lo=0)


TABLES = {"data": Data, "variations": Variations, "scenarios": Scenarios, "scenarios.handling": Handling,
          "objectives": Objective, "constraints": Constraint, "analysis": Analysis, "tune": TuneRef, "run": Run}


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
    for k, value in base.items():
        _check_value(k, value, table, "base")

    data = {k: v for k, v in vars(read_table(Data, cfg, "data")).items() if v is not None}
    for k, value in data.items():
        p = value if os.path.isabs(value) else os.path.join(here, value)
        if not os.path.isfile(p):
            _fail(f"data.{k} = {value!r}: no such file ({p})")
        data[k] = p
    if data:
        _check_data(data)

    analysis = read_table(Analysis, cfg, "analysis")
    given = {k: set(_table(cfg, k)) for k in ("analysis", "variations", "run")}
    only = dict(levels="morris")
    for k in sorted(given["analysis"] - {"sensitivity"}):
        if only.get(k, analysis.sensitivity) != analysis.sensitivity or not analysis.sensitivity:
            _fail(f"analysis.{k}: only with analysis.sensitivity = {only.get(k, 'sobol or morris')!r}")
    if len(set(analysis.metrics)) < len(analysis.metrics):
        _fail(f"analysis.metrics = {analysis.metrics!r}: expected distinct metric names")

    var = read_table(Variations, cfg, "variations")
    if analysis.sensitivity:
        for k in ("method", "scramble", "optimization"):
            if k in given["variations"]:
                _fail(f"variations.{k}: not with analysis.sensitivity = {analysis.sensitivity!r}, whose sample "
                      f"is SALib's (variations.samples is its base size)")
    method = "salib" if analysis.sensitivity else var.method
    samples = var.samples
    if (method == "sobol" or analysis.sensitivity == "sobol") and samples & (samples - 1):
        what = "analysis.sensitivity 'sobol'" if analysis.sensitivity else "method 'sobol'"
        _fail(f"variations.samples = {samples}: {what} keeps its balance only at a power of two "
              f"(e.g. {1 << (samples - 1).bit_length()}); 'lhs' and 'halton' take any count")
    if var.optimization is not None and method not in QMC:
        _fail(f"variations.optimization = {var.optimization!r}: only with method 'lhs', 'sobol' or 'halton'")
    if "scramble" in given["variations"] and method not in QMC:
        _fail(f"variations.scramble: only with method 'lhs', 'sobol' or 'halton' (method is {method!r})")
    ranges, grid, choices = dict(var.ranges), dict(var.grid), dict(var.choices)
    if method == "grid" and ranges:
        _fail("variations.ranges: method 'grid' takes explicit lists only (use variations.grid)")
    for k, r in ranges.items():
        where = f"variations.ranges.{k!r}"
        if k in CATEGORICAL or k not in table.index:
            _fail(f"{where}: unknown parameter path (see docs/parameters.md)")
        if not isinstance(r, list) or len(r) != 2:
            _fail(f"{where} = {r!r}: expected [lo, hi]")
        lo, hi = _number(r[0], where), _number(r[1], where)
        if not lo < hi:
            _fail(f"{where} = {r!r}: expected lo < hi")
        row = table.loc[k]
        if lo < row["min"] or hi > row["max"]:
            _fail(f"{where} = {r!r}: outside the physical range [{row['min']:g}, {row['max']:g}] {row['unit']}")
        ranges[k] = (lo, hi)
    for k, values in grid.items():
        if not isinstance(values, list) or not values:
            _fail(f"variations.grid.{k!r} = {values!r}: expected a non-empty list")
        for v in values:
            _check_value(k, v, table, "variations.grid")
    for k, values in choices.items():
        if k not in CATEGORICAL:
            _fail(f"variations.choices.{k!r}: unknown choice (expected one of {', '.join(CATEGORICAL)})")
        if not isinstance(values, list) or not values:
            _fail(f"variations.choices.{k!r} = {values!r}: expected a non-empty list")
        for v in values:
            if v not in CATEGORICAL[k]:
                _fail(f"variations.choices.{k!r}: {v!r} is not one of {', '.join(CATEGORICAL[k])}")
    overlap = (set(ranges) & set(grid)) | (set(ranges) & set(choices)) | (set(grid) & set(choices))
    if overlap:
        _fail(f"variations: {', '.join(sorted(overlap))} varied twice")
    if analysis.sensitivity and not (ranges or grid or choices):
        _fail("analysis.sensitivity: nothing is varied (variations.ranges, grid or choices)")
    for where, listed in (("grid", grid), ("choices", choices)):
        for k, values in listed.items():
            if analysis.sensitivity and len(values) < 2:
                _fail(f"variations.{where}.{k!r} = {values!r}: one value is not a factor of "
                      f"analysis.sensitivity (set it in [base])")

    scen = read_table(Scenarios, cfg, "scenarios")
    resolved = []
    for c in scen.cycles:
        c2 = c if c.lower() in SHIPPED_CYCLES or os.path.isabs(c) else os.path.join(here, c)
        try:
            load_cycle(c2)
        except CycleError as e:
            _fail(f"scenarios.cycles: {e}")
        except OSError as e:
            _fail(f"scenarios.cycles: drive cycle {c!r}: cannot read it ({e.strerror or e})")
        resolved.append(c2)
    handling = scen.handling
    if isinstance(handling, dict):
        handling = read(Handling, handling, "scenarios.handling").driver
    else:
        handling = "coast" if handling else ""
    if not resolved and not scen.acceleration and not handling:
        _fail("scenarios: no scenario to run (empty cycles, acceleration = false, no handling)")
    if scen.optimal and not resolved:
        _fail("scenarios.optimal = true but scenarios.cycles is empty: the DP bound is defined on drive cycles")

    scen_names = ([_cycle_name(c) for c in resolved] + (["accel"] if scen.acceleration else [])
                  + (["handling"] if handling else []))
    objectives = cfg.get("objectives", [{"metric": "combined.mpg_label", "sense": "max"},
                                        {"metric": "accel.t_0_60_s", "sense": "min"}])
    if not isinstance(objectives, list) or not objectives or not all(isinstance(o, dict) for o in objectives):
        _fail("objectives: expected a non-empty list of {metric, sense} tables")
    for i, o in enumerate(objectives):
        _check_metric(read(Objective, o, f"objectives[{i}]").metric, scen_names, f"objectives[{i}].metric",
                      scen.optimal)
    constraints = cfg.get("constraints", [])
    if not isinstance(constraints, list) or not all(isinstance(c, dict) for c in constraints):
        _fail("constraints: expected a list of {metric, op, value} tables")
    for i, c in enumerate(constraints):
        _check_metric(read(Constraint, c, f"constraints[{i}]").metric, scen_names, f"constraints[{i}].metric",
                      scen.optimal)

    run = read_table(Run, cfg, "run")
    for i, m in enumerate(analysis.metrics):
        _check_metric(m, scen_names, f"analysis.metrics[{i}]", scen.optimal)
    if analysis.sensitivity and run.fidelity == "screen":
        _fail("analysis.sensitivity with run.fidelity = \"screen\": the indices need every design on one model "
              "(\"quasi_static\" or \"dynamic\")")
    if "screen_neighbours" in given["run"] and run.fidelity != "screen":
        _fail(f"run.screen_neighbours is set but run.fidelity = {run.fidelity!r}: it only applies to \"screen\"")
    varied = list(ranges) + list(grid) + list(choices)
    color_by = run.color_by
    if color_by is not None and color_by not in varied:
        _fail(f"run.color_by = {color_by!r}: expected one of the varied inputs ({', '.join(varied) or 'none'})")
    if color_by is None and varied:
        color_by = varied[0]

    tune_path = ""
    if "tune" in cfg:
        tune = read_table(TuneRef, cfg, "tune").config
        tune_path = tune if os.path.isabs(tune) else os.path.join(here, tune)
        try:
            load_tune(tune_path)
        except (TuneError, OSError) as e:
            _fail(f"tune.config = {tune!r}: {e}")

    return SweepConfig(name=name, path=os.path.abspath(path), base=base, data=data, method=method, samples=samples,
                       scramble=var.scramble, optimization=var.optimization, seed=var.seed, ranges=ranges, grid=grid,
                       choices=choices, cycles=resolved, acceleration=scen.acceleration, objectives=objectives,
                       constraints=constraints, chunk=run.chunk, handling=handling, optimal=scen.optimal,
                       tune=tune_path, dt=run.dt, dtype=run.dtype, color_by=color_by, fidelity=run.fidelity,
                       screen_neighbours=run.screen_neighbours, sensitivity=analysis.sensitivity,
                       analysis_metrics=list(analysis.metrics), levels=analysis.levels,
                       resamples=analysis.resamples, confidence=analysis.confidence, raw=cfg)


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
    loaders = dict(engine_map=load_engine_map, engine_wot=load_wot_csv, wheel_pm_map=loss_table_from_file,
                   pump_map=loss_table_from_file, tire=tire_from_file)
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
