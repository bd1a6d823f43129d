"""Shared test set-up."""

from __future__ import annotations

import os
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
