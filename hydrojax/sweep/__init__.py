"""The design sweep: `python -m hydrojax.sweep CONFIG` (config, runner, pareto, report, show)."""
