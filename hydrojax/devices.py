"""Host-device setup, done only when asked: a library does not change its user's JAX setup on import.

XLA sees a CPU as one device unless told otherwise; asking for one host device per core lets ``simulate`` shard a
batch over the cores. The flag only takes effect before JAX initialises its backends, so the command-line tools call
:func:`use_host_devices` first thing, and a library user who wants it calls it before any JAX computation (or sets
``XLA_FLAGS`` themselves). GPUs are unaffected.

The same call also sets the XLA CPU options hydrojax's programs run best with, where the installed jaxlib knows them
and the user has not set them: :data:`CPU_FLAGS`.
"""
from __future__ import annotations

import glob
import mmap
import os
import warnings

import jaxlib                    # jax's own binary part: its libraries say which XLA flags it knows (no JAX start)

try:
    from jax._src import xla_bridge as _xla_bridge    # private, hence guarded: a moved module only loses the warning
except ImportError:
    _xla_bridge = None

__all__ = ["use_host_devices", "DEVICE_FLAG", "MAX_DEFAULT_DEVICES", "CPU_FLAGS"]

DEVICE_FLAG = "xla_force_host_platform_device_count"
MAX_DEFAULT_DEVICES = 8          # beyond ~8 shards a CPU batch gains little and compile time grows

# XLA CPU options, each with its reason. Recent jaxlibs hand reductions to YNNPACK, whose per-call cost is far above
# the work of the truck step's tiny reductions (over 2-4 wheel groups, 4 allocation candidates, 18 WOT segments): at
# batch 512 per device one [512, 4, 2] sum took 16 % of the dynamic step's kernel time (jax.profiler, jaxlib 0.10.2;
# the known regression jax-ml/jax#37465, whose workaround this is). Off, the dynamic model ran 1.27x faster on this
# 2-core machine (python -m hydrojax.bench --batches 1024 --duration 300 --repeats 3, the tree before and after in
# one sitting: 27,774 -> 35,251 design-s/s), with bitwise the same metrics.
CPU_FLAGS = {"xla_cpu_experimental_ynn_fusion_type": "-reduce"}


def _backends_started() -> bool:
    return bool(getattr(_xla_bridge, "_backends", False))     # a moved attribute too only loses the warning


def use_host_devices(n: int | None = None) -> int:
    """Ask XLA for ``n`` host devices (default ``$HYDROJAX_HOST_DEVICES``, else one per core, at most 8).

    Returns the count now in ``XLA_FLAGS``. A count the user already put in ``XLA_FLAGS`` is kept unless ``n`` is
    given; once JAX's backends have started the flag cannot change any more, which is warned about. Adds the
    :data:`CPU_FLAGS` the user has not set (before JAX starts)."""
    flags = os.environ.get("XLA_FLAGS", "").split()
    current = [f for f in flags if DEVICE_FLAG in f]
    users_count = n is None and bool(current)
    if users_count:
        n = int(current[-1].rpartition("=")[2])
    elif n is None:
        n = int(os.environ.get("HYDROJAX_HOST_DEVICES", min(os.cpu_count() or 1, MAX_DEFAULT_DEVICES)))
    if n < 1:
        raise ValueError(f"use_host_devices: n = {n}, expected at least 1")
    if _backends_started():
        if not users_count:
            warnings.warn("use_host_devices: JAX has already started; the host device count is left as it is",
                          stacklevel=2)
        return int(current[-1].rpartition("=")[2]) if current else 1
    count = current if users_count else [f"--{DEVICE_FLAG}={n}"]
    extra = [f"--{k}={v}" for k, v in CPU_FLAGS.items() if not any(k in f for f in flags) and _jaxlib_knows(k)]
    os.environ["XLA_FLAGS"] = " ".join([f for f in flags if DEVICE_FLAG not in f] + count + extra)
    return n


_KNOWN = {}


def _jaxlib_knows(flag: str) -> bool:
    """Whether the installed jaxlib's libraries name ``flag`` (an XLA flag it does not know aborts the process when
    JAX starts, so a flag is only set where it is found; ~0.1 s, once per process)."""
    if flag not in _KNOWN:
        libs = glob.glob(os.path.join(os.path.dirname(jaxlib.__file__), "*.so"))
        _KNOWN[flag] = any(_contains(p, flag.encode()) for p in libs)
    return _KNOWN[flag]


def _contains(path: str, needle: bytes) -> bool:
    try:
        with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
            return m.find(needle) >= 0
    except (OSError, ValueError):         # unreadable, or empty (mmap of an empty file)
        return False
