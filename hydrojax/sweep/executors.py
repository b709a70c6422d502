"""Where a sweep's tasks run: in this process (``LocalExecutor``, the default) or on a Dask.distributed cluster
(``DaskExecutor``, from ``connect("tcp://HOST:PORT")`` or ``connect("local:N")``).

Both run ``runner.task_rows`` (the references, or one chunk, from the config spec and the task's index) and hand the
rows back to ``runner.run_sweep``, which alone writes the files. A Dask task is one chunk; a worker keeps its
compiled programs (``simulate`` caches them per scenario and chunk shape) and the parsed config (``runner._context``)
warm across tasks, and shards each chunk over its own local devices. A worker lost mid-task is handled by the
scheduler (the task is rerun elsewhere, up to ``distributed.scheduler.allowed-failures`` times); an exception in a
task is retried ``retries`` times. Dask is imported only when a Dask executor is asked for.
"""
from __future__ import annotations

import os
import time
import uuid

import jax

from ..devices import DEVICE_FLAG
from .runner import REFERENCES, _local, is_rerun, task_rows

__all__ = ["ExecutorError", "LocalExecutor", "DaskExecutor", "connect", "parse_scheduler", "worker_env", "run_task",
           "compilation_cache", "CONNECT_TIMEOUT_S"]

CONNECT_TIMEOUT_S = 5.0
RETRIES = 3
INSTALL = "pip install -e \".[dask]\" (or pip install \"dask[distributed]\")"


class ExecutorError(RuntimeError):
    """A scheduler that cannot be used, or a task the cluster could not finish; the message says which and why."""


def compilation_cache(path=None) -> str:
    """Point JAX's persistent compilation cache at ``path`` (default ``$HYDROJAX_CACHE`` or ~/.cache/hydrojax/jax)."""
    path = (path or os.environ.get("HYDROJAX_CACHE")
            or os.path.join(os.path.expanduser("~"), ".cache", "hydrojax", "jax"))
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path


def worker_env(devices: int, environ=None) -> dict:
    """Environment for a worker process with ``devices`` XLA host devices: this process's XLA_FLAGS without the
    device count (this process's CLI set it, and workers would inherit it) and HYDROJAX_HOST_DEVICES, which
    ``runner.task_rows`` turns back into the flag (``use_host_devices``) when the worker's first task starts."""
    environ = os.environ if environ is None else environ
    flags = " ".join(f for f in environ.get("XLA_FLAGS", "").split() if DEVICE_FLAG not in f)
    return {"HYDROJAX_HOST_DEVICES": str(int(devices)), "XLA_FLAGS": flags}


def devices_per_worker(n_workers: int) -> int:
    """CPU cores shared out between the workers of a LocalCluster (1 on 2 cores with 2 workers), at most 8."""
    return max(1, min((os.cpu_count() or 1) // n_workers, 8))


class LocalExecutor:
    """The tasks run here, one after the other; each chunk is sharded over this process's devices."""
    name = "local"
    workers = None

    def map(self, spec, tasks, designs_override=None):
        return _local(spec, tasks, designs_override)

    def describe(self) -> dict:
        return dict(executor="local", scheduler=None, workers=1)

    def close(self):
        pass


_WORKER_STATE = {}                       # per worker process: set once, kept across tasks


def run_task(spec, task, designs_override, cache):
    """A Dask task, run on a worker: the first one points the worker's compilation cache, all return their rows and
    how long the worker spent on them (the benchmark's per-task overhead)."""
    if not _WORKER_STATE.get("cache_set"):
        compilation_cache(cache)
        _WORKER_STATE["cache_set"] = True
    t0 = time.perf_counter()
    rows = task_rows(spec, task, designs_override)
    return dict(rows=rows, seconds=time.perf_counter() - t0)


def _worker_facts() -> dict:
    return dict(devices=jax.local_device_count(), platform=jax.devices()[0].platform, pid=os.getpid())


def _task_name(task) -> str:
    if task == REFERENCES:
        return "references"
    return f"re-run {int(task[1])}" if is_rerun(task) else f"chunk {int(task)}"


class DaskExecutor:
    """Every task submitted at once to a Dask client; results are yielded as they finish, anywhere on the cluster."""
    name = "dask"

    def __init__(self, client, scheduler: str, cluster=None, cache=None, retries: int = RETRIES):
        self.client, self.scheduler, self.cluster, self.cache, self.retries = client, scheduler, cluster, cache, retries
        self.task_seconds = []            # worker time of each finished task (for the benchmark)

    @property
    def workers(self) -> int:
        return len(self.client.nthreads())

    def map(self, spec, tasks, designs_override=None):
        from distributed import as_completed  # optional: the dask extra
        token = uuid.uuid4().hex[:8]      # a fresh key per run: a rerun of the same config is not an old result
        futures = [self.client.submit(run_task, spec, t, designs_override, self.cache, pure=False,
                                      retries=self.retries, key=f"hydrojax-{_task_name(t).replace(' ', '-')}-{token}")
                   for t in tasks]
        task_of = {f.key: t for f, t in zip(futures, tasks)}
        try:
            for f in as_completed(futures):
                try:
                    out = f.result()
                except Exception as e:     # the task's own error after its retries, a KilledWorker, a lost scheduler
                    raise ExecutorError(f"{_task_name(task_of[f.key])} failed on the Dask cluster at "
                                        f"{self.scheduler}: {type(e).__name__}: {e}") from e
                self.task_seconds.append(out["seconds"])
                yield task_of[f.key], out["rows"]
        finally:
            self.client.cancel(futures)   # what is still queued or running when we stop early

    def describe(self) -> dict:
        facts = self.client.run(_worker_facts)
        return dict(executor="dask", scheduler=self.scheduler, workers=len(facts),
                    worker_threads=int(sum(self.client.nthreads().values())),
                    worker_devices=sorted(int(f["devices"]) for f in facts.values()),
                    worker_platform=sorted({f["platform"] for f in facts.values()}))

    def close(self):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def parse_scheduler(text: str):
    """``("local", N)`` for ``local:N`` or ``("address", ADDRESS)`` for a scheduler address; ExecutorError otherwise."""
    if text.startswith("local"):
        n = text[len("local:"):] if text.startswith("local:") else ""
        if not n.isdigit() or int(n) < 1:
            raise ExecutorError(f"--scheduler {text!r}: expected local:N with N a whole number >= 1 (the workers of a "
                                f"LocalCluster started here), e.g. local:2")
        return "local", int(n)
    try:
        from distributed.comm.addressing import parse_address, parse_host_port  # optional: the dask extra
        from distributed.comm.registry import backends  # optional: the dask extra
    except ImportError:
        raise ExecutorError(f"--scheduler {text!r} needs Dask.distributed, which is not installed: {INSTALL}") from None
    try:
        scheme, loc = parse_address(text)
        if scheme not in backends:
            raise ValueError(f"unknown scheme {scheme!r} (known: {', '.join(sorted(backends))})")
        if scheme in ("tcp", "tls"):
            parse_host_port(loc)
    except ValueError as e:
        raise ExecutorError(f"--scheduler {text!r}: not a scheduler address ({e}); expected tcp://HOST:PORT or "
                            f"local:N") from None
    return "address", text


def connect(scheduler: str, cache=None, timeout: float = CONNECT_TIMEOUT_S, retries: int = RETRIES) -> DaskExecutor:
    """A Dask executor on the scheduler at ``scheduler``, or on a LocalCluster of N one-thread workers for
    ``local:N``. Fails within ``timeout`` seconds with an ExecutorError naming the address; creates no files."""
    kind, value = parse_scheduler(scheduler)
    try:
        from distributed import Client, LocalCluster  # optional: the dask extra
    except ImportError:
        raise ExecutorError(f"--scheduler needs Dask.distributed, which is not installed: {INSTALL}") from None
    if kind == "local":
        try:      # one thread per worker: JAX parallelises inside a chunk over the worker's devices
            cluster = LocalCluster(n_workers=value, threads_per_worker=1, processes=True, dashboard_address=None,
                                   env=worker_env(devices_per_worker(value)))
            client = Client(cluster, timeout=f"{timeout}s")
        except Exception as e:
            raise ExecutorError(f"--scheduler {scheduler}: could not start a LocalCluster of {value} worker(s): "
                                f"{type(e).__name__}: {e}") from None
        return DaskExecutor(client, f"{scheduler} ({cluster.scheduler_address})", cluster, cache, retries)
    try:
        client = Client(value, timeout=f"{timeout}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise ExecutorError(f"cannot reach a Dask scheduler at {value} within {timeout:g} s ({e}); is `dask "
                            f"scheduler` running there and is the port open from here?") from None
    return DaskExecutor(client, value, None, cache, retries)
