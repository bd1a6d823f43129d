"""``duallane bench plant``: the cost of one frame (plant + one lane) and the real-time factor.

The frame is one step of the in-process rig of the plant and lane A (:func:`build_rig`):
``Plant.step`` (fallback chain, valve, engine step, both sensor channels, message
construction) then ``Lane.step`` on channel 1, whose command feeds the next plant step. The
run follows the ``no_fault`` manoeuvre (a block load rejection and acceptance) so transients
are in the numbers, not only steady frames.

With ``--plant-fmu ENGINE.fmu --fmu-map MAP.toml`` the same frames run twice, back to back:
the native engine, then the FMU as the plant's engine (plant/fmu/); the result gives both,
the FMU's own cost per ``fmi2DoStep`` (inputs set, step, outputs read) and the ratio.
"""

from __future__ import annotations

import argparse
import platform
import time
from typing import Any

import numpy as np

from instruments.benchmarks import write_json
from plant.scenario import LoadChange, LoadSchedule, Scenario

FRAME_RATE_HZ = 100.0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=None,
                        help="frames to time (default 6000, 600 with --quick)")
    parser.add_argument("--profile", action="store_true",
                        help="also print the top functions of a cProfile of the frame")
    from deploy.rig.build import add_fmu_arguments

    add_fmu_arguments(parser)


def bench_scenario(frames: int) -> Scenario:
    """Full load, rejection to 10 % at a third of the run, acceptance at two thirds."""
    dur = frames / FRAME_RATE_HZ
    load = LoadSchedule(initial_frac=1.0, changes=(LoadChange(t_s=round(dur / 3, 2), frac=0.1),
                                                   LoadChange(t_s=round(2 * dur / 3, 2), frac=1.0)))
    return Scenario(name="bench_plant", description="bench plant", duration_s=dur, seed=1,
                    frame_rate_hz=FRAME_RATE_HZ, load=load)


def run_bench(frames: int, plant_fmu: Any = None) -> dict[str, Any]:
    """Time ``frames`` frames; returns the statistics (microseconds per frame).
    ``plant_fmu``: a :class:`plant.fmu.FmuPlant` as the plant's engine."""
    from deploy.rig.inprocess import build_rig

    rig = build_rig(bench_scenario(frames), lanes=("A",), plant_fmu=plant_fmu)
    per_frame = np.empty(frames)
    clock = time.perf_counter_ns
    cpu0 = time.process_time_ns()
    for i in range(frames):
        t0 = clock()
        rig.step()
        per_frame[i] = clock() - t0
    cpu_us = (time.process_time_ns() - cpu0) / 1000.0 / frames
    us = per_frame[1:] / 1000.0  # frame 0 is the trim, not a frame of the loop
    mean = float(us.mean())
    engine = rig.plant.model
    extra: dict[str, Any] = {"engine": "native"}
    if plant_fmu is not None:
        extra = {"engine": "fmu", "fmu": plant_fmu.fmu_path,
                 "fmu_step_mean_us": engine.step_ns / max(engine.steps, 1) / 1000.0}
        engine.close()
    return {
        "benchmark": "plant",
        "frames": frames,
        "frame_rate_hz": FRAME_RATE_HZ,
        "mean_us": mean,
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
        "realtime_factor": 1e6 / FRAME_RATE_HZ / mean,
        # CPU time of this process per frame: less sensitive to other load on the machine
        "cpu_mean_us": cpu_us,
        "realtime_factor_cpu": 1e6 / FRAME_RATE_HZ / cpu_us,
        "realtime_factor_p50": 1e6 / FRAME_RATE_HZ / float(np.percentile(us, 50)),
        "python": platform.python_version(),
        "machine": platform.machine(),
        **extra,
    }


def profile(frames: int, top: int = 15) -> str:
    import cProfile
    import io
    import pstats

    pr = cProfile.Profile()
    pr.enable()
    run_bench(frames)
    pr.disable()
    buf = io.StringIO()
    pstats.Stats(pr, stream=buf).sort_stats("tottime").print_stats(top)
    return buf.getvalue()


def main(args: argparse.Namespace) -> int:
    from bus.errors import UserError

    frames = args.frames if args.frames is not None else (600 if args.quick else 6000)
    if frames < 10:
        raise UserError(f"--frames: expected at least 10 frames, got {frames}")
    from deploy.rig.build import fmu_from_args

    plant_fmu = fmu_from_args(args)
    res = run_bench(frames)
    _print(res)
    if plant_fmu is not None:
        fmu = run_bench(frames, plant_fmu)
        _print(fmu)
        print(f"  the FMU's own cost per fmi2DoStep (inputs, step, outputs): "
              f"{fmu['fmu_step_mean_us']:.1f} us; FMU frame / native frame: "
              f"x{fmu['mean_us'] / res['mean_us']:.2f} (mean), "
              f"x{fmu['cpu_mean_us'] / res['cpu_mean_us']:.2f} (CPU)")
        res = {**res, "fmu_plant": fmu}
    if args.profile:
        print(profile(min(frames, 3000)))
    write_json(res, args.out)
    return 0


def _print(res: dict[str, Any]) -> None:
    print(f"bench plant: {res['frames']} frames (plant + lane A, seed 1 manoeuvre), "
          f"{res['engine']} engine")
    print(f"  per frame  mean {res['mean_us']:8.1f} us   p50 {res['p50_us']:8.1f} us   "
          f"p99 {res['p99_us']:8.1f} us   max {res['max_us']:8.1f} us")
    print(f"  CPU time per frame {res['cpu_mean_us']:.1f} us (this process only)")
    print(f"  real-time factor at {FRAME_RATE_HZ:.0f} Hz: x{res['realtime_factor']:.0f} (mean), "
          f"x{res['realtime_factor_p50']:.0f} (p50), x{res['realtime_factor_cpu']:.0f} (CPU)")
