"""``duallane bench soak --duration S --load N``: a fault-free realtime rig on a busy host.

One realtime run of the full rig (``duallane run`` through the launcher, ``--priority`` as
there) on a scenario with no fault and load steps (full load, then 60 %, 90 %, 50 % and
100 % at equal intervals), beside ``N`` busy loops per core at normal priority (``python
-c "while True: pass"``, started once the rig's processes are up, stopped when they end).
Nothing in the run is a fault, so every diagnosis it makes is a false one. It reports:

- *false sensor faults*: ``fault_isolated`` events (a channel declared soft or hard), and
  ``fault_confirmed`` apart;
- *false lane faults* (``lane_fault``) and *switches* (``lane_switched``);
- *recording gaps*: control messages published and not recorded (``recording_gaps``, the sum
  over the control keys; None when a node's report is missing);
- *rig_overloaded episodes* and the frames they marked (supervisor/rig_timing.py): the
  host's own lateness, counted, not diagnosed;
- the loop latency at the plant (sensor sample to the applied lane's command, p50, p99,
  p99.9, max), late plant frames and fallback frames.

The verdict is clean when the false counts and the gaps are all 0. The machine's load
average is in the result: timing figures on a shared machine are the machine's as much as
the rig's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any, Final

from bus.errors import UserError
from bus.session import free_port
from deploy.exitcodes import ExitCode
from deploy.priority import add_priority_argument
from instruments.benchmarks import (
    full_rig,
    machine,
    rig_scenario,
    wait_for_pids,
    workdir,
    write_json,
)

LOAD_STEPS: Final = (0.6, 0.9, 0.5, 1.0)
"""Load fractions after the initial full load, at equal intervals of the run."""
BUSY: Final = "while True: pass"


def scenario_text(duration_s: float) -> str:
    """The ``[load]`` changes of the soak's scenario: :data:`LOAD_STEPS` at equal intervals."""
    step = duration_s / (len(LOAD_STEPS) + 1)
    changes = ", ".join(f"{{ t_s = {round(step * (i + 1), 2)!r}, frac = {f!r} }}"
                        for i, f in enumerate(LOAD_STEPS))
    return f"changes = [{changes}]"


def busy_loops(out: Path, per_core: int, stop: threading.Event,
               started: list[subprocess.Popen[bytes]]) -> None:
    """Start ``per_core`` busy loops per core once the rig is up (its ``pids.json``)."""
    if per_core <= 0 or wait_for_pids(out, stop) is None:
        return
    for _ in range(per_core * (os.cpu_count() or 1)):
        started.append(subprocess.Popen([sys.executable, "-c", BUSY],
                                        stdin=subprocess.DEVNULL))


def verdict(events: list[dict[str, Any]], dist: dict[str, Any]) -> dict[str, Any]:
    """The soak's counts from a run's events and its summary's ``distributed`` part."""
    def count(kind: str) -> int:
        return sum(1 for e in events if e.get("kind") == kind)

    gaps = dist.get("recording_gaps") or {}
    gap_total = None if any(v is None for v in gaps.values()) else sum(gaps.values())
    rig = dist.get("rig_timing") or {}
    res = {
        "false_sensor_faults": count("fault_isolated"),
        "false_confirmations": count("fault_confirmed"),
        "false_lane_faults": count("lane_fault"),
        "switches": count("lane_switched"),
        "no_healthy_lane": count("no_healthy_lane"),
        "recording_gaps": gap_total,
        "rig_overloaded_episodes": count("rig_overloaded"),
        "rig_marked_frames": rig.get("rig_marked_frames", 0),
        "rig_late_frames": rig.get("rig_late_frames", 0),
        "lane_late_alarms": count("lane_late"),
        "supervisor_lost": count("supervisor_lost"),
        "frames": dist.get("frames"),
        "late_frames": dist.get("late_frames"),
        "fallback_frames": dist.get("fallback_frames"),
        "loop_latency_ms": dist.get("loop_latency_ms") or {},
    }
    res["clean"] = (res["false_sensor_faults"] == res["false_lane_faults"] == res["switches"]
                    == res["no_healthy_lane"] == 0 and gap_total == 0)
    return res


def run(duration_s: float, load: int, rate_hz: float = 100.0, keep: str | None = None,
        priority: str = "fifo") -> dict[str, Any]:
    """The soak run and its verdict (module docstring)."""
    from deploy.rig.options import RunOptions
    from deploy.rig.run import run as run_rig

    with workdir(keep) as folder:
        scenario = rig_scenario(folder, "bench_soak", duration_s=duration_s, rate_hz=rate_hz,
                                load_step=False)
        text = scenario.read_text(encoding="utf-8").replace(
            "initial_frac = 1.0", f"initial_frac = 1.0\n{scenario_text(duration_s)}", 1)
        scenario.write_text(text, encoding="utf-8")
        out = folder / "soak"
        opts = RunOptions(mode="realtime", out=out, nodes=full_rig(),
                          prefix=f"bench/soak{free_port()}",
                          endpoint=f"tcp/127.0.0.1:{free_port()}", priority=priority,
                          collect=False)
        stop, busy = threading.Event(), []  # type: ignore[var-annotated]
        starter = threading.Thread(target=busy_loops, args=(out, load, stop, busy), daemon=True)
        starter.start()
        try:
            rc = run_rig(scenario, opts).exit_code
        finally:
            stop.set()
            starter.join(timeout=10)
            for p in busy:
                p.kill()
                p.wait()
        load_avg = machine()
        if not (out / "summary.json").exists():
            raise UserError(f"the soak run wrote no summary (exit code {rc}); "
                            f"see {out / 'logs'}")
        dist = json.loads((out / "summary.json").read_text())["distributed"]
        events = [json.loads(line) for line in
                  (out / "events.jsonl").read_text().splitlines() if line.strip()]
    return {"benchmark": "soak", "duration_s": duration_s, "load_per_core": load,
            "busy_loops": len(busy), "rate_hz": rate_hz, "priority": priority,
            "machine": load_avg, "exit_code": rc, **verdict(events, dist)}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="seconds of realtime run, 5..86400 (default 300, --quick 10)")
    parser.add_argument("--load", type=int, default=2, metavar="N",
                        help="busy loops per core beside the rig, 0..16 (default 2)")
    parser.add_argument("--rate", type=float, default=100.0, help="frame rate [Hz]")
    parser.add_argument("--keep", default=None, metavar="DIR",
                        help="keep the run's outputs in DIR (default: a temporary folder)")
    add_priority_argument(parser)


def _ms(x: Any) -> str:
    return "-" if x is None else f"{x:.2f}"


def main(args: argparse.Namespace) -> int:
    duration = args.duration if args.duration is not None else (10.0 if args.quick else 300.0)
    if not 5.0 <= duration <= 86400.0:
        raise UserError(f"--duration: expected 5..86400 s, got {duration:g}")
    if not 0 <= args.load <= 16:
        raise UserError(f"--load: expected 0..16 busy loops per core, got {args.load}")
    if not 10.0 <= args.rate <= 1000.0:
        raise UserError(f"--rate: expected 10..1000 Hz, got {args.rate:g}")
    res = run(duration, args.load, args.rate, args.keep, args.priority)
    lat = res["loop_latency_ms"]
    print(f"bench soak: {duration:g} s realtime at {args.rate:g} Hz beside {res['busy_loops']} "
          f"busy loops ({args.load} per core), machine {res['machine']}")
    print(f"  false sensor faults {res['false_sensor_faults']} (confirmations "
          f"{res['false_confirmations']}), false lane faults {res['false_lane_faults']}, "
          f"switches {res['switches']}, recording gaps {res['recording_gaps']}")
    print(f"  rig_overloaded episodes {res['rig_overloaded_episodes']}, "
          f"{res['rig_marked_frames']} frames marked ({res['rig_late_frames']} late); "
          f"late plant frames {res['late_frames']}, fallback frames {res['fallback_frames']} "
          f"of {res['frames']}")
    print(f"  loop latency at the plant [ms]  p50 {_ms(lat.get('p50'))}, p99 "
          f"{_ms(lat.get('p99'))}, p99.9 {_ms(lat.get('p99_9'))}, max {_ms(lat.get('max'))}")
    print(f"  verdict: {'clean' if res['clean'] else 'NOT clean'} (exit code of the run "
          f"{res['exit_code']})")
    write_json(res, args.out)
    clean = res["clean"] and res["exit_code"] == 0
    return ExitCode.OK if clean else ExitCode.TARGET_MISSED
