"""The config grammar (hydrojax.configs): a table dataclass checks every key against its declaration, names the
key in each error, and the reference docs/configs.md is generated from the same declarations."""
from __future__ import annotations

import dataclasses

import pytest

from hydrojax.configs import ConfigError, option, read, read_table, reference
from hydrojax.reports.configs import render
from hydrojax.sweep import config as sweep_config
from hydrojax.tune import config as tune_config


@dataclasses.dataclass(frozen=True)
class Table:
    """``[t]``: a table of every kind of key."""
    needed: str = option(doc="a required key")
    flag: bool = option(True, "a switch")
    count: int = option(3, "a count", lo=1)
    step: float = option(0.5, "a step", lo=0.0, hi=1.0, unit="s")
    mode: str = option("a", "a mode", choices=("a", "b"))
    names: list[str] = option(["x"], "names", choices=("x", "y"))
    levels: list[float] = option([1.0], "levels", hi=2.0)
    either: bool | dict = option(False, "a switch or a table")
    odd: int = option(1, "an odd number", rule=(lambda v: v % 2 == 1, "an odd integer"))


def test_a_table_takes_its_defaults_and_checks_what_is_given():
    t = read(Table, {"needed": "n", "step": 1, "levels": [1, 2.0], "either": {"k": 1}}, "t")
    assert t == Table(needed="n", step=1.0, levels=[1.0, 2.0], either={"k": 1}) and isinstance(t.step, float)
    assert all(isinstance(x, float) for x in t.levels)
    assert read_table(Table, {"t": {"needed": "n"}}, "t") == Table(needed="n")
    assert Table(needed="n").names == ["x"] and Table(needed="n").names is not Table(needed="m").names


@pytest.mark.parametrize("raw, message", [
    ({}, "t.needed: required (a required key)"),
    ({"nedded": "n"}, "t.nedded: unknown key (expected one of count, either, flag, levels, mode, names, needed, odd, step)"),
    ({"flag": 1}, "t.flag = 1: expected true or false"),
    ({"count": True}, "t.count = True: expected an integer"),
    ({"count": 0}, "t.count = 0: expected an integer >= 1"),
    ({"count": 2.0}, "t.count = 2.0: expected an integer"),
    ({"step": "fast"}, "t.step = 'fast': expected a number"),
    ({"step": float("nan")}, "t.step = nan: expected a finite number"),
    ({"step": 1.5}, "t.step = 1.5: expected a number in [0, 1] s"),
    ({"mode": "c"}, "t.mode = 'c': expected one of 'a', 'b'"),
    ({"names": ["x", "z"]}, "t.names = ['x', 'z']: expected each of them one of 'x', 'y'"),
    ({"names": "x"}, "t.names = 'x': expected a list of strings"),
    ({"levels": [1.0, 3.0]}, "t.levels = [1.0, 3.0]: expected a number <= 2"),
    ({"levels": [1.0, float("nan")]}, "t.levels[1] = nan: expected a finite number"),
    ({"either": 3}, "t.either = 3: expected true or false or a table"),
    ({"odd": 2}, "t.odd = 2: expected an odd integer"),
])
def test_every_bad_value_is_named_with_what_its_key_accepts(raw, message):
    with pytest.raises(ConfigError) as e:
        read(Table, {"needed": "n", **raw} if "needed" not in raw and raw else raw, "t")
    assert message in str(e.value)


def test_the_reference_lists_every_key_with_its_type_default_and_range():
    rows = reference(Table, "t")
    assert rows[0] == "### t" and "a table of every kind of key" in rows[2]
    by_key = {r.split(" | ")[0].strip("| `"): r for r in rows if r.startswith("| `")}
    assert set(by_key) == {f.name for f in dataclasses.fields(Table)}
    assert "| number | `0.5` | a number in [0, 1] s | a step |" in by_key["step"]
    assert '"a" \\| "b"' in by_key["mode"] and "| required |" in by_key["needed"]
    assert "boolean or table" in by_key["either"]


def test_every_config_table_is_documented_and_docs_configs_md_is_current():
    for tables in (sweep_config.TABLES, tune_config.TABLES):
        for name, cls in tables.items():
            assert cls.__doc__ and not cls.__doc__.startswith(cls.__name__ + "("), f"{name}: no docstring"
            for f in dataclasses.fields(cls):
                assert f.metadata.get("doc"), f"{name}.{f.name}: no doc"
    with open("docs/configs.md", encoding="utf-8") as f:
        assert f.read() == render(), "docs/configs.md is stale: run python -m hydrojax.reports.configs"
