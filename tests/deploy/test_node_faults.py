"""Node faults on the five-process rig: a realtime run with the supervisor hung, then killed
and restarted, then the active lane hung (``duallane bench faults --quick``), and bad
payloads from hypothesis on a live lockstep rig (``duallane bench fuzz``, small)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from deploy.exitcodes import ExitCode
from instruments.benchmarks import fault_trials, faults, fuzz

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def fault_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("faults")
    return faults.run(list(faults.QUICK), 100.0, str(tmp), priority="fifo")


def test_the_rig_before_the_faults(fault_run: dict[str, Any]) -> None:
    base = fault_run["rows"][0]
    assert base["frames"] == round((fault_trials.FIRST_S - 1.0) * 100)
    assert base["plant_frames_lost"] == 0


def _row(res: dict[str, Any], name: str) -> dict[str, Any]:
    return next(r for r in res["rows"] if r["fault"] == name)


def test_the_rig_runs_on_and_the_summary_says_what_died(fault_run: dict[str, Any]) -> None:
    assert fault_run["exit_code"] == ExitCode.NODE_DIED and fault_run["completed"]
    deaths = fault_run["node_deaths"]
    assert [(d["node"], d["returncode"]) for d in deaths] == [("supervisor", -9)]
    assert deaths[0]["at_s"] > fault_trials.FIRST_S
    assert fault_run["lost_messages"] == {}


def test_a_hung_supervisor_is_an_alarm_and_the_rig_holds(fault_run: dict[str, Any]) -> None:
    row = _row(fault_run, "supervisor_hang")
    assert {"plant", "lane_A", "lane_B"} <= set(row["lost_by"])
    assert row["detected_ms"] is not None and row["detected_ms"] < 1000.0 * row["hold_s"]
    assert row["recovered_ms"] is not None  # supervisor_back after SIGCONT
    assert row["shed_frames"] == 0 and row["plant_frames_lost"] == 0
    # the supervisor's frames of the hang are not computed later: that is the data it loses
    assert row["frames_without_output"] >= 0.5 * row["hold_s"] * 100


def test_a_killed_supervisor_restarts_from_the_retained_assignment(
        fault_run: dict[str, Any]) -> None:
    row = _row(fault_run, "supervisor_kill_restart")
    assert {"plant", "lane_A", "lane_B"} <= set(row["lost_by"])
    assert row["recovered_ms"] is not None, row  # supervisor_back from the restarted node
    assert row["epoch_after"] > row["epoch_before"]
    restarted = fault_run["restarted_nodes"]["supervisor"]
    assert restarted["resumed_epoch"] is not None and restarted["step_errors"] == 0
    assert row["shed_frames"] == 0 and row["plant_frames_lost"] == 0


def test_a_hung_active_lane_is_replaced_and_rejoins_as_standby(
        fault_run: dict[str, Any]) -> None:
    row = _row(fault_run, "active_lane_hang")
    assert row["detected_ms"] is not None and row["switched_ms"] is not None, row
    # the plant takes the other lane's command within a few frames, long before the
    # supervisor's decision: the fuel never goes without a valid command
    assert row["other_lane_applied_ms"] is not None and row["other_lane_applied_ms"] <= 50.0
    assert row["shed_frames"] == 0 and row["plant_frames_lost"] == 0
    assert row["rejoined_role"] == "standby"


def test_fuzzed_lockstep_run_is_the_clean_run(tmp_path: Path) -> None:
    res = fuzz.run(2000, str(tmp_path))
    assert res["sent"] == 2000 and res["keys"] == 12
    assert res["crashes"] == 0, res["nodes_exit"]
    # a lockstep run is the clean run's only while no node lets a frame's wait time out
    assert res["decisions_identical"], (res["identical"], res["lockstep_timeouts"],
                                        res["frames"], res["exit_codes"])
    assert res["all_counted"], (res["expected_rejects"], res["counted_rejects"])
    assert set(res["clean_run_rejects"].values()) == {0}
    assert len(res["sent_by_reason"]) >= 6  # the payloads reach many different checks
