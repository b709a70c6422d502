"""hydrojax: a JAX batch simulator for hydraulic hybrid vehicles with hydrostatic wheel drives."""
from . import numerics, params, tables, units  # noqa: F401

__version__ = "0.1.0"
