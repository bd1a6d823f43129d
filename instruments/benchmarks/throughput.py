"""``duallane bench throughput``: frames per second and real-time factor, inprocess and
lockstep, with a cProfile summary of the top functions of the in-process rig.

Both modes run the reference manoeuvre (``scenarios/no_fault.toml``, shortened to
``--duration``) on the full rig. Inprocess: frames / time of the frames, the outputs
sink included and its columns packed (what a campaign case costs per frame once its worker
has imported the code), in wall time and in the process's CPU time (per core: on a shared
machine the wall time also counts other processes); building the rig (trim, calibration,
sensitivities) is timed apart, and the first, cold build (imports) left out. Lockstep: frames
/ wall time between the first and the last sensor frame at the recorder (start-up and output
writing left out).

``--baseline TREE`` times another source tree of the project (e.g. ``git worktree add
/tmp/base COMMIT``) against this one: in-process runs, each in a fresh process, alternating
the two trees, every run timed by the same function (:func:`timed_run`, its source handed to
the child) so that only the code measured differs.
"""

from __future__ import annotations

import argparse
import cProfile
import inspect
import json
import math
import os
import pstats
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

from bus.errors import UserError
from bus.session import free_port
from instruments.benchmarks import full_rig, machine, print_table, workdir, write_json

REFERENCE = "no_fault"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated seconds per mode (default 20, --quick 1)")
    parser.add_argument("--top", type=int, default=15, help="functions in the profile (15)")
    parser.add_argument("--keep", default=None, metavar="DIR",
                        help="keep the lockstep run's outputs in DIR")
    parser.add_argument("--repeat", type=int, default=1, metavar="N",
                        help="timed in-process runs; the best is reported (1)")
    parser.add_argument("--inprocess-only", action="store_true",
                        help="skip the lockstep run")
    parser.add_argument("--baseline", default=None, metavar="TREE",
                        help="also time the in-process rig of the project's source tree TREE "
                        "against this one, alternating, --repeat runs each (at least 2)")


def timed_run(scenario: str, duration_s: float, warm_up: bool = False) -> dict[str, float]:
    """One in-process run of the full rig on ``scenario`` shortened to ``duration_s``: wall
    and CPU seconds of its frames (the outputs sink included, its columns packed) and of the
    rig's build. ``warm_up``: a 0.1 s run first (imports, caches), as a campaign worker has.

    Also the garbage collector's passes during the frames (young, middle, full) and their
    CPU seconds. Self-contained (its imports inside): ``--baseline`` runs its source in
    another tree."""
    import gc
    import time

    try:
        from deploy.outputs.files import ColumnSink
        from deploy.rig.inprocess import build_rig
    except ImportError:  # a --baseline tree from before deploy/ was split by role
        from deploy.inprocess import build_rig  # type: ignore[no-redef]

        from deploy.outputs import RunRecorder as ColumnSink  # type: ignore[no-redef]
    from plant.scenario import load_scenario

    kw = {"with_virtual": True, "with_supervisor": True}
    if warm_up:
        build_rig(load_scenario(scenario).with_duration(0.1), **kw).run()
    sc = load_scenario(scenario).with_duration(duration_s)
    rec = ColumnSink()
    passes, gc_s, started = [0, 0, 0], [0.0], [0.0]

    def count(phase: str, info: dict) -> None:
        if phase == "start":
            started[0] = time.process_time()
        else:
            passes[info["generation"]] += 1
            gc_s[0] += time.process_time() - started[0]

    w0 = time.perf_counter()
    rig = build_rig(sc, sink=rec, **kw)
    gc.callbacks.append(count)
    w1, c1 = time.perf_counter(), time.process_time()
    try:
        rig.run()
        rec.timeseries()
    finally:
        w2, c2 = time.perf_counter(), time.process_time()
        gc.callbacks.remove(count)
    return {"frames": sc.frames, "build_s": w1 - w0, "wall_s": w2 - w1, "cpu_s": c2 - c1,
            "gc_s": gc_s[0], "gc_young": passes[0], "gc_middle": passes[1],
            "gc_full": passes[2]}


def inprocess(duration_s: float, profile_top: int, repeat: int = 1) -> dict[str, Any]:
    from deploy.outputs.files import ColumnSink
    from deploy.rig.inprocess import build_rig
    from plant.scenario import load_scenario

    sc = load_scenario(REFERENCE).with_duration(duration_s)
    nodes = full_rig()
    kw = {"with_virtual": "virtual_sensor" in nodes, "with_supervisor": "supervisor" in nodes}
    runs = [timed_run(REFERENCE, duration_s, warm_up=i == 0) for i in range(repeat)]
    best = min(runs, key=lambda r: r["cpu_s"])
    prof = cProfile.Profile()
    rec = ColumnSink()
    rig = build_rig(sc, sink=rec, **kw)
    prof.enable()
    rig.run()
    rec.timeseries()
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
    return {"frames": sc.frames, "wall_s": best["wall_s"], "cpu_s": best["cpu_s"],
            "build_s": best["build_s"], "frames_per_s": sc.frames / best["wall_s"],
            "frames_per_cpu_s": sc.frames / best["cpu_s"],
            "realtime_factor": sc.duration_s / best["wall_s"],
            "realtime_factor_cpu": sc.duration_s / best["cpu_s"],
            "gc_share": best["gc_s"] / best["cpu_s"],
            "gc_passes": [best["gc_young"], best["gc_middle"], best["gc_full"]],
            "runs": [{k: round(v, 4) for k, v in r.items()} for r in runs],
            "profile_top": top, "profile_by_part": parts}


def against_baseline(baseline: Path, duration_s: float, rounds: int) -> dict[str, Any]:
    """``rounds`` pairs of in-process runs of this tree and ``baseline``, each run in a fresh
    process of this interpreter with its tree first on the path, in the order ABBA ABBA...
    (neither tree always first); frames per CPU second per run, best and median per tree,
    and the median of the pairs' ratios."""
    here = Path(__file__).resolve().parents[2]
    code = (inspect.getsource(timed_run) + "\nimport json, sys\nprint(json.dumps(timed_run("
            "sys.argv[1], float(sys.argv[2]), warm_up=True)))\n")

    def run(tree: Path) -> dict[str, Any]:
        env = {**os.environ, "PYTHONPATH": str(tree)}
        proc = subprocess.run([sys.executable, "-c", code, REFERENCE, str(duration_s)],
                              cwd=tree, env=env, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            raise UserError(f"--baseline: the run in {tree} failed: {tail}")
        return json.loads(proc.stdout.strip().splitlines()[-1])

    runs: dict[str, list[dict[str, Any]]] = {"tree": [], "baseline": []}
    for i in range(rounds):
        for name in ("tree", "baseline") if i % 2 == 0 else ("baseline", "tree"):
            runs[name].append(run(here if name == "tree" else baseline))
    rates = {name: [r["frames"] / r["cpu_s"] for r in rs] for name, rs in runs.items()}
    ratios = [a / b for a, b in zip(rates["tree"], rates["baseline"], strict=True)]
    return {"baseline": str(baseline), "tree": str(here), "rounds": rounds,
            "frames_per_cpu_s": {n: [round(x) for x in r] for n, r in rates.items()},
            "best": {n: max(r) for n, r in rates.items()},
            "median": {n: statistics.median(r) for n, r in rates.items()},
            "gc_share_median": {n: statistics.median(r.get("gc_s", math.nan) / r["cpu_s"]
                                                     for r in rs) for n, rs in runs.items()},
            "runs": runs,
            "ratio_median": statistics.median(ratios), "ratio_range": [min(ratios), max(ratios)]}


def load_rate() -> float:
    """Frame rate of the reference manoeuvre, Hz."""
    from plant.scenario import load_scenario

    return load_scenario(REFERENCE).frame_rate_hz


PARTS = ("bus", "plant", "lanes", "virtual_sensor", "supervisor", "deploy", "instruments")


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
    from deploy.rig.options import RunOptions
    from deploy.rig.run import run
    from deploy.stream.mcap import read_recording
    from plant.scenario import load_scenario

    sc = load_scenario(REFERENCE)
    with workdir(keep) as folder:
        out = folder / "lockstep"
        prefix = f"bench/throughput{free_port()}"
        rc = run(sc, RunOptions(mode="lockstep", out=out, nodes=full_rig(),
                                duration_s=duration_s, prefix=prefix,
                                endpoint=f"tcp/127.0.0.1:{free_port()}",
                                collect=False)).exit_code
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
    if not 1 <= args.repeat <= 100:
        raise UserError(f"--repeat: expected 1..100, got {args.repeat}")
    baseline = None
    if args.baseline is not None:
        baseline = Path(args.baseline).resolve()
        if not any((baseline / "deploy" / p).is_file()
                   for p in ("rig/inprocess.py", "inprocess.py")):
            raise UserError(f"--baseline {args.baseline}: expected a source tree of the "
                            "project (no deploy/rig/inprocess.py there)")
    ip = inprocess(duration, args.top, args.repeat)
    ls = None if args.inprocess_only else lockstep(duration, args.keep)
    vs = None if baseline is None else against_baseline(baseline, duration, max(2, args.repeat))
    res = {"benchmark": "throughput", "scenario": REFERENCE, "duration_s": duration,
           "nodes": list(full_rig()), "machine": machine(), "inprocess": ip, "lockstep": ls,
           "against_baseline": vs}
    rows = [("inprocess  frames/s (wall)", f"{ip['frames_per_s']:.0f}"),
            ("           frames/s per core (CPU time)", f"{ip['frames_per_cpu_s']:.0f}"),
            ("           real-time factor (wall, CPU)",
             f"x{ip['realtime_factor']:.2f}, x{ip['realtime_factor_cpu']:.2f}"),
            ("           build of the rig", f"{ip['build_s']:.2f} s"),
            ("           runs (wall, CPU s)", ", ".join(
                f"{r['wall_s']:.2f}/{r['cpu_s']:.2f}" for r in ip["runs"])),
            ("           garbage collector (best run)",
             f"{100 * ip['gc_share']:.1f} % of the CPU; passes young/middle/full "
             + "/".join(map(str, ip["gc_passes"])))]
    if ls is not None:
        rows += [("lockstep   frames/s", f"{ls['frames_per_s']:.0f}"),
                 ("           real-time factor", f"x{ls['realtime_factor']:.2f}"),
                 ("lockstep / inprocess", f"{ls['frames_per_s'] / ip['frames_per_s']:.2f}")]
    if vs is not None:
        rate = load_rate()
        for name in ("tree", "baseline"):
            rows.append((f"{'this tree' if name == 'tree' else 'baseline':<10} frames/s per "
                         "core, best / median",
                         f"{vs['best'][name]:.0f} (x{vs['best'][name] / rate:.1f}) / "
                         f"{vs['median'][name]:.0f} (x{vs['median'][name] / rate:.1f}); runs "
                         + ", ".join(map(str, vs["frames_per_cpu_s"][name]))))
        rows.append(("garbage collector's share of the CPU (median)",
                     f"this tree {100 * vs['gc_share_median']['tree']:.1f} %, baseline "
                     f"{100 * vs['gc_share_median']['baseline']:.1f} %"))
        lo, hi = vs["ratio_range"]
        rows.append(("this tree / baseline (median of pairs)",
                     f"{vs['ratio_median']:.2f} (range {lo:.2f}-{hi:.2f}, {vs['rounds']} pairs; "
                     f"baseline {vs['baseline']})"))
    print_table(
        f"bench throughput: {REFERENCE}, {duration:g} s simulated, nodes "
        f"{', '.join(res['nodes'])}; machine {res['machine']}", rows)
    print("\ncProfile of the in-process rig, own time by part:")
    for row in ip["profile_by_part"]:
        print(f"  {row['tottime_s']:8.3f} s  {100 * row['share']:5.1f} %  {row['part']}")
    print(f"\ncProfile of the in-process rig, top {args.top} by own time:")
    for row in ip["profile_top"]:
        print(f"  {row['tottime_s']:8.3f} s own  {row['cumtime_s']:8.3f} s cum  "
              f"{row['calls']:>8} calls  {row['function']}")
    write_json(res, args.out)
    return 0
