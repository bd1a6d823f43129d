"""The whole realtime rig stopped for 0.5 s (SIGSTOP of every process, launcher and
recorder too), then resumed: a host stall is the rig's own timing, never a diagnosis.
No lane is latched, no sensor declared; the supervisor raises ``rig_overloaded`` and
clears it, and the plant is back on its schedule within 2 s of the stall (measured in
frames from the recording, not in wall time)."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from bus.session import free_port
from deploy.exitcodes import ExitCode

pytestmark = pytest.mark.slow
RATE_HZ = 100.0
STALL_S = 0.5
RECOVERY_FRAMES = 200  # 2 s at 100 Hz (the bound of the rig's recovery)


@pytest.fixture(scope="module")
def stalled_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("stall") / "run"
    launcher = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "run", "no_fault", "--mode", "realtime",
         "--duration", "16", "--out", str(out), "--no-plots", "--quiet",
         "--prefix", f"test/stall{os.getpid()}", "--endpoint", f"tcp/127.0.0.1:{free_port()}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    pids_file = out / "pids.json"
    try:
        while not pids_file.exists() and launcher.poll() is None:
            time.sleep(0.05)
        assert launcher.poll() is None, "the rig never started"
        pids = list(json.loads(pids_file.read_text()).values())  # the launcher's too
        time.sleep(8.0)  # start-up (a few s on a loaded machine) and the estimate's settling
        for pid in pids:
            os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(STALL_S)
        finally:
            for pid in pids:
                os.kill(pid, signal.SIGCONT)
        _, err = launcher.communicate(timeout=180)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    # the stall is the host's: the run completes and says so (one warning, exit code 9)
    assert launcher.returncode == ExitCode.RIG_OVERLOADED, err[-2000:]
    assert "warning: the host overloaded the rig" in err, err[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    return {"out": out, "summary": summary, "events": events}


def _sample_walls(out: Path) -> dict[int, float]:
    from deploy.stream.mcap import decoded_stream, read_recording

    prefix = json.loads((out / "summary.json").read_text())["distributed"]["prefix"]
    return {msg.k: msg.t_wall for key, msg, _ in decoded_stream(
        read_recording(out / "recording.mcap"), prefix, {}) if key == "plant/sensors/1"}


def test_a_stall_latches_no_lane_and_declares_no_sensor(stalled_run: dict[str, Any]) -> None:
    kinds = [e["kind"] for e in stalled_run["events"]]
    for kind in ("lane_fault", "fault_confirmed", "fault_isolated", "lane_switched",
                 "no_healthy_lane", "crosscheck_unresolved"):
        assert kind not in kinds, [e for e in stalled_run["events"] if e["kind"] == kind]


def test_the_stall_is_raised_as_rig_overloaded_and_cleared(stalled_run: dict[str, Any]) -> None:
    ev = stalled_run["events"]
    walls = _sample_walls(stalled_run["out"])
    ks = sorted(walls)
    gaps = [(walls[b] - walls[a], a) for a, b in itertools.pairwise(ks)]
    gap, k_stall = max(gaps)
    assert gap >= STALL_S * 0.9  # the plant's own frames show the stall
    # the episode that holds the stall: cleared after it, within the recovery bound, and
    # raised by its first late frame (the supervisor's first after the stall: it has the
    # lowest priority of the rig, so it comes back last, frames after the plant)
    cleared = next((e for e in ev if e["kind"] == "rig_timing_ok" and e["k"] > k_stall), None)
    assert cleared is not None and cleared["k"] - k_stall <= RECOVERY_FRAMES, (k_stall, ev)
    raised = [e for e in ev if e["kind"] == "rig_overloaded" and e["k"] < cleared["k"]]
    assert raised and raised[-1]["k"] >= cleared["detail"]["from_k"] - 1
    assert raised[-1]["k"] > max((e["k"] for e in ev if e["kind"] == "rig_timing_ok"
                                  and e["k"] < k_stall), default=-1)
    assert cleared["detail"]["late_frames"] >= 1
    rig = stalled_run["summary"]["distributed"]["rig_timing"]
    assert rig["rig_overloaded_episodes"] >= 1 and rig["rig_marked_frames"] >= (
        cleared["detail"]["marked_frames"])


def test_the_plant_is_back_on_its_schedule_within_two_seconds(
        stalled_run: dict[str, Any]) -> None:
    """Frames sampled more than a frame period behind the plant's schedule after the
    stall: the plant's catch-up burst, over within 2 s (200 frames) of the stall."""
    walls = _sample_walls(stalled_run["out"])
    ks = sorted(walls)
    offset = {k: walls[k] - k / RATE_HZ for k in ks}
    base = min(offset.values())
    gaps = [(walls[b] - walls[a], a) for a, b in itertools.pairwise(ks)]
    k_stall = max(gaps)[1]
    back = next((k for k in ks if k > k_stall and offset[k] - base <= 1.0 / RATE_HZ), None)
    assert back is not None and back > k_stall + 1  # the stall made frames late, then none
    assert back - k_stall <= RECOVERY_FRAMES, (k_stall, back)
