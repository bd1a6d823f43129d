"""Loading frozen-dataclass configuration from TOML with validation.

``load_dataclass(cls, table, path)`` builds ``cls`` from a TOML table with
:func:`msgspec.convert` (strict: the declared types, ``Literal`` sets, nested dataclasses,
tuples, lists and maps; a dataclass's ``__post_init__`` runs its own checks), the machinery
that decodes the bus messages. What convert does not check, unknown keys and NaN or infinite
numbers, is checked before. Errors are :class:`bus.errors.ConfigError`, which name the file,
the dotted field and what was expected.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import msgspec

from bus.errors import ConfigError

T = TypeVar("T")


def read_toml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(str(p), "<file>", "an existing TOML file", "not found") from None
    except IsADirectoryError:
        raise ConfigError(str(p), "<file>", "a TOML file", "a directory") from None
    except OSError as exc:
        raise ConfigError(str(p), "<file>", "a readable TOML file", exc.strerror) from None
    except UnicodeDecodeError:
        raise ConfigError(str(p), "<file>", "UTF-8 text", "undecodable bytes") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), "<file>", "valid TOML", str(exc)) from None


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _options(tp: Any) -> tuple[Any, ...]:
    """The alternatives of a union (``X | None``), or ``tp`` alone."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return tuple(a for a in typing.get_args(tp) if a is not type(None))
    return (tp,)


def _check(tp: Any, value: Any, path: str, where: str) -> None:
    """Unknown keys of dataclass tables and non-finite numbers in float fields."""
    for option in _options(tp):
        if dataclasses.is_dataclass(option) and isinstance(value, dict):
            hints = typing.get_type_hints(option)
            for key, item in value.items():
                if key not in hints or key.startswith("_"):
                    raise ConfigError(path, _join(where, str(key)),
                                      "one of " + ", ".join(sorted(hints)), "unknown field")
                _check(hints[key], item, path, _join(where, key))
        elif option is float and isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(path, where, "a finite number", value)
        elif typing.get_origin(option) in (tuple, list) and isinstance(value, list):
            args = typing.get_args(option)
            for i, item in enumerate(value):
                inner = args[0] if len(args) != len(value) or Ellipsis in args else args[i]
                _check(inner, item, path, f"{where}[{i}]")
        elif typing.get_origin(option) is dict and isinstance(value, dict):
            inner = typing.get_args(option)[1]
            for key, item in value.items():
                _check(inner, item, path, _join(where, str(key)))


_STEP = re.compile(r"\.(\w+)|\[(\d+)\]|\[\.\.\.\]")
_WORDS = {"int": "an integer", "float": "a number", "str": "a string", "bool": "true or false",
          "array": "an array", "object": "a table"}


def _at(tp: Any, value: Any, steps: str) -> tuple[Any, Any, str]:
    """The declared type, the given value and the dotted field at a msgspec error path
    (``$.inner.gain``; ``$.signals[...]``, a map value, is found by converting each)."""
    where = ""
    for name, index in (s.groups() for s in _STEP.finditer(steps)):
        tp = next((o for o in _options(tp) if dataclasses.is_dataclass(o)), _options(tp)[0])
        if name is not None:
            tp = typing.get_type_hints(tp).get(name, Any) if dataclasses.is_dataclass(tp) \
                else Any
            value = value.get(name) if isinstance(value, dict) else None
            where = _join(where, name)
            continue
        args = typing.get_args(tp)
        tp = args[-1] if args else Any
        if index is not None:
            value = value[int(index)] if isinstance(value, list) and int(index) < len(value) \
                else None
            where += f"[{index}]"
            continue
        key = next((k for k, v in value.items() if not _converts(v, tp)), None) \
            if isinstance(value, dict) else None
        value = None if key is None else value[key]
        where = _join(where, str(key) if key is not None else "[...]")
    return tp, value, where


def _converts(value: Any, tp: Any) -> bool:
    try:
        msgspec.convert(value, tp, strict=True)
    except msgspec.ValidationError:
        return False
    return True


def _error(text: str, cls: type, table: Any, path: str, prefix: str) -> ConfigError:
    """The one-line :class:`ConfigError` for one msgspec validation error."""
    message, _, at = text.partition(" - at `")
    tp, got, steps = _at(cls, table, at.rstrip("`").removeprefix("$"))
    where = _join(prefix, steps)
    missing = re.match(r"Object missing required field `(\w+)`", message)
    if missing:
        name = missing.group(1)
        hint = typing.get_type_hints(tp).get(name, "") if dataclasses.is_dataclass(tp) else ""
        return ConfigError(path, _join(where, name), f"a value ({hint})", "missing")
    if message.startswith("Invalid enum value"):
        args = typing.get_args(_options(tp)[0])
        return ConfigError(path, where, "one of " + ", ".join(map(repr, args)), got)
    expected = re.match(r"Expected `([^`]+)`", message)
    if expected:
        words = [_WORDS.get(w.strip(), w.strip()) for w in expected.group(1).split("|")]
        dc = next((o for o in _options(tp) if dataclasses.is_dataclass(o)), None)
        if dc is not None and "a table" in words:
            words[words.index("a table")] = f"a table ({dc.__name__})"
        return ConfigError(path, where, " or ".join(dict.fromkeys(words)), got)
    return ConfigError(path, where or "<table>", message)  # a __post_init__ check


def load_dataclass(cls: type[T], table: dict[str, Any], path: str, prefix: str = "") -> T:
    """Build dataclass ``cls`` from ``table``; unknown keys and missing fields are errors."""
    _check(cls, table, path, prefix)
    try:
        return msgspec.convert(table, cls, strict=True)
    except msgspec.ValidationError as exc:
        raise _error(str(exc), cls, table, path, prefix) from None
