"""The package's import graph, read from the source with ``ast``: no cycles, and every import (at the top of a file or
inside a function) goes down or sideways in the layer order written in README.md's "Layout" section.

A cycle or an upward import fails here with the chain or the offending line; the helpers are also checked on a
deliberately cyclic graph so the test itself can fail.
"""
import ast
import pathlib
import re

PACKAGE = pathlib.Path(__file__).resolve().parent.parent / "hydrojax"

# README "Layout": each floor may import from its own floor and the floors below it, never above.
LAYERS = [
    ["version", "units", "devices", "params", "numerics", "tables", "io", "fileio", "configs", "metrics",
     "fmvss126"],
    ["components"],
    ["control", "vehicle"],
    ["design"],
    ["truck", "conventional", "models"],
    ["scenarios", "simulate", "handling", "optimal", ""],   # "" is the package itself (hydrojax/__init__.py)
    ["datagen", "reports", "sweep", "tune", "bench"],
]


def module_name(path: pathlib.Path, package: pathlib.Path = PACKAGE) -> str:
    parts = list(path.relative_to(package.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package: pathlib.Path = PACKAGE) -> dict[str, dict[str, int]]:
    """module -> {imported hydrojax module: line}; ``from . import x`` counts as importing module ``x`` when it is
    one, else the package."""
    files = {module_name(p, package): p for p in package.rglob("*.py")}
    graph = {}
    for mod, path in files.items():
        pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        edges = {}
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[:len(pkg.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                subs = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in files]
                found = subs or ([target] if target in files else [])
            elif isinstance(node, ast.Import):
                found = [a.name for a in node.names if a.name in files]
            else:
                continue
            for t in found:
                if t != mod:
                    edges.setdefault(t, node.lineno)
        graph[mod] = edges
    return graph


def find_cycle(graph) -> list[str] | None:
    """One import cycle as a chain [a, b, ..., a], or None."""
    state = {}

    def visit(m, chain):
        state[m] = "open"
        for t in graph.get(m, ()):
            if state.get(t) == "open":
                return chain[chain.index(t):] + [t]
            if t not in state and (c := visit(t, chain + [t])):
                return c
        state[m] = "done"
        return None

    for m in sorted(graph):
        if m not in state and (c := visit(m, [m])):
            return c
    return None


def layer(mod: str) -> int:
    first = mod.split(".")[1] if "." in mod else ""
    for i, names in enumerate(LAYERS):
        if first in names:
            return i
    raise AssertionError(f"{mod}: not placed in a layer (add it to LAYERS and to README's Layout)")


def upward_imports(graph) -> list[str]:
    return [f"{m} (floor {layer(m)}) imports {t} (floor {layer(t)}) at line {line}"
            for m, edges in sorted(graph.items()) for t, line in sorted(edges.items()) if layer(t) > layer(m)]


def test_the_package_has_no_import_cycle():
    assert find_cycle(import_graph()) is None, " -> ".join(find_cycle(import_graph()))


def test_every_import_follows_the_documented_layer_order():
    assert upward_imports(import_graph()) == []


def test_the_checks_fail_on_a_deliberate_cycle_and_an_upward_import(tmp_path):
    pkg = tmp_path / "hydrojax"
    (pkg / "components").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "components" / "__init__.py").write_text("")
    (pkg / "units.py").write_text("from .components import engine\n")                 # floor 0 -> floor 1
    (pkg / "components" / "engine.py").write_text("def f():\n    from .. import units\n")   # inside a function
    graph = import_graph(pkg)
    assert find_cycle(graph) in (["hydrojax.units", "hydrojax.components.engine", "hydrojax.units"],
                                 ["hydrojax.components.engine", "hydrojax.units", "hydrojax.components.engine"])
    assert upward_imports(graph) == ["hydrojax.units (floor 0) imports hydrojax.components.engine (floor 1) at line 1"]


# The only imports left inside functions: heavy or optional dependencies, loaded where they are needed (each has a
# comment saying why). Everything else (the standard library, numpy, jax, hydrojax itself) goes at the top of its file.
LAZY_ALLOWED = {"pandas", "matplotlib", "scipy", "plotly", "SALib", "CoolProp", "distributed", "fastsim"}


def nested_imports(package: pathlib.Path = PACKAGE, allowed=LAZY_ALLOWED) -> list[str]:
    """``file:line: statement`` of every import inside a function or method whose top-level module is not in
    ``allowed`` (a relative import counts as hydrojax)."""
    found = []

    def visit(node, path, in_function):
        for child in ast.iter_child_nodes(node):
            if in_function and isinstance(child, (ast.Import, ast.ImportFrom)):
                tops = ({"hydrojax"} if isinstance(child, ast.ImportFrom) and child.level
                        else {child.module.split(".")[0]} if isinstance(child, ast.ImportFrom)
                        else {a.name.split(".")[0] for a in child.names})
                if tops - allowed:
                    found.append(f"{path.relative_to(package.parent)}:{child.lineno}: {ast.unparse(child)}")
            visit(child, path, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

    for path in sorted(package.rglob("*.py")):
        visit(ast.parse(path.read_text(encoding="utf-8")), path, False)
    return found


def test_imports_inside_functions_are_only_the_heavy_optional_ones():
    assert nested_imports() == []


def test_the_nested_import_check_fails_on_a_light_import_inside_a_function(tmp_path):
    pkg = tmp_path / "hydrojax"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("import os\n")                                    # top level: fine
    (pkg / "units.py").write_text("def f():\n    import pandas as pd\n    import json\n")
    (pkg / "design.py").write_text("class D:\n    def g(self):\n        from . import units\n"
                                   "        from scipy.stats import qmc\n")
    assert nested_imports(pkg) == [f"{pathlib.Path('hydrojax', 'design.py')}:3: from . import units",
                                   f"{pathlib.Path('hydrojax', 'units.py')}:3: import json"]


def test_the_readme_documents_the_same_layers():
    readme = (PACKAGE.parent / "README.md").read_text(encoding="utf-8")
    layout = readme[readme.index("## Layout"):]
    layout = layout[:layout.index("\n## ", 1)]
    floors = re.findall(r"^(\d)\. (.*?)(?=^\d\. |\Z)", layout, re.S | re.M)
    assert len(floors) == len(LAYERS), "README's Layout lists another number of floors"
    for (number, text), names in zip(floors, LAYERS):
        for name in filter(None, names):
            assert re.search(rf"[`/]{name}[`/]", text), f"README's Layout floor {number} does not name {name}"


_NO_READS = """
import pathlib, pkgutil, importlib, sys
data = []
sys.addaudithook(lambda event, args: event == "open" and isinstance(args[0], str) and
                 pathlib.Path(args[0]).suffix in {".csv", ".json", ".tir", ".toml", ".md", ".txt"} and
                 data.append(args[0]))
import hydrojax
for m in pkgutil.walk_packages(hydrojax.__path__, "hydrojax."):
    if not m.name.endswith("__main__") and m.name not in ("hydrojax.bench.fastsim_timing",):
        importlib.import_module(m.name)
print(repr(data))
"""


def test_importing_any_module_reads_no_file():
    """Every module of the package imported (the CLIs' __main__ aside; bench.fastsim_timing needs the optional FASTSim):
    no data file (CSV, JSON, .tir, TOML, text) is opened, so an import is fast and cannot fail on a missing file.
    The audit hook sees every open, by Python or by a library."""
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", _NO_READS], capture_output=True, text=True, check=True,
                         cwd=PACKAGE.parent)
    assert out.stdout.strip() == "[]", out.stdout


_READERS = {"open", "read_text", "read_bytes", "load_json", "data_file", "loadtxt", "genfromtxt", "read_csv"}


def file_reads(package: pathlib.Path) -> list[str]:
    """``file:line name`` of every call of a file reader (:data:`_READERS`) in the modules under ``package``."""
    out = []
    for path in sorted(package.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call):
                name = getattr(node.func, "id", getattr(node.func, "attr", ""))
                if name in _READERS:
                    out.append(f"{path.name}:{node.lineno} {name}")
    return out


def test_the_components_read_no_file(tmp_path):
    """The physics takes arrays and tables; reading files is hydrojax.io's (README "Layout"). The check fails on a
    component that opens a file."""
    assert file_reads(PACKAGE / "components") == []
    (tmp_path / "part.py").write_text("def table(path):\n    with open(path) as f:\n        return f.read()\n")
    assert file_reads(tmp_path) == ["part.py:2 open"]
