"""Each benchmark's quick mode runs the multi-process rig and reports (not the numbers)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from deploy.cli import main as duallane


def _bench(tmp_path: Path, name: str, *extra: str) -> dict:
    out = tmp_path / f"{name}.json"
    assert duallane(["bench", name, "--quick", "--out", str(out), *extra]) == 0
    return json.loads(out.read_text())


def test_latency_quick_reports_the_loop_and_the_ping_pong(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    res = _bench(tmp_path, "latency")
    assert res["rig"]["frames"] == 201  # 2 s at 100 Hz, frame 0 included
    lat = res["rig"]["latency_ms"]
    assert lat["n"] > 0 and lat["p50"] <= lat["p99"] <= lat["p99_9"] <= lat["max"]
    pp = res["ping_pong"]
    assert pp["round_trips"] + pp["lost"] == 100 and pp["payload_bytes"] > 100
    assert res["ratio_rig_p50_to_rtt_p50"] > 0
    text = capsys.readouterr().out
    assert "sensor -> command  p50" in text and "zenoh ping-pong RTT" in text


def test_switching_quick_reports_each_step_of_the_chain(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from supervisor.config import load_thresholds

    res = _bench(tmp_path, "switching", "--mode", "lockstep")
    (trial,) = res["trials"]
    # the fault comes 2 s after the supervisor's settling time, at 100 Hz
    assert trial["exit_code"] == 0
    assert trial["onset_frame"] == round((load_thresholds().settle_s + 2.0) * 100)
    # lockstep is deterministic: the hard fault on lane A's channel moves control to lane B
    assert trial["switched"] and trial["reason"].startswith("hard fault on channel 1")
    assert trial["confirmation_ms"] <= trial["total_ms"]
    assert trial["switching_ms"] <= trial["total_ms"]
    assert res["summary"]["within_critical_time"] in (0, 1)
    assert "onset -> lane B applied (sim)" in capsys.readouterr().out


def test_throughput_quick_reports_both_modes_and_a_profile(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    res = _bench(tmp_path, "throughput", "--top", "5")
    assert res["inprocess"]["frames"] == 101 and res["lockstep"]["frames"] == 101
    for mode in ("inprocess", "lockstep"):
        assert res[mode]["frames_per_s"] > 0 and res[mode]["realtime_factor"] > 0
    assert len(res["inprocess"]["profile_top"]) == 5
    assert "cProfile of the in-process rig" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [["latency", "--rate", "0"], ["switching", "--trials", "0"],
                                  ["throughput", "--duration", "-1"]])
def test_bad_arguments_exit_2(argv: list[str]) -> None:
    assert duallane(["bench", *argv]) == 2
