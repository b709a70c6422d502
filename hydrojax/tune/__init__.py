"""Gradient-based tuning of controller gains through the simulated maneuvers (issue #8, SPEC §4, §5, §8).

``python -m hydrojax.tune CONFIG`` (see docs/tune.md); the library parts: :class:`GainBox` (the tuned paths and
their box), :class:`Maneuvers` / :func:`maneuver_grid` (a batch of sine-with-dwell runs), :class:`LossSpec` (weights
and smooth surrogates), :class:`Tuner` (the compiled batch forward and gradient, Adam over a batch of designs, the
random search baseline), :func:`load_config` / :func:`tune_designs` (tune a list of designs from a config, for a
sweep's per-design option) and :func:`run_tuning` (the whole report command).
"""
from .loss import TERMS, GainBox, LossSpec, Maneuvers, RunSpec, loss_one, make_functions, maneuver_grid
from .optimize import OptimSpec, SearchResult, TuneResult, Tuner
from .config import ConfigError, TuneConfig, build_designs, load_config
from .run import run_tuning, tune_designs

__all__ = ["TERMS", "GainBox", "LossSpec", "Maneuvers", "RunSpec", "loss_one", "make_functions", "maneuver_grid",
           "OptimSpec", "SearchResult", "TuneResult", "Tuner", "ConfigError", "TuneConfig", "build_designs",
           "load_config", "run_tuning", "tune_designs"]
