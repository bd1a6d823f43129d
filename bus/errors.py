"""Errors a user can fix: printed as one line and exit code 2, never a traceback."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class UserError(Exception):
    """Bad input from the user: a file, a field, a command-line argument."""


class ConfigError(UserError):
    """A configuration or scenario file is invalid.

    The message names the file, the field and what was expected.
    """

    def __init__(self, path: str, field: str, expected: str, got: object = None,
                 hint: str = "") -> None:
        self.path, self.field, self.expected, self.got = path, field, expected, got
        msg = f"{path}: field '{field}': expected {expected}"
        if got is not None:
            msg += f", got {got!r}"
        super().__init__(msg + hint)


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """``"; did you mean 'no_fault'?"`` for the closest of ``choices`` (difflib), else ``""``:
    to append to an "unknown name" message."""
    by_lower = {c.lower(): c for c in choices}  # lane_a -> lane_A before lane_B
    close = difflib.get_close_matches(name.lower(), list(by_lower), n=1, cutoff=0.6)
    return f"; did you mean {by_lower[close[0]]!r}?" if close else ""
