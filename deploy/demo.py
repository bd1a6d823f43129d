"""``duallane demo``: the reference lab run, in process, with a summary table and the plots.

The reference is ``scenarios/demo.toml``: ``single_channel_hard`` (seed 1's manoeuvre with a
hard CDP fault on lane A's channel at 30 s) shortened to 60 s, so ``make demo`` (five processes
in realtime) ends in about a minute; on the full rig (plant, both lanes, virtual sensor and
supervisor) unless ``--nodes`` names a part of it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bus.errors import UserError
from bus.signals import NODES
from deploy.nodes import add_nodes_argument
from deploy.priority import add_priority_argument
from deploy.run import run_inprocess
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


def summary_table(summary: dict[str, Any]) -> list[str]:
    """The lines of the summary table printed by the demo."""
    rows = [("scenario", summary.get("scenario", "")),
            ("frames", summary.get("frames", "")),
            ("Npt peak / min [rpm]", f"{summary.get('npt_peak_rpm', float('nan')):.0f} / "
                                     f"{summary.get('npt_min_rpm', float('nan')):.0f}")]
    for step in summary.get("load_steps", []):
        rec = step.get("recovery_s")
        rows.append((f"load step to {100 * (step.get('frac') or 0):.0f} % at {step['t_s']:g} s",
                     f"Npt {step['peak_deviation_pct']:+.1f} %, recovered in "
                     + (f"{rec:.1f} s" if rec is not None else "(not recovered)")))
    for f in summary.get("faults", []):
        what = f.get("signal") or f.get("param")
        rows.append((f"fault at {f['t_s']:g} s", f"{f.get('kind')} on {what}"
                     + (f" channel {f['channel']}" if f.get("channel") else "")))
    for kind, n in sorted(summary.get("event_counts", {}).items()):
        rows.append((f"events: {kind}", n))
    width = max(len(str(a)) for a, _ in rows)
    return [f"  {a!s:<{width}}  {b}" for a, b in rows]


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
    if args.mode != "inprocess":
        from deploy.launcher import demo_distributed

        return demo_distributed(sc, out_dir, args.mode, nodes, summary_table, args.priority)
    res = run_inprocess(sc, out_dir, nodes=nodes, plots=True, progress=True)
    summary = json.loads(res["paths"]["summary"].read_text(encoding="utf-8"))
    print(f"duallane demo: {sc.name} ({sc.description})")
    print("\n".join(summary_table(summary)))
    print(f"  {res['frames']} frames in {res['wall_s']:.1f} s "
          f"(x{res['realtime_factor']:.1f} real time)")
    for p in res["paths"].get("plots", []):
        print(f"  plot: {p}")
    print(f"  outputs: {out_dir}")
    return 0
