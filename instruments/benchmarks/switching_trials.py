"""The trials of ``duallane bench switching`` (:mod:`instruments.benchmarks.switching` says
what each times): a sensor trial (a hard bias on lane A's channel), an actuator trial
(``driver_open`` on lane A's coil, or a stuck valve) and a kill trial (SIGKILL of the active
lane's process), each a run of the rig (:func:`deploy.rig.run.run`) and its fault timing chain
read from the run's stream, with the fuel step at the switch.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from bus.keys import REL
from bus.session import free_port
from bus.signals import SIGNALS
from instruments.benchmarks import full_rig, rig_scenario, wait_for_pids

FAULT = """
[[sensor_faults]]
signal = "{signal}"
channel = "1"
kind = "bias"
start_s = {start_s!r}
value_pct = {value_pct!r}
"""
SIZE_PCT = (5.0, 15.0)  # hard fault sizes, % of the full-load value
ONSET_AFTER_SETTLE_S = (1.0, 3.0)
KILL_WINDOW_S = (2.0, 4.0)
AFTER_S = 1.5  # run time after the onset (the chain ends within the critical time)
ACTUATOR_FAULT = """
[[actuator_faults]]
kind = "{kind}"
start_s = {start_s!r}
{more}"""
ACTUATOR_ONSET_S = (2.0, 4.0)
STUCK_AFTER_S = 3.0  # a stuck valve shows when the demand moves: the governor's own moves
FUEL_STEP_MAX_PCT = 0.5


def draw_fault(rng: np.random.Generator, settle_s: float, rate_hz: float) -> dict[str, Any]:
    """A random hard bias: signal, sign, size (% of full load), onset on a frame boundary."""
    start = settle_s + rng.uniform(*ONSET_AFTER_SETTLE_S)
    return {"signal": str(rng.choice(SIGNALS)),
            "value_pct": round(float(rng.choice((-1.0, 1.0)) * rng.uniform(*SIZE_PCT)), 2),
            "start_s": round(round(start * rate_hz) / rate_hz, 6)}


def fuel_step(acts: dict[int, Any], applied_k: int | None, onset_k: int | None = None
              ) -> dict[str, float] | None:
    """Change of the fuel demand [kg/s, and % of the value before] from the frame before
    ``applied_k`` to it; with ``onset_k``, also the new lane's demand against the demand of
    the frame before the onset (``vs_onset_pct``: what the switch left of the fault's move)."""
    if applied_k is None or applied_k not in acts or applied_k - 1 not in acts:
        return None
    before, after = acts[applied_k - 1].wf_demand, acts[applied_k].wf_demand
    step = after - before
    out = {"kg_s": step, "pct": 100.0 * step / before if before else float("nan")}
    ref = acts.get(onset_k - 1) if onset_k is not None else None
    if ref is not None and ref.wf_demand:
        out["vs_onset_pct"] = 100.0 * (after - ref.wf_demand) / ref.wf_demand
    return out


def _stream_of_run(out: Path, prefix: str) -> list[tuple[str, Any]]:
    from deploy.stream.mcap import decoded_stream, read_recording

    return [(key, msg) for key, msg, _ in
            decoded_stream(read_recording(out / "recording.mcap"), prefix)]


def _actuators(stream: list[tuple[str, Any]]) -> dict[int, Any]:
    from bus.messages import Actuator

    return {m.k: m for _, m in stream if isinstance(m, Actuator)}


def _wall(stream: list[tuple[str, Any]]) -> dict[int, float]:
    return {m.k: m.t_wall for key, m in stream if key.endswith(REL.sensors(1))}


def sensor_trial(i: int, fault: dict[str, Any], mode: str, rate_hz: float, folder: Path,
                 seed: int, priority: str = "fifo") -> dict[str, Any]:
    from supervisor.timing import fault_timing

    name = f"bench_switching_{i}"
    scenario = rig_scenario(folder, name, duration_s=fault["start_s"] + AFTER_S,
                            rate_hz=rate_hz, seed=seed, load_step=False,
                            extra=FAULT.format(**fault))
    trial: dict[str, Any] = {"trial": i, "seed": seed, "mode": mode, **fault}
    stream = _run_trial(scenario, mode, folder / f"trial{i}", priority, trial)
    if stream is None:
        return {**trial, "switched": False}
    timing = fault_timing(stream, frame_rate_hz=rate_hz)
    trial["critical_time_s"] = timing["critical_time_s"]
    if not timing["faults"]:
        return {**trial, "switched": False, "why": "the fault was not injected"}
    chain = timing["faults"][0]
    trial["lane_faults_before"] = sum(1 for lf in timing["lane_faults"]
                                      if lf["detected_k"] <= chain["onset_k"])
    if trial["lane_faults_before"]:
        trial["why"] = "not timed: a lane fault before the onset (the rig missed real time)"
    for step in ("first_crossing", "confirmed", "isolated", "decision", "applied"):
        s = chain[f"{step}_s"]
        trial[f"{step}_ms"] = None if s is None else s * 1e3
    trial.update(onset_k=chain["onset_k"], isolated_state=chain["isolated_state"],
                 isolated_channel=chain["isolated_channel"],
                 switched_to=chain["switched_to"], switched=chain["switched_to"] == "B",
                 fits_critical_time=chain["fits_critical_time"],
                 fuel_step=fuel_step(_actuators(stream), chain["applied_k"], chain["onset_k"]))
    if mode == "realtime" and chain.get("applied_wall_s") is not None:
        trial["applied_wall_ms"] = chain["applied_wall_s"] * 1e3
    return trial


def _run_trial(scenario: Path, mode: str, out: Path, priority: str,
               trial: dict[str, Any]) -> list[tuple[str, Any]] | None:
    """Run one trial's scenario; its message stream (None, with ``trial["why"]``, when a
    multi-process run left no recording). Exit code and late frames go into ``trial``."""
    from deploy.rig.options import RunOptions
    from deploy.rig.run import run

    if mode == "inprocess":
        stream: list[tuple[str, Any]] = []
        run(scenario, RunOptions(observer=lambda key, msg: stream.append((key, msg)),
                                 collect=False))
        return stream
    prefix = f"bench/switching{free_port()}"
    rc = run(scenario, RunOptions(mode=mode, out=out, nodes=full_rig(), prefix=prefix,
                                  priority=priority, collect=False)).exit_code
    trial["exit_code"] = rc
    if not (out / "recording.mcap").exists():
        trial["why"] = f"no recording (exit code {rc})"
        return None
    summary = out / "summary.json"
    if summary.exists():
        trial["late_frames"] = json.loads(summary.read_text())["distributed"]["late_frames"]
    return _stream_of_run(out, prefix)


def actuator_trial(i: int, kind: str, start_s: float, mode: str, rate_hz: float,
                   folder: Path, seed: int, priority: str = "fifo") -> dict[str, Any]:
    """One actuator trial (``driver_open`` on lane A, or ``stuck``); see the module
    docstring."""
    more = 'lane = "A"\n' if kind == "driver_open" else ""
    after = AFTER_S if kind == "driver_open" else STUCK_AFTER_S
    scenario = rig_scenario(folder, f"bench_switching_{kind}_{i}", duration_s=start_s + after,
                            rate_hz=rate_hz, seed=seed, load_step=False,
                            extra=ACTUATOR_FAULT.format(kind=kind, start_s=start_s, more=more))
    trial: dict[str, Any] = {"trial": i, "seed": seed, "mode": mode, "kind": kind,
                             "start_s": start_s}
    stream = _run_trial(scenario, mode, folder / f"{kind}{i}", priority, trial)
    if stream is None:
        return {**trial, "ok": False}
    return {**trial, **actuator_chain(stream, rate_hz, kind)}


def actuator_chain(stream: list[tuple[str, Any]], rate_hz: float, kind: str,
                   critical_time_s: float = 0.1) -> dict[str, Any]:
    """Onset -> ``actuator_fault`` -> ``lane_switched`` -> the new lane's command applied
    (frames, as ms), the fuel step at the switch and the verdict ``ok``: a driver fault
    switched to B and applied within the critical time, the fuel step <= 0.5 %; a stuck
    valve alarmed as ``valve`` with no switch."""
    from bus.messages import Event

    events = [m for _, m in stream if isinstance(m, Event)]
    acts = _actuators(stream)
    for ev in events:
        if ev.kind == "supervisor_started":
            critical_time_s = float(ev.detail.get("critical_time_s") or critical_time_s)
    onset = next((ev.k for ev in events if ev.kind == "fault_injected"
                  and dict(ev.detail.get("fault") or {}).get("type") == "actuator"), None)
    if onset is None:
        return {"ok": False, "why": "the fault was not injected"}

    def ms(k: int | None) -> float | None:
        return None if k is None else (k - onset) * 1e3 / rate_hz

    found = next((ev for ev in events if ev.kind == "actuator_fault" and ev.k >= onset), None)
    switches = [ev for ev in events if ev.kind == "lane_switched" and ev.k >= onset]
    out: dict[str, Any] = {
        "onset_k": onset, "critical_time_s": critical_time_s,
        "found_class": None if found is None else found.detail.get("class"),
        "found_lane": None if found is None else found.detail.get("lane"),
        "found_ms": ms(None if found is None else found.k),
        "switches": len(switches), "decision_ms": ms(switches[0].k if switches else None)}
    if kind != "driver_open":
        out["ok"] = out["found_class"] == "valve" and not switches
        return out
    applied = next((k for k in sorted(acts) if k >= onset and acts[k].lane == "B"), None)
    out["applied_ms"] = ms(applied)
    out["fuel_step"] = fuel_step(acts, applied, onset)
    if applied is not None and onset in acts and acts[onset].t_wall and acts[applied].t_wall:
        out["applied_wall_ms"] = (acts[applied].t_wall - acts[onset].t_wall) * 1e3
    step = out["fuel_step"]
    out["ok"] = bool(out["found_class"] == "driver" and out["found_lane"] == "A" and applied
                     is not None and out["applied_ms"] <= critical_time_s * 1e3 + 1e-6
                     and step is not None and abs(step["pct"]) <= FUEL_STEP_MAX_PCT)
    return out


class _Killer:
    """Watches the rig's frames on its own session and SIGKILLs the active lane's process
    at frame ``kill_k`` (the lane the latest assignment names)."""

    def __init__(self, out: Path, endpoint: str, prefix: str, kill_k: int) -> None:
        self.out, self.endpoint, self.prefix, self.kill_k = out, endpoint, prefix, kill_k
        self.done = threading.Event()
        self.stop = threading.Event()
        self.result: dict[str, Any] = {}
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        from bus.codec import unpack
        from bus.session import open_session

        pids = wait_for_pids(self.out, self.stop)
        if pids is None:
            return
        active = ["A"]
        session = open_session(endpoint=self.endpoint)
        try:
            def on_assignment(sample: Any) -> None:
                # a malformed sample or a lane already gone: no kill, the trial says so
                with contextlib.suppress(Exception):
                    active[0] = str(unpack(sample.payload.to_bytes())["active_lane"])

            def on_sensors(sample: Any) -> None:
                if self.done.is_set():
                    return
                with contextlib.suppress(Exception):
                    k = int(unpack(sample.payload.to_bytes())["k"])
                    if k >= self.kill_k:
                        lane = active[0]
                        pid = pids[f"lane_{lane}"]
                        # stamped before the signal: a preempted thread would otherwise stamp
                        # it late, after the supervisor already saw the lane gone
                        wall = time.time()
                        os.kill(pid, signal.SIGKILL)
                        self.result = {"lane": lane, "pid": pid, "seen_k": k, "wall": wall}
                        self.done.set()

            subs = [session.declare_subscriber(f"{self.prefix}/supervisor/assignment",
                                               on_assignment),
                    session.declare_subscriber(f"{self.prefix}/plant/sensors/1", on_sensors)]
            while not (self.done.is_set() or self.stop.wait(0.05)):
                pass
            for s in subs:
                s.undeclare()
        finally:
            session.close()


def kill_trial(i: int, rng: np.random.Generator, rate_hz: float, folder: Path,
               priority: str = "fifo") -> dict[str, Any]:
    from deploy.rig.options import RunOptions
    from deploy.rig.run import run
    from plant.scenario import load_scenario
    from supervisor.config import load_supervisor_config
    from supervisor.timing import fault_timing

    kill_k = round(float(rng.uniform(*KILL_WINDOW_S)) * rate_hz)
    scenario = rig_scenario(folder, f"bench_kill_{i}", duration_s=KILL_WINDOW_S[1] + 2.0,
                            rate_hz=rate_hz, seed=100 + i, load_step=False)
    sc = load_scenario(scenario)
    deadline = load_supervisor_config(sc.supervisor, sc.path).lane.command_deadline_frames
    out, prefix = folder / f"kill{i}", f"bench/kill{free_port()}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    killer = _Killer(out, endpoint, prefix, kill_k)
    killer.thread.start()
    try:
        rc = run(scenario, RunOptions(mode="realtime", out=out, nodes=full_rig(),
                                      prefix=prefix, endpoint=endpoint, priority=priority,
                                      collect=False)).exit_code
    finally:
        killer.stop.set()
        killer.thread.join(timeout=10)
    # the supervisor declares a lane stopped after this many frames without a command: the
    # floor under kill -> detected
    trial: dict[str, Any] = {"trial": i, "kill_frame_planned": kill_k, "exit_code": rc,
                             "command_deadline_ms": deadline / rate_hz * 1e3}
    if not killer.done.is_set():
        return {**trial, "switched": False, "why": "the lane was not killed"}
    kill = killer.result
    trial.update(killed_lane=kill["lane"])
    if not (out / "recording.mcap").exists():
        return {**trial, "switched": False, "why": f"no recording (exit code {rc})"}
    stream = _stream_of_run(out, prefix)
    wall = _wall(stream)
    # the kill's frame: the one whose period it fell in (the last sampled before it); the
    # supervisor's step of that frame may already miss the lane's liveliness token
    before = [k for k in sorted(wall) if wall[k] <= kill["wall"]]
    kill_k_seen = before[-1] if before else None
    trial["kill_frame"] = kill_k_seen
    summary = out / "summary.json"
    if summary.exists():
        trial["late_frames"] = json.loads(summary.read_text())["distributed"]["late_frames"]
    timing = fault_timing(stream, frame_rate_hz=rate_hz)
    chain = next((lf for lf in timing["lane_faults"] if lf["lane"] == kill["lane"]
                  and kill_k_seen is not None and lf["detected_k"] >= kill_k_seen), None)
    if chain is None or kill_k_seen is None:
        return {**trial, "switched": False, "why": "no lane fault after the kill"}
    other = "B" if kill["lane"] == "A" else "A"
    trial["switched"] = chain["switched_to"] == other
    trial["lane_faults_before"] = sum(1 for lf in timing["lane_faults"]
                                      if lf["detected_k"] < kill_k_seen)
    if trial["lane_faults_before"]:
        trial["why"] = "not timed: a lane fault before the kill (the rig missed real time)"

    def ms(k: int | None) -> float | None:
        return None if k is None else (k - kill_k_seen) / rate_hz * 1e3

    def wall_ms(k: int | None) -> float | None:
        return None if k is None or k not in wall else (wall[k] - kill["wall"]) * 1e3

    trial.update(detected_ms=ms(chain["detected_k"]), decision_ms=ms(chain["decision_k"]),
                 applied_ms=ms(chain["applied_k"]),
                 detected_wall_ms=wall_ms(chain["detected_k"]),
                 decision_wall_ms=wall_ms(chain["decision_k"]),
                 applied_wall_ms=wall_ms(chain["applied_k"]),
                 critical_time_s=timing["critical_time_s"],
                 fuel_step=fuel_step(_actuators(stream), chain["applied_k"], kill_k_seen))
    return trial
