"""Key strings are spelled once, in bus/keys.py: every other module of the project names a key
through :class:`bus.keys.Keys` (a rig's full keys) or :data:`bus.keys.REL` (relative to the
prefix). Docstrings and messages may name keys; code may not spell one."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("bus", "plant", "lanes", "virtual_sensor", "supervisor", "deploy", "instruments",
            "scenarios")
# a key, or the head of one an f-string completes; prose that names a key (an error message
# "inject/fault: ...", a help text) or a file path (supervisor/thresholds.toml) is no key
KEY = re.compile(r"(plant|lane|virtual|supervisor|inject|alive)/[A-Za-z0-9_/*]*")


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
        else:
            continue
        for stmt in body:  # the docstring and attribute docstrings (a bare string statement)
            if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
                ids.add(id(stmt.value))
    return ids


def key_literals(path: Path) -> list[str]:
    """``file:line: text`` of every string constant (f-string parts too) in ``path`` that
    spells a bus key, docstrings left out."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _docstrings(tree)
    found = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                and id(node) not in skip and KEY.fullmatch(node.value)):
            found.append(f"{path.name}:{node.lineno}: {node.value!r}")
    return found


def test_the_checker_finds_a_key_literal(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text('"""Reads "plant/truth" (a docstring: allowed)."""\n'
                     'KEY = "plant/truth"\nNAME = f"lane/{1}/command"\n', encoding="utf-8")
    found = key_literals(probe)
    assert [f.split(": ", 1)[1] for f in found] == ["'plant/truth'", "'lane/'"]


def test_key_literals_appear_only_in_bus_keys() -> None:
    found = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            if path != ROOT / "bus" / "keys.py":
                found += [f"{path.parent.relative_to(ROOT)}/{f}" for f in key_literals(path)]
    assert found == []
