"""The project's import graph: no circle (imports inside functions counted), and the arrows of DESIGN.md.

Every module of `pneumatic_gym`, `controllers` and `benchmarks` is read with `ast` (not imported), and
every ``import`` in it, at any depth, is an edge to the project module it names: ``from a.b import c``
names ``a.b.c`` where that is a module, else ``a.b``. A parent package's ``__init__`` is not an edge
(Python runs it first, but it imports what it re-exports, not what the importer needs).
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pneumatic_gym", "controllers", "benchmarks")


def _modules(root: Path = ROOT) -> dict[str, Path]:
    """Module name -> file, for every ``.py`` of the project's packages (a package as its ``__init__``)."""
    found: dict[str, Path] = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


@cache
def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Module -> the project modules it imports anywhere in its source (functions and classes too)."""
    modules = _modules(root)
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = name.split(".") if is_package else name.split(".")[:-1]
                    anchor = anchor[: len(anchor) - (node.level - 1)]
                    base = ".".join([*anchor, *([base] if base else [])])
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            for target in targets:
                while target and target not in modules:  # `import a.b.c` where c is a name in a.b
                    target = target.rpartition(".")[0]
                if target and target != name:
                    graph[name].add(target)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_graph_sees_imports_inside_functions() -> None:
    graph = import_graph()
    # a lazy import (inside a function) of the benchmark's job layer, and a top-level one
    assert "pneumatic_gym.studies.jobs" in graph["pneumatic_gym.studies.score"]
    assert "pneumatic_gym.plants.linear" in graph["pneumatic_gym.kernels.linear"]
    # the circle finder finds a planted circle, lazy import included
    planted = {**graph, "pneumatic_gym.plants.linear": graph["pneumatic_gym.plants.linear"] | {
        "pneumatic_gym.kernels.linear"}}
    assert ["pneumatic_gym.kernels.linear", "pneumatic_gym.plants.linear"] in cycles(planted)


def test_no_import_circle() -> None:
    assert cycles(import_graph()) == []


def test_the_plants_sit_below_the_kernels() -> None:
    graph = import_graph()
    for plant in ("pneumatic_gym.plants.linear", "pneumatic_gym.plants.nonlinear"):
        assert not {m for m in graph[plant] if m.startswith(("pneumatic_gym.kernels", "pneumatic_gym.envs"))}


@pytest.mark.parametrize("name", sorted(n for n in _modules() if n.startswith("pneumatic_gym")))
def test_arrows_go_one_way(name: str) -> None:
    # benchmarks -> controllers -> pneumatic_gym; inside pneumatic_gym only the studies use controllers,
    # and nothing outside the studies imports them (nor the checkout's benchmarks entry points)
    imported = import_graph()[name]
    assert not {m for m in imported if m.split(".")[0] == "benchmarks"}
    if not name.startswith("pneumatic_gym.studies"):
        assert not {m for m in imported if m.split(".")[0] == "controllers"}
        assert not {m for m in imported if m.startswith("pneumatic_gym.studies")}


def test_controllers_import_no_study() -> None:
    graph = import_graph()
    for name in (n for n in graph if n.split(".")[0] == "controllers"):
        assert not {m for m in graph[name] if m.startswith(("pneumatic_gym.studies", "benchmarks"))}, name
