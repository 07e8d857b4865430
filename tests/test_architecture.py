"""Import contracts: the layers point down, no module import circles, a pure-maths core.

The layers are declared once, in pyproject.toml's ``[tool.importlinter]``, and
checked here with import-linter (``lint-imports`` by hand).  grimp, the graph
library underneath it, reads every import statement, including the ones inside
functions, so a lazy import counts like any other.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = ROOT / "pyproject.toml"
PACKAGE = "massol"
CORE = "massol.core"
NOT_IN_CORE = ("matplotlib", "rasterio", "cv2", "torch", "onnxruntime", "socket", "asyncio")


@pytest.fixture(scope="module")
def graph():
    return grimp.build_graph(PACKAGE, cache_dir=None)


@pytest.fixture(scope="module")
def graph_with_externals():
    return grimp.build_graph(PACKAGE, include_external_packages=True, cache_dir=None)


def _where(graph, importer: str, imported: str) -> str:
    details = graph.get_import_details(importer=importer, imported=imported)
    if not details:
        return f"{importer} -> {imported}"
    lines = ", ".join(f"l.{d['line_number']} `{d['line_contents']}`" for d in details)
    return f"{importer} -> {imported} ({lines})"


def test_import_contracts_hold():
    """Every contract in pyproject.toml (layers, pure core) is kept; the failure is import-linter's report."""
    assert PYPROJECT.is_file(), f"no {PYPROJECT}"
    proc = subprocess.run(
        [sys.executable, "-c", "from importlinter.cli import lint_imports_command; lint_imports_command()",
         "--no-cache", "--no-logo", str(PYPROJECT)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
        env={**os.environ, "NO_COLOR": "1", "TERM": "dumb", "COLUMNS": "200"},
    )
    report = proc.stdout + proc.stderr
    assert "Contracts:" in report, f"import-linter did not run (exit {proc.returncode}):\n{report}"
    assert proc.returncode == 0, f"import contracts broken (lint-imports exit {proc.returncode}):\n{report}"


def _strongly_connected(nodes: list[str], edges: dict[str, list[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components, iteratively (no recursion limit)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []
    counter = 0
    for root in nodes:
        if root in index:
            continue
        work = [(root, iter(edges[root]))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(edges[child])))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                components.append(sorted(component))
    return components


def _shortest_cycle(start: str, members: set[str], edges: dict[str, list[str]]) -> list[str]:
    """The shortest import circle through ``start`` inside one component (breadth first)."""
    previous: dict[str, str] = {}
    frontier = [start]
    seen = {start}
    while frontier:
        following = []
        for node in frontier:
            for child in edges[node]:
                if child not in members:
                    continue
                if child == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(previous[path[-1]])
                    return [start, *reversed(path[:-1]), start] if node != start else [start, start]
                if child not in seen:
                    seen.add(child)
                    previous[child] = node
                    following.append(child)
        frontier = following
    raise AssertionError(f"{start} is in a component without a cycle")


def find_cycles(graph) -> list[tuple[list[str], list[list[str]]]]:
    """Each group of modules that import each other in a circle (a strongly connected
    component of the module import graph), with the shortest circle through each member."""
    nodes = sorted(graph.modules)
    edges = {m: sorted(graph.find_modules_directly_imported_by(m)) for m in nodes}
    groups = []
    for component in sorted(_strongly_connected(nodes, edges)):
        if len(component) == 1 and component[0] not in edges[component[0]]:
            continue
        circles: list[list[str]] = []
        seen: set[tuple[str, ...]] = set()
        for member in component:
            circle = _shortest_cycle(member, set(component), edges)
            i = circle.index(min(circle[:-1]))
            key = tuple(circle[i:-1] + circle[:i])
            if key not in seen:
                seen.add(key)
                circles.append(circle)
        groups.append((component, circles))
    return groups


def test_cycle_finder_finds_cycles():
    class Toy:
        modules = {"a", "b", "c", "d", "e"}
        _edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"d", "a"}, "e": set()}

        def find_modules_directly_imported_by(self, m):
            return self._edges[m]

    assert find_cycles(Toy()) == [(["a", "b", "c"], [["a", "b", "c", "a"]]), (["d"], [["d", "d"]])]


def test_no_import_cycles_between_modules(graph):
    groups = find_cycles(graph)
    report = []
    for members, circles in groups:
        report.append(f"{len(members)} module(s) in one circle: {', '.join(members)}")
        for circle in circles:
            report.append("  " + " -> ".join(circle))
            report.extend(f"      {_where(graph, a, b)}" for a, b in zip(circle, circle[1:]))
    assert not groups, "import circles between massol modules (lazy imports count):\n" + "\n".join(report)


def test_core_is_pure_maths(graph_with_externals):
    """massol.core reaches none of the heavy or I/O packages, directly or through other modules."""
    g = graph_with_externals
    core = sorted(m for m in g.modules if m == CORE or m.startswith(CORE + "."))
    assert core, f"no {CORE} modules found"
    found = []
    for name in NOT_IN_CORE:
        if name not in g.modules:
            continue  # nothing in massol imports it at all
        chains = [c for c in (g.find_shortest_chain(importer=m, imported=name) for m in core) if c]
        if chains:
            chain = min(chains, key=len)
            found.append(" -> ".join(chain) + "".join(f"\n    {_where(g, a, b)}" for a, b in zip(chain, chain[1:])))
    assert not found, f"{CORE} must not import {', '.join(NOT_IN_CORE)}:\n" + "\n".join(found)
