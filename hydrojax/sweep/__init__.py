"""The design sweep: `python -m hydrojax.sweep CONFIG` (config, runner, executors (local, Dask), pareto, report, show)."""
