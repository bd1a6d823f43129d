"""A degraded run says so: lanes lost, critical time missed and the host overloading the rig
are each one warning line and an exit code, the most severe winning (deploy/runreport.py)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from deploy.cli import main as cli
from deploy.cli.run import report_run
from deploy.exitcodes import ExitCode
from deploy.runreport import exit_code, problems_of, warning_lines

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def _summary(*, mode: str = "realtime", lost: bool = False, missed: bool = False,
             episodes: int = 0, died: bool = False) -> dict[str, Any]:
    fault = {"signal": "p3", "channel": "1", "kind": "bias", "onset_k": 3000,
             "critical_time_s": 0.1, "applied_s": None if missed else 0.04,
             "fits_critical_time": not missed}
    soft = {"signal": "t5", "channel": "both", "kind": "drift", "onset_k": 100,
            "applied_s": None, "fits_critical_time": None}  # not hard: no critical time
    return {
        "mode": mode,
        "event_counts": {"supervisor_started": 1, **({"no_healthy_lane": 1} if lost else {})},
        "fault_timing": {"faults": [soft, fault],
                         "lane_faults": [{"lane": "A", "fault": "invalid"},
                                         {"lane": "B", "fault": "invalid"}] if lost else []},
        "distributed": {"node_deaths": [{"node": "lane_A", "returncode": -9}] if died else [],
                        "rig_timing": {"rig_overloaded_episodes": episodes,
                                       "rig_marked_frames": 40 * episodes,
                                       "rig_late_frames": 12 * episodes}},
    }


def _kinds(summary: dict[str, Any], events: list[dict[str, Any]] | None = None) -> list[str]:
    return [p.kind for p in problems_of(summary, events or [])]


def test_a_healthy_run_has_no_problem_and_exits_0() -> None:
    s = _summary()
    assert problems_of(s) == [] and exit_code(ExitCode.OK, []) == ExitCode.OK


@pytest.mark.parametrize("flags, kind, code", [
    ({"lost": True}, "lanes_lost", ExitCode.LANES_LOST),
    ({"missed": True}, "critical_time_missed", ExitCode.CRITICAL_TIME_MISSED),
    ({"episodes": 2}, "rig_overloaded", ExitCode.RIG_OVERLOADED),
])
def test_each_problem_alone_is_one_warning_and_its_code(flags: dict[str, Any], kind: str,
                                                        code: ExitCode) -> None:
    problems = problems_of(_summary(**flags))
    assert [p.kind for p in problems] == [kind]
    assert exit_code(ExitCode.OK, problems) == code
    lines = warning_lines("run", problems)
    assert len(lines) == 1 and "\n" not in lines[0]
    assert lines[0].startswith("duallane run: warning: ") and f"exit code {int(code)}" in lines[0]


def test_the_lanes_loss_is_dated_from_its_event_and_names_the_lane_faults() -> None:
    events = [{"kind": "lane_fault", "t": 9.0}, {"kind": "no_healthy_lane", "t": 10.25}]
    (p,) = problems_of(_summary(lost=True), events)
    assert "no healthy lane from 10.25 s" in p.message
    assert "A (invalid), B (invalid)" in p.message
    # the event alone (a summary without its count) is enough
    assert _kinds({"mode": "lockstep"}, events) == ["lanes_lost"]


def test_a_missed_critical_time_says_which_fault_and_how_late() -> None:
    s = _summary(missed=True)
    (p,) = problems_of(s)
    assert "p3/1 bias at k=3000 never applied" in p.message and "(100 ms)" in p.message
    s["fault_timing"]["faults"][1].update(applied_s=2.2)
    assert "applied after 2200 ms" in problems_of(s)[0].message


def test_overload_counts_only_for_a_realtime_run() -> None:
    for mode in ("inprocess", "lockstep"):
        assert _kinds(_summary(mode=mode, episodes=3)) == []
    # the episode count from the events, when the supervisor wrote no report
    s = {"mode": "realtime", "event_counts": {"rig_overloaded": 1}}
    assert _kinds(s) == ["rig_overloaded"]


@pytest.mark.parametrize("flags, rc, code", [
    ({"lost": True, "missed": True, "episodes": 1}, ExitCode.OK, ExitCode.LANES_LOST),
    ({"lost": True, "died": True}, ExitCode.NODE_DIED, ExitCode.LANES_LOST),
    ({"died": True, "missed": True, "episodes": 1}, ExitCode.NODE_DIED, ExitCode.NODE_DIED),
    ({"missed": True, "episodes": 1}, ExitCode.OK, ExitCode.CRITICAL_TIME_MISSED),
    ({"lost": True, "episodes": 1}, ExitCode.RUN_FAILED, ExitCode.RUN_FAILED),
    ({"missed": True}, ExitCode.INTERRUPTED, ExitCode.INTERRUPTED),
])
def test_the_most_severe_wins_and_an_incomplete_run_keeps_its_code(
        flags: dict[str, Any], rc: ExitCode, code: ExitCode) -> None:
    problems = problems_of(_summary(**flags))
    assert exit_code(rc, problems) == code


def test_every_problem_is_warned_but_a_node_death_only_once() -> None:
    problems = problems_of(_summary(lost=True, missed=True, episodes=1, died=True))
    assert [p.kind for p in problems] == ["lanes_lost", "node_died", "critical_time_missed",
                                          "rig_overloaded"]
    lines = warning_lines("demo", problems)  # the launcher said which nodes died already
    assert len(lines) == 3 and not any("nodes died" in line for line in lines)


@pytest.fixture(scope="module")
def late_switch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """single_channel_hard in process, cut to just after its hard fault at 30 s, with a
    critical time (10 ms) shorter than its decision takes to apply (two or more frames)."""
    tmp = tmp_path_factory.mktemp("late")
    scenario = tmp / "late_switch.toml"
    scenario.write_text((SCENARIOS / "single_channel_hard.toml").read_text()
                        + "\n[supervisor]\ncritical_time_s = 0.01\n")
    return scenario


def test_an_inprocess_run_that_misses_its_critical_time_exits_8(
        late_switch: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    rc = cli(["run", str(late_switch), "--duration", "30.3", "--out", str(out), "--no-plots",
              "--quiet"])
    printed = capsys.readouterr()
    assert rc == ExitCode.CRITICAL_TIME_MISSED, printed.err
    warned = [line for line in printed.err.splitlines() if "warning" in line]
    assert len(warned) == 1 and re.fullmatch(
        r"duallane run: warning: critical time missed \(10 ms\): p3/1 bias at k=3000 applied "
        r"after \d+ ms \(exit code 8, CRITICAL_TIME_MISSED\)", warned[0]), warned
    assert "events:" not in printed.out  # quiet: no summary table
    # not quiet, the same outputs give the table too, and the same verdict
    assert report_run(out, ExitCode.OK, "inprocess") == ExitCode.CRITICAL_TIME_MISSED
    again = capsys.readouterr()
    assert "events: fault_isolated" in again.out and "critical time missed" in again.err


def test_the_api_returns_the_problems_instead_of_an_exit_code(late_switch: Path) -> None:
    from deploy.api import run

    r = run(late_switch, duration=30.3)
    assert [(p["kind"], p["exit_code"]) for p in r.problems] == [("critical_time_missed", 8)]
    healthy = run(late_switch, duration=1.0)  # before the fault
    assert healthy.problems == []


def test_a_short_lockstep_run_prints_its_summary_and_exits_0(tmp_path: Path) -> None:
    from bus.session import free_port

    res = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "run", "no_fault", "--mode", "lockstep",
         "--duration", "0.5", "--out", str(tmp_path / "run"), "--no-plots",
         "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--prefix", f"test/rr{free_port()}"],
        capture_output=True, text=True, timeout=180)
    assert res.returncode == ExitCode.OK, res.stdout + res.stderr
    assert re.search(r"^  scenario +no_fault$", res.stdout, re.M), res.stdout
    for line in ("events: supervisor_started",
                 "sensor -> command at the recorder [ms]", "late frames (plant)  0; "
                 "fallback frames 0", "rig overloaded  0 episode(s)"):
        assert line in res.stdout, res.stdout
    assert "warning" not in res.stderr, res.stderr
