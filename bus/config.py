"""Loading frozen-dataclass configuration from TOML with validation.

``load_dataclass(cls, table, path)`` builds ``cls`` from a TOML table, checking that every
field is present (or has a default), has the declared type, and is finite; nested dataclasses,
tuples and lists of dataclasses are followed. Errors are :class:`bus.errors.ConfigError`, which
name the file, the dotted field and what was expected.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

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


def _check_scalar(tp: Any, value: Any, path: str, where: str) -> Any:
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(path, where, "a number", value)
        if not math.isfinite(value):
            raise ConfigError(path, where, "a finite number", value)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, where, "an integer", value)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, where, "true or false", value)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(path, where, "a string", value)
        return value
    return value


def _convert(tp: Any, value: Any, path: str, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(path, where, f"a table ({tp.__name__})", value)
        return load_dataclass(tp, value, path, prefix=where)
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(path, where, "one of " + ", ".join(map(repr, args)), value)
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(a, value, path, where)
            except ConfigError as exc:
                errors.append(exc.expected)
        raise ConfigError(path, where, " or ".join(errors), value)
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise ConfigError(path, where, "an array", value)
        inner = args[0] if args else Any
        items = [_convert(inner, v, path, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(path, where, "a table", value)
        vt = args[1] if len(args) == 2 else Any
        return {k: _convert(vt, v, path, f"{where}.{k}") for k, v in value.items()}
    return _check_scalar(tp, value, path, where)


def load_dataclass(cls: type[T], table: dict[str, Any], path: str, prefix: str = "") -> T:
    """Build dataclass ``cls`` from ``table``; unknown keys and missing fields are errors."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for key in table:
        if key not in fields:
            where = f"{prefix}.{key}" if prefix else key
            raise ConfigError(path, where, "one of " + ", ".join(sorted(fields)), "unknown field")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        where = f"{prefix}.{name}" if prefix else name
        if name not in table:
            has_default = f.default is not dataclasses.MISSING
            if has_default or f.default_factory is not dataclasses.MISSING:
                continue
            raise ConfigError(path, where, f"a value ({hints[name]})", "missing")
        kwargs[name] = _convert(hints[name], table[name], path, where)
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ConfigError(path, prefix or "<table>", str(exc)) from None
