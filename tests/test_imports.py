"""The direction of imports (DESIGN.md "Layout and the direction of imports", STYLE.md "Shape of the tree"),
and no import cycles among our modules.

Every .py file is parsed with ``ast``, never imported, so a module that would misbehave on import
is still checked, and lazy imports inside functions count as much as top-level ones (a cycle hidden
behind a function-level import is still a cycle).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: The pure core of mavguard: arrays in, arrays out; no sockets, clocks, event loops or MAVLink.
CORE_REQUIRED = ("envelope", "kinematics", "box", "errors", "model")
CORE_OPTIONAL = ("selector", "loops", "detector", "estimator", "monitor", "decode", "setpoint_filter", "health", "sticks",
                 "alarms")
CORE_FORBIDDEN = ("socket", "time", "asyncio", "selectors", "pymavlink")

RULES = {
    "mavguard": ("training", "sitl_mock"),
    "sitl_mock": ("mavguard", "training"),
}


def module_name(path: Path, root: Path = REPO) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(source: str, module: str, is_package: bool = False) -> set[str]:
    """Absolute names of every module ``source`` imports (``module`` is its dotted name)."""
    tree = ast.parse(source)
    package = module.split(".") if is_package else module.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)] if node.level > 1 else package
                if node.level - 1 > len(package):
                    base = []
                prefix = ".".join(base)
                target = ".".join(p for p in (prefix, node.module or "") if p)
                if node.module is None:  # from . import x: x may be a module
                    found.update(f"{target}.{alias.name}" if target else alias.name for alias in node.names)
                found.add(target)
            else:
                found.add(node.module)
                found.update(f"{node.module}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Call):
            # importlib.import_module("x") / __import__("x") with a literal name
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else fn.id if isinstance(fn, ast.Name) else None
            if name in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant) \
                    and isinstance(node.args[0].value, str):
                found.add(node.args[0].value)
    return {m for m in found if m}


def violations(source: str, module: str, forbidden, is_package: bool = False) -> list[str]:
    """The imports of ``source`` whose top-level package (or the module itself) is in ``forbidden``."""
    bad = []
    for name in sorted(imported_modules(source, module, is_package)):
        if name.split(".")[0] in forbidden:
            bad.append(name)
    return bad


def _py_files(package: str) -> list[Path]:
    return sorted((REPO / package).rglob("*.py"))


#: The packages whose module graph must be free of cycles.
GRAPH_PACKAGES = ("mavguard", "training", "sitl_mock")


def module_graph(sources: dict[str, tuple[str, bool]]) -> dict[str, set[str]]:
    """``{module: the modules of ``sources`` it imports}``; ``sources`` maps a dotted module name to
    ``(source, is_package)``. An imported name resolves to its longest prefix that is one of the
    modules (``training.pool.CandidatePool`` -> ``training.pool``); names outside them are dropped.
    ``from pkg import sub`` of a submodule ``sub`` depends on ``pkg.sub``, not on ``pkg/__init__``
    (which is already being imported when one of its modules does that)."""

    def resolve(name: str) -> str:
        while name and name not in sources:
            name = name.rpartition(".")[0]
        return name

    graph = {}
    for mod, (source, is_package) in sources.items():
        deps = set()
        for node in ast.walk(ast.parse(source)):
            if not isinstance(node, (ast.Import, ast.ImportFrom, ast.Call)):
                continue
            names = imported_modules(ast.unparse(node), mod, is_package)
            if isinstance(node, ast.ImportFrom) and names:
                target = min(names, key=len)  # the module imported from; the others are target.alias
                subs = {n for n in names if n != target and n in sources}
                deps |= subs
                if len(subs) < len(node.names):
                    deps.add(resolve(target))
            else:
                deps |= {resolve(n) for n in names}
        graph[mod] = {d for d in deps if d and d != mod}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of ``graph``: its strongly connected components of more than one module,
    each sorted, in sorted order (Tarjan's algorithm, iterative)."""
    index, low, on_stack, stack, found = {}, {}, set(), [], []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter; counter += 1
        stack.append(root); on_stack.add(root)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter; counter += 1
                    stack.append(child); on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop(); on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
    return sorted(found)


def _tree_sources() -> dict[str, tuple[str, bool]]:
    files = [path for package in GRAPH_PACKAGES for path in _py_files(package)]
    return {module_name(path): (path.read_text(), path.name == "__init__.py") for path in files}


# ------------------------------------------------------------------------------ the checker itself


@pytest.mark.parametrize("source, module, forbidden, expected", [
    ("import socket\n", "mavguard.envelope", CORE_FORBIDDEN, ["socket"]),
    ("import os, time\n", "mavguard.envelope", CORE_FORBIDDEN, ["time"]),
    ("from time import monotonic\n", "mavguard.envelope", CORE_FORBIDDEN, ["time", "time.monotonic"]),
    ("from pymavlink import mavutil\n", "mavguard.box", CORE_FORBIDDEN, ["pymavlink", "pymavlink.mavutil"]),
    ("import pymavlink.dialects.v20.common as m\n", "mavguard.box", CORE_FORBIDDEN, ["pymavlink.dialects.v20.common"]),
    ("def f():\n    import asyncio\n    return asyncio\n", "mavguard.kinematics", CORE_FORBIDDEN, ["asyncio"]),
    ("import importlib\nimportlib.import_module('selectors')\n", "mavguard.errors", CORE_FORBIDDEN, ["selectors"]),
    ("import timeit, datetime, numpy\n", "mavguard.envelope", CORE_FORBIDDEN, []),
    ("from .errors import ConfigError\n", "mavguard.envelope", CORE_FORBIDDEN, []),
    ("from training.problems import get_problem\n", "mavguard.cli", RULES["mavguard"], ["training.problems", "training.problems.get_problem"]),
    ("from ..training import problems\n", "mavguard.cli", RULES["mavguard"], ["training"]),
    ("from .. import sitl_mock\n", "mavguard.cli", RULES["mavguard"], ["sitl_mock"]),
    ("from . import link\n", "mavguard.cli", RULES["mavguard"], []),
    ("import mavguard.kinematics\n", "sitl_mock.vehicle", RULES["sitl_mock"], ["mavguard.kinematics"]),
    ("from ..mavguard.envelope import Limit\n", "sitl_mock.vehicle", RULES["sitl_mock"], ["mavguard.envelope"]),
    ("from . import physics\n", "sitl_mock", RULES["sitl_mock"], []),
])
def test_checker_catches_violations(source, module, forbidden, expected):
    assert violations(source, module, forbidden, is_package="." not in module) == expected


def test_checker_resolves_relative_imports():
    assert imported_modules("from .errors import X\n", "mavguard.envelope") >= {"mavguard.errors"}
    assert imported_modules("from . import box\n", "mavguard", is_package=True) >= {"mavguard.box"}
    assert imported_modules("from ..x import y\n", "mavguard.sub.mod") >= {"mavguard.x"}
    assert module_name(REPO / "mavguard" / "__init__.py") == "mavguard"
    assert module_name(REPO / "mavguard" / "box.py") == "mavguard.box"


def test_cycle_check_sees_lazy_imports_and_leaves_a_chain_alone():
    lazy = {
        "pkg": ("", True),
        "pkg.a": ("from .b import thing\n", False),
        "pkg.b": ("def f():\n    from . import a\n    return a\n", False),
        "pkg.c": ("import pkg.a\nimport numpy\nfrom pkg import VERSION\n", False),
    }
    graph = module_graph(lazy)
    assert graph == {"pkg": set(), "pkg.a": {"pkg.b"}, "pkg.b": {"pkg.a"}, "pkg.c": {"pkg", "pkg.a"}}
    assert cycles(graph) == [["pkg.a", "pkg.b"]]
    chain = {"pkg": ("", True), "pkg.a": ("from . import b\n", False), "pkg.b": ("from .c import x\n", False),
             "pkg.c": ("", False)}
    assert cycles(module_graph(chain)) == []
    assert cycles({"x": {"y"}, "y": {"z"}, "z": {"x"}, "w": {"x"}}) == [["x", "y", "z"]]


# ------------------------------------------------------------------------------ the tree


def test_core_modules_exist():
    for name in CORE_REQUIRED:
        assert (REPO / "mavguard" / f"{name}.py").is_file(), name


@pytest.mark.parametrize("name", CORE_REQUIRED + CORE_OPTIONAL)
def test_pure_core_has_no_io_imports(name):
    path = REPO / "mavguard" / f"{name}.py"
    if not path.exists():
        assert name in CORE_OPTIONAL
        pytest.skip(f"mavguard/{name}.py does not exist yet")
    bad = violations(path.read_text(), f"mavguard.{name}", CORE_FORBIDDEN)
    assert not bad, f"mavguard/{name}.py is pure core but imports {bad}"


@pytest.mark.parametrize("package", sorted(RULES))
def test_package_import_direction(package):
    files = _py_files(package)
    if package == "mavguard":
        assert len(files) >= len(CORE_REQUIRED)  # the check is not vacuous
    problems = {}
    for path in files:
        mod = module_name(path)
        bad = violations(path.read_text(), mod, RULES[package], is_package=path.name == "__init__.py")
        if bad:
            problems[str(path.relative_to(REPO))] = bad
    assert not problems, f"{package} must not import {RULES[package]}: {problems}"


def test_every_file_parses():
    files = _py_files("mavguard") + _py_files("training") + _py_files("sitl_mock")
    assert files
    for path in files:
        ast.parse(path.read_text(), filename=str(path))


def test_no_import_cycles():
    sources = _tree_sources()
    assert {"mavguard.loops", "training.samplers", "training.anchors", "training.problems"} <= set(sources)
    found = cycles(module_graph(sources))
    assert not found, f"import cycles (lazy imports count): {found}"


#: The sizes issue 10 set: the Monitor's dispatch and the selector's search stay small; no module
#: in mavguard/ grows past what one reader holds in mind (split it, as health_rows and replay_bench were).
MAX_LINES = {"monitor.py": 249, "selector.py": 249}
MAX_LINES_ANY = 400


def test_mavguard_modules_stay_small():
    too_long = {}
    for path in sorted((REPO / "mavguard").glob("*.py")):
        n = len(path.read_text().splitlines())
        if n > MAX_LINES.get(path.name, MAX_LINES_ANY):
            too_long[path.name] = n
    assert not too_long, f"modules over their size ({MAX_LINES} or {MAX_LINES_ANY} lines): {too_long}"


def _is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def private_reads(source: str) -> list[str]:
    """Private names a test takes from our packages (issue 10: no test reads a private member of
    the code under test): ``from mavguard.x import _y``, and any ``_y`` in an attribute chain
    rooted at a name bound to our code (``loops._y``, ``mavguard.selector._y``, ``Monitor._y``)."""
    tree = ast.parse(source)
    ours, found = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] in GRAPH_PACKAGES:
            for alias in node.names:
                if _is_private(alias.name):
                    found.append(f"{node.module}.{alias.name}")
                ours.add(alias.asname or alias.name)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in GRAPH_PACKAGES:
                    ours.add(alias.asname or alias.name.split(".")[0])
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            chain, root = [node.attr], node.value
            while isinstance(root, ast.Attribute):
                chain.append(root.attr)
                root = root.value
            if isinstance(root, ast.Name) and root.id in ours and any(_is_private(a) for a in chain):
                found.append(".".join([root.id, *reversed(chain)]))
    return sorted(set(found))


def private_names_of_our_code() -> set[str]:
    """Every private name our packages define: functions, classes, and attributes assigned on
    ``self`` or ``cls`` (``self._lo = ...``)."""
    names = set()
    for pkg in GRAPH_PACKAGES:
        for path in (REPO / pkg).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and _is_private(node.name):
                    names.add(node.name)
                elif (isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store) and isinstance(node.value, ast.Name)
                      and node.value.id in ("self", "cls") and _is_private(node.attr)):
                    names.add(node.attr)
    return names


def instance_private_reads(source: str, ours: set[str]) -> list[str]:
    """``x._y`` where ``x`` is any object and ``_y`` a private name our code defines: what
    `private_reads` cannot see, a private attribute read on an instance (``sampler._n0``). By name,
    so a third-party private that shares one of our names would be caught too; none does today."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load) and node.attr in ours:
            found.append(f"{ast.unparse(node.value)}.{node.attr}")
    return sorted(set(found))


def test_instance_private_read_check_finds_our_names_only():
    ours = {"_n0", "_lo"}
    src = "s._n0\nsel.box._lo\nlog._timestamp\nclf._gamma\nx.n0\n"
    assert instance_private_reads(src, ours) == ["s._n0", "sel.box._lo"]
    assert {"_standardized_gp", "_sobol"} <= private_names_of_our_code()  # a function and a self attribute


def test_no_test_reads_a_private_attribute_of_our_objects():
    ours = private_names_of_our_code()
    tests = REPO / "tests"
    found = {str(p.relative_to(REPO)): r for p in sorted(tests.rglob("*.py"))
             if (r := instance_private_reads(p.read_text(), ours))}
    assert not found, f"tests reading private attributes of our objects: {found}"


def test_private_read_check_catches_both_forms_and_leaves_public_ones_alone():
    src = ("from mavguard.flightlog import _values, parse\nfrom mavguard import loops\nimport training.bench as tb\n"
           "from pymavlink import mavutil\nloops._kernel_unit(1)\ntb.small_config()\nmavutil._private\nx._y\n"
           "from training.evaluate import table1\ntable1.__doc__\n")
    assert private_reads(src) == ["loops._kernel_unit", "mavguard.flightlog._values"]


def test_no_test_reads_a_private_member_of_our_code():
    tests = REPO / "tests"
    found = {str(p.relative_to(REPO)): r for p in sorted(tests.rglob("*.py")) if (r := private_reads(p.read_text()))}
    assert not found, f"tests reading private members of mavguard/training/sitl_mock: {found}"
