"""The package version: one home, read by pyproject.toml (setuptools dynamic version), run.json and markers."""
__version__ = "0.1.0"
