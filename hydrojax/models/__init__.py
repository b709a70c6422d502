"""Truck models behind one protocol (:class:`hydrojax.models.base.Model`): the series hydraulic hybrid
(:mod:`.hybrid`), the same truck quasi-static on long steps (:mod:`.quasi_static`, chosen by name: it steps the
same designs) and the conventional baseline (:mod:`.conventional`). :func:`model_of` is the one table from a
design's type to the model that steps it; nothing else in the package asks what kind of truck it runs."""
from __future__ import annotations

from .base import FULL, STRAIGHT, Groups, Model, StepEnergy, StepLog, StorageLimits, Summary, TruckInputs
from .conventional import CONVENTIONAL, ConventionalDesign, conventional_design
from .hybrid import HYBRID
from .quasi_static import QUASI_STATIC

__all__ = ["Model", "Groups", "STRAIGHT", "FULL", "TruckInputs", "StepEnergy", "StepLog", "Summary", "StorageLimits",
           "HYBRID", "QUASI_STATIC", "CONVENTIONAL", "MODELS", "ConventionalDesign", "conventional_design", "model_of"]

MODELS = (HYBRID, CONVENTIONAL)


def model_of(designs) -> Model:
    """The model of a design, a stacked batch of them, or a list of them (the first decides)."""
    first = designs[0] if isinstance(designs, (list, tuple)) and designs else designs
    for model in MODELS:
        if isinstance(first, model.design_type):
            return model
    names = ", ".join(m.design_type.__name__ for m in MODELS)
    raise TypeError(f"designs must be one of {names} (a design, a stacked batch of them or a list), "
                    f"got {type(first)}")
