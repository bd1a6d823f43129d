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
