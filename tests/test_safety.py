"""Nothing a user owns is deleted and every bad input gets one message (issue #17): ``--force`` deletes only a folder
hydrojax wrote (its marker) or an empty one, sweeps too big to fit are refused before anything is generated, include
cycles and repeats are errors naming the chain, ``--resume`` refuses another version's or config's folder, writes are
atomic, and every CLI answers a missing or unreadable path, an unwritable folder and a full disk with one line.

No simulation runs here: every refusal comes before one (and the few commands that get further have their
simulation replaced by a stub)."""
import ast
import errno
import json
import os
import shutil
import subprocess

import numpy as np
import pandas as pd
import pytest

import hydrojax
from hydrojax import fileio
from hydrojax.fileio import MARKER, OutputError, check_output, remove_output, swap_in, write_atomic, write_marker
from hydrojax.sweep import runner
from hydrojax.sweep.__main__ import main as sweep
from hydrojax.sweep.config import ConfigError, config_files, generate, load_config, variations

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMOKE = os.path.join(ROOT, "sweeps", "tune_smoke.toml")

CFG = """name = "t"
[variations]
method = "lhs"
samples = 3
seed = 3
[variations.ranges]
"accumulator.volume" = [0.06, 0.10]
[variations.grid]
"power.p_threshold" = [40e3, 50e3]
[scenarios]
cycles = ["udds"]
acceleration = false
[[objectives]]
metric = "udds.mpg_raw"
sense = "max"
[run]
chunk = 4
"""


@pytest.fixture(autouse=True, scope="module")
def parameter_table_once():
    """The parameter table (engine map and all, ~0.6 s) built once for the file, not at every config read."""
    import functools

    from hydrojax import design
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(design, "parameters", functools.lru_cache(design.parameters))
        yield


def write_cfg(folder, text=CFG, name="cfg.toml", **subs):
    for k, v in subs.items():
        text = text.replace(k, v)
    p = folder / name
    p.write_text(text)
    return str(p)


def tree(folder):
    """Every file under ``folder`` with its bytes (to show that nothing changed)."""
    return {os.path.relpath(os.path.join(d, f), folder): open(os.path.join(d, f), "rb").read()
            for d, _, fs in os.walk(folder) for f in fs}


def user_folder(tmp_path):
    d = tmp_path / "mine"
    (d / "data").mkdir(parents=True)
    (d / "notes.txt").write_text("my thesis\n")
    (d / "data" / "x.csv").write_text("1,2\n")
    return d


def one_error(err, prog):
    """Exactly one error line from ``prog``, no traceback."""
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert "Traceback" not in err and len(lines) == 1 and lines[0].startswith(f"{prog}: error: "), err
    return lines[0]


@pytest.fixture
def no_sweep(monkeypatch):
    """The sweep itself replaced by an interrupt, and no JAX cache set up: a run that gets this far returns 130."""
    calls = []

    def interrupted(*a, **k):
        calls.append(a)
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run_sweep", interrupted)
    monkeypatch.setattr("hydrojax.sweep.executors.compilation_cache", lambda path=None: "")
    return calls


# --------------------------------------------------------------------------------------------------- --force

@pytest.mark.parametrize("flags", [["--force"], ["--resume"], []])
def test_force_resume_or_none_never_touch_a_folder_hydrojax_did_not_write(tmp_path, capsys, no_sweep, flags):
    cfg = write_cfg(tmp_path)
    mine = user_folder(tmp_path)
    before = tree(mine)
    assert sweep([cfg, "--out", str(mine)] + flags) == 2
    msg = one_error(capsys.readouterr().err, "hydrojax.sweep")
    assert str(mine) in msg and "data, notes.txt" in msg and "did not write" in msg
    assert tree(mine) == before and not no_sweep


def test_force_refuses_a_home_like_folder_a_json_of_another_tool_and_a_file(tmp_path, capsys, no_sweep):
    home = tmp_path / "home"
    home.mkdir()
    cfg = write_cfg(home)                                          # --out ~ with the config in it
    (home / "run.json").write_text('{"experiment": 3}')            # a run.json that is not hydrojax's
    before = tree(home)
    assert sweep([cfg, "--out", str(home), "--force"]) == 2
    assert "cfg.toml, run.json" in one_error(capsys.readouterr().err, "hydrojax.sweep")
    f = tmp_path / "results.txt"
    f.write_text("keep")
    assert sweep([cfg, "--out", str(f), "--force"]) == 2
    assert "is not a folder" in one_error(capsys.readouterr().err, "hydrojax.sweep")
    assert tree(home) == before and f.read_text() == "keep" and not no_sweep


@pytest.mark.parametrize("kind", ["marked", "legacy run.json", "empty"])
def test_force_replaces_a_folder_hydrojax_wrote_or_an_empty_one(tmp_path, no_sweep, kind):
    cfg = write_cfg(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    if kind == "marked":
        write_marker(str(out), "hydrojax.sweep", config_hash="0" * 64)
        (out / "chunks").mkdir()
        (out / "chunks" / "chunk_00000.csv").write_text("old")
    elif kind == "legacy run.json":                                   # a hydrojax output from before the marker
        (out / "run.json").write_text(json.dumps(dict(config={}, package_versions={"hydrojax": "0.0.1"})))
    assert sweep([cfg, "--out", str(out), "--force"]) == 130          # got past the deletion to the sweep
    assert len(no_sweep) == 1
    assert sorted(os.listdir(out)) == [MARKER, "sweep_config.json"]  # the old files are gone, the marker first
    marker = json.loads((out / MARKER).read_text())
    assert marker["tool"] == "hydrojax.sweep" and marker["hydrojax"] == hydrojax.__version__
    assert len(marker["config_hash"]) == 64


def test_tune_force_refuses_a_foreign_folder_before_tuning(tmp_path, capsys, monkeypatch):
    from hydrojax.tune.__main__ import main as tune
    monkeypatch.setattr("hydrojax.tune.run.run_tuning", lambda *a, **k: pytest.fail("tuned"))
    mine = user_folder(tmp_path)
    before = tree(mine)
    assert tune([SMOKE, "--out", str(mine), "--force"]) == 2
    msg = one_error(capsys.readouterr().err, "hydrojax.tune")
    assert str(mine) in msg and "notes.txt" in msg and tree(mine) == before


def test_remove_and_swap_refuse_foreign_folders_and_delete_nothing_when_one_part_is_locked(tmp_path, monkeypatch):
    mine = user_folder(tmp_path)
    before = tree(mine)
    stage = fileio.stage_folder(str(mine), "hydrojax.tune")
    with pytest.raises(OutputError, match="notes.txt"):
        remove_output(str(mine))
    with pytest.raises(OutputError, match="notes.txt"):
        swap_in(stage, str(mine))
    assert tree(mine) == before
    ours = tmp_path / "ours"
    (ours / "chunks").mkdir(parents=True)
    write_marker(str(ours), "hydrojax.sweep")
    (ours / "chunks" / "a.csv").write_text("a")
    (ours / "b.csv").write_text("b")
    before = tree(ours)
    locked = str(ours / "chunks")
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **k: os.fspath(p) != locked and real(p, mode, **k))
    with pytest.raises(PermissionError, match="nothing deleted"):
        remove_output(str(ours))
    assert tree(ours) == before
    monkeypatch.setattr(os, "access", real)
    swap_in(stage, str(ours))                                         # ours: replaced whole
    assert os.listdir(ours) == [MARKER] and not os.path.exists(stage)
    assert [p for p in os.listdir(tmp_path) if p.startswith(".")] == []      # no stage or trash left beside it


def test_committed_output_folders_carry_the_marker_and_git_keeps_it():
    """The README's main job (`python -m hydrojax.sweep sweeps/paper.toml --force`) and the other committed reports
    must stay replaceable by their commands."""
    tracked = subprocess.run(["git", "ls-files", "reports/paper", "reports/sweeps", "reports/tune"], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout.split()
    folders = sorted({os.path.join(ROOT, *p.split("/")[:2 if p.startswith("reports/paper/") else 3]) for p in tracked})
    assert len(folders) >= 4, folders
    for d in folders:
        marker = fileio.read_marker(d)
        assert marker is not None and marker["tool"].startswith("hydrojax."), d
        check_output(d, "delete")
        ignored = subprocess.run(["git", "check-ignore", "-q", os.path.join(d, MARKER)], cwd=ROOT)
        assert ignored.returncode == 1, f"{d}/{MARKER} is gitignored"
    for name in ("paper", "handling"):              # the sweep markers name the config the committed run used
        d = os.path.join(ROOT, "reports", "sweeps", name)
        with open(os.path.join(d, "run.json")) as f:
            assert fileio.read_marker(d)["config_hash"] == json.load(f)["config_hash"]


# --------------------------------------------------------------------------------------------------- sizes

def test_a_sweep_too_big_to_fit_is_refused_before_anything_is_generated(tmp_path, capsys, monkeypatch):
    from hydrojax.sweep import config
    monkeypatch.setattr(config, "_qmc_unit", lambda *a: pytest.fail("generated"))
    cfg = write_cfg(tmp_path, **{"samples = 3": "samples = 1000000000000"})
    out = tmp_path / "out"
    for extra in ([], ["--dry-run"]):
        assert sweep([cfg, "--out", str(out)] + extra) == 2
        msg = one_error(capsys.readouterr().err, "hydrojax.sweep")
        assert "2000000000000 designs (samples 1000000000000 x 2 power.p_threshold)" in msg
        assert "over the limit of 1000000 designs" in msg and "TB of memory" in msg and "years at" in msg
        assert "--max-designs 2000000000000" in msg and "--scheduler" in msg
    assert not out.exists()


def test_max_designs_sets_the_limit(tmp_path, capsys):
    cfg = write_cfg(tmp_path)
    assert sweep([cfg, "--max-designs", "5", "--dry-run"]) == 2
    assert "6 designs" in one_error(capsys.readouterr().err, "hydrojax.sweep")
    assert sweep([cfg, "--max-designs", "6", "--dry-run"]) == 0
    assert "6 designs" in capsys.readouterr().out
    assert sweep([cfg, "--max-designs", "0", "--dry-run"]) == 2


def test_each_chunk_generates_only_its_own_designs(tmp_path):
    """``variations(cfg, lo, hi)`` is ``generate(cfg)[lo:hi]`` (every sampling method, grid and choices alike); the
    random method draws a chunk's samples alone, so a chunk of a 10^12-sample sweep costs what a chunk costs."""
    grid = '"power.p_threshold" = [40e3, 50e3, 60e3]\n[variations.choices]\nlayout = ["4WD", "FWD"]'
    for method in ("lhs", "sobol", "halton", "random"):
        c = load_config(write_cfg(tmp_path, **{"lhs": method, "samples = 3": "samples = 8",
                                               '"power.p_threshold" = [40e3, 50e3]': grid}))
        v = generate(c)
        assert len(v) == c.count() == 48 and len({json.dumps(x, sort_keys=True) for x in v}) == 48
        for lo, hi in ((0, 48), (0, 4), (5, 19), (40, 60), (13, 14)):
            assert variations(c, lo, hi) == v[lo:hi], (method, lo, hi)
    big = load_config(write_cfg(tmp_path, **{"lhs": "random", "samples = 3": "samples = 1000000000000"}))
    last = variations(big, 2 * 10**12 - 2, 2 * 10**12)
    assert len(last) == 2 and last[1]["power.p_threshold"] == 50e3 and 0.06 <= last[1]["accumulator.volume"] < 0.1
    # the committed paper sweep's designs are what the chunks generate
    paper = load_config(os.path.join(ROOT, "sweeps", "paper.toml"))
    df = pd.read_csv(os.path.join(ROOT, "reports", "sweeps", "paper", "results.csv"))
    df = df[df.kind == "design"].set_index("design_id")
    for lo in (0, 500, 1020):
        for i, var in enumerate(variations(paper, lo, lo + 4)):
            row = df.loc[f"d{lo + i:05d}"]
            assert row["layout"] == var.pop("layout")
            np.testing.assert_allclose([row[k] for k in var], list(var.values()), rtol=1e-12)


# --------------------------------------------------------------------------------------------------- includes

@pytest.mark.parametrize("files, message", [
    ({"cfg.toml": ["cfg.toml"]}, "include cycle: {cfg} -> cfg.toml"),
    ({"cfg.toml": ["b.toml"], "b.toml": ["cfg.toml"]}, "include cycle: {cfg} -> b.toml -> cfg.toml"),
    ({"cfg.toml": ["b.toml"], "b.toml": ["c.toml"], "c.toml": ["b.toml"]},
     "include cycle: {cfg} -> b.toml -> c.toml -> b.toml"),
    ({"cfg.toml": ["g.toml", "g.toml"], "g.toml": []}, "include 'g.toml': included twice ({cfg} -> g.toml and {cfg} "
                                                       "-> g.toml)"),
    ({"cfg.toml": ["b.toml", "c.toml"], "b.toml": ["g.toml"], "c.toml": ["g.toml"], "g.toml": []},
     "included twice ({cfg} -> b.toml -> g.toml and {cfg} -> c.toml -> g.toml)"),
])
def test_include_cycles_and_repeats_are_errors_naming_the_chain(tmp_path, capsys, files, message):
    for name, inc in files.items():
        head = f"include = {json.dumps(inc)}\n"
        text = (head + CFG) if name == "cfg.toml" else head + '[base]\n"accumulator.volume" = 0.08\n'
        (tmp_path / name).write_text(text)
    cfg = str(tmp_path / "cfg.toml")
    assert sweep([cfg, "--dry-run"]) == 2
    assert message.format(cfg=cfg) in one_error(capsys.readouterr().err, "hydrojax.sweep")


def test_a_tuning_config_that_includes_itself_is_refused(tmp_path):
    from hydrojax.tune.config import load_config as load_tune
    p = tmp_path / "tune.toml"
    p.write_text('include = ["tune.toml"]\n' + open(SMOKE).read())
    with pytest.raises(ConfigError, match="include cycle"):
        load_tune(str(p))


def test_nested_includes_merge_under_the_including_file_and_are_hashed(tmp_path):
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "g.toml").write_text('[base]\n"accumulator.volume" = 0.07\n"power.soc_high" = 0.5\n')
    (tmp_path / "b.toml").write_text('include = ["sub/g.toml"]\n[base]\n"power.soc_high" = 0.45\n')
    cfg = write_cfg(tmp_path, text='include = ["b.toml"]\n' + CFG.replace("[variations]", '[base]\n"power.dead_band" = '
                                                                          '0.15\n[variations]'))
    assert load_config(cfg).base == {"accumulator.volume": 0.07, "power.soc_high": 0.45, "power.dead_band": 0.15}
    assert [os.path.basename(p) for p in config_files(cfg)] == ["cfg.toml", "g.toml", "b.toml"]


# --------------------------------------------------------------------------------------------------- --resume

def _started(tmp_path, no_sweep):
    """A sweep folder as an interrupted start leaves it (marker, sweep_config.json) and a finished chunk."""
    cfg = write_cfg(tmp_path)
    out = tmp_path / "out"
    assert sweep([cfg, "--out", str(out)]) == 130
    (out / "chunks").mkdir()
    (out / "chunks" / "chunk_00000.csv").write_text("design_id\nd00000\n")
    no_sweep.clear()
    return cfg, out


@pytest.mark.parametrize("change, message", [
    ("marker version", "written by hydrojax 0.0.9 (.hydrojax-output)"),
    ("marker version, no rows yet", "written by hydrojax 0.0.9 (.hydrojax-output)"),
    ("run.json version", "written by hydrojax 0.0.9 (run.json)"),
    ("config edited", "differs from the config the sweep in"),
    ("no marker", "has no .hydrojax-output marker nor run.json"),
])
def test_resume_refuses_a_folder_of_another_version_or_config(tmp_path, capsys, no_sweep, change, message):
    cfg, out = _started(tmp_path, no_sweep)
    marker = json.loads((out / MARKER).read_text())
    if change.startswith("marker version"):
        (out / MARKER).write_text(json.dumps({**marker, "hydrojax": "0.0.9"}))
        if change.endswith("no rows yet"):
            shutil.rmtree(out / "chunks")
            (out / "sweep_config.json").unlink()
    elif change == "run.json version":
        (out / "run.json").write_text(json.dumps(dict(config={}, config_hash=marker["config_hash"],
                                                      package_versions={"hydrojax": "0.0.9"})))
    elif change == "config edited":                  # same designs, but not the file the sweep was started with
        with open(cfg, "a") as f:
            f.write("# a later edit\n")
    else:
        (out / MARKER).unlink()
    before = tree(out)
    assert sweep([cfg, "--out", str(out), "--resume"]) == 2
    msg = one_error(capsys.readouterr().err, "hydrojax.sweep")
    assert message in msg and "--force" in msg
    assert tree(out) == before and not no_sweep


def test_resume_continues_a_folder_of_this_version_and_config(tmp_path, no_sweep):
    cfg, out = _started(tmp_path, no_sweep)
    assert sweep([cfg, "--out", str(out), "--resume"]) == 130 and len(no_sweep) == 1
    assert (out / "chunks" / "chunk_00000.csv").exists()


# --------------------------------------------------------------------------------------------------- atomic writes

def fill_disk(monkeypatch):
    """Every atomic write fails from now on as on a full disk (after the data went into the temporary file)."""
    def fsync(fd):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(fileio.os, "fsync", fsync)


@pytest.fixture
def full_disk(monkeypatch):
    fill_disk(monkeypatch)


def test_write_atomic_keeps_the_old_file_on_a_full_disk(tmp_path, full_disk):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    for name, data in (("gains.toml", "[base]\n"), ("fig.png", None)):
        p = tmp_path / name
        p.write_bytes(b"old")
        with pytest.raises(OSError) as e:
            if data is None:
                fig = plt.figure()
                try:
                    fileio.save_figure(fig, str(p))
                finally:
                    plt.close(fig)
            else:
                write_atomic(str(p), data)
        assert e.value.errno == errno.ENOSPC and e.value.filename == str(p)     # names the file, not the temporary
        assert p.read_bytes() == b"old"
    assert sorted(os.listdir(tmp_path)) == ["fig.png", "gains.toml"]             # no temporary file left


def test_every_report_file_is_written_through_the_atomic_writer():
    """No module writes a file but through ``fileio`` (figures, CSVs, text): a report is never left half written.
    ``hydrojax/datagen`` (the generators of the package's own data files, run by developers) is exempt."""
    bad = []
    pkg = os.path.join(ROOT, "hydrojax")
    for d, _, fs in os.walk(pkg):
        for f in fs:
            path = os.path.join(d, f)
            rel = os.path.relpath(path, pkg)
            if not f.endswith(".py") or rel == "fileio.py" or rel.startswith("datagen"):
                continue
            for node in ast.walk(ast.parse(open(path).read())):
                if not isinstance(node, ast.Call):
                    continue
                fn = node.func
                name = fn.attr if isinstance(fn, ast.Attribute) else fn.id if isinstance(fn, ast.Name) else ""
                mode = node.args[1] if len(node.args) > 1 else next((k.value for k in node.keywords
                                                                      if k.arg == "mode"), None)
                if (name in ("savefig", "write_text", "write_bytes", "savetxt") or (name == "to_csv" and node.args)
                        or (name == "open" and isinstance(mode, ast.Constant) and set(str(mode.value)) & set("wax"))):
                    bad.append(f"{rel}:{node.lineno} {name}")
    assert not bad, bad


# --------------------------------------------------------------------------------------------------- every CLI

def _main(name):
    import importlib
    return importlib.import_module({"sweep": "hydrojax.sweep.__main__", "tune": "hydrojax.tune.__main__",
                                    "bench": "hydrojax.bench.throughput"}.get(name, f"hydrojax.reports.{name}")).main


def _show_folder(tmp_path):
    d = tmp_path / "sweep"
    d.mkdir(exist_ok=True)
    runner.dump_json(str(d / "sweep_config.json"), runner.config_json(load_config(write_cfg(tmp_path))))
    write_marker(str(d), "hydrojax.sweep")
    return d


def _unreadable(monkeypatch, module, path):
    real = open

    def fake(p, *a, **k):
        if os.fspath(p) == str(path):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real(p, *a, **k)
    monkeypatch.setattr(module, "open", fake, raising=False)


@pytest.mark.parametrize("case", ["sweep missing", "sweep unreadable", "sweep cycle unreadable", "show missing",
                                  "show corrupt", "tune missing", "tune unreadable", "bench cycle missing",
                                  "bench corrupt json", "parameters foreign", "configs foreign", "components foreign",
                                  "paper foreign"])
def test_every_cli_answers_a_missing_or_unreadable_input_with_one_message(tmp_path, capsys, monkeypatch, case):
    from hydrojax.io import cycles
    from hydrojax import configs as config      # where every config file is read
    cli, what = case.split(" ", 1)
    keep = tmp_path / "keep"                      # what must be left as it was
    keep.mkdir()
    argv = []
    if cli == "sweep":
        cfg = write_cfg(tmp_path)
        if what == "missing":
            cfg = str(tmp_path / "nope.toml")
        elif what == "unreadable":
            _unreadable(monkeypatch, config, cfg)
        else:
            (tmp_path / "c.csv").write_text("time_s,speed_mps\n0,0\n1,1\n")
            cfg = write_cfg(tmp_path, **{'"udds"': '"c.csv"', "udds.mpg_raw": "c.mpg_raw"})
            _unreadable(monkeypatch, cycles, tmp_path / "c.csv")
        argv = [cfg, "--out", str(keep)]
    elif cli == "show":
        d = _show_folder(tmp_path) if what == "corrupt" else tmp_path / "nope"
        if what == "corrupt":
            (d / "sweep_config.json").write_text('{"name": "t"')
        argv = ["show", str(d), "--design", "d00000", "--out", str(keep)]
        cli = "sweep"
    elif cli == "tune":
        cfg = SMOKE if what == "unreadable" else str(tmp_path / "nope.toml")
        if what == "unreadable":
            _unreadable(monkeypatch, config, SMOKE)
        argv = [cfg, "--out", str(keep)]
    elif cli == "bench":
        monkeypatch.setattr("hydrojax.bench.throughput.run_batch", lambda *a, **k: pytest.fail("timed"))
        (keep / "bench.json").write_text("{not json" if what == "corrupt json" else "[]")
        argv = ["--out-dir", str(keep), "--no-breakdown", "--batches", "1"]
        argv += ["--cycle", str(tmp_path / "nope.csv")] if what == "cycle missing" else ["--append"]
    elif cli in ("parameters", "configs", "components"):
        monkeypatch.setattr("hydrojax.reports.components.build", lambda: pytest.fail("computed"))
        (keep / "README.md").write_text("# My project\n")
        argv = ["--out", str(keep / "README.md")]
    else:
        monkeypatch.setattr("hydrojax.reports.paper.table1", lambda dt: pytest.fail("computed"))
        (keep / "table1.csv").write_text("my own table\n")
        argv = ["--out", str(keep)]
    before = tree(keep)
    assert _main(cli)(argv) in (1, 2)
    msg = one_error(capsys.readouterr().err, f"hydrojax.{cli}" if cli in ("sweep", "tune", "bench") else
                    f"hydrojax.reports.{cli}")
    assert any(s in msg for s in ("nope", "cannot read", "Permission denied", "not a sweep", "not a bench.json",
                                  "did not write", "not written by this command")), msg
    assert tree(keep) == before


def _cli_setups(tmp_path, monkeypatch, out):
    """argv per CLI writing into ``out``; whatever would compute is replaced by a stub (or must not be reached)."""
    monkeypatch.setattr("hydrojax.sweep.executors.compilation_cache", lambda path=None: "")
    monkeypatch.setattr(runner, "run_sweep", lambda *a, **k: pytest.fail("simulated"))
    monkeypatch.setattr("hydrojax.sweep.show._scenarios", lambda cfg: [])
    monkeypatch.setattr("hydrojax.reports.components.build", lambda: "# Component figures\n")
    monkeypatch.setattr("hydrojax.reports.paper.table1", lambda dt: pytest.fail("computed"))
    from hydrojax.bench import throughput as bench
    rec = {k: 1.0 for k in bench.KEYS} | dict(executor="local", device="cpu x1", cycle="udds", batch=1)
    monkeypatch.setattr(bench, "run_batch", lambda *a, **k: (rec, dict(first_s=1.0, steady_s=1.0, flags=0,
                                                                       while_loops=0)))
    monkeypatch.setattr(bench, "_steps", lambda scen, dt: (200, 2.0))
    monkeypatch.setattr(bench, "device_description", lambda: "cpu x1")
    return {"sweep": [write_cfg(tmp_path), "--out", str(out)],
            "show": ["show", str(_show_folder(tmp_path)), "--design", "paper", "--out", str(out)],
            "tune": [SMOKE, "--out", str(out)],
            "bench": ["--out-dir", str(out), "--no-breakdown", "--batches", "1", "--duration", "2"],
            "parameters": ["--out", str(out / "parameters.md")],
            "configs": ["--out", str(out / "configs.md")],
            "components": ["--out", str(out / "components.md")],
            "paper": ["--out", str(out)]}


CLIS = ["sweep", "show", "tune", "bench", "parameters", "configs", "components", "paper"]


def _prog(cli):
    return {"show": "hydrojax.sweep", "sweep": "hydrojax.sweep", "tune": "hydrojax.tune",
            "bench": "hydrojax.bench"}.get(cli, f"hydrojax.reports.{cli}")


@pytest.mark.parametrize("cli", CLIS)
def test_every_cli_answers_a_folder_without_write_permission(tmp_path, capsys, monkeypatch, cli):
    locked = tmp_path / "locked"
    locked.mkdir()
    argv = _cli_setups(tmp_path, monkeypatch, locked / "out" if cli != "bench" else locked)
    monkeypatch.setattr("hydrojax.tune.run.run_tuning", lambda *a, **k: pytest.fail("tuned"))
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **k: not os.fspath(p).startswith(str(locked)) and
                        real(p, mode, **k))
    assert _main("sweep" if cli == "show" else cli)(argv[cli]) == 1
    msg = one_error(capsys.readouterr().err, _prog(cli))
    assert "no write permission" in msg and str(locked) in msg
    assert os.listdir(locked) == []                                   # nothing written


@pytest.mark.parametrize("cli", CLIS)
def test_every_cli_answers_a_full_disk_and_keeps_what_existed(tmp_path, capsys, monkeypatch, cli):
    out = tmp_path / "out"
    argv = _cli_setups(tmp_path, monkeypatch, out)
    out.mkdir()
    write_marker(str(out), "hydrojax.x")
    old = {"sweep": "chunks/chunk_00000.csv", "bench": "bench.json", "parameters": "parameters.md",
           "configs": "configs.md", "components": "components.md"}.get(cli, "run.json")
    (out / old).parent.mkdir(exist_ok=True)
    (out / old).write_text({"bench": "[]", "parameters": "# Parameters\nold\n",
                            "configs": "# Config reference\nold\n",
                            "components": "# Component figures\nold\n"}.get(cli, "{}"))
    if cli == "sweep":                             # a started sweep of this config, continued
        from hydrojax.sweep.__main__ import _config_hash
        cfg = load_config(argv[cli][0])
        write_marker(str(out), "hydrojax.sweep", config_hash=_config_hash(cfg))
        runner.dump_json(str(out / "sweep_config.json"), runner.config_json(cfg))
        argv[cli].append("--resume")
    if cli == "tune":                              # the tuning replaced by its last step: writing the staged report
        def write_report(cfg, designs, gains0, out_, log, staged):
            staged.append(fileio.stage_folder(out_, "hydrojax.tune"))
            write_atomic(os.path.join(staged[-1], "gains.toml"), "[base]\n")
        monkeypatch.setattr("hydrojax.tune.run._run_tuning", write_report)
        argv[cli].append("--force")
    before = tree(out)
    fill_disk(monkeypatch)
    assert _main("sweep" if cli == "show" else cli)(argv[cli]) == 1
    msg = one_error(capsys.readouterr().err, _prog(cli))
    assert "No space left on device" in msg and str(out) in msg
    assert tree(out) == before
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".")]           # no stage left beside it
