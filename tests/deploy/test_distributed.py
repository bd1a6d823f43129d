"""The five-process rig with the real nodes: lockstep runs, inprocess equivalence, garbage on
the bus, tools against a running realtime rig, Ctrl-C, and a lane killed mid-run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from test_launcher_process import _reap, _wait_gone

from bus.keys import Keys
from bus.session import free_port
from bus.signals import NODES
from deploy.exitcodes import ExitCode
from deploy.stream.mcap import decoded_stream, read_recording

TRANSPORT_EVENTS = {"node_report"}

SCENARIO = """
name = "dist_short"
description = "distributed test: load step, then a hard p3 bias on channel 1"
duration_s = {duration}
frame_rate_hz = 100.0
seed = 7

[load]
initial_frac = 1.0
changes = [{{ t_s = 0.3, frac = 0.6 }}]
"""
FAULT = """
[[sensor_faults]]
signal = "p3"
channel = "1"
kind = "bias"
start_s = 0.6
value_pct = -20.0
"""


def _scenario(tmp_path: Path, duration: float = 1.0, fault: bool = True) -> Path:
    p = tmp_path / "dist_short.toml"
    p.write_text(SCENARIO.format(duration=duration) + (FAULT if fault else ""))
    return p


def _duallane(*argv: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """``duallane ARGV`` to its end; on a timeout its whole session is reaped (_reap)."""
    proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", *argv], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        _reap(proc)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def _run(scenario: Path, out: Path, mode: str, *extra: str,
         prefix: str | None = None) -> subprocess.CompletedProcess[str]:
    argv = ["run", str(scenario), "--mode", mode, "--out", str(out), "--no-plots", "--quiet",
            *extra]
    if mode != "inprocess":
        argv += ["--endpoint", f"tcp/127.0.0.1:{free_port()}",
                 "--prefix", prefix or f"test/d{free_port()}"]
    return _duallane(*argv)


def _events(out: Path) -> list[tuple[int, str, str, str]]:
    rows = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    return [(e["k"], e["src"], e["kind"], json.dumps(e["detail"], sort_keys=True))
            for e in rows if e["kind"] not in TRANSPORT_EVENTS]


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One lockstep run and the inprocess run of the same scenario, shared by the tests."""
    tmp = tmp_path_factory.mktemp("lockstep")
    scenario = _scenario(tmp)
    res = _run(scenario, tmp / "lockstep", "lockstep")
    ref = _run(scenario, tmp / "inprocess", "inprocess")
    return {"tmp": tmp, "scenario": scenario, "res": res, "ref": ref}


def test_lockstep_run_finishes_writes_outputs_and_leaves_no_process(
        lockstep_run: dict[str, Any]) -> None:
    res, out = lockstep_run["res"], lockstep_run["tmp"] / "lockstep"
    assert res.returncode == 0, res.stdout + res.stderr
    for name in ("recording.mcap", "events.jsonl", "summary.json", "timeseries.npz"):
        assert (out / name).is_file(), name
    dist = json.loads((out / "summary.json").read_text())["distributed"]
    assert tuple(dist["nodes"]) == NODES  # the full rig, by default
    assert all(n["returncode"] == 0 for n in dist["nodes"].values()), dist["nodes"]
    assert dist["node_deaths"] == [] and dist["completed"]
    assert dist["frames"] == 101 and dist["lost_messages"] == {} and dist["out_of_order"] == {}
    assert set(dist["node_reports"]) == set(dist["nodes"])
    assert all(v == 0 for v in dist["lockstep_timeouts"].values()), dist["lockstep_timeouts"]
    # the plant's own view of the loop: in lockstep every frame gets its assigned command
    loop = dist["loop_latency_ms"]
    assert dist["loop_misses"] == 0 and loop["n"] == 99  # frames 2..100
    assert loop["p50"] > 0.0
    assert _wait_gone([n["pid"] for n in dist["nodes"].values()]) == []


def test_lockstep_gives_the_inprocess_events_at_the_same_frames(
        lockstep_run: dict[str, Any]) -> None:
    assert lockstep_run["ref"].returncode == 0, lockstep_run["ref"].stderr
    tmp = lockstep_run["tmp"]
    ref, got = _events(tmp / "inprocess"), _events(tmp / "lockstep")
    assert {kind for _, _, kind, _ in ref} >= {"load_change", "fault_injected"}
    assert got == ref


def test_garbage_on_every_key_does_not_change_a_lockstep_run(
        lockstep_run: dict[str, Any]) -> None:
    """A rogue session publishes garbage on every key while a lockstep run proceeds."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bus"))
    from bus_rogue import Rogue

    from bus.session import open_session

    tmp, scenario = lockstep_run["tmp"], lockstep_run["scenario"]
    prefix = f"test/g{free_port()}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp / "garbage"
    run = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "run", str(scenario), "--mode", "lockstep",
         "--out", str(out), "--no-plots", "--quiet", "--endpoint", endpoint,
         "--prefix", prefix],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        while not (out / "pids.json").exists() and run.poll() is None:
            time.sleep(0.05)
        session = open_session(endpoint=endpoint)
        try:
            rogue = Rogue(session, Keys(prefix), after=20)
            rogue.attack(rounds=3, last_frame=100, timeout_s=60.0)
        finally:
            session.close()
        output, _ = run.communicate(timeout=120)
    finally:
        killed = _reap(run)
    assert run.returncode == 0, output
    assert killed == []
    assert sum(rogue.sent.values()) > 100
    assert _events(out) == _events(tmp / "lockstep")
    dist = json.loads((out / "summary.json").read_text())["distributed"]
    assert sum(v or 0 for v in dist["node_rejects"].values()) > 0  # garbage was seen...
    assert dist["recorder_rejects"] != {}
    assert dist["frames"] == 101 and dist["lost_messages"] == {}  # ...and nothing was lost


# Realtime on a shared 2-core machine: 50 Hz keeps five Python processes on time. Every
# node's frame rate and the supervisor's critical time follow (its deadlines count frames);
# the plant takes a command one frame old as fresh (PlantConfig.max_age_frames, "realtime
# may allow 1-2").
REALTIME = """
name = "dist_realtime"
description = "distributed test, realtime at 50 Hz, no fault"
duration_s = {duration}
frame_rate_hz = 50.0
seed = 7

[plant]
max_age_frames = 1

[lanes]
frame_rate_hz = 50.0

[virtual_sensor]
frame_rate_hz = 50.0

[supervisor]
frame_rate_hz = 50.0
critical_time_s = 0.2
"""


def _start_realtime(tmp: Path, duration: float, prefix: str, endpoint: str, *extra: str
                    ) -> tuple[subprocess.Popen[str], dict[str, int], Path]:
    out = tmp / "realtime"
    scenario = tmp / "dist_realtime.toml"
    scenario.write_text(REALTIME.format(duration=duration))
    proc = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "run", str(scenario), "--mode",
         "realtime", "--out", str(out), "--no-plots", "--quiet", "--endpoint", endpoint,
         "--prefix", prefix, *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    end = time.monotonic() + 60
    while not (out / "pids.json").exists():
        if proc.poll() is not None or time.monotonic() > end:
            _reap(proc)
            raise AssertionError(f"no pids.json within 60 s: {proc.communicate()[0]}")
        time.sleep(0.05)
    pids = json.loads((out / "pids.json").read_text())
    return proc, pids, out


def _wait_for_frame(endpoint: str, prefix: str, k: int, timeout_s: float = 60.0) -> None:
    """Block until the running rig's plant has published frame ``k``."""
    from bus.codec import decode
    from bus.messages import SensorFrame
    from bus.session import open_session

    seen: list[int] = []
    session = open_session(endpoint=endpoint)
    try:
        sub = session.declare_subscriber(
            Keys(prefix).sensors(1),
            lambda s: seen.append(decode(s.payload.to_bytes(), SensorFrame).k))
        end = time.monotonic() + timeout_s
        while not (seen and seen[-1] >= k):
            assert time.monotonic() < end, f"no frame {k} within {timeout_s} s"
            time.sleep(0.02)
        sub.undeclare()
    finally:
        session.close()


def test_tools_against_a_running_rig_and_ctrl_c(tmp_path: Path) -> None:
    """inject is answered (accepted and rejected), monitor and record see the rig; then
    Ctrl-C of the launcher leaves no process behind."""
    prefix, endpoint = f"test/t{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    proc, pids, out = _start_realtime(tmp_path, 60.0, prefix, endpoint)
    bus = ["--endpoint", endpoint, "--prefix", prefix]
    try:
        ok = _duallane("inject", "fault", "--signal", "t3", "--channel", "2", "--type", "bias",
                       "--value", "3.0", "--timeout-s", "20", *bus, timeout=60)
        assert ok.returncode == 0, ok.stdout + ok.stderr
        # inject repeats its get (same id) until answered: on a loaded host the answer can
        # be to a repeat, applied once all the same
        assert ok.stdout.startswith(("accepted: fault_injected", "accepted (answered on a "
                                     "repeat of this request; applied once): fault_injected"))
        # passes the local checks, but its end lies before the rig's current time
        late = _duallane("inject", "fault", "--signal", "t3", "--type", "bias", "--value", "1",
                         "--end-s", "0.01", "--timeout-s", "20", *bus, timeout=60)
        assert late.returncode == 4 and late.stdout.startswith("rejected (refused)")
        assert "--end-s" in late.stdout  # the command's option, not the wire field
        load = _duallane("inject", "load", "--frac", "0.8", "--ramp-s", "1", *bus, timeout=60)
        assert load.returncode == 0 and "load_change" in load.stdout
        mon = _duallane("monitor", "--once", *bus, timeout=60)
        assert mon.returncode == 0, mon.stderr
        assert "plant" in mon.stdout and "frame " in mon.stdout
        rec = _duallane("record", str(tmp_path / "live.mcap"), "--duration", "1", *bus,
                        timeout=60)
        assert rec.returncode == 0, rec.stderr
        keys = {r.key for r in read_recording(tmp_path / "live.mcap")}
        assert Keys(prefix).sensors(1) in keys
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
        left = _wait_gone([pid for name, pid in pids.items() if name != "launcher"])
    finally:
        killed = _reap(proc)
    assert proc.returncode == 130, output
    assert left == [] and killed == []
    assert (out / "summary.json").exists() and (out / "recording.mcap").exists()


def test_inject_without_a_rig_exits_3() -> None:
    res = _duallane("inject", "load", "--frac", "0.5", "--timeout-s", "1",
                    "--endpoint", f"tcp/127.0.0.1:{free_port()}", timeout=60)
    assert res.returncode == 3 and "no rig" in res.stderr


def test_killing_the_virtual_sensor_in_realtime(tmp_path: Path) -> None:
    """kill -9 of the virtual sensor: the supervisor falls back to cross-check only and the
    conservative mode, says so, and keeps lane A."""
    prefix, endpoint = f"test/v{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    proc, pids, out = _start_realtime(tmp_path, 5.0, prefix, endpoint)
    try:
        _wait_for_frame(endpoint, prefix, 100)
        os.kill(pids["virtual_sensor"], signal.SIGKILL)
        output, _ = proc.communicate(timeout=120)
    finally:
        killed = _reap(proc)
    assert proc.returncode == ExitCode.NODE_DIED and killed == [], output
    assert "node virtual_sensor died (exit code -9" in output
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    lost = [e for e in events if e["kind"] == "virtual_lost"]
    assert lost and lost[-1]["k"] >= 100, lost
    after = [e for e in events if e["k"] >= lost[-1]["k"]]
    assert not any(e["kind"] == "virtual_restored" for e in after)
    modes = [e for e in events if e["kind"] == "mode_changed"]
    assert modes and modes[-1]["detail"]["to"] == "conservative", modes
    # losing the estimator is no reason to change lanes (a loaded machine may have raised a
    # lane alarm at start-up; that is the lane-health test's business)
    assert not any(e["kind"] in ("lane_switched", "lane_fault") for e in after), after


@pytest.mark.parametrize("victim", ["active", "standby"])
def test_killing_a_lane_in_realtime(tmp_path: Path, victim: str) -> None:
    """kill -9 of the active lane: the supervisor moves control to the other lane inside the
    critical time (liveliness) and the plant is never longer than its watchdog without a
    valid command. Killing the standby: no switch, an alarm."""
    from plant.scenario import load_scenario
    from supervisor.config import load_supervisor_config

    prefix, endpoint = f"test/k{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    proc, pids, out = _start_realtime(tmp_path, 5.0, prefix, endpoint)
    sc = load_scenario(tmp_path / "dist_realtime.toml")
    deadline = load_supervisor_config(sc.supervisor, sc.path).lane.command_deadline_frames
    lane = "lane_A" if victim == "active" else "lane_B"  # lane A is active at the start
    try:
        _wait_for_frame(endpoint, prefix, 100)  # two seconds into the run
        os.kill(pids[lane], signal.SIGKILL)
        output, _ = proc.communicate(timeout=120)
    finally:
        killed = _reap(proc)
    assert proc.returncode == ExitCode.NODE_DIED and killed == [], output
    assert f"node {lane} died (exit code -9" in output
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    faults = [e for e in events if e["kind"] == "lane_fault"]
    switches = [e for e in events if e["kind"] == "lane_switched"]
    letter = lane[-1]
    assert [f["detail"]["lane"] for f in faults] == [letter], faults
    stream = list(decoded_stream(read_recording(out / "recording.mcap"), prefix))
    last_cmd = max(m.k for k, m, _ in stream if k == f"lane/{letter}/command")
    if victim == "standby":
        assert switches == []
        return
    assert len(switches) == 1 and switches[0]["detail"]["to"] == "B"
    # the killed process's liveliness token goes in milliseconds: the switch comes inside
    # the critical time from lane A's last command, well before the command deadline
    assert "liveliness" in faults[0]["detail"]["detail"], faults
    k_switch = switches[0]["k"]
    critical_s = sc.supervisor["critical_time_s"]
    assert (k_switch - last_cmd) / sc.frame_rate_hz <= critical_s, (k_switch, last_cmd)
    assert k_switch - last_cmd < deadline, (k_switch, last_cmd)
    # the plant's fallback chain: never longer than its watchdog (hold) without a valid command
    sources = [m.source for k, m, _ in stream if k == "plant/actuator" and m.k > 0]
    assert "shed" not in sources
    hold_frames = round(sc.plant.hold_s * sc.frame_rate_hz)
    runs = "".join("h" if s == "hold" else "." for s in sources).split(".")
    assert max(len(r) for r in runs) < hold_frames
