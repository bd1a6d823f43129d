"""The composition root: build and run the rig (one :func:`run` for every mode), streams,
outputs, the outside tools and the command line.

``deploy.run(scenario, RunOptions(...)) -> RunResult`` (:mod:`deploy.rig.run`) is imported on
first use, so that the tools and the command line that need none of the rig load none of it.
"""

from __future__ import annotations

from typing import Any

_ONE_RUN = {"run": "deploy.rig.run", "RunResult": "deploy.rig.run",
            "RunOptions": "deploy.rig.options"}


def __getattr__(name: str) -> Any:
    if name in _ONE_RUN:
        import importlib

        return getattr(importlib.import_module(_ONE_RUN[name]), name)
    raise AttributeError(f"module 'deploy' has no attribute {name!r}")
