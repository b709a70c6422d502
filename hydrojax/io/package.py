"""Access to the data files shipped inside the package (found through importlib.resources)."""
from __future__ import annotations

import json
from importlib import resources

__all__ = ["data_file", "read_text", "load_json"]


def data_file(relpath: str):
    """A Traversable for ``hydrojax/data/<relpath>``; raises FileNotFoundError naming the file if absent."""
    f = resources.files("hydrojax") / "data" / relpath
    if not f.is_file():
        raise FileNotFoundError(f"hydrojax package data file not found: data/{relpath}")
    return f


def read_text(relpath: str) -> str:
    return data_file(relpath).read_text(encoding="utf-8")


def load_json(relpath: str):
    return json.loads(read_text(relpath))
