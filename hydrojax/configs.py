"""The grammar every hydrojax TOML config shares (sweeps and ``hydrojax.tune``): reading a file, tables with known
keys, finite numbers, ``include`` files (followed depth first; cycles and repeats are errors naming the chain), the
name, and ``[base]`` merged over the included ``[base]`` tables. Every error is a :class:`ConfigError` whose message
names the key, the value and what was expected.

A config table is a dataclass whose fields are its keys, each declared with :func:`option` (default, doc, and what it
accepts beyond its annotated type); :func:`read` checks a TOML table against it and builds it, and
:func:`reference` writes the tables' rows of ``docs/configs.md`` (``python -m hydrojax.reports.configs``)."""
from __future__ import annotations

import dataclasses
import math
import os
import tomllib

__all__ = ["ConfigError", "CATEGORICAL", "fail", "read_toml", "table", "number", "divides_second", "config_files",
           "read_header", "option", "read", "read_table", "reference"]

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


# ------------------------------------------------------------------------------------------- tables as dataclasses

def option(default=dataclasses.MISSING, doc="", *, choices=None, lo=None, hi=None, unit="", rule=None):
    """A config key, as a dataclass field: its ``default`` (none: the key is required), its ``doc``, and what it
    accepts beyond its annotated type (``bool``, ``int``, ``float``, ``str``, ``list[...]`` of one of these,
    ``dict``, or a union of them, ``None`` included): ``choices``, the closed range [``lo``, ``hi``] in ``unit``, and
    ``rule`` = ``(predicate, what it expects)`` for anything else."""
    meta = dict(doc=doc, choices=choices, lo=lo, hi=hi, unit=unit, rule=rule)
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


_KINDS = {"bool": ("true or false", lambda v: isinstance(v, bool)),
          "int": ("an integer", lambda v: isinstance(v, int) and not isinstance(v, bool)),
          "float": ("a number", lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)),
          "str": ("a string", lambda v: isinstance(v, str)),
          "dict": ("a table", lambda v: isinstance(v, dict)),
          "None": ("nothing", lambda v: v is None)}


def _kinds(f) -> list[str]:
    return [k.strip() for k in str(f.type).split("|")]


def _accepts(kind, value) -> bool:
    if kind.startswith("list[") and kind.endswith("]"):
        return isinstance(value, list) and all(_KINDS[kind[5:-1]][1](v) for v in value)
    return _KINDS[kind][1](value)


def _what(kind) -> str:
    """What a kind accepts, in words ("a number", "a list of integers")."""
    if kind.startswith("list["):
        return f"a list of {_KINDS[kind[5:-1]][0].split(' ', 1)[1]}s"
    return _KINDS[kind][0]


def _check(f, value, name):
    """``value`` of the key declared by field ``f``, checked (floats as float); ConfigError naming ``name``."""
    kinds = [k for k in _kinds(f) if k != "None"]
    kind = next((k for k in kinds if _accepts(k, value)), None)
    if kind is None:
        fail(f"{name} = {value!r}: expected {' or '.join(_what(k) for k in kinds)}")
    if kind == "float":
        value = number(value, name)
    elif kind == "list[float]":
        value = [number(v, f"{name}[{i}]") for i, v in enumerate(value)]
    m = f.metadata
    if m.get("choices") is not None and kind in ("str", "list[str]"):
        for v in value if kind == "list[str]" else [value]:
            if v not in m["choices"]:
                fail(f"{name} = {value!r}: expected {'each of them ' if kind != 'str' else ''}one of "
                     f"{', '.join(map(repr, m['choices']))}")
    if kind in ("int", "float", "list[float]", "list[int]"):
        lo, hi = m.get("lo"), m.get("hi")
        for v in value if kind.startswith("list[") else [value]:
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                fail(f"{name} = {value!r}: expected {_span(kind, m)}")
    rule = m.get("rule")
    if rule is not None and not rule[0](value):
        fail(f"{name} = {value!r}: expected {rule[1]}")
    return value


def _span(kind, m) -> str:
    """What a range accepts, in words ("an integer >= 1", "a number in [0, 1] s")."""
    what = "an integer" if "int" in kind else "a number"
    lo, hi, unit = m.get("lo"), m.get("hi"), m.get("unit") or ""
    if lo is not None and hi is not None:
        return f"{what} in [{lo:g}, {hi:g}]{' ' + unit if unit else ''}"
    return f"{what} {'>=' if lo is not None else '<='} {lo if lo is not None else hi:g}{' ' + unit if unit else ''}"


def read(cls, raw: dict, where: str):
    """``raw`` (a TOML table, named ``where`` in messages) as an instance of the table dataclass ``cls``: no unknown
    key, every required key present, every value checked against its :func:`option`."""
    fields = [f for f in dataclasses.fields(cls) if f.init]
    names = {f.name for f in fields}
    at = (lambda k: f"{where}.{k}") if where else str
    for k in raw:
        if k not in names:
            fail(f"{at(k)}: unknown key (expected one of {', '.join(sorted(names))})")
    values = {}
    for f in fields:
        if f.name in raw:
            values[f.name] = _check(f, raw[f.name], at(f.name))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            fail(f"{at(f.name)}: required ({' '.join(f.metadata.get('doc', '').split())})")
    return cls(**values)


def read_table(cls, cfg: dict, name: str, where: str = ""):
    """The table ``cfg[name]`` (absent: every default) as :func:`read` builds it."""
    return read(cls, table(cfg, name, where=where), f"{where}{name}")


def _default(f) -> str:
    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
        return "required"
    v = f.default_factory() if f.default is dataclasses.MISSING else f.default
    if v is None or v == "":
        return "none"
    return "`" + (toml_value(v)) + "`"


def toml_value(v) -> str:
    """``v`` as TOML writes it (``true``, ``"dynamic"``, ``["udds", "hwfet"]``, ``0.01``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, tuple) and all(isinstance(x, tuple) and len(x) == 2 for x in v):
        v = dict(v)             # a table held as a tuple of pairs (hashable specs: hydrojax.tune.loss.LossSpec)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    return f"{v:g}" if isinstance(v, float) else str(v)


_TYPE_WORDS = {"bool": "boolean", "int": "integer", "float": "number", "str": "string", "dict": "table",
               "tuple": "table", "list[str]": "list of strings", "list[float]": "list of numbers",
               "list[int]": "list of integers"}


def reference(cls, name: str) -> list[str]:
    """The Markdown rows of table ``cls`` (TOML name ``name``): key, type, default, what it accepts, its doc."""
    rows = [f"### {name}", "", " ".join((cls.__doc__ or "").split()), "",
            "| key | type | default | accepts | meaning |", "|---|---|---|---|---|"]
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        m = f.metadata
        kinds = [k for k in _kinds(f) if k != "None"]
        accepts = []
        if m.get("choices") is not None:
            accepts.append(" \\| ".join(toml_value(c) for c in m["choices"]))
        if m.get("lo") is not None or m.get("hi") is not None:
            accepts.append(_span(kinds[0], m))
        if m.get("rule") is not None:
            accepts.append(m["rule"][1])
        doc = " ".join(str(m.get("doc", "")).split()).replace("|", "\\|")
        rows.append(f"| `{f.name}` | {' or '.join(_TYPE_WORDS.get(k, k) for k in kinds)} | {_default(f)} | "
                    f"{'; '.join(accepts)} | {doc} |")
    return rows + [""]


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


@dataclasses.dataclass(frozen=True)
class Header:
    """The top level of every config (sweeps and ``hydrojax.tune``), beside its tables."""
    name: str = option(doc="the study's name: its output folder is reports/sweeps/<name>/ (a sweep) or reports/tune/"
                           "<name>/ (a tuning) unless --out",
                       rule=(lambda n: bool(n) and not any(c in n for c in "/\\"),
                             "a non-empty string without slashes"))
    include: list[str] = option([], "TOML files whose [base] tables merge under this file's [base] (paths relative to "
                                    "this file; later files and this file's own [base] win; an included file's own "
                                    "includes merge under its [base]; a file reached twice is an error)")


def read_header(path: str, top_keys) -> tuple[dict, str, str, dict]:
    """What every hydrojax TOML config shares (sweeps and hydrojax.tune): the file, no unknown top-level key, the
    name, and ``[base]`` merged over the ``include`` files' ``[base]`` tables (values not yet checked).
    Returns ``(cfg, folder of the file, name, base)``."""
    cfg = read_toml(path, "config")
    here = os.path.dirname(os.path.abspath(path))
    for k in cfg:
        if k not in top_keys:
            fail(f"{k}: unknown top-level key (expected one of {', '.join(sorted(top_keys))})")
    name = read(Header, {k: cfg[k] for k in ("name", "include") if k in cfg}, "").name
    base = {}
    for _, inc_base in _include_bases(cfg, path):
        base.update(inc_base)
    base.update(table(cfg, "base"))
    return cfg, here, name, base
