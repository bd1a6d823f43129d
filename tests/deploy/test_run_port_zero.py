"""``--endpoint tcp/127.0.0.1:0``: the launcher picks a free port, prints it and gives it to
every node, in lockstep and in realtime."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from bus.session import free_port
from deploy.cli import main as cli
from deploy.exitcodes import ExitCode


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_port_zero_runs_on_a_picked_port(mode: str, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / mode
    prefix = f"test/port0/{free_port()}"
    rc = cli(["run", "no_fault", "--mode", mode, "--endpoint", "tcp/127.0.0.1:0",
              "--prefix", prefix, "--duration", "0.5", "--nodes", "plant,lane_A,lane_B",
              "--priority", "normal", "--no-plots", "--out", str(out)])
    printed = capsys.readouterr()
    assert rc == ExitCode.OK, printed.out + printed.err
    found = re.search(rf"rig {prefix} on tcp/127\.0\.0\.1:(\d+)", printed.out)
    assert found, printed.out
    port = int(found[1])
    assert port != 0
    dist = json.loads((out / "summary.json").read_text())["distributed"]
    assert dist["endpoint"] == f"tcp/127.0.0.1:{port}"
    assert dist["completed"] and dist["node_deaths"] == []
    assert dist["frames"] == 51  # every node joined the launcher's port and the plant ran
    # the two counts the launcher prints agree, and say where every message went
    written = re.search(r"writing the JSON recording \((\d+) messages\)", printed.out)
    said = re.search(r"\((\d+) messages recorded: (\d+) in the outputs, (\d+) node reports\)",
                     printed.out)
    assert written and said, printed.out
    assert written[1] == said[1] and int(said[2]) == dist["messages"]
    assert int(said[2]) + int(said[3]) == int(said[1]) and int(said[3]) == 3  # one per node


def test_port_zero_is_said_even_when_quiet(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "quiet"
    rc = cli(["run", "no_fault", "--mode", "lockstep", "--endpoint", "tcp/127.0.0.1:0",
              "--prefix", f"test/port0q/{free_port()}", "--duration", "0.2",
              "--nodes", "plant,lane_A", "--no-plots", "--quiet", "--out", str(out)])
    printed = capsys.readouterr()
    assert rc == ExitCode.OK, printed.err
    found = re.fullmatch(r"endpoint tcp/127\.0\.0\.1:(\d+) \(a free port for "
                         r"tcp/127\.0\.0\.1:0\)\n", printed.err)
    assert found and int(found[1]) != 0, printed.err
    assert printed.out == ""
