"""The conventional baseline truck: kept as a name for its users; the model lives in
:mod:`hydrojax.models.conventional`."""
from __future__ import annotations

from .models.conventional import (CONVENTIONAL, ConventionalDesign, ConventionalExtras, ConventionalPrepared, ConvState,
                                  conventional_design, correction_efficiency, default_soc, initial_state, prepare,
                                  step, stored_energy, summary)

__all__ = ["ConventionalDesign", "ConventionalExtras", "ConventionalPrepared", "ConvState", "CONVENTIONAL",
           "conventional_design", "prepare", "initial_state", "step", "stored_energy", "summary",
           "correction_efficiency", "default_soc"]
