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
STALL_FRAME = 1200  # 12 s in: past the settle time (10 s) before analytical residuals count
ON_TIME_RUN = 20  # frames on time in a row that end a recovery (rig_timing's clear_frames)


@pytest.fixture(scope="module")
def stalled_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("stall") / "run"
    prefix, endpoint = f"test/stall{os.getpid()}", f"tcp/127.0.0.1:{free_port()}"
    launcher = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "run", "no_fault", "--mode", "realtime",
         "--duration", "20", "--out", str(out), "--no-plots", "--quiet",
         "--prefix", prefix, "--endpoint", endpoint],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    pids_file = out / "pids.json"
    try:
        while not pids_file.exists() and launcher.poll() is None:
            time.sleep(0.05)
        assert launcher.poll() is None, "the rig never started"
        pids = list(json.loads(pids_file.read_text()).values())  # the launcher's too
        # past the estimate's settling (the analytical residuals count from then on),
        # counted in the plant's frames: the start-up takes from a few seconds to over ten
        # on a loaded machine, and a stall inside it is no overload (nor a test of them)
        _wait_for_frame(endpoint, prefix, STALL_FRAME, launcher)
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


def _wait_for_frame(endpoint: str, prefix: str, k: int, launcher: subprocess.Popen[str],
                    timeout_s: float = 120.0) -> None:
    """Block until the running rig's plant has published frame ``k``."""
    from bus.codec import decode
    from bus.keys import Keys
    from bus.messages import SensorFrame
    from bus.session import open_session

    seen: list[int] = []
    session = open_session(endpoint=endpoint)
    try:
        session.declare_subscriber(Keys(prefix).sensors(1), lambda s: seen.append(
            decode(s.payload.to_bytes(), SensorFrame).k))
        end = time.monotonic() + timeout_s
        while not (seen and seen[-1] >= k):
            assert launcher.poll() is None, "the run ended before the stall"
            assert time.monotonic() < end, f"no frame {k} within {timeout_s} s"
            time.sleep(0.02)
    finally:
        session.close()


def _stream(out: Path) -> tuple[dict[int, float], dict[int, str]]:
    """The plant's sample time of each frame, and the source of the command it applied."""
    from deploy.stream.mcap import decoded_stream, read_recording

    prefix = json.loads((out / "summary.json").read_text())["distributed"]["prefix"]
    walls, sources = {}, {}
    for key, msg, _ in decoded_stream(read_recording(out / "recording.mcap"), prefix, {}):
        if key == "plant/sensors/1":
            walls[msg.k] = msg.t_wall
        elif key == "plant/actuator":
            sources[msg.k] = msg.source
    return walls, sources


def _sample_walls(out: Path) -> dict[int, float]:
    return _stream(out)[0]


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


def _back(ks: list[int], after: int, on_time: Any) -> int | None:
    """The first frame after ``after`` that opens ``ON_TIME_RUN`` frames on time in a row."""
    run = 0
    for k in (k for k in ks if k > after):
        run = run + 1 if on_time(k) else 0
        if run == ON_TIME_RUN:
            return k - ON_TIME_RUN + 1
    return None


def test_the_rig_is_back_to_no_late_frame_within_two_seconds(
        stalled_run: dict[str, Any]) -> None:
    """After the stall the plant bursts frames sampled behind its schedule, and the lanes'
    commands of those frames come late (the plant applies the other lane's or holds). Both
    are over within 2 s (200 frames) of the stall: from there the plant samples on its
    schedule and applies the assigned lane's command, ``ON_TIME_RUN`` frames in a row (one
    stray late frame of a loaded host is not the stall's). Prints the measured figures."""
    walls, sources = _stream(stalled_run["out"])
    ks = sorted(walls)
    offset = {k: walls[k] - k / RATE_HZ for k in ks}
    base = min(offset.values())
    gaps = [(walls[b] - walls[a], a) for a, b in itertools.pairwise(ks)]
    k_stall = max(gaps)[1]
    plant_back = _back(ks, k_stall, lambda k: offset[k] - base <= 1.0 / RATE_HZ)
    lanes_back = _back(sorted(sources), k_stall, lambda k: sources[k] == "assigned")
    late_after = sum(1 for k in ks if k > k_stall and offset[k] - base > 1.0 / RATE_HZ)
    def later(k: int | None) -> str:
        return "never" if k is None else f"{k - k_stall} frames"

    print(f"stall at frame {k_stall}: the plant on its schedule again {later(plant_back)} "
          f"later, on the assigned lane's command {later(lanes_back)} later; {late_after} "
          "plant frames sampled late after the stall")
    assert plant_back is not None and plant_back > k_stall + 1  # the stall made frames late
    assert plant_back - k_stall <= RECOVERY_FRAMES, (k_stall, plant_back)
    assert lanes_back is not None and lanes_back - k_stall <= RECOVERY_FRAMES, (
        k_stall, lanes_back)
