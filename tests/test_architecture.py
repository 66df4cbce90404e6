"""The layers of docs/architecture.md, read from the source's imports.

Every ``import`` and ``from ... import`` of our four packages (at module level
and inside functions alike), and every ``importlib.import_module("...")`` of
a literal name, is an arrow; the test fails on an arrow that
points up a layer, on any import cycle, on an analysis module other than
`clustertrace.gravity` importing the solver, and on a private name (``_x``)
imported from another module.  Two subprocess checks make sure the light
entry points stay light: ``import clustertrace`` and ``import refsolver``
load none of the analysis modules, and the command line's ``--help`` loads
no scipy, pandas or networkx.
"""
from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

import networkx as nx
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("clustertrace", "refsolver", "workflows", "figures")

#: layer of a module (longest matching prefix); a module may import its own
#: layer and those below it.
LAYERS = {
    "clustertrace": 0,            # the package's __init__: lazy names only
    "clustertrace.core": 0,       # units, errors, snapshot model
    "clustertrace.io": 1,         # file formats, ours included
    "refsolver": 2,               # the solver (C core + Python driver)
    "clustertrace.analysis": 3,   # every other clustertrace module
    "figures": 4,
    "workflows": 5,
}
LAYER_NAMES = {0: "foundation", 1: "formats", 2: "solver", 3: "analysis",
               4: "figures", 5: "workflows"}
#: the one analysis module that may call the solver
SOLVER_DOOR = "clustertrace.gravity"


def _module_name(path):
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def layer(mod):
    if mod == "clustertrace" or mod.startswith(("clustertrace.core",)):
        return 0
    if mod.startswith("clustertrace.io"):
        return 1
    if mod.startswith("clustertrace."):
        return LAYERS["clustertrace.analysis"]
    return LAYERS[mod.split(".")[0]]


def _known(name):
    """The longest prefix of a dotted name that is one of our modules, or None."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports(mod, path):
    """(target module, imported name or None, line) of every import in ``mod``."""
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if (isinstance(node, ast.Call) and node.args
                and getattr(node.func, "attr", getattr(node.func, "id", None)) == "import_module"
                and isinstance(node.args[0], ast.Constant)
                and isinstance(node.args[0].value, str)
                and node.args[0].value.split(".")[0] in PACKAGES):
            # importlib.import_module("refsolver.spiral"): an arrow like any other
            yield _known(node.args[0].value), None, node.lineno
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in PACKAGES:
                    yield _known(a.name), None, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] not in PACKAGES:
                continue
            for a in node.names:
                full = f"{target}.{a.name}"
                if full in MODULES:
                    yield full, None, node.lineno
                else:
                    yield _known(target), a.name, node.lineno


def _unresolved():
    """Imports of our packages that name no module of ours (a stale path such
    as ``clustertrace.errors`` after the move to ``clustertrace.core``)."""
    bad = []
    for mod, path in MODULES.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[:len(base) - node.level + 1]
                    names = [".".join(base + ([node.module] if node.module else []))]
                else:
                    names = [node.module or ""]
            for name in names:
                if name.split(".")[0] in PACKAGES and name not in MODULES \
                        and name != "refsolver._refsolver":
                    bad.append(f"{mod}:{node.lineno} imports {name}, which is no module")
    return bad


def test_every_import_names_a_module():
    bad = _unresolved()
    assert not bad, "\n".join(bad)


def _graph():
    g = nx.DiGraph()
    private = []
    for mod, path in MODULES.items():
        g.add_node(mod)
        for target, name, line in _imports(mod, path):
            if target is None or target == mod:
                continue
            # importing a submodule runs its parent packages first: not an arrow
            if mod.startswith(target + "."):
                continue
            g.add_edge(mod, target, line=line)
            if name and name.startswith("_") and not name.startswith("__") \
                    and name != "_refsolver":     # the compiled extension (refsolver._lib)
                private.append(f"{mod}:{line} imports {name} from {target}")
    return g, private


GRAPH, PRIVATE = _graph()


def test_the_scan_sees_the_code():
    """The scan reads our modules and their arrows (a broken scan passes nothing)."""
    assert {"clustertrace.core.units", "clustertrace.finder", "refsolver.physics",
            "workflows.pipeline", "figures.ch6"} <= set(MODULES)
    assert GRAPH.has_edge("clustertrace.finder", "clustertrace.core.units")
    assert GRAPH.has_edge("clustertrace.gravity", "refsolver")
    assert GRAPH.has_edge("refsolver.problems", "refsolver.spiral")    # importlib
    assert GRAPH.number_of_edges() > 200


def test_no_import_cycle():
    cycles = list(nx.simple_cycles(GRAPH))
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles[:20])


def test_no_arrow_points_up():
    bad = []
    for a, b, d in GRAPH.edges(data=True):
        if layer(b) > layer(a):
            bad.append(f"{a}:{d['line']} ({LAYER_NAMES[layer(a)]}) imports {b} "
                       f"({LAYER_NAMES[layer(b)]})")
    assert not bad, "upward imports:\n" + "\n".join(bad)


def test_analysis_reaches_the_solver_through_one_module():
    callers = sorted(a for a, b in GRAPH.edges
                     if b.split(".")[0] == "refsolver" and layer(a) == 3)
    assert callers == [SOLVER_DOOR]


def test_no_private_name_crosses_a_module():
    assert not PRIVATE, "\n".join(PRIVATE)


def _loaded_after(code):
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\n"
                          "print('\\n'.join(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True, cwd=ROOT)
    return set(out.stdout.split())


@pytest.mark.parametrize("code", ["import clustertrace", "import refsolver",
                                  "import refsolver.params",
                                  "import clustertrace.io"])
def test_light_imports_load_no_analysis(code):
    loaded = _loaded_after(code)
    analysis = sorted(m for m in loaded if m in MODULES and layer(m) >= 3)
    assert not analysis, f"{code!r} loads {analysis}"
    heavy = {"scipy", "networkx", "matplotlib", "dask"} & loaded
    assert not heavy, f"{code!r} loads {sorted(heavy)}"


def test_lazy_names_resolve():
    """Every name `clustertrace` promises resolves to the object its module defines."""
    import importlib
    import clustertrace
    for name, module in clustertrace._EXPORTS.items():
        assert getattr(clustertrace, name) is getattr(importlib.import_module(module), name)
    assert clustertrace.synthetic.__name__ == "clustertrace.synthetic"
    with pytest.raises(AttributeError, match="no_such_name"):
        clustertrace.no_such_name  # noqa: B018


def test_help_loads_no_heavy_dependency():
    loaded = _loaded_after("import sys\nsys.argv = ['clustertrace', '--help']\n"
                           "from workflows.cli import main\n"
                           "try:\n    main()\nexcept SystemExit:\n    pass")
    heavy = {"scipy", "networkx", "pandas", "matplotlib", "dask", "h5py"} & loaded
    assert not heavy, f"`clustertrace --help` loads {sorted(heavy)}"
