"""Host-device setup, done only when asked: a library does not change its user's JAX setup on import.

XLA sees a CPU as one device unless told otherwise; asking for one host device per core lets ``simulate`` shard a
batch over the cores. The flag only takes effect before JAX initialises its backends, so the command-line tools call
:func:`use_host_devices` first thing, and a library user who wants it calls it before any JAX computation (or sets
``XLA_FLAGS`` themselves). GPUs are unaffected.
"""
from __future__ import annotations

import os
import warnings

try:
    from jax._src import xla_bridge as _xla_bridge    # private, hence guarded: a moved module only loses the warning
except ImportError:
    _xla_bridge = None

__all__ = ["use_host_devices", "DEVICE_FLAG", "MAX_DEFAULT_DEVICES"]

DEVICE_FLAG = "xla_force_host_platform_device_count"
MAX_DEFAULT_DEVICES = 8          # beyond ~8 shards a CPU batch gains little and compile time grows


def _backends_started() -> bool:
    return bool(getattr(_xla_bridge, "_backends", False))     # a moved attribute too only loses the warning


def use_host_devices(n: int | None = None) -> int:
    """Ask XLA for ``n`` host devices (default ``$HYDROJAX_HOST_DEVICES``, else one per core, at most 8).

    Returns the count now in ``XLA_FLAGS``. A count the user already put in ``XLA_FLAGS`` is kept unless ``n`` is
    given; once JAX's backends have started the flag cannot change any more, which is warned about."""
    flags = os.environ.get("XLA_FLAGS", "").split()
    current = [f for f in flags if DEVICE_FLAG in f]
    if n is None:
        if current:
            return int(current[-1].rpartition("=")[2])
        n = int(os.environ.get("HYDROJAX_HOST_DEVICES", min(os.cpu_count() or 1, MAX_DEFAULT_DEVICES)))
    if n < 1:
        raise ValueError(f"use_host_devices: n = {n}, expected at least 1")
    if _backends_started():
        warnings.warn("use_host_devices: JAX has already started; the host device count is left as it is",
                      stacklevel=2)
        return int(current[-1].rpartition("=")[2]) if current else 1
    os.environ["XLA_FLAGS"] = " ".join([f for f in flags if DEVICE_FLAG not in f] + [f"--{DEVICE_FLAG}={n}"])
    return n
