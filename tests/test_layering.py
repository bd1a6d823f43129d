"""The layering of the README's "Layout" table holds: the import-linter contracts of
pyproject.toml pass, and no two top-level packages import each other."""

from __future__ import annotations

import subprocess
import sys
from itertools import permutations
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bus", "plant", "lanes", "virtual_sensor", "supervisor", "deploy", "instruments",
            "scenarios")


def test_lint_imports_keeps_every_contract() -> None:
    pytest.importorskip("importlinter", reason="import-linter missing: pip install duallane[test]")
    lint = Path(sys.executable).with_name("lint-imports")
    done = subprocess.run([str(lint)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "0 broken" in done.stdout


def test_no_two_top_level_packages_import_each_other() -> None:
    grimp = pytest.importorskip("grimp", reason="grimp missing: pip install duallane[test]")
    graph = grimp.build_graph(*PACKAGES)
    mutual = {
        frozenset((a, b)) for a, b in permutations(PACKAGES, 2)
        if graph.direct_import_exists(importer=a, imported=b, as_packages=True)
        and graph.direct_import_exists(importer=b, imported=a, as_packages=True)
    }
    # the instruments (studies among them) drive deploy; deploy never imports them
    assert mutual == set()


def import_circles(graph: object, modules: set[str]) -> list[list[str]]:
    """The strongly connected sets of more than one module of the import graph (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.find_modules_directly_imported_by(v):  # type: ignore[attr-defined]
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                circles.append(sorted(part))

    for m in sorted(modules):
        if m not in index:
            visit(m)
    return circles


def test_the_circle_finder_finds_one() -> None:
    imports = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}

    class Graph:
        def find_modules_directly_imported_by(self, m: str) -> set[str]:
            return imports.get(m, set())

    assert import_circles(Graph(), {"a", "b", "c", "d"}) == [["a", "b", "c"]]


def test_no_import_circle_between_modules() -> None:
    grimp = pytest.importorskip("grimp", reason="grimp missing: pip install duallane[test]")
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    graph = grimp.build_graph(*PACKAGES)
    assert import_circles(graph, set(graph.modules)) == []
