"""``duallane bench switching --trials N``: fault onset to the new lane's command applied.

Each trial runs the full rig as five processes (``--mode realtime``, the default, or
``lockstep``) with a hard fault on the active lane's own channel: compressor delivery
pressure, channel 1, reading 10 % low, 2 s after the supervisor's settling time (the
thresholds file's ``settle_s``: before it, the virtual sensor is not used). From the
recording:

- confirmation: fault onset (the plant's ``fault_injected`` frame) to ``fault_confirmed``;
- switch: the first assignment naming lane B (and the reason the supervisor gave);
- switching: that assignment to the plant applying lane B's command (first ``actuator``
  frame with lane B as the assigned source);
- total, in simulated time (frames / rate) and, in realtime, wall time (sensor sample of the
  onset frame to that actuator frame's sample), against the supervisor's critical time.

Trials differ by seed (sensor noise). A trial without a switch is reported as such.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from bus.errors import UserError
from bus.session import free_port
from deploy.benchmarks import full_rig, machine, print_table, rig_scenario, workdir, write_json

FAULT = """
[[sensor_faults]]
signal = "p3"
channel = "1"
kind = "bias"
start_s = {start_s!r}
value_pct = -10.0
"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=None, help="runs (default 5, --quick 1)")
    parser.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime",
                        help="realtime (default) or lockstep")
    parser.add_argument("--rate", type=float, default=100.0, help="frame rate [Hz] (default 100)")
    parser.add_argument("--keep", default=None, metavar="DIR",
                        help="keep the runs' outputs in DIR (default: a temporary folder)")


def measure(out: Path, prefix: str, rate_hz: float, wall_clock: bool) -> dict[str, Any]:
    """The switching chain of one run, from its outputs (``wall_clock``: a realtime run,
    whose sample times mean something).

    The switch is the first assignment after the onset that names lane B, its reason the
    ``lane_switched`` event of that frame (if recorded).
    """
    from deploy.recording import decoded_stream, read_recording

    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    onset = next((e for e in events if e["kind"] == "fault_injected"), None)
    if onset is None:
        return {"switched": False, "why": "no fault_injected event"}
    k0 = onset["k"]
    confirmed = next((e["k"] for e in events if e["kind"] == "fault_confirmed"
                      and e["k"] >= k0 and e["detail"].get("signal") == "p3"), None)
    wall: dict[int, float] = {}
    switch_k = applied_k = None
    active_at_onset = "A"
    for key, msg, _ in decoded_stream(read_recording(out / "recording.mcap"), prefix):
        if key == "plant/sensors/1":
            wall[msg.k] = msg.t_wall
        elif key == "supervisor/assignment" and msg.k < k0:
            active_at_onset = msg.active_lane
        elif (key == "supervisor/assignment" and switch_k is None and msg.k >= k0
              and msg.active_lane == "B"):
            switch_k = msg.k
        elif (key == "plant/actuator" and applied_k is None and msg.k > k0
              and msg.lane == "B" and msg.source == "assigned"):
            applied_k = msg.k
    if active_at_onset != "A":
        # the rig had already left lane A (a lane fault before the onset): nothing to time
        return {"onset_frame": k0, "switched": False, "why": "lane B active before the fault"}
    res: dict[str, Any] = {"onset_frame": k0, "switched": applied_k is not None}
    reason = next((e["detail"].get("reason") for e in events
                   if e["kind"] == "lane_switched" and e["k"] == switch_k), None)
    if reason is not None:
        res["reason"] = reason

    def ms(frames: int) -> float:
        return frames / rate_hz * 1e3

    if confirmed is not None:
        res["confirmation_ms"] = ms(confirmed - k0)
    if switch_k is not None:
        res["switch_frame"] = switch_k
    if applied_k is not None:
        res["applied_frame"] = applied_k
        res["total_ms"] = ms(applied_k - k0)
        if switch_k is not None:
            res["switching_ms"] = ms(applied_k - switch_k)
        if wall_clock and k0 in wall and applied_k in wall:
            res["total_wall_ms"] = (wall[applied_k] - wall[k0]) * 1e3
    return res


def run(trials: int, mode: str, rate_hz: float, keep: str | None) -> dict[str, Any]:
    from deploy.launcher import DistributedOptions, run_distributed
    from plant.scenario import load_scenario
    from supervisor.config import load_supervisor_config, load_thresholds

    # steady full load; the fault once the supervisor uses the virtual sensor (its settling
    # time after start-up, from the thresholds file) and the virtual sensor is tuning
    start_s = load_thresholds().settle_s + 2.0
    duration_s = start_s + 1.0
    results = []
    critical_s = None
    with workdir(keep) as folder:
        for i in range(trials):
            scenario = rig_scenario(folder, f"bench_switching_{i}", duration_s=duration_s,
                                    rate_hz=rate_hz, seed=i + 1, load_step=False,
                                    extra=FAULT.format(start_s=start_s))
            if critical_s is None:
                sc = load_scenario(scenario)
                critical_s = load_supervisor_config(sc.supervisor, sc.path).critical_time_s
            out = folder / f"trial{i}"
            prefix = f"bench/switching{free_port()}"
            opts = DistributedOptions(
                scenario=scenario, mode=mode, out=out, nodes=full_rig(), prefix=prefix,
                endpoint=f"tcp/127.0.0.1:{free_port()}", quiet=True, plots=False)
            rc = run_distributed(None, opts)
            trial = {"trial": i, "seed": i + 1, "exit_code": rc}
            if (out / "events.jsonl").exists():
                trial.update(measure(out, prefix, rate_hz, wall_clock=mode == "realtime"))
                dist = json.loads((out / "summary.json").read_text())["distributed"]
                # a rig that cannot keep real time explains a trial without a switch
                trial["late_frames"] = dist["late_frames"]
                trial["lane_faults"] = sum(1 for line in (out / "events.jsonl").open()
                                           if '"kind": "lane_fault"' in line)
            results.append(trial)
    return {"benchmark": "switching", "mode": mode, "rate_hz": rate_hz, "trials": results,
            "critical_time_s": critical_s, "machine": machine(),
            "summary": summarize(results, critical_s)}


def summarize(trials: list[dict[str, Any]], critical_s: float | None) -> dict[str, Any]:
    def stats(name: str) -> dict[str, float] | None:
        vals = [t[name] for t in trials if name in t]
        if not vals:
            return None
        return {"mean": float(np.mean(vals)), "min": float(np.min(vals)),
                "max": float(np.max(vals))}

    totals = [t["total_ms"] for t in trials if "total_ms" in t]
    within = None
    if critical_s is not None:
        within = sum(1 for t in totals if t <= critical_s * 1e3)
    return {"switched": sum(1 for t in trials if t.get("switched")), "of": len(trials),
            "confirmation_ms": stats("confirmation_ms"), "switching_ms": stats("switching_ms"),
            "total_ms": stats("total_ms"), "total_wall_ms": stats("total_wall_ms"),
            "within_critical_time": within}


def main(args: argparse.Namespace) -> int:
    trials = args.trials if args.trials is not None else (1 if args.quick else 5)
    if not 1 <= trials <= 100:
        raise UserError(f"--trials: expected 1..100, got {trials}")
    if not 10.0 <= args.rate <= 1000.0:
        raise UserError(f"--rate: expected 10..1000 Hz, got {args.rate}")
    res = run(trials, args.mode, args.rate, args.keep)
    s = res["summary"]

    def fmt(d: dict[str, float] | None) -> str:
        return "-" if d is None else (f"mean {d['mean']:.1f} ms (min {d['min']:.1f}, "
                                      f"max {d['max']:.1f})")

    crit = res["critical_time_s"]
    print_table(
        f"bench switching: hard p3 fault on lane A's channel, {args.mode}, {args.rate:g} Hz, "
        f"{trials} trial(s); machine {res['machine']}",
        [("switched to lane B", f"{s['switched']} of {s['of']}"),
         ("late frames per trial", [t.get("late_frames") for t in res["trials"]]),
         ("lane faults per trial", [t.get("lane_faults") for t in res["trials"]]),
         ("onset -> confirmed", fmt(s["confirmation_ms"])),
         ("assignment B -> lane B applied", fmt(s["switching_ms"])),
         ("onset -> lane B applied (sim)", fmt(s["total_ms"])),
         ("onset -> lane B applied (wall)", fmt(s["total_wall_ms"])),
         ("critical time", "-" if crit is None else f"{crit * 1e3:.0f} ms"),
         ("within the critical time", f"{s['within_critical_time']} of {s['of']}")])
    write_json(res, args.out)
    return 0
