"""The series hydraulic hybrid truck's step: kept as a name for its users; the wiring lives in
:mod:`hydrojax.models.hybrid` and the shared types in :mod:`hydrojax.models.base`."""
from __future__ import annotations

from .models.base import FULL, STRAIGHT, Groups, StepEnergy, StepLog, Summary, TruckInputs
from .models.hybrid import (HYBRID, HybridPrepared, TruckState, correction_efficiency, default_soc, has_pm,
                            initial_state, prepare, step, stored_energy, summary)

__all__ = ["Groups", "STRAIGHT", "FULL", "HybridPrepared", "TruckState", "TruckInputs", "StepEnergy", "StepLog",
           "Summary",
           "HYBRID", "prepare", "initial_state", "step", "stored_energy", "summary", "correction_efficiency",
           "default_soc", "has_pm"]
