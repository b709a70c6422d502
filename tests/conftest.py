import os
import shutil
import tempfile

import jax

import hydrojax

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


def pytest_unconfigure(config):
    if getattr(config, "_hydrojax_cache_owner", False):
        shutil.rmtree(os.environ.pop(_CACHE_ENV), ignore_errors=True)
