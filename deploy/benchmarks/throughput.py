"""``duallane bench throughput``: frames per second and real-time factor, inprocess and
lockstep, with a cProfile summary of the top functions of the in-process rig.

Both modes run the reference manoeuvre (``scenarios/no_fault.toml``, shortened to
``--duration``) on the full rig. Inprocess: frames / wall time of the whole run
(outputs sink included). Lockstep: frames / wall time between the first and the last sensor
frame at the recorder (start-up and output writing left out).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time
from pathlib import Path
from typing import Any

from bus.errors import UserError
from bus.session import free_port
from deploy.benchmarks import full_rig, machine, print_table, workdir, write_json

REFERENCE = "no_fault"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated seconds per mode (default 20, --quick 1)")
    parser.add_argument("--top", type=int, default=15, help="functions in the profile (15)")
    parser.add_argument("--keep", default=None, metavar="DIR",
                        help="keep the lockstep run's outputs in DIR")


def inprocess(duration_s: float, profile_top: int) -> dict[str, Any]:
    from deploy.inprocess import run_scenario
    from deploy.outputs import RunRecorder
    from plant.scenario import load_scenario

    sc = load_scenario(REFERENCE).with_duration(duration_s)
    nodes = full_rig()
    kw = {"with_virtual": "virtual_sensor" in nodes, "with_supervisor": "supervisor" in nodes}
    t0 = time.perf_counter()
    run_scenario(sc, RunRecorder(), **kw)
    wall = time.perf_counter() - t0
    prof = cProfile.Profile()
    prof.enable()
    run_scenario(sc, RunRecorder(), **kw)
    prof.disable()
    # pstats keeps (primitive calls, calls, own time, cumulative time, callers) per function
    rows = pstats.Stats(prof).stats.items()  # type: ignore[attr-defined]
    top = [{"function": f"{path}:{line}({func})", "calls": calls,
            "tottime_s": round(tottime, 4), "cumtime_s": round(cumtime, 4)}
           for (path, line, func), (_, calls, tottime, cumtime, _) in
           sorted(rows, key=lambda kv: kv[1][2], reverse=True)[:profile_top]]
    by_part: dict[str, float] = {}
    for (path, _, _), (_, _, tottime, _, _) in rows:
        part = where(path)
        by_part[part] = by_part.get(part, 0.0) + tottime
    total = sum(by_part.values()) or 1.0
    parts = [{"part": p, "tottime_s": round(t, 4), "share": round(t / total, 4)}
             for p, t in sorted(by_part.items(), key=lambda kv: kv[1], reverse=True)]
    return {"frames": sc.frames, "wall_s": wall, "frames_per_s": sc.frames / wall,
            "realtime_factor": sc.duration_s / wall, "profile_top": top,
            "profile_by_part": parts}


PARTS = ("bus", "plant", "lanes", "virtual_sensor", "supervisor", "deploy")


def where(path: str) -> str:
    """The part of the system a profiled function belongs to: a project package, numpy or
    scipy, or the rest (the Python runtime and the standard library)."""
    parts = Path(path).parts
    for lib in ("numpy", "scipy"):
        if lib in parts:
            return lib
    if "site-packages" not in parts:
        for i in range(len(parts) - 1, -1, -1):  # the innermost project package wins
            if parts[i] in PARTS:
                return parts[i]
    return "python / other"


def lockstep(duration_s: float, keep: str | None) -> dict[str, Any]:
    from deploy.launcher import DistributedOptions, run_distributed
    from deploy.recording import read_recording
    from plant.scenario import load_scenario

    sc = load_scenario(REFERENCE)
    with workdir(keep) as folder:
        out = folder / "lockstep"
        prefix = f"bench/throughput{free_port()}"
        opts = DistributedOptions(
            scenario=Path(sc.path), mode="lockstep", out=out,
            nodes=full_rig(), duration_s=duration_s, prefix=prefix,
            endpoint=f"tcp/127.0.0.1:{free_port()}", quiet=True, plots=False)
        rc = run_distributed(None, opts)
        times = [r.log_time_ns for r in read_recording(out / "recording.mcap")
                 if r.key == f"{prefix}/plant/sensors/1"]
    if len(times) < 2:
        raise UserError(f"the lockstep run recorded {len(times)} frames (exit code {rc})")
    span = (max(times) - min(times)) * 1e-9
    frames = len(times) - 1
    return {"exit_code": rc, "frames": len(times), "wall_s": span,
            "frames_per_s": frames / span,
            "realtime_factor": frames / sc.frame_rate_hz / span}


def main(args: argparse.Namespace) -> int:
    duration = args.duration if args.duration is not None else (1.0 if args.quick else 20.0)
    if not 0.1 <= duration <= 3600.0:
        raise UserError(f"--duration: expected 0.1..3600 s, got {duration}")
    if not 1 <= args.top <= 100:
        raise UserError(f"--top: expected 1..100, got {args.top}")
    ip = inprocess(duration, args.top)
    ls = lockstep(duration, args.keep)
    res = {"benchmark": "throughput", "scenario": REFERENCE, "duration_s": duration,
           "nodes": list(full_rig()), "machine": machine(), "inprocess": ip, "lockstep": ls}
    print_table(
        f"bench throughput: {REFERENCE}, {duration:g} s simulated, nodes "
        f"{', '.join(res['nodes'])}; machine {res['machine']}",
        [("inprocess  frames/s", f"{ip['frames_per_s']:.0f}"),
         ("           real-time factor", f"x{ip['realtime_factor']:.2f}"),
         ("lockstep   frames/s", f"{ls['frames_per_s']:.0f}"),
         ("           real-time factor", f"x{ls['realtime_factor']:.2f}"),
         ("lockstep / inprocess", f"{ls['frames_per_s'] / ip['frames_per_s']:.2f}")])
    print("\ncProfile of the in-process rig, own time by part:")
    for row in ip["profile_by_part"]:
        print(f"  {row['tottime_s']:8.3f} s  {100 * row['share']:5.1f} %  {row['part']}")
    print(f"\ncProfile of the in-process rig, top {args.top} by own time:")
    for row in ip["profile_top"]:
        print(f"  {row['tottime_s']:8.3f} s own  {row['cumtime_s']:8.3f} s cum  "
              f"{row['calls']:>8} calls  {row['function']}")
    write_json(res, args.out)
    return 0
