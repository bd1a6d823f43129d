"""The command line itself: every sub-command's help, ``--version``, the exit codes."""

from __future__ import annotations

import argparse
import importlib.metadata
import re
import sys
import types
from pathlib import Path

import pytest

from bus.errors import ConfigError, UserError
from bus.session import free_port
from deploy.cli import COMMANDS, build_parser, main
from deploy.exitcodes import ExitCode, RigUnreachable

DOCS = Path(__file__).resolve().parents[2] / "docs" / "running.md"


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...]) -> list[tuple[str, ...]]:
    found = [path]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                found += _walk(sub, (*path, name))
    return found


def _command_paths() -> list[tuple[str, ...]]:
    paths: list[tuple[str, ...]] = [()]
    for name in COMMANDS:
        parser = build_parser([name])  # configures only the command named
        (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        paths += _walk(sub.choices[name], (name,))
    return paths


PATHS = _command_paths()


def test_the_walk_reaches_nested_commands() -> None:
    assert ("inject", "fault") in PATHS and ("bench", "latency") in PATHS
    assert {p[0] for p in PATHS if p} == set(COMMANDS)


@pytest.mark.parametrize("path", PATHS, ids=lambda p: " ".join(p) or "duallane")
def test_every_help_exits_0(path: tuple[str, ...], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main([*path, "--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(" ".join(("usage: duallane", *path)))


def test_version_comes_from_the_package_metadata(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out == f"duallane {importlib.metadata.version('duallane')}\n"


def test_exit_codes_are_distinct_and_documented() -> None:
    assert len({int(c) for c in ExitCode}) == len(ExitCode)
    assert ExitCode.USAGE == 2 and ExitCode.INTERRUPTED == 130  # argparse's, the shell's
    text = DOCS.read_text(encoding="utf-8").split("## Exit codes", 1)[1].split("\n## ", 1)[0]
    rows = dict(re.findall(r"^\| (\d+) \| `(\w+)` \|", text, flags=re.M))
    assert rows == {str(int(c)): c.name for c in ExitCode}


def _fake_command(monkeypatch: pytest.MonkeyPatch, outcome: object) -> None:
    """A ``duallane fake`` command that raises or returns ``outcome``."""
    mod = types.ModuleType("fake_command")

    def run(args: argparse.Namespace) -> object:
        if isinstance(outcome, BaseException):
            raise outcome
        return outcome

    mod.configure = lambda parser: None  # type: ignore[attr-defined]
    mod.main = run  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "fake_command", mod)
    monkeypatch.setitem(COMMANDS, "fake", ("fake_command", "a stand-in"))


@pytest.mark.parametrize(("outcome", "code"), [
    (None, ExitCode.OK),
    (ExitCode.REJECTED, ExitCode.REJECTED),
    (UserError("--x: expected y"), ExitCode.USAGE),
    (ConfigError("f.toml", "seed", "an integer >= 0", -1), ExitCode.USAGE),
    (RigUnreachable("no rig at p"), ExitCode.UNREACHABLE),
    (KeyboardInterrupt(), ExitCode.INTERRUPTED),
])
def test_main_maps_each_outcome_to_its_code(outcome: object, code: ExitCode,
                                            monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    _fake_command(monkeypatch, outcome)
    assert main(["fake"]) == code
    err = capsys.readouterr().err
    assert len(err.splitlines()) == (0 if code in (ExitCode.OK, ExitCode.REJECTED) else 1)


def test_a_usage_error_is_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["run", "no_fault", "--mode", "fast"])
    assert stop.value.code == ExitCode.USAGE
    assert main(["run", "no_fault", "--duration", "-1"]) == ExitCode.USAGE


def test_no_rig_is_unreachable(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["inject", "load", "--frac", "0.5", "--timeout-s", "0.5",
            "--endpoint", f"tcp/127.0.0.1:{free_port()}"]
    assert main(argv) == ExitCode.UNREACHABLE
    assert "no rig" in capsys.readouterr().err


def test_a_plant_that_fails_is_a_run_failure(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    from test_launcher_process import _opts

    from deploy.rig.launcher import run_distributed

    monkeypatch.setenv("STUB_DIE", "plant")  # the stand-in plant exits 3 before frame 0
    assert run_distributed(_opts(tmp_path)) == ExitCode.RUN_FAILED
