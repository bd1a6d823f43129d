"""The ``duallane`` command.

Each sub-command lives in the module of the role it belongs to and exposes two functions:
``configure(parser: argparse.ArgumentParser) -> None`` and ``main(args) -> int``. They are
imported only when their command runs, so ``duallane --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import types
from collections.abc import Sequence

from bus.errors import UserError

COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("deploy.run", "run a scenario (inprocess, lockstep or realtime) and write its outputs"),
    "demo": ("deploy.demo", "the reference lab run with a summary table and plots"),
    "engine": ("plant.cli", "engine model: design point and steady operating line"),
    "bench": ("deploy.bench", "benchmarks: plant, virtual, latency, switching, throughput"),
    "campaign": ("deploy.campaign.cli", "Monte-Carlo campaign over an envelope, scored diagnosis"),
    "calibrate": ("deploy.calibrate", "measure fault-free residuals and write thresholds"),
    "coefficients": ("deploy.coefficients", "coefficient diagnostics (seed 2)"),
    "node": ("deploy.node", "run one node of the rig against a zenoh config"),
    "inject": ("deploy.tools.inject", "send a fault, load or reset request to a running rig"),
    "monitor": ("deploy.tools.monitor", "live terminal view of a running rig"),
    "record": ("deploy.tools.record", "record a running rig's messages to MCAP"),
    "report": ("deploy.tools.report", "redraw a run's plots from its recording"),
    "replay": ("deploy.tools.replay", "republish a recording with its original timing"),
}


def _load(name: str) -> types.ModuleType:
    module_name, _ = COMMANDS[name]
    return importlib.import_module(module_name)


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="duallane", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (_, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == wanted:
            _load(name).configure(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(_load(args.command).main(args) or 0)
    except UserError as exc:
        print(f"duallane {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"duallane {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
