"""``duallane bench soak``, small: 10 s of a fault-free realtime rig with load steps beside
a busy loop per core. Nothing in it is a fault, so it must diagnose nothing: no sensor or
lane fault, no switch, no recording gap (the host's lateness is counted, not diagnosed)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from instruments.benchmarks.soak import LOAD_STEPS, scenario_text, verdict

pytestmark = pytest.mark.slow


def test_a_fault_free_soak_on_a_busy_host_diagnoses_nothing(tmp_path: Path) -> None:
    out = tmp_path / "soak.json"
    proc = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "bench", "soak", "--duration", "10", "--load", "1",
         "--out", str(out), "--keep", str(tmp_path / "run")],
        capture_output=True, text=True, timeout=300)
    assert out.exists(), proc.stderr[-2000:]
    res = json.loads(out.read_text())
    assert res["busy_loops"] >= 1 and res["frames"] == 1001 and res["exit_code"] == 0
    assert res["false_sensor_faults"] == 0 and res["false_lane_faults"] == 0, res
    assert res["switches"] == 0 and res["no_healthy_lane"] == 0, res
    assert res["recording_gaps"] == 0, res
    assert res["clean"] and proc.returncode == 0
    assert res["rig_marked_frames"] >= 0 and res["loop_latency_ms"]["n"] > 900
    # the scenario had its load steps (the plant's events name them)
    events = (tmp_path / "run" / "soak" / "events.jsonl").read_text()
    assert events.count('"kind": "load_change"') == len(LOAD_STEPS)


def test_the_verdict_counts_what_a_fault_free_run_must_not_have() -> None:
    events = [{"kind": "fault_isolated"}, {"kind": "lane_fault"}, {"kind": "rig_overloaded"},
              {"kind": "lane_switched"}, {"kind": "fault_confirmed"}]
    dist = {"recording_gaps": {"plant/actuator": 0, "lane/A/command": 2},
            "rig_timing": {"rig_marked_frames": 25, "rig_late_frames": 4}}
    v = verdict(events, dist)
    assert (v["false_sensor_faults"], v["false_lane_faults"], v["switches"]) == (1, 1, 1)
    assert v["recording_gaps"] == 2 and v["rig_overloaded_episodes"] == 1
    assert v["rig_marked_frames"] == 25 and not v["clean"]
    assert verdict([], {"recording_gaps": {"plant/actuator": 0}})["clean"]
    assert verdict([], {"recording_gaps": {"plant/actuator": None}})["recording_gaps"] is None
    assert not verdict([], {"recording_gaps": {"plant/actuator": None}})["clean"]
    assert scenario_text(50.0) == ("changes = [{ t_s = 10.0, frac = 0.6 }, { t_s = 20.0, "
                                   "frac = 0.9 }, { t_s = 30.0, frac = 0.5 }, { t_s = 40.0, "
                                   "frac = 1.0 }]")
