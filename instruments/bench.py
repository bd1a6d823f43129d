"""``duallane bench NAME``: each benchmark prints a table and writes JSON (``--out``)."""

from __future__ import annotations

import argparse
import importlib

BENCHMARKS: dict[str, tuple[str, str]] = {
    "plant": ("instruments.benchmarks.plant",
              "cost of one frame (plant + one lane), real-time factor at 100 Hz"),
    "virtual": ("instruments.benchmarks.virtual", "cost of one RTM-plus-tuner frame"),
    "lane": ("instruments.benchmarks.lane", "cost of one controller lane step (target <= 30 us)"),
    "bus": ("instruments.benchmarks.bus",
            "codec CPU cost per message type and per frame of the rig"),
    "latency": ("instruments.benchmarks.latency",
                "sensor-to-actuator loop latency, five processes"),
    "switching": ("instruments.benchmarks.switching", "fault onset to new lane's command applied"),
    "throughput": ("instruments.benchmarks.throughput",
                   "frames per second, inprocess and lockstep"),
    "campaign": ("instruments.benchmarks.campaign", "campaign engine-hours per wall-hour: 1 and 2 "
                 "local workers, a 2-worker Dask cluster on loopback, a larger cluster "
                 "projected"),
    "requests": ("instruments.benchmarks.requests", "one-shot requests from outside processes: "
                 "applied and answered, put against get"),
    "fuzz": ("instruments.benchmarks.fuzz", "hypothesis-made bad payloads on a live lockstep rig"),
    "tls": ("instruments.benchmarks.tls", "sensor-to-command latency and node CPU, TLS against "
            "plain TCP, back to back"),
    "faults": ("instruments.benchmarks.faults", "node hangs, kills and restarts on a realtime rig"),
    "soak": ("instruments.benchmarks.soak", "a fault-free realtime rig beside busy loops: false "
             "faults, switches, recording gaps, rig_overloaded episodes, latency"),
}


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="benchmark", metavar="NAME", required=True)
    for name, (module, help_text) in BENCHMARKS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--out", default=None, help="write the result as JSON to this file")
        p.add_argument("--quick", action="store_true", help="seconds, not minutes (for tests)")
        importlib.import_module(module).configure(p)


def main(args: argparse.Namespace) -> int:
    module, _ = BENCHMARKS[args.benchmark]
    return int(importlib.import_module(module).main(args) or 0)
