"""bus.config: TOML files to frozen dataclasses, with errors that name file, field, expectation."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from bus.config import load_dataclass, read_toml
from bus.errors import ConfigError


@dataclass(frozen=True)
class Inner:
    gain: float
    mode: Literal["normal", "conservative"] = "normal"


@dataclass(frozen=True)
class Outer:
    name: str
    count: int
    inner: Inner
    levels: tuple[float, ...] = ()
    tags: dict[str, float] = field(default_factory=dict)


def test_a_valid_table_builds_nested_frozen_dataclasses() -> None:
    got = load_dataclass(
        Outer,
        {"name": "x", "count": 3, "inner": {"gain": 2}, "levels": [1, 2.5], "tags": {"a": 1}},
        "f.toml",
    )
    assert got == Outer("x", 3, Inner(2.0), (1.0, 2.5), {"a": 1.0})
    assert isinstance(got.inner.gain, float)


@pytest.mark.parametrize(
    ("table", "field_name", "expected"),
    [
        ({"count": 1, "inner": {"gain": 1.0}}, "name", "a value"),
        ({"name": "x", "count": 1.5, "inner": {"gain": 1.0}}, "count", "an integer"),
        ({"name": "x", "count": True, "inner": {"gain": 1.0}}, "count", "an integer"),
        ({"name": "x", "count": 1, "inner": {"gain": float("nan")}}, "inner.gain", "finite"),
        ({"name": "x", "count": 1, "inner": {"gain": "fast"}}, "inner.gain", "a number"),
        ({"name": "x", "count": 1, "inner": {"gain": 1.0, "mode": "fast"}}, "inner.mode",
         "one of"),
        ({"name": "x", "count": 1, "inner": {"gain": 1.0}, "extra": 1}, "extra", "one of"),
        ({"name": "x", "count": 1, "inner": {"gain": 1.0}, "levels": [1, "a"]}, "levels[1]",
         "a number"),
    ],
)
def test_each_bad_field_is_named_with_what_was_expected(
    table: dict, field_name: str, expected: str
) -> None:
    with pytest.raises(ConfigError) as err:
        load_dataclass(Outer, table, "cfg.toml")
    msg = str(err.value)
    assert msg.startswith("cfg.toml: field '" + field_name + "'"), msg
    assert expected in msg


def test_read_toml_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        read_toml(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="a directory"):
        read_toml(tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text("a = [1,\n")
    with pytest.raises(ConfigError, match="valid TOML"):
        read_toml(bad)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"a = '\xff\xfe'\n")
    with pytest.raises(ConfigError) as err:
        read_toml(binary)
    assert str(binary) in str(err.value)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their mode")
def test_unreadable_file(tmp_path: Path) -> None:
    f = tmp_path / "locked.toml"
    f.write_text("a = 1\n")
    f.chmod(0)
    with pytest.raises(ConfigError, match="readable"):
        read_toml(f)
