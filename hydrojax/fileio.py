"""Writing result files so that an interruption never leaves a half-written one, and the one rule for the folders
commands write: a command writes into, replaces or deletes only a folder that is missing, empty or written by
hydrojax (recognised by the marker file it writes there first), never a user's own."""
from __future__ import annotations

import argparse
import errno
import io
import json
import os
import shutil
import sys
import tempfile
import time

from .version import __version__

__all__ = ["write_atomic", "report_file_cli", "pyplot", "save_figure", "versions", "MARKER", "OutputError",
           "write_marker", "read_marker", "read_json", "output_entries", "check_output", "check_file",
           "check_writable", "remove_output", "stage_folder", "swap_in", "os_error", "run_cli"]

MARKER = ".hydrojax-output"       # JSON {tool, hydrojax, ...}: this folder is hydrojax output and may be replaced
_LEGACY = {"run.json": {"config", "package_versions"},            # what hydrojax wrote before the marker
           "sweep_config.json": {"samples", "chunk", "cycles"}}


class OutputError(Exception):
    """A folder (or file) a command was asked to write into, replace or delete that hydrojax did not write."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: str, data: str | bytes) -> None:
    """Write ``data`` (text or bytes) to ``path`` through a temporary file in the same folder, fsync'ed and renamed
    into place: ``path`` is either its old self or the whole new file. On failure the temporary file is removed and
    the OSError names ``path``."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=os.path.basename(path) + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())        # mkstemp makes it 0600; a report is an ordinary file
        os.replace(tmp, path)
    except BaseException as e:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.errno is not None:
            raise OSError(e.errno, e.strerror, path) from e       # the file meant, not the temporary one
        raise


def pyplot():
    """``matplotlib.pyplot`` on the file-only Agg backend (reports never open a window)."""
    import matplotlib  # heavy: matplotlib only when a figure is drawn
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # heavy: after matplotlib.use, as pyplot requires
    return plt


def save_figure(fig, path: str, **kwargs) -> None:
    """``fig.savefig`` through :func:`write_atomic` (the format from the file name)."""
    buf = io.BytesIO()
    fig.savefig(buf, format=os.path.splitext(path)[1][1:] or "png", **kwargs)
    write_atomic(path, buf.getvalue())


def os_error(e: OSError) -> str:
    """One line for an OSError: what went wrong and the file (a CLI prints it instead of a traceback)."""
    return f"{e.strerror or e}: {e.filename}" if e.filename else str(e)


def run_cli(prog: str, main, argv) -> int:
    """``main(argv)`` of a command, its file errors turned into one line on stderr and an exit code, never a
    traceback: OutputError (a folder or file hydrojax did not write) 2, OSError (a path that cannot be read or
    written: missing, no permission, a full disk) 1. What existed is kept (writes are atomic, checks come first)."""
    try:
        return main(argv)
    except OutputError as e:
        msg, code = str(e), 2
    except OSError as e:
        msg, code = os_error(e), 1
    print(f"{prog}: error: {msg}", file=sys.stderr)
    return code


def report_file_cli(prog: str, doc: str, default_out: str, header: str, build, argv) -> int:
    """The command of a report that is one file (``docs/parameters.md``, ``docs/configs.md``,
    ``reports/components.md``): ``--out FILE`` (default ``default_out``), refused unless FILE is absent or starts with
    ``header`` (never a file it did not write) and checked writable before ``build()`` computes its text, which is
    then written atomically; errors as :func:`run_cli`."""
    def _main(argv) -> int:
        ap = argparse.ArgumentParser(prog=f"python -m {prog}", description=doc.splitlines()[0])
        ap.add_argument("--out", default=default_out, help="output markdown file")
        args = ap.parse_args(argv)
        check_file(args.out, header)
        check_writable(os.path.dirname(os.path.abspath(args.out)))
        t0 = time.perf_counter()
        write_atomic(args.out, build())
        print(f"wrote {args.out} in {time.perf_counter() - t0:.1f} s")
        return 0
    return run_cli(prog, _main, argv)


def write_marker(folder: str, tool: str, **facts) -> None:
    """Mark ``folder`` as hydrojax output (the first file a command writes there); ``facts`` (e.g. a config hash)
    let a later ``--resume`` check what wrote it."""
    write_atomic(os.path.join(folder, MARKER),
                 json.dumps(dict(tool=tool, hydrojax=__version__, **facts), indent=1, sort_keys=True) + "\n")


def read_json(path: str):
    """A JSON file's content, or None when it is missing or unreadable."""
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def read_marker(folder: str) -> dict | None:
    m = read_json(os.path.join(folder, MARKER))
    return m if isinstance(m, dict) else None


def _ours(folder: str) -> bool:
    if read_marker(folder) is not None:
        return True
    legacy = [read_json(os.path.join(folder, name)) for name in _LEGACY]
    return any(isinstance(d, dict) and keys <= set(d) for d, keys in zip(legacy, _LEGACY.values()))


def output_entries(folder: str) -> list[str]:
    """The entries of ``folder`` other than the marker, sorted ([] when it is missing or empty)."""
    return sorted(e for e in os.listdir(folder) if e != MARKER) if os.path.isdir(folder) else []


def check_output(folder: str, what: str = "write into") -> None:
    """OutputError unless ``folder`` is missing, empty or hydrojax output (its marker, or the run.json or
    sweep_config.json of a hydrojax from before the marker); the message names the folder and what is in it."""
    if os.path.lexists(folder) and not os.path.isdir(folder):
        raise OutputError(f"{folder!r} exists and is not a folder: refusing to {what} it; choose another --out")
    entries = output_entries(folder)
    if entries and not _ours(folder):
        shown = ", ".join(entries[:5]) + (f" and {len(entries) - 5} more" if len(entries) > 5 else "")
        raise OutputError(f"{folder!r} holds files hydrojax did not write ({shown}; no {MARKER} marker): refusing "
                          f"to {what} it; choose another --out")


def check_file(path: str, *first_lines: str) -> None:
    """OutputError unless ``path`` is missing or a file the command that overwrites it wrote (its first line is one
    of ``first_lines``)."""
    if not os.path.lexists(path):
        return
    if os.path.isdir(path):
        raise OutputError(f"{path!r} is a folder: expected the path of a file")
    with open(path, encoding="utf-8", errors="replace") as f:
        head = f.readline().rstrip("\n")
    if head not in first_lines:
        raise OutputError(f"{path!r} exists and was not written by this command (its first line is {head[:60]!r}, "
                          f"not {first_lines[0]!r}): refusing to overwrite it; choose another --out")


def check_writable(folder: str) -> None:
    """PermissionError naming the folder unless files can be made in ``folder`` (or, where it does not exist yet,
    in the nearest folder above it that does), so that a command fails before it computes anything."""
    p = os.path.abspath(folder)
    while not os.path.exists(p):
        p = os.path.dirname(p)
    if not os.path.isdir(p):
        raise NotADirectoryError(errno.ENOTDIR, "not a folder", p)
    if not os.access(p, os.W_OK | os.X_OK):
        raise PermissionError(errno.EACCES, "no write permission", p)


def remove_output(folder: str) -> None:
    """Delete an output folder (``--force``) that passes :func:`check_output`; write permission is checked on every
    folder in it first, so a refusal deletes nothing."""
    check_output(folder, "delete")
    if not os.path.isdir(folder):
        return
    for d in [os.path.dirname(os.path.abspath(folder))] + [d for d, _, _ in os.walk(folder)]:
        if not os.access(d, os.W_OK | os.X_OK):
            raise PermissionError(errno.EACCES, "no write permission (nothing deleted)", d)
    shutil.rmtree(folder)


def stage_folder(folder: str, tool: str) -> str:
    """A new marked folder beside ``folder`` to write a whole report into before :func:`swap_in` puts it in place."""
    parent = os.path.dirname(os.path.abspath(folder))
    os.makedirs(parent, exist_ok=True)
    stage = tempfile.mkdtemp(dir=parent, prefix=f".{os.path.basename(os.path.abspath(folder))}.")
    try:
        os.chmod(stage, 0o777 & ~_umask())
        write_marker(stage, tool)
    except BaseException:
        shutil.rmtree(stage)
        raise
    return stage


def swap_in(stage: str, folder: str) -> None:
    """Put the finished ``stage`` where ``folder`` is (renames in one parent) and delete the old ``folder``, which
    must pass :func:`check_output`: a failure before the swap leaves the old folder as it was."""
    check_output(folder, "replace")
    if not os.path.isdir(folder):
        os.rename(stage, folder)
        return
    trash = tempfile.mkdtemp(dir=os.path.dirname(os.path.abspath(folder)), prefix=".hydrojax-old.")
    os.rename(folder, os.path.join(trash, "old"))
    try:
        os.rename(stage, folder)
    except BaseException:
        os.rename(os.path.join(trash, "old"), folder)
        raise
    shutil.rmtree(trash)


def versions() -> dict:
    """Package versions for a run's provenance (run.json): the numerical stack and hydrojax."""
    out = {}
    for mod in ("jax", "jaxlib", "numpy", "optax", "pandas", "matplotlib"):
        try:
            out[mod] = __import__(mod).__version__
        except ImportError:
            out[mod] = None
    out["hydrojax"] = __version__
    return out
