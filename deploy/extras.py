"""Optional extras: which ``pip install 'duallane[EXTRA]'`` brings a missing import.

The default commands (runs, recordings, plots, progress) need only the core dependencies of
``pyproject.toml``. What an extra brings is imported where it is used; when it is missing the
command ends with one line naming the extra (:func:`require`, and :func:`missing_extra` for the
CLI's last resort), never a traceback.
"""

from __future__ import annotations

import importlib
import types

from bus.errors import UserError

EXTRA_OF: dict[str, str] = {
    "pyarrow": "parquet",
    "foxglove": "foxglove",
    "distributed": "cluster",
    "dask": "cluster",
    "hypothesis": "test",
    "jsonschema": "test",
    "websockets": "test",
    "zenoh_cli": "test",
    "pytest": "test",
}
"""Top-level module -> the extra of ``pyproject.toml`` that installs it."""


class MissingExtra(UserError):
    """An optional dependency is not installed (exit code 2, one line)."""


def message(module: str, what: str | None = None) -> str:
    """``"<what> needs <module>: pip install 'duallane[<extra>]'"``."""
    top = module.split(".")[0]
    extra = EXTRA_OF.get(top, "all")
    return f"{what or 'this command'} needs {top}: install duallane[{extra}] " \
           f"(pip install 'duallane[{extra}]')"


def require(module: str, what: str) -> types.ModuleType:
    """Import ``module``; when it (or what it imports) is missing, a :class:`MissingExtra`
    naming the extra."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise MissingExtra(message(exc.name or module, what)) from None


def missing_extra(exc: ModuleNotFoundError) -> MissingExtra | None:
    """The one-line error for an optional module missing at any depth; None when the module
    is not one an extra brings (a real bug: let it surface)."""
    top = (exc.name or "").split(".")[0]
    return MissingExtra(message(top)) if top in EXTRA_OF else None
