"""``duallane bench lane``: the cost of one ``Lane.step``
(:func:`instruments.benchmarks.lane_step.run_bench`),
judged against its target, at most 30 us of CPU per step."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bus.errors import UserError
from instruments.benchmarks import Target, targets_exit_code


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=None,
                        help="frames per lane (default 20000, 2000 with --quick)")


def main(args: argparse.Namespace) -> int:
    frames = args.frames if args.frames is not None else (2000 if args.quick else 20000)
    if frames <= 0:
        raise UserError(f"--frames must be > 0, got {frames}")
    from instruments.benchmarks.lane_step import run_bench

    r = run_bench(frames)
    target = step_target(r)
    r["targets"] = {target.name: target.as_dict()}
    print(f"lane step: CPU {r['cpu_us_per_step']:.1f} us; wall p50 {r['us_per_step_p50']:.1f} us, "
          f"p90 {r['us_per_step_p90']:.1f} us, "
          f"p99 {r['us_per_step_p99']:.1f} us, mean {r['us_per_step_mean']:.1f} us, "
          f"max {r['us_per_step_max']:.1f} us ({frames} frames x 2 lanes)")
    name, verdict = target.row()
    print(f"{name}: {verdict}")
    if args.out:
        Path(args.out).write_text(json.dumps(r, indent=2) + "\n")
    return targets_exit_code([target])


def step_target(r: dict[str, Any]) -> Target:
    """The target, judged on the CPU time per step (what a step costs; wall-clock samples on
    a shared machine include waiting for a core)."""
    cpu = r["cpu_us_per_step"]
    return Target(f"step <= {r['target_us']:.0f} us", "CPU per step [us]", round(cpu, 2),
                  cpu <= r["target_us"])
