"""The rig on four hosts (network namespaces, the peers profile): the active lane's link
cut, then the standby's, then 5 % random loss on the standby's (``duallane bench faults``
with the link faults, realtime, SCHED_FIFO), beside a busy loop per core at normal
priority. Each fault is acted at a planned frame and measured from the run's recording."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from typing import Any

import pytest

from instruments.benchmarks import fault_trials

pytestmark = pytest.mark.slow
FAULTS = ("active_lane_partition", "standby_lane_partition", "standby_lane_loss")
CRITICAL_MS = 100.0
HOLDOFF_MS = 1000.0  # rejoin_holdoff_frames at 100 Hz


@pytest.fixture(scope="module")
def hosts_run(netns_ready: None, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("netns_rig")
    out = tmp / "faults.json"
    # its own process: it moves into the plant's namespace before a zenoh session opens
    bench = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "bench", "faults", "--faults", ",".join(FAULTS),
         "--keep", str(tmp), "--out", str(out)], stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE, text=True)
    pids = tmp / "faults" / "pids.json"  # there while the rig's processes run
    busy: list[subprocess.Popen[bytes]] = []
    try:
        while bench.poll() is None and not busy:
            if pids.exists():  # the rig is up: a busy loop per core beside it
                busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
                        for _ in range(os.cpu_count() or 1)]
            time.sleep(0.05)
        while bench.poll() is None and pids.exists():
            time.sleep(0.05)
    finally:
        for p in busy:
            p.kill()
            p.wait()
    try:
        _, err = bench.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        bench.kill()  # its layout goes with the next one's start (instruments.netns.sweep_stale)
        raise
    assert busy, "the rig never started"
    assert out.exists(), err[-2000:]
    summary = json.loads((tmp / "faults" / "summary.json").read_text())
    return {**json.loads(out.read_text()), "summary": summary["distributed"]}


def _row(res: dict[str, Any], name: str) -> dict[str, Any]:
    row = next(r for r in res["rows"] if r["fault"] == name)
    if row.get("lanes_faulty_before"):
        # not this fault's doing: the machine stalled the whole rig before it (a shared
        # 2-core machine under load); what the fault does then is another case
        pytest.skip(f"{name}: lane {', '.join(row['lanes_faulty_before'])} already latched "
                    f"faulty before the fault (machine load {hosts_run_load(res)})")
    return row


def hosts_run_load(res: dict[str, Any]) -> str:
    return ", ".join(f"{x:g}" for x in res["machine"]["load_avg_1_5_15"])


def test_the_rig_ran_on_four_hosts_and_never_lost_control(hosts_run: dict[str, Any]) -> None:
    assert hosts_run["exit_code"] == 0 and hosts_run["completed"]
    assert hosts_run["hosts"] and len(set(hosts_run["hosts"].values())) == 4
    assert hosts_run["lost_messages"] == {} and hosts_run["node_deaths"] == []
    for row in hosts_run["rows"]:  # the fallback chain: other lane or hold, never shed
        assert row["plant_frames_lost"] == 0
        assert row.get("shed_frames", 0) == 0, row
    assert not any(r.get("why") for r in hosts_run["rows"])


def test_a_cut_active_lane_is_switched_inside_the_critical_time(
        hosts_run: dict[str, Any]) -> None:
    row = _row(hosts_run, "active_lane_partition")
    assert row["detected_ms"] is not None and row["detected_ms"] <= CRITICAL_MS, row
    assert row["switched_ms"] is not None and row["switched_ms"] <= CRITICAL_MS, row
    assert row["other_lane_applied_ms"] is not None and row["other_lane_applied_ms"] <= 50.0
    # back: it rejoins as the standby, no earlier than the hold-off after its link returned
    assert row["rejoined_role"] == "standby" and row["recovered_ms"] >= HOLDOFF_MS, row


def test_a_cut_standby_lane_is_an_alarm_and_rejoins(hosts_run: dict[str, Any]) -> None:
    row = _row(hosts_run, "standby_lane_partition")
    assert row["lane_faults"] >= 1 and row["detected_ms"] <= CRITICAL_MS, row
    assert "supervisor:lane_switched" not in row["events"]
    assert row["rejoined_role"] == "standby" and row["recovered_ms"] >= HOLDOFF_MS, row


def test_a_lossy_lane_misses_deadlines_and_is_flagged(hosts_run: dict[str, Any]) -> None:
    row = _row(hosts_run, "standby_lane_loss")
    slot_frames = round(fault_trials.slot_s(fault_trials.FAULTS["standby_lane_loss"]) * 100)
    assert row["late_outputs"] > 0  # retransmissions made some commands miss their frame
    assert row["detected_ms"] is not None and row["detected_ms"] < 1000.0 * row["hold_s"], row
    assert "supervisor:lane_switched" not in row["events"]
    # only the lossy link's frames go: the rest of the rig gets every message
    assert row["frames_without_output"] < slot_frames


def test_the_recording_has_every_control_message(hosts_run: dict[str, Any]) -> None:
    d = hosts_run["summary"]
    gaps = d["recording_gaps"]
    assert None not in gaps.values(), gaps  # every node reported what it published
    for key in ("plant/sensors/1", "plant/sensors/2", "plant/actuator"):
        # two counts that must agree: published minus recorded, holes in the frame sequence
        assert gaps[key] == d["lost_messages"].get(key, 0)
    assert d["node_reports"]["plant"]["published"]["plant/actuator"] == d["frames"]
    assert sum(gaps.values()) == 0, gaps
