"""The Dask executor (issue #9) on a LocalCluster of 2 one-thread workers with one device each: the same results as
the local executor (identical at the same per-device batch, close to the default local run), compile once per worker,
resume, a worker killed mid-task, and a scheduler that cannot be reached. One short cycle (60 s of UDDS), 8 designs
in 4 chunks of 2, float64 so that the default local run (another per-device batch) agrees to 1e-6."""
import importlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

import cloudpickle  # a dependency of distributed; dask is in the test extra, so a missing one fails loudly
from distributed import Client, LocalCluster

from hydrojax.io.cycles import load_cycle
from hydrojax.sweep.__main__ import main
from hydrojax.sweep.config import load_config
from hydrojax.sweep.executors import DaskExecutor, worker_env
from hydrojax.sweep.runner import run_sweep

cloudpickle.register_pickle_by_value(sys.modules[__name__])    # the test's hooks run on the workers
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLI_ONLY = ["pareto", "dominance_rank"]                         # columns the CLI adds to run_sweep's frame

CONFIG = """
name = "dask"
[variations]
method = "lhs"
samples = 4
seed = 3
[variations.ranges]
"accumulator.volume" = [0.06, 0.10]
[variations.grid]
"power.p_threshold" = [40e3, 50e3]
[scenarios]
cycles = ["{cycle}"]
acceleration = false
[[objectives]]
metric = "udds60.mpg_raw"
sense = "max"
[[objectives]]
metric = "udds60.fuel_kg"
sense = "min"
[run]
chunk = 2
dtype = "float64"
"""


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("dask")
    _, t, v = load_cycle("udds")
    cycle = d / "udds60.csv"
    cycle.write_text("\n".join(["time_s,speed_mps"] + [f"{a:g},{b:.6f}" for a, b in zip(t[:61], v[:61])]) + "\n")
    cfg = d / "cfg.toml"
    cfg.write_text(CONFIG.format(cycle=cycle))
    return str(cfg), d, str(d / "cache")


@pytest.fixture(scope="module")
def cluster(setup):
    cl = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      env=worker_env(1))
    client = Client(cl)
    yield cl, client
    client.close()
    cl.close()


def _traces():
    return importlib.import_module("hydrojax.simulate").TRACE_COUNT["n"]


def _cli(cfg, out, cache, devices=None):
    """``python -m hydrojax.sweep`` here in a fresh process, with ``devices`` host devices (None: the default)."""
    env = dict(os.environ, **worker_env(devices or 1))
    if devices is None:
        del env["HYDROJAX_HOST_DEVICES"]
    r = subprocess.run([sys.executable, "-m", "hydrojax.sweep", cfg, "--out", str(out), "--cache", cache], cwd=REPO,
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr


@pytest.fixture(scope="module")
def local1(setup):
    """The workers' layout (one device, the whole chunk on it) in one local process, run first: it compiles the
    programs once into the sweep's cache, which the two workers then read instead of both compiling them."""
    cfg, d, cache = setup
    _cli(cfg, d / "local1", cache, devices=1)
    return d / "local1"


@pytest.fixture(scope="module")
def dask_run(setup, local1, cluster):
    cfg, d, cache = setup
    cl, client = cluster
    assert main([cfg, "--scheduler", cl.scheduler_address, "--out", str(d / "dask"), "--cache", cache]) == 0
    return d / "dask", client.run(_traces)


@pytest.mark.slow
def test_same_results_as_the_local_executor(setup, local1, dask_run):
    cfg, d, cache = setup
    out, _ = dask_run
    run = json.loads((out / "run.json").read_text())
    assert run["executor"] == "dask" and run["workers"] == 2 and run["worker_devices"] == [1, 1]
    assert run["scheduler"].startswith("tcp://127.0.0.1:")
    dask_text = (out / "results.csv").read_text()
    # the workers' layout (one device, the whole chunk on it) in one local process: the same bytes
    assert (local1 / "results.csv").read_text() == dask_text
    assert json.loads((local1 / "run.json").read_text())["executor"] == "local"
    # the default local run shards each chunk over this machine's devices: another per-device batch, so XLA's
    # rounding differs; rtol 1e-6, with atol 1e-6 of the column's largest value for the residual columns (the
    # audit mismatch, 1e-3 of its terms) whose own relative error is not meaningful, and at least 1e-12 for a column
    # that is rounding noise itself (the float64 engine-audit residual, ~1e-14 %, of either sign)
    _cli(cfg, d / "local", cache)
    a, b = pd.read_csv(out / "results.csv"), pd.read_csv(d / "local" / "results.csv")
    assert list(a.columns) == list(b.columns) and list(a.design_id) == list(b.design_id)
    assert (a.status == "ok").all() and (a.status == b.status).all()
    for c in a.columns:
        if a[c].dtype.kind == "f":
            x, y = a[c].to_numpy(), b[c].to_numpy()
            scale = np.nanmax(np.abs(np.where(np.isfinite(y), y, np.nan))) if np.isfinite(y).any() else 0.0
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=max(1e-6 * scale, 1e-12), err_msg=c)
        elif c not in CLI_ONLY:
            assert a[c].equals(b[c]), c


@pytest.mark.slow
def test_resume_on_the_cluster_reuses_the_warm_workers(setup, cluster, dask_run):
    cfg, d, cache = setup
    cl, client = cluster
    out, traces = dask_run
    # each worker traced the chunk program once (one scenario, one chunk shape); one of them the two references
    assert all(n <= 3 for n in traces.values()) and sum(traces.values()) <= len(traces) + 2
    again = d / "resume"
    shutil.copytree(out, again)
    os.unlink(again / "chunks" / "chunk_00002.csv")
    os.unlink(again / "results.csv")
    assert main([cfg, "--scheduler", cl.scheduler_address, "--out", str(again), "--cache", cache, "--resume"]) == 0
    assert (again / "results.csv").read_text() == (out / "results.csv").read_text()
    assert json.loads((again / "run.json").read_text())["simulated_this_run"] == 2
    after = client.run(_traces)                               # no worker traces a program it already has:
    assert all(after[w] == n if n % 2 else after[w] <= n + 1 for w, n in traces.items())   # odd = has the chunk's


def _die_once(marker, index):
    """A design hook that kills its worker process (SIGKILL, as ``kill -9`` would) the first time design ``index``
    is built, i.e. in the middle of that chunk's task."""
    def hook(i, design):
        if i == index and not os.path.exists(marker):
            open(marker, "w").close()
            os.kill(os.getpid(), signal.SIGKILL)
        return design
    return hook


@pytest.mark.slow
def test_a_worker_killed_mid_task_loses_nothing(setup, cluster, dask_run):
    cfg, d, cache = setup
    cl, client = cluster
    out_clean, _ = dask_run
    marker, out = str(d / "killed"), d / "fault"
    pids = set(client.run(os.getpid).values())
    progress = io.StringIO()
    df, info = run_sweep(load_config(cfg), str(out), progress=progress, designs_override=_die_once(marker, 4),
                         executor=DaskExecutor(client, cl.scheduler_address, cache=cache))
    assert os.path.exists(marker)                              # chunk 2's first try died with its worker
    client.wait_for_workers(2, timeout=60)
    assert set(client.run(os.getpid).values()) != pids         # the nanny started a new worker process
    assert "[chunk 4/4] 8/8 designs" in progress.getvalue()    # every chunk counted once, across the cluster
    assert sorted(os.listdir(out / "chunks")) == [f"chunk_{k:05d}.csv" for k in range(4)]   # no temporaries
    ids = pd.read_csv(out / "results.csv").design_id
    assert ids.is_unique and sorted(ids) == ["conventional"] + [f"d{i:05d}" for i in range(8)] + ["paper"]
    clean = pd.read_csv(out_clean / "results.csv").drop(columns=CLI_ONLY)
    assert pd.read_csv(out / "results.csv").equals(clean)
    assert info["simulated"] == 8


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_an_unreachable_scheduler_fails_fast_and_writes_nothing(setup, capsys):
    cfg, d, cache = setup
    out = d / "unreachable"
    out.mkdir()
    (out / ".hydrojax-output").write_text('{"tool": "hydrojax.sweep"}')      # an earlier sweep: --force may delete it
    (out / "keep.txt").write_text("an earlier sweep")
    address = f"tcp://127.0.0.1:{_closed_port()}"
    t0 = time.perf_counter()
    assert main([cfg, "--scheduler", address, "--out", str(out), "--force", "--cache", cache]) == 2
    assert time.perf_counter() - t0 < 10.0
    err = capsys.readouterr().err
    assert address in err and "cannot reach" in err and "Traceback" not in err
    assert sorted(os.listdir(out)) == [".hydrojax-output", "keep.txt"]      # --force deleted nothing: connect first


@pytest.mark.parametrize("scheduler, message", [
    ("local:0", "local:N"), ("local:two", "local:N"), ("local", "local:N"),
    ("tcp://127.0.0.1", "missing port"), ("bogus://127.0.0.1:1", "unknown scheme"),
])
def test_a_bad_scheduler_is_rejected_before_anything_runs(setup, capsys, scheduler, message):
    cfg, d, cache = setup
    out = d / "bad"
    assert main([cfg, "--scheduler", scheduler, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and repr(scheduler) in err and not out.exists()


def test_without_dask_the_local_path_imports_none_of_it(setup, tmp_path):
    """In a process where distributed cannot be imported: the sweep modules load, --scheduler says how to install."""
    cfg, _, _ = setup
    code = ("import sys; sys.modules['distributed'] = None\n"
            "import hydrojax.sweep.executors, hydrojax.sweep.runner\n"
            "from hydrojax.sweep.__main__ import main\n"
            f"assert main([{cfg!r}, '--scheduler', 'tcp://127.0.0.1:1', '--out', {str(tmp_path / 'o')!r}]) == 2\n"
            "assert not any(m == 'dask' or m.startswith(('dask.', 'distributed.')) for m in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "pip install" in r.stderr and "[dask]" in r.stderr and not (tmp_path / "o").exists()


def test_bench_executor_rows_merge_into_the_report():
    """``python -m hydrojax.bench --only dask`` keeps every other record and section (fake numbers: nothing timed)."""
    from hydrojax.bench import throughput as bench
    common = dict(bench="executors", cycle="udds", batch=64, dt_s=0.01, designs=256, tasks=4, wall_s=10.0,
                  design_s_per_s=35000.0, designs_per_s=25.6, ns_per_design_step=285.0, compile_s=6.0,
                  peak_rss_mb=900.0, load_before=0.1)
    local = dict(common, executor="local", device="cpu x2", workers=1, devices_per_worker=2, per_device_batch=32,
                 task_s=2.5, per_task_overhead_ms=None, task_round_trip_ms=None)
    dask = dict(common, executor="dask", device="LocalCluster 2 workers x cpu x1", workers=2, devices_per_worker=1,
                per_device_batch=64, task_s=4.9, per_task_overhead_ms=20.0, task_round_trip_ms=8.0)
    simulate = dict(executor="local", device="cpu x2", cycle="udds", batch=64, dt_s=0.01)
    merged = bench.merge([simulate, local], [local, dask])
    assert merged == [simulate, local, dask]                 # same batch as a simulate row, another bench: both kept
    section = bench.executors_section([local, dask])
    assert "| dask | LocalCluster 2 workers x cpu x1 |" in section and "20 ms, 0.4 % of a 4.9 s chunk" in section
    md = "# Simulator throughput\n\n## Results\n\ntable\n\n## Where the time goes\n\nbreakdown\n"
    once = bench.splice_section(md, section)
    assert once.startswith(md.rstrip("\n")) and once.count(bench.EXECUTOR_SECTION) == 1
    again = bench.splice_section(once.replace("\n", "\n", 1), bench.executors_section([dict(local), dict(dask)]))
    assert again == once                                      # replaced in place, nothing else touched
