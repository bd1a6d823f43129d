"""Recording completeness: the recording says which control messages it lacks, and beside
a busy loop per core (normal priority) a realtime rig's recording lacks none."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bus.session import free_port
from deploy.launcher import CONTROL_KEYS, DistributedOptions, recording_gaps, run_distributed
from plant.scenario import load_scenario

pytestmark = pytest.mark.slow
PLANT_KEYS = ("plant/sensors/1", "plant/sensors/2", "plant/actuator")


def test_gaps_are_what_the_nodes_published_and_the_recording_lacks() -> None:
    reports = {"plant": {"published": {"plant/actuator": 10, "plant/sensors/1": 10}},
               "lane_A": {"published": {"lane/A/command": 9}}, "lane_B": {}}
    gaps = recording_gaps(reports, {"plant/actuator": 8, "plant/sensors/1": 10,
                                    "lane/A/command": 12})
    assert gaps["plant/actuator"] == 2 and gaps["plant/sensors/1"] == 0
    assert gaps["lane/A/command"] == 0  # more recorded (a restarted lane's) is no gap
    assert gaps["lane/B/command"] is None  # nobody says what was published
    assert set(gaps) == set(CONTROL_KEYS)


def test_a_realtime_recording_beside_busy_loops_has_every_control_message(
        tmp_path: Path) -> None:
    scenario = load_scenario("no_fault")
    opts = DistributedOptions(scenario=Path(scenario.path), mode="realtime", out=tmp_path,
                              duration_s=5.0, endpoint=f"tcp/127.0.0.1:{free_port()}",
                              prefix=f"test/stress{free_port()}", quiet=True, plots=False,
                              priority="fifo")
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
            for _ in range(os.cpu_count() or 1)]
    try:
        assert run_distributed(None, opts) == 0
    finally:
        for proc in busy:
            proc.kill()
            proc.wait()
    d = json.loads((tmp_path / "summary.json").read_text())["distributed"]
    gaps = d["recording_gaps"]
    assert None not in gaps.values(), gaps  # every node reported what it published
    for key in PLANT_KEYS:  # two counts that must agree: published-recorded, frame holes
        assert gaps[key] == d["lost_messages"].get(key, 0)
    assert d["node_reports"]["plant"]["published"]["plant/actuator"] == d["frames"]
    assert sum(gaps.values()) == 0, gaps
