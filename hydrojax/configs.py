"""The grammar every hydrojax TOML config shares (sweeps and ``hydrojax.tune``): reading a file, tables with known
keys, finite numbers, ``include`` files (followed depth first; cycles and repeats are errors naming the chain), the
name, and ``[base]`` merged over the included ``[base]`` tables. Every error is a :class:`ConfigError` whose message
names the key, the value and what was expected."""
from __future__ import annotations

import math
import os
import tomllib

__all__ = ["ConfigError", "CATEGORICAL", "fail", "read_toml", "table", "number", "divides_second", "config_files",
           "read_header"]

# the design choices a config names by word (hydrojax.paper_design's arguments)
CATEGORICAL = {"layout": ("4WD", "FWD", "FWD-110"), "loss_set": ("pourmovahed_uw", "manufacturer"),
               "chassis": ("paper", "pickup")}


class ConfigError(ValueError):
    """A config that cannot run; the message names the key, the value and what was expected."""


def fail(msg):
    raise ConfigError(msg)


def read_toml(path: str, what: str) -> dict:
    if os.path.isdir(path):
        fail(f"{what}: {path!r} is a folder, not a TOML file")
    if not os.path.isfile(path):
        fail(f"{what}: no such file {path!r}")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        fail(f"{what} {path!r} is not valid TOML: {e}")
    except OSError as e:
        fail(f"{what} {path!r}: cannot read it ({e.strerror or e})")


def table(cfg, key, allowed=None, where=""):
    value = cfg.get(key, {})
    if not isinstance(value, dict):
        fail(f"{where}{key}: expected a table, got {type(value).__name__}")
    if allowed is not None:
        for k in value:
            if k not in allowed:
                fail(f"{where}{key}.{k}: unknown key (expected one of {', '.join(sorted(allowed))})")
    return value


def number(value, key):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        fail(f"{key} = {value!r}: expected a number")
    if not math.isfinite(float(value)):
        fail(f"{key} = {value!r}: expected a finite number")
    return float(value)


def divides_second(x) -> bool:
    """Whether a step or log interval ``x`` (s) divides one second, to round-off: runs are scanned in whole blocks of
    one second (``hydrojax.simulate``)."""
    return x > 0 and abs(round(1.0 / x) * x - 1.0) <= 1e-9


def _includes(cfg, path, chain, seen, where=""):
    """``[(file, its [base])]`` of ``cfg``'s include files, depth first (an included file's own includes before its
    [base], so that it wins over them). ``chain``: the (name, real path) of the files that led here; ``seen``: the
    chain of every file read, by real path. A file reached twice, in a cycle or not, is an error naming the chains."""
    includes = cfg.get("include", [])
    if not isinstance(includes, list) or not all(isinstance(i, str) for i in includes):
        fail(f"{where}include = {includes!r}: expected a list of TOML file paths")
    out = []
    for inc in includes:
        inc_path = inc if os.path.isabs(inc) else os.path.join(os.path.dirname(os.path.abspath(path)), inc)
        links = chain + [(inc, os.path.realpath(inc_path))]
        names = " -> ".join(name for name, _ in links)
        if links[-1][1] in {real for _, real in chain}:
            fail(f"include cycle: {names}")
        if links[-1][1] in seen:
            fail(f"include {inc!r}: included twice ({seen[links[-1][1]]} and {names})")
        seen[links[-1][1]] = names
        inc_cfg = read_toml(inc_path, f"include {inc!r}")
        out += _includes(inc_cfg, inc_path, links, seen, f"include {inc!r}: ")
        out.append((inc_path, table(inc_cfg, "base", where=f"include {inc!r}: ")))
    return out


def _include_bases(cfg, path):
    return _includes(cfg, path, [(path, os.path.realpath(path))], {})


def config_files(path: str) -> list[str]:
    """The config file and every file it includes (what a sweep's config hash covers)."""
    return [path] + [p for p, _ in _include_bases(read_toml(path, "config"), path)]


def read_header(path: str, top_keys) -> tuple[dict, str, str, dict]:
    """What every hydrojax TOML config shares (sweeps and hydrojax.tune): the file, no unknown top-level key, the
    name, and ``[base]`` merged over the ``include`` files' ``[base]`` tables (values not yet checked).
    Returns ``(cfg, folder of the file, name, base)``."""
    cfg = read_toml(path, "config")
    here = os.path.dirname(os.path.abspath(path))
    for k in cfg:
        if k not in top_keys:
            fail(f"{k}: unknown top-level key (expected one of {', '.join(sorted(top_keys))})")
    name = cfg.get("name")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\"):
        fail(f"name = {name!r}: expected a non-empty string without slashes")
    base = {}
    for _, inc_base in _include_bases(cfg, path):
        base.update(inc_base)
    base.update(table(cfg, "base"))
    return cfg, here, name, base
