"""``python -m hydrojax.bench`` on tiny settings: the files, their keys and sane values (never the timings)."""
import json
import math

import pytest

from hydrojax.bench import throughput as bench


@pytest.mark.slow
def test_bench_tiny(tmp_path, capsys):
    out = tmp_path / "reports"
    # batches 1 and 2 pad to the same shape on 2 CPU devices: one compile of the simulate program
    argv = ["--batches", "1,2", "--duration", "2", "--out-dir", str(out), "--no-breakdown", "--fidelity", "dynamic",
            "--fastsim-runs", "0"]
    assert bench.main(argv) == 0
    assert "batch     1" in capsys.readouterr().out                      # progress per batch
    records = json.loads((out / "bench.json").read_text())
    assert [r["batch"] for r in records] == [1, 2]
    for r in records:
        assert tuple(r) == bench.KEYS
        assert r["measured"] == records[0]["measured"] and r["measured"].endswith(" UTC")   # one run, one sitting
        assert r["executor"] == "local" and r["cycle"] == "udds" and r["fidelity"] == "dynamic"
        assert r["device"].startswith(("cpu x", "gpu x", "tpu x"))
        assert r["dt_s"] == bench.sim.DEFAULT_DT
        for k in ("design_s_per_s", "ns_per_design_step", "peak_rss_mb", "flops_per_step", "gflops"):
            assert math.isfinite(r[k]) and r[k] > 0.0, k
        assert r["compile_s"] >= 0.0
        assert 1e3 < r["flops_per_step"] < 1e6                           # a truck step: thousands of flops
        assert math.isclose(r["gflops"], r["flops_per_step"] / r["ns_per_design_step"], rel_tol=1e-9)
        assert math.isclose(r["design_s_per_s"] * r["ns_per_design_step"], 2.0 / 200 * 1e9, rel_tol=1e-9)
    md = (out / "bench.md").read_text()
    assert "| " + " | ".join(bench.KEYS) + " |" in md
    assert md.count("| local |") == 2 and "## Where the time goes" in md

    # --append replaces the record with the same key and keeps the others; no temporary files are left
    assert bench.main(["--batches", "2", "--duration", "2", "--out-dir", str(out), "--no-breakdown", "--append",
                       "--fidelity", "dynamic", "--fastsim-runs", "0"]) == 0
    again = json.loads((out / "bench.json").read_text())
    assert [r["batch"] for r in again] == [1, 2] and again[0] == records[0]
    assert again[1]["measured"] >= records[1]["measured"]                   # the replaced row: this run's stamp
    assert sorted(p.name for p in out.iterdir()) == ["bench.json", "bench.md"]

    # the quasi-static model's records sit beside the dynamic ones (their own key), at its step, in the side-by-side
    # table of this run
    assert bench.main(["--batches", "2", "--duration", "2", "--out-dir", str(out), "--no-breakdown", "--append",
                       "--fidelity", "quasi_static", "--fastsim-runs", "0"]) == 0
    qs = json.loads((out / "bench.json").read_text())
    assert [(r["fidelity"], r["batch"]) for r in qs] == [("dynamic", 1), ("dynamic", 2), ("quasi_static", 2)]
    assert qs[-1]["dt_s"] == bench.DEFAULT_DT_QS and tuple(qs[-1]) == bench.KEYS
    assert qs[-1]["design_s_per_s"] > 0.0
    md = (out / "bench.md").read_text()
    assert "## Fidelities and FASTSim" in md and f"| quasi_static | {bench.DEFAULT_DT_QS:g} | 2 |" in md
    with pytest.raises(SystemExit):
        bench.main(["--fidelity", "bogus", "--out-dir", str(out)])

    # the where-the-time-goes section renders from a measured breakdown (fake numbers: nothing timed here)
    run = dict(command="x", device=records[0]["device"], cycle="udds", sim_s=2.0, steps=200, dt=0.01,
               extras={2: dict(transcendentals=70.0)}, keys={bench._key(r) for r in again}, breakdown_batch=2,
               breakdown_steps=5, breakdown=[("vehicle step alone, straight (reduced) (bench_vehicle)", 1.0, 1),
                                             ("truck step alone (truck.step in a bare scan)", 4.0, 1),
                                             ("truck step alone, sharded", 2.5, 2)])
    md = bench.report(again, run)
    assert "| truck step alone, sharded | 2.5 | 2 | 5.0 |" in md and "whole simulate" in md and "GFLOP/s" in md
