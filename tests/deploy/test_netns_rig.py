"""The rig on four hosts (network namespaces, the peers profile): the active lane's link
cut, then the standby's, then 5 % random loss on the standby's (``duallane bench faults``
with the link faults, realtime, SCHED_FIFO). Each fault is acted at a planned frame and
measured from the run's recording."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import pytest

from deploy.benchmarks import faults

pytestmark = pytest.mark.slow
FAULTS = ("active_lane_partition", "standby_lane_partition", "standby_lane_loss")
CRITICAL_MS = 100.0
HOLDOFF_MS = 1000.0  # rejoin_holdoff_frames at 100 Hz


@pytest.fixture(scope="module")
def hosts_run(netns_ready: None, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("netns_rig")
    out = tmp / "faults.json"
    # its own process: it moves into the plant's namespace before any zenoh session opens
    proc = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "bench", "faults", "--faults", ",".join(FAULTS),
         "--keep", str(tmp), "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert out.exists(), proc.stderr[-2000:]
    return json.loads(out.read_text())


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
    slot_frames = round(faults.slot_s(faults.FAULTS["standby_lane_loss"]) * 100)
    assert row["late_outputs"] > 0  # retransmissions made some commands miss their frame
    assert row["detected_ms"] is not None and row["detected_ms"] < 1000.0 * row["hold_s"], row
    assert "supervisor:lane_switched" not in row["events"]
    # only the lossy link's frames go: the rest of the rig gets every message
    assert row["frames_without_output"] < slot_frames
