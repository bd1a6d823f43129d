"""Errors a user can fix: printed as one line and exit code 2, never a traceback."""

from __future__ import annotations


class UserError(Exception):
    """Bad input from the user: a file, a field, a command-line argument."""


class ConfigError(UserError):
    """A configuration or scenario file is invalid.

    The message names the file, the field and what was expected.
    """

    def __init__(self, path: str, field: str, expected: str, got: object = None) -> None:
        self.path, self.field, self.expected, self.got = path, field, expected, got
        msg = f"{path}: field '{field}': expected {expected}"
        if got is not None:
            msg += f", got {got!r}"
        super().__init__(msg)
