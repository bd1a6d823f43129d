"""The ``duallane`` command.

Each sub-command lives in the module of the role it belongs to and exposes two functions:
``configure(parser: argparse.ArgumentParser) -> None`` and ``main(args) -> int``. They are
imported only when their command runs, so ``duallane --help`` stays fast. Exit codes:
:class:`deploy.exitcodes.ExitCode`.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import re
import sys
import types
from collections.abc import Sequence
from typing import NoReturn

from bus.errors import UserError, did_you_mean
from deploy.exitcodes import ExitCode, exit_code_of

DESCRIPTION = (
    "duallane: a dual-lane gas-turbine controller emulation over Eclipse Zenoh. Run a "
    "scenario in one process or as one process per node (plant, two lanes, virtual sensor, "
    "supervisor), benchmark and calibrate the rig, and join a running rig with its tools.")
EPILOG = ("`duallane COMMAND --help` gives a command's options; exit codes and the modes: "
          "docs/running.md.")

COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("deploy.cli.run",
            "run a scenario (inprocess, lockstep or realtime) and write its outputs"),
    "demo": ("deploy.cli.demo", "the reference lab run with a summary table and plots"),
    "engine": ("plant.cli", "engine model: design point and steady operating line"),
    "bench": ("instruments.bench", "benchmarks: {benchmarks}"),
    "campaign": ("instruments.campaign.cli",
                 "Monte-Carlo campaign over an envelope, scored diagnosis"),
    "calibrate": ("instruments.calibrate", "measure fault-free residuals and write thresholds"),
    "coefficients": ("instruments.coefficients", "coefficient diagnostics (seed 2)"),
    "node": ("deploy.cli.node", "run one node of the rig against a zenoh config"),
    "inject": ("deploy.tools.inject", "send a fault, load or reset request to a running rig"),
    "monitor": ("deploy.tools.monitor", "live terminal view of a running rig"),
    "foxglove": ("deploy.tools.foxglove", "serve a running rig to Foxglove (WebSocket protocol)"),
    "record": ("deploy.tools.record", "record a running rig's messages to MCAP"),
    "report": ("deploy.tools.report", "redraw a run's plots from its recording"),
    "export": ("deploy.outputs.export", "export a run or recording to CSV, Parquet or MATLAB"),
    "replay": ("deploy.tools.replay", "republish a recording with its original timing"),
    "fmu": ("plant.fmu.export", "FMI: export the engine as a co-simulation FMU (pythonfmu)"),
}


# The commands of instruments/ (bench, campaign, calibrate, coefficients) measure the runtime
# and are not part of it: no module of deploy imports instruments (the import-linter contract
# "the runtime never imports instruments"); this entry point reaches them by module name only,
# when one of them runs or the help lists the benchmarks.


def _help(name: str) -> str:
    _, help_text = COMMANDS[name]
    if "{benchmarks}" in help_text:
        names = importlib.import_module("instruments.bench").BENCHMARKS
        help_text = help_text.format(benchmarks=", ".join(names))
    return help_text


def _load(name: str) -> types.ModuleType:
    module_name, _ = COMMANDS[name]
    return importlib.import_module(module_name)


def version() -> str:
    """The installed distribution's version (package metadata)."""
    try:
        return importlib.metadata.version("duallane")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"


class Parser(argparse.ArgumentParser):
    """argparse's parser, with "did you mean" on a mistyped choice (a command, a benchmark,
    a mode). Sub-command parsers are of this class too."""

    def error(self, message: str) -> NoReturn:
        bad = re.search(r"invalid choice: '(.*?)' \(choose from (.*)\)$", message)
        if bad:
            choices = re.findall(r"'([^']*)'", bad[2]) or bad[2].split(", ")
            message += did_you_mean(bad[1], choices)
        super().error(message)


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = Parser(prog="duallane", description=DESCRIPTION, epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"duallane {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name in COMMANDS:
        help_text = _help(name)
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
        return ExitCode.USAGE
    try:
        return int(_load(args.command).main(args) or ExitCode.OK)
    except UserError as exc:
        print(f"duallane {args.command}: error: {exc}", file=sys.stderr)
        return exit_code_of(exc)
    except ModuleNotFoundError as exc:
        from deploy.extras import missing_extra

        # an optional extra's module imported without a guard: still one line, never a
        # traceback; any other missing module is a bug and surfaces as one
        err = missing_extra(exc)
        if err is None:
            raise
        print(f"duallane {args.command}: error: {err}", file=sys.stderr)
        return exit_code_of(err)
    except KeyboardInterrupt:
        print(f"duallane {args.command}: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
