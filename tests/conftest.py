"""Shared test set-up."""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def subprocesses_import_this_tree() -> Iterator[None]:
    """Processes the tests start (nodes, launchers, ``duallane`` itself) import the tree
    under test: its root goes first on ``PYTHONPATH``. Without it, a run from a second
    checkout of the project (a git worktree) would start processes that import whichever
    checkout the environment's editable install points at."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PYTHONPATH", str(ROOT), prepend=os.pathsep)
        yield


# What makes a test module an integration test: it starts processes, opens zenoh sessions,
# builds network namespaces or runs a rig over zenoh (lockstep, realtime, TLS). Read from the
# module's text, so that a new test file is classed without a list to keep.
INTEGRATION = re.compile(r"\bsubprocess\b|\bPopen\b|run_distributed|DistributedOptions|"
                         r"open_session|free_port|netns|NetnsRig|secure|[\"'](lockstep|realtime)[\"']")
_KIND: dict[Path, str] = {}


def test_kind(path: Path) -> str:
    """``"integration"`` or ``"unit"`` for the test module at ``path``."""
    if path not in _KIND:
        text = path.read_text(encoding="utf-8", errors="replace")
        _KIND[path] = "integration" if INTEGRATION.search(text) else "unit"
    return _KIND[path]


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        item.add_marker(test_kind(Path(str(item.fspath))))
