"""``duallane bench switching --trials N --kills M``: fault onset to the new lane's command.

Two kinds of trial, both timed with the supervisor's fault timing chain
(:func:`supervisor.timing.fault_timing`):

- **sensor trials** (``--trials``): a hard bias on the active lane's own channel (channel 1,
  lane A) of a random signal, random sign and random size (5-15 % of the full-load value),
  at a random frame 1-3 s after the supervisor's settling time (``settle_s`` of the
  thresholds file: before it the virtual sensor is not used). Chain: onset -> first residual
  crossing -> confirmed -> isolated -> decision (the assignment with the new epoch) -> new
  lane's command applied by the plant, against the critical time. In process by default
  (fast, deterministic); ``--mode lockstep|realtime`` runs them as five processes.
- **actuator trials** (``--actuator-trials N``: N of each): ``driver_open`` on the active
  lane's coil (lane A) at a random frame 2-4 s into the run (chain: onset -> the supervisor's
  ``actuator_fault`` (class ``driver``) -> decision -> lane B's command applied, against the
  critical time, and the fuel step at the switch, which must be <= 0.5 %); and ``stuck`` (the
  valve holds): an ``actuator_fault`` of class ``valve`` and no lane switch. Same modes as
  the sensor trials.
- **kill trials** (``--kills``): a realtime five-process run in which the active lane's node
  process gets SIGKILL at a random frame (2-4 s into the run). Chain: kill -> the
  supervisor's ``lane_fault`` (stopped) -> decision -> the other lane's command applied, in
  frames and in wall time from the kill.

For each switch, the fuel step: the change of the plant's fuel demand between the last frame
on the old lane and the first on the new one. ``--out FILE`` writes JSON and, next to it,
a PNG of the distributions (``--png`` to choose the file).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from bus.errors import UserError
from bus.keys import REL
from bus.session import free_port
from bus.signals import SIGNALS
from deploy.priority import add_priority_argument
from instruments.benchmarks import (
    full_rig,
    machine,
    png_path,
    print_table,
    rig_scenario,
    wait_for_pids,
    workdir,
    write_json,
)

FAULT = """
[[sensor_faults]]
signal = "{signal}"
channel = "1"
kind = "bias"
start_s = {start_s!r}
value_pct = {value_pct!r}
"""

SENSOR_MODES = ("inprocess", "lockstep", "realtime")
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


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=None,
                        help="sensor-fault trials (default 10, --quick 1)")
    parser.add_argument("--kills", type=int, default=None,
                        help="trials killing the active lane's process (default 3, --quick 1)")
    parser.add_argument("--actuator-trials", type=int, default=None,
                        help="actuator trials of each kind, driver_open on the active lane "
                             "and stuck (default 10, --quick 1)")
    parser.add_argument("--mode", choices=SENSOR_MODES, default="inprocess",
                        help="how sensor trials run (default inprocess; kills are realtime)")
    parser.add_argument("--rate", type=float, default=100.0, help="frame rate [Hz] (default 100)")
    parser.add_argument("--seed", type=int, default=1, help="draws of the trials (default 1)")
    parser.add_argument("--png", default=None, help="histogram file (default: --out's .png)")
    add_priority_argument(parser)
    parser.add_argument("--keep", default=None, metavar="DIR",
                        help="keep the runs' outputs in DIR (default: a temporary folder)")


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


def summarize_actuator(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Per kind: trials, verdicts ok, alarms, switches; for driver_open the chain's stats."""
    out: dict[str, Any] = {}
    for kind in ("driver_open", "stuck"):
        ts = [t for t in trials if t["kind"] == kind]
        row: dict[str, Any] = {"trials": len(ts), "ok": sum(1 for t in ts if t.get("ok")),
                               "alarmed": sum(1 for t in ts if t.get("found_class")),
                               "switched": sum(1 for t in ts if t.get("switches"))}
        for name in ("found_ms", "decision_ms", "applied_ms", "applied_wall_ms"):
            row[name] = stats([t[name] for t in ts if t.get(name) is not None])
        row["fuel_step_pct"] = stats([t["fuel_step"]["pct"] for t in ts if t.get("fuel_step")])
        out[kind] = row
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


def stats(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    a = np.asarray(values, dtype=float)
    return {"n": len(a), "mean": float(a.mean()), "min": float(a.min()),
            "p50": float(np.median(a)), "max": float(a.max())}


def summarize(trials: list[dict[str, Any]], steps: tuple[str, ...]) -> dict[str, Any]:
    # a trial whose rig had a lane fault before the fault or kill (it missed real time) does
    # not time the chain: the supervisor had already left the lane, or latched the other one
    timed = [t for t in trials if not t.get("lane_faults_before")]

    def vals(name: str) -> list[float]:
        return [t[name] for t in timed if t.get(name) is not None]

    out: dict[str, Any] = {"trials": len(trials), "timed": len(timed),
                           "switched": sum(1 for t in timed if t.get("switched"))}
    for s in steps:
        out[f"{s}_ms"] = stats(vals(f"{s}_ms"))
    out["applied_wall_ms"] = stats(vals("applied_wall_ms"))
    out["fuel_step_pct"] = stats([t["fuel_step"]["pct"] for t in timed if t.get("fuel_step")])
    out["new_lane_vs_onset_pct"] = stats([t["fuel_step"]["vs_onset_pct"] for t in timed
                                          if t.get("fuel_step")
                                          and "vs_onset_pct" in t["fuel_step"]])
    crit = next((t["critical_time_s"] for t in trials if t.get("critical_time_s")), None)
    out["critical_time_s"] = crit
    out["command_deadline_ms"] = next((t["command_deadline_ms"] for t in trials
                                       if "command_deadline_ms" in t), None)
    if crit is not None:
        out["within_critical_time"] = sum(1 for v in vals("applied_ms") if v <= crit * 1e3 + 1e-6)
    return out


SENSOR_STEPS = ("first_crossing", "confirmed", "isolated", "decision", "applied")
KILL_STEPS = ("detected", "decision", "applied")


def run(trials: int, kills: int, mode: str, rate_hz: float, seed: int, keep: str | None,
        priority: str = "fifo", actuator_trials: int = 0) -> dict[str, Any]:
    from supervisor.config import load_thresholds

    settle_s = load_thresholds().settle_s
    rng = np.random.default_rng(seed)
    with workdir(keep) as folder:
        sensor = [sensor_trial(i, draw_fault(rng, settle_s, rate_hz), mode, rate_hz, folder,
                               seed * 1000 + i, priority) for i in range(trials)]
        killed = [kill_trial(i, rng, rate_hz, folder, priority) for i in range(kills)]
        actuator = []
        for i in range(actuator_trials):
            for kind in ("driver_open", "stuck"):
                start = round(round(rng.uniform(*ACTUATOR_ONSET_S) * rate_hz) / rate_hz, 6)
                actuator.append(actuator_trial(i, kind, start, mode, rate_hz, folder,
                                               seed * 1000 + 500 + i, priority))
    return {"benchmark": "switching", "mode": mode, "rate_hz": rate_hz, "seed": seed,
            "priority": priority,
            "settle_s": settle_s, "machine": machine(),
            "sensor_trials": sensor, "kill_trials": killed, "actuator_trials": actuator,
            "summary": {"sensor": summarize(sensor, SENSOR_STEPS),
                        "kill": summarize(killed, KILL_STEPS),
                        "actuator": summarize_actuator(actuator)}}


def plot(res: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    crit = (res["summary"]["sensor"].get("critical_time_s")
            or res["summary"]["kill"].get("critical_time_s"))
    for ax, trials, steps, title in (
            (axes[0], res["sensor_trials"], SENSOR_STEPS, "sensor fault: onset -> step"),
            (axes[1], res["kill_trials"], KILL_STEPS, "lane killed: kill -> step")):
        for step in steps:
            v = [t[f"{step}_ms"] for t in trials if t.get(f"{step}_ms") is not None]
            if v:
                ax.plot(sorted(v), np.arange(1, len(v) + 1) / len(v), drawstyle="steps-post",
                        marker=".", label=step)
        if crit:
            ax.axvline(crit * 1e3, color="k", ls="--", lw=1, label="critical time")
        ax.set(title=title, xlabel="ms (frames / rate)", ylabel="fraction of trials")
        _legend_or_none(ax)
    switches = [t["fuel_step"] for t in res["sensor_trials"] + res["kill_trials"]
                if t.get("fuel_step")]
    for name, label in (("pct", "step at the switch"), ("vs_onset_pct", "new lane vs before")):
        v = [f[name] for f in switches if name in f]
        if v:
            axes[2].hist(v, bins=max(5, len(v) // 2), histtype="step", label=label)
    axes[2].set(title="fuel demand at the switch", xlabel="% of the demand before",
                ylabel="switches")
    _legend_or_none(axes[2])
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _legend_or_none(ax: Any) -> None:
    """A legend, or "no trials" on a panel with nothing drawn (``--trials 0``)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "no trials", ha="center", va="center", transform=ax.transAxes)


def _fmt(d: dict[str, float] | None) -> str:
    return "-" if d is None else (f"p50 {d['p50']:.1f}  mean {d['mean']:.1f}  "
                                  f"min {d['min']:.1f}  max {d['max']:.1f}  (n={d['n']})")


def main(args: argparse.Namespace) -> int:
    trials = args.trials if args.trials is not None else (1 if args.quick else 10)
    kills = args.kills if args.kills is not None else (1 if args.quick else 3)
    act = (args.actuator_trials if args.actuator_trials is not None
           else (1 if args.quick else 10))
    if (not 0 <= trials <= 200 or not 0 <= kills <= 50 or not 0 <= act <= 200
            or trials + kills + act == 0):
        raise UserError("--trials 0..200, --kills 0..50 and --actuator-trials 0..200, not all "
                        f"0; got {trials}, {kills}, {act}")
    if not 10.0 <= args.rate <= 1000.0:
        raise UserError(f"--rate: expected 10..1000 Hz, got {args.rate}")
    png = png_path(args)
    res = run(trials, kills, args.mode, args.rate, args.seed, args.keep, args.priority, act)
    s, kk = res["summary"]["sensor"], res["summary"]["kill"]
    crit = s.get("critical_time_s") or kk.get("critical_time_s")
    rows = _chain_rows("sensor trials: switched to B", args.mode, "onset", SENSOR_STEPS, s)
    rows += _chain_rows("kill trials: switched", "realtime", "kill", KILL_STEPS, kk)
    rows += _actuator_rows(res["summary"]["actuator"], args.mode)
    rows += [("  supervisor's lane command deadline", "-" if kk["command_deadline_ms"] is None
              else f"{kk['command_deadline_ms']:.0f} ms"),
             ("critical time", "-" if crit is None else f"{crit * 1e3:.0f} ms")]
    print_table(f"bench switching: {args.rate:g} Hz, seed {args.seed}; machine "
                f"{res['machine']}", rows)
    print("\nper trial:")
    for t in res["sensor_trials"]:
        print(f"  sensor {t['trial']:>2}: {t['signal']:>4} {t['value_pct']:+6.2f} % at "
              f"{t['start_s']:.2f} s: {t.get('isolated_state') or '-':>4}, switched "
              f"{'yes' if t.get('switched') else 'no '}, applied {_ms(t.get('applied_ms'))}"
              f", fuel step {_pct(t.get('fuel_step'))}{_why(t)}")
    for t in res["kill_trials"]:
        print(f"  kill   {t['trial']:>2}: lane {t.get('killed_lane', '-')} at frame "
              f"{t.get('kill_frame', '-')}: switched {'yes' if t.get('switched') else 'no '}"
              f", detected {_ms(t.get('detected_ms'))}, applied {_ms(t.get('applied_ms'))}"
              f" (wall {_ms(t.get('applied_wall_ms'))}), fuel step {_pct(t.get('fuel_step'))}"
              f"{_why(t)}")
    for t in res["actuator_trials"]:
        print(f"  actuator {t['trial']:>2}: {t['kind']:>11} at {t['start_s']:.2f} s: found "
              f"{t.get('found_class') or '-'} {t.get('found_lane') or ''} "
              f"{_ms(t.get('found_ms'))}, switches {t.get('switches', '-')}"
              + (f", applied {_ms(t.get('applied_ms'))}, fuel step {_pct(t.get('fuel_step'))}"
                 if t["kind"] == "driver_open" else "")
              + f": {'ok' if t.get('ok') else 'NOT ok'}{_why(t)}")
    write_json(res, args.out)
    if png is not None:
        plot(res, png)
        print(f"histogram: {png}")
    return 0


def _chain_rows(title: str, mode: str, start: str, steps: tuple[str, ...],
                summary: dict[str, Any]) -> list[tuple[str, Any]]:
    """The table rows of one kind of trial: the chain from ``start`` (onset or kill)."""
    x = summary
    return [(title, f"{x['switched']} of {x['timed']} timed, {x['trials']} run ({mode})"),
            *((f"  {start} -> {step}", _fmt(x[f"{step}_ms"])) for step in steps),
            (f"  {start} -> applied (wall)", _fmt(x["applied_wall_ms"])),
            ("  fuel step at the switch [%]", _fmt(x["fuel_step_pct"])),
            (f"  new lane's fuel vs before {start} [%]", _fmt(x["new_lane_vs_onset_pct"])),
            ("  within the critical time", f"{x.get('within_critical_time', '-')} of "
                                           f"{x['timed']}")]


def _actuator_rows(summary: dict[str, Any], mode: str) -> list[tuple[str, Any]]:
    """The table rows of the actuator trials."""
    d, s = summary["driver_open"], summary["stuck"]
    if not d["trials"] and not s["trials"]:
        return []
    return [("actuator trials: driver_open on lane A",
             f"{d['ok']} of {d['trials']} switched and applied in the critical time with a fuel "
             f"step <= {FUEL_STEP_MAX_PCT} % ({mode})"),
            ("  onset -> actuator_fault", _fmt(d["found_ms"])),
            ("  onset -> applied", _fmt(d["applied_ms"])),
            ("  onset -> applied (wall)", _fmt(d["applied_wall_ms"])),
            ("  fuel step at the switch [%]", _fmt(d["fuel_step_pct"])),
            ("actuator trials: stuck valve",
             f"{s['ok']} of {s['trials']} alarmed (valve) without a switch; switched "
             f"{s['switched']}"),
            ("  onset -> actuator_fault", _fmt(s["found_ms"]))]


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f} ms"


def _pct(step: dict[str, float] | None) -> str:
    return "-" if not step else f"{step['pct']:+.2f} %"


def _why(t: dict[str, Any]) -> str:
    return f" ({t['why']})" if t.get("why") else ""
