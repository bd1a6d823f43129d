"""Which nodes a run has: the full rig by default in every mode, a part of it only when
``--nodes`` names it, and a clear usage error for a list that cannot run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bus.signals import NODES
from deploy.cli import build_parser
from deploy.cli import main as cli
from deploy.cli.node import _parse_nodes
from deploy.outputs.files import load_timeseries
from deploy.rig.options import RunOptions


def _events(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


def test_the_default_run_detects_the_hard_fault(tmp_path: Path) -> None:
    """``duallane run single_channel_hard``, no flag: the CDP bias injected on channel 1 at
    30 s is isolated and control moves to lane B."""
    out = tmp_path / "run"
    assert cli(["run", "single_channel_hard", "--duration", "30.2", "--out", str(out),
                "--no-plots", "--quiet"]) == 0
    assert json.loads((out / "summary.json").read_text())["nodes"] == list(NODES)
    events = _events(out)
    injected = [e["k"] for e in events if e["kind"] == "fault_injected"]
    assert injected == [3000]
    isolated = [e for e in events if e["kind"] == "fault_isolated"]
    assert [(e["detail"]["signal"], e["detail"]["channel"]) for e in isolated] == [("p3", 1)]
    assert isolated[0]["k"] >= 3000
    switched = [e["detail"] for e in events if e["kind"] == "lane_switched"]
    assert [(d["frm"], d["to"]) for d in switched] == [("A", "B")]


def test_a_partial_rig_is_what_nodes_names(tmp_path: Path) -> None:
    out = tmp_path / "part"
    assert cli(["run", "single_channel_hard", "--duration", "0.2", "--out", str(out),
                "--nodes", "lane_B,plant", "--no-plots", "--quiet"]) == 0
    assert json.loads((out / "summary.json").read_text())["nodes"] == ["plant", "lane_B"]
    keys = set(load_timeseries(out / "timeseries.npz"))
    assert "lane/B/command" in keys and "lane/A/command" not in keys
    assert not {"virtual/estimate", "supervisor/assignment"} & keys


@pytest.mark.parametrize("nodes, why", [
    ("plant,lane_C", "unknown lane_C"),
    ("lane_A,lane_B", "the plant and at least one lane"),
    ("plant,virtual_sensor,supervisor", "the plant and at least one lane"),
    ("", "the plant and at least one lane"),
])
@pytest.mark.parametrize("command", [["run", "single_channel_hard"], ["demo"]])
def test_a_list_that_cannot_run_is_a_usage_error(
        command: list[str], nodes: str, why: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        cli([*command, "--nodes", nodes, "--out", "/nonexistent/never"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "argument --nodes" in err and why in err


@pytest.mark.parametrize("flags, nodes", [
    ([], NODES),
    (["--full"], NODES),  # the old spelling of the default still works
    (["--nodes", "plant,lane_A,lane_B"], ("plant", "lane_A", "lane_B")),
    (["--nodes", "plant,lane_A", "--with-supervisor"], ("plant", "lane_A", "supervisor")),
])
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_the_multi_process_modes_get_the_same_nodes(mode: str, flags: list[str],
                                                    nodes: tuple[str, ...]) -> None:
    argv = ["run", "single_channel_hard", "--mode", mode, *flags]
    args = build_parser(argv).parse_args(argv)
    opts = RunOptions.from_args(args, "single_channel_hard")
    assert opts.nodes == nodes


def test_a_node_started_by_hand_joins_the_full_rig_unless_told() -> None:
    assert _parse_nodes(None, "lane_A") == NODES
    # one node with outside tools (docs/interfaces.md) is no rig, and is allowed
    assert _parse_nodes("plant", "plant") == ("plant",)
