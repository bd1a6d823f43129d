"""``duallane demo``: the reference lab run, in process, with a summary table and the plots.

The reference is ``scenarios/demo.toml``: ``single_channel_hard`` (seed 1's manoeuvre with a
hard CDP fault on lane A's channel at 30 s) shortened to 60 s, so ``make demo`` (five processes
in realtime) ends in about a minute; on the full rig (plant, both lanes, virtual sensor and
supervisor) unless ``--nodes`` names a part of it.

It judges the run as ``duallane run`` does (:mod:`deploy.runreport`): a warning line and an
exit code per problem (lanes lost, critical time missed, the host overloading the rig).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from bus.errors import UserError
from bus.signals import NODES
from deploy.priority import add_priority_argument
from deploy.rig.build import add_nodes_argument
from deploy.rig.options import RunOptions
from deploy.rig.run import run
from deploy.runreport import conclude, distributed_lines, read_run, summary_table
from plant.scenario import load_scenario

REFERENCE = "demo"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default=REFERENCE,
                        help=f"scenario name or path (default {REFERENCE})")
    parser.add_argument("--out", default=None, help="output directory (default runs/demo)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="override the scenario's duration_s")
    add_nodes_argument(parser)
    parser.add_argument("--plant-only", action="store_true",
                        help="short for --nodes plant,lane_A,lane_B (fixed assignment: lane A)")
    parser.add_argument("--mode", choices=("inprocess", "lockstep", "realtime"),
                        default="inprocess", help="inprocess (default) or one process per node "
                        "over zenoh on loopback (lockstep, realtime)")
    add_priority_argument(parser)


def main(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario)
    if args.duration is not None:
        sc = sc.with_duration(args.duration)
    out_dir = Path(args.out) if args.out else Path("runs") / "demo"
    nodes = args.nodes
    if args.plant_only:
        if nodes != NODES:
            raise UserError("--plant-only and --nodes: give one of them")
        nodes = ("plant", "lane_A", "lane_B")
    distributed = args.mode != "inprocess"
    # one process per node on loopback: a free port
    res = run(sc, RunOptions(mode=args.mode, out=out_dir, nodes=nodes, plots=True, quiet=False,
                             **({"duration_s": sc.duration_s, "endpoint": "tcp/127.0.0.1:0",
                                 "priority": args.priority} if distributed else {})))
    run_ = read_run(out_dir)
    if run_ is None:
        return res.exit_code or 1
    summary, events = run_
    how = f", {args.mode}, {len(summary.get('distributed', {}).get('nodes', {}))} processes" \
        if distributed else ""
    print(f"duallane demo: {sc.name} ({sc.description}){how}")
    print("\n".join(summary_table(summary)))
    if distributed:
        print("\n".join(distributed_lines(summary)))
        print(f"  {summary.get('frames', 0)} frames in {res.wall_s:.1f} s wall clock")
    else:
        print(f"  {sc.frames} frames in {res.wall_s:.1f} s "
              f"(x{sc.duration_s / res.wall_s if res.wall_s > 0 else math.inf:.1f} real time)")
    for png in sorted(out_dir.glob("*.png")) if distributed else res.paths.get("plots", []):
        print(f"  plot: {png}")
    print(f"  outputs: {out_dir}")
    return conclude("demo", summary, events, res.exit_code)
