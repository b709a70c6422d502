import os
import shutil
import subprocess
import sys
import tempfile

import jax

import hydrojax

# The suite's time is mostly XLA compiling ~100 short programs on the CPU. XLA's loop emitters compile them in about
# half the time of its default fusion emitters (tests/test_truck.py + tests/test_vsc.py in one process: 211 s ->
# 110 s, the same sitting) and run the same operations, so results agree to float32 rounding; the tools and
# `python -m hydrojax.bench` keep XLA's defaults. The flag is used only where this jaxlib knows it (an unknown XLA
# flag aborts the process), decided once per session in a probe process and inherited by the xdist workers and the
# commands the tests start; HYDROJAX_TEST_XLA_DEFAULTS=1 runs the suite on XLA's defaults.
_FAST_COMPILE = "--xla_cpu_use_fusion_emitters=false"
if "HYDROJAX_TEST_XLA_DECIDED" not in os.environ:
    os.environ["HYDROJAX_TEST_XLA_DECIDED"] = "1"
    if os.environ.get("HYDROJAX_TEST_XLA_DEFAULTS") != "1":
        _probe = subprocess.run([sys.executable, "-c", "import jax; jax.devices()"], capture_output=True,
                                env=dict(os.environ, XLA_FLAGS=_FAST_COMPILE), timeout=120)
        if _probe.returncode == 0:
            os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_FAST_COMPILE}".strip()

# Batches are sharded over the cores as the command-line tools do it (importing hydrojax no longer sets this up).
hydrojax.use_host_devices()

# float64 is available for the checks that need it; components keep the dtype of their inputs, and float32
# checks cast their inputs explicitly (see tests/helpers.py).
jax.config.update("jax_enable_x64", True)

# One persistent compilation cache per test session, new and empty each time (so timings stay those of a cold
# start), shared by the xdist workers: a program that two test files compile (the tuner of test_tune and of a
# tuned sweep, say) is compiled once. A command under test that names its own --cache uses that instead.
_CACHE_ENV = "HYDROJAX_TEST_SESSION_CACHE"


def pytest_configure(config):
    if not hasattr(config, "workerinput") and _CACHE_ENV not in os.environ:    # the controller, before workers start
        os.environ[_CACHE_ENV] = tempfile.mkdtemp(prefix="hydrojax-test-jax-cache-")
        config._hydrojax_cache_owner = True
    jax.config.update("jax_compilation_cache_dir", os.environ[_CACHE_ENV])
    # ... and the cache of every command under test that names none (in this process or a child), so that the suite
    # never writes to the user's own (~/.cache/hydrojax/jax or $HYDROJAX_CACHE)
    os.environ["HYDROJAX_CACHE"] = os.environ[_CACHE_ENV]


def pytest_unconfigure(config):
    if getattr(config, "_hydrojax_cache_owner", False):
        os.environ.pop("HYDROJAX_CACHE", None)
        shutil.rmtree(os.environ.pop(_CACHE_ENV), ignore_errors=True)


# xdist hands whole files to the workers in collection order (--dist loadfile), so a long file collected last runs
# alone at the end while the other worker idles: the longest files go first (longest-processing-time first). Their
# worker-seconds, measured with HYDROJAX_TEST_COMPILE_LOG (2-core machine, 2026-12-22, the whole suite): tune 212,
# sweep 153, vsc 104, dask 95, truck 64, optimal 64, optimal_sweep 52, vehicle 38, quasi_static 25; others under 25.
_LONGEST_FIRST = ("test_tune.py", "test_sweep.py", "test_vsc.py", "test_dask.py", "test_truck.py", "test_optimal.py",
                  "test_optimal_sweep.py", "test_vehicle.py", "test_quasi_static.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))     # stable: a file's tests keep their order


# Where the suite's time goes: with HYDROJAX_TEST_COMPILE_LOG=FILE each test appends one row (test, phase, wall s,
# programs compiled, XLA compile s, tracing s) to FILE, so a slow test can be told compiling from running.
_COMPILE_LOG = os.environ.get("HYDROJAX_TEST_COMPILE_LOG")
if _COMPILE_LOG:
    import time

    import pytest
    from jax import monitoring

    _seconds = {"/jax/core/compile/backend_compile_duration": 0.0, "/jax/core/compile/jaxpr_trace_duration": 0.0}
    _counts = {"compiles": 0}

    # ... and FILE.programs one row per program XLA compiled (test, function, a key of its signature and x64 mode,
    # compile s, the signature's start), to find the tests that compile the same program twice
    import hashlib
    import logging

    jax.config.update("jax_log_compiles", True)
    _current = {"test": "", "program": None}

    class _Programs(logging.Handler):
        def emit(self, record):
            msg = record.getMessage()
            if msg.startswith("Compiling "):
                key = hashlib.sha1(f"{msg}{jax.config.jax_enable_x64}".encode()).hexdigest()[:12]
                _current["program"] = (msg.split(" ")[1], key, f"x64={jax.config.jax_enable_x64}",
                                       " ".join(msg.split())[:300])

    logging.getLogger("jax").addHandler(_Programs())

    def _listen(event, duration, **_):
        if event in _seconds:
            _seconds[event] += duration
            _counts["compiles"] += event.endswith("backend_compile_duration") and duration > 0.5
        if event.endswith("backend_compile_duration") and _current["program"]:
            name, key, x64, sig = _current["program"]
            with open(_COMPILE_LOG + ".programs", "a") as f:
                f.write(f"{_current['test']}\t{name}\t{key}\t{x64}\t{duration:.2f}\t{sig}\n")
            _current["program"] = None

    monitoring.register_event_duration_secs_listener(_listen)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        before, n0, t0 = dict(_seconds), _counts["compiles"], time.perf_counter()
        _current["test"] = item.nodeid
        yield
        compile_s, trace_s = (_seconds[k] - before[k] for k in _seconds)
        with open(_COMPILE_LOG, "a") as f:
            f.write(f"{item.nodeid}\t{time.perf_counter() - t0:.1f}\t{_counts['compiles'] - n0}\t"
                    f"{compile_s:.1f}\t{trace_s:.1f}\n")
