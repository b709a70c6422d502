"""Drive-cycle traces: the shipped EPA cycles and user CSV files (``time_s,speed_mps``), validated on load."""
from __future__ import annotations

import io
import os

import numpy as np

from .package import data_file

__all__ = ["CycleError", "load_cycle", "SHIPPED_CYCLES"]

SHIPPED_CYCLES = {"udds": "cycles/udds.csv", "fuds": "cycles/udds.csv", "hwfet": "cycles/hwfet.csv"}


class CycleError(ValueError):
    """A drive-cycle file that cannot be used; the message names the file and the problem."""


def load_cycle(name_or_path: str):
    """Return ``(name, time_s, speed_mps)`` as float64 arrays.

    ``name_or_path`` is a shipped cycle name (udds, fuds, hwfet; case-insensitive) or a CSV path with the header
    ``time_s,speed_mps``. The times must be finite and strictly increasing from 0 and the speeds finite and >= 0.
    """
    key = str(name_or_path).lower()
    if key in SHIPPED_CYCLES:
        text, label, name = data_file(SHIPPED_CYCLES[key]).read_text(encoding="utf-8"), key, key
    else:
        path = os.fspath(name_or_path)
        if not os.path.isfile(path):
            raise CycleError(f"drive cycle {path!r}: no such file and not a shipped cycle "
                             f"(shipped: {', '.join(sorted(SHIPPED_CYCLES))})")
        with open(path, encoding="utf-8") as f:
            text = f.read()
        label, name = path, os.path.splitext(os.path.basename(path))[0]
    t, v = _parse(text, label)
    return name, t, v


def _parse(text: str, label: str):
    lines = text.lstrip("\ufeff").splitlines()
    if not lines:
        raise CycleError(f"drive cycle {label!r}: file is empty")
    header = [h.strip() for h in lines[0].split(",")]
    if header != ["time_s", "speed_mps"]:
        raise CycleError(f"drive cycle {label!r}: header must be 'time_s,speed_mps', got {lines[0].strip()!r}")
    try:
        data = np.loadtxt(io.StringIO("\n".join(lines[1:])), delimiter=",", dtype=np.float64, ndmin=2)
    except ValueError as e:
        raise CycleError(f"drive cycle {label!r}: rows must be two numbers 'time_s,speed_mps' ({e})") from None
    if data.shape[0] < 2 or data.shape[1] != 2:
        raise CycleError(f"drive cycle {label!r}: needs at least 2 rows of 2 columns, got shape {data.shape}")
    t, v = data[:, 0], data[:, 1]
    if not np.all(np.isfinite(t)) or not np.all(np.isfinite(v)):
        bad = int(np.flatnonzero(~(np.isfinite(t) & np.isfinite(v)))[0])
        raise CycleError(f"drive cycle {label!r}: non-finite value in data row {bad + 1}")
    if t[0] != 0.0:
        raise CycleError(f"drive cycle {label!r}: time must start at 0 s, starts at {t[0]} s")
    if np.any(np.diff(t) <= 0.0):
        bad = int(np.flatnonzero(np.diff(t) <= 0.0)[0])
        raise CycleError(f"drive cycle {label!r}: time must increase strictly (data rows {bad + 1}-{bad + 2})")
    if np.any(v < 0.0):
        bad = int(np.flatnonzero(v < 0.0)[0])
        raise CycleError(f"drive cycle {label!r}: speed must be >= 0 (data row {bad + 1}: {v[bad]})")
    return t, v
