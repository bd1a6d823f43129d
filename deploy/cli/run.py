"""``duallane run SCENARIO --mode inprocess --out DIR``: run a scenario and write its outputs.

Outputs in DIR (default ``runs/<scenario name>``): ``timeseries.npz``, ``events.jsonl``,
``summary.json`` and PNG plots (``npt.png``, ``fuel.png``, ``signals.png``), all derived from
the run's message stream by :mod:`deploy.outputs.files` and :mod:`deploy.outputs.plots`; with
``--record`` also ``recording.mcap`` (the stream; ``--encoding json|msgpack``), with ``--csv`` a
CSV file per key (every mode).

The arguments make one :class:`deploy.rig.options.RunOptions`, and :func:`deploy.rig.run.run`
runs it in every mode (``--mode lockstep|realtime``: the nodes as processes over zenoh).

Every mode ends with the run's summary table (not with ``--quiet``) and is judged by
:mod:`deploy.runreport`: lanes lost, critical time missed and (realtime) the host overloading
the rig are each a warning line on stderr and an exit code (docs/running.md "Exit codes").
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from bus.keys import DEFAULT_PREFIX
from bus.rig import RUN_MODES
from deploy.outputs.plots import FORMATS
from deploy.priority import add_priority_argument
from deploy.rig.build import (
    add_fmu_arguments,
    add_nodes_argument,
)
from deploy.rig.external import add_external_arguments
from deploy.rig.options import RunOptions
from deploy.rig.run import RunResult, run
from deploy.stream.mcap import add_encoding_argument
from plant.scenario import Scenario, load_scenario


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario name (scenarios/<name>.toml) or a TOML path")
    parser.add_argument("--mode", choices=RUN_MODES, default="inprocess",
                        help="inprocess (default, one process), lockstep or realtime (zenoh)")
    parser.add_argument("--out", default=None, help="output directory (default runs/<name>)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="override the scenario's duration_s")
    parser.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    add_nodes_argument(parser)
    parser.add_argument("--full", action="store_true",
                        help="the full rig: the default already (kept for older commands)")
    # older spellings that add one node each; the full rig is the default now
    parser.add_argument("--with-virtual", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--with-supervisor", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--prefix", default=None,
                        help=f"key prefix of the rig (default {DEFAULT_PREFIX})")
    parser.add_argument("--endpoint", default=None,
                        help="lockstep/realtime: the zenoh endpoint the launcher listens on "
                             "(default tcp/127.0.0.1:7447)")
    parser.add_argument("--secure", default=None, metavar="DIR",
                        help="lockstep/realtime: the secure profile (mTLS, access control by "
                             "certificate); makes or reuses the test PKI in DIR "
                             "(docs/security.md)")
    parser.add_argument("--no-plots", action="store_true", help="skip the plots")
    parser.add_argument("--format", dest="plot_format", choices=FORMATS, default="png",
                        help="file format of the plots (default png)")
    parser.add_argument("--record", action="store_true",
                        help="inprocess: also record the message stream to recording.mcap "
                             "(as a distributed run does; `duallane report` redraws from it)")
    add_encoding_argument(parser)
    parser.add_argument("--csv", action="store_true",
                        help="also write the time series as CSV, one file per key (csv/)")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress on stderr (a live line on a terminal, else a line "
                        "per tenth of the run)")
    add_priority_argument(parser)
    add_external_arguments(parser)
    add_fmu_arguments(parser)


def main(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    opts = RunOptions.from_args(args, scenario.name)
    result = run(scenario, opts)
    rc = report_run(result.out or opts.out, result.exit_code, args.mode, quiet=args.quiet)
    if args.mode == "inprocess":
        wall, duration = result.wall_s, result.summary["duration_s"]
        frames = round(duration * result.summary["frame_rate_hz"]) + 1  # Scenario.frames
        print(f"{scenario.name}: {frames} frames in "
              f"{wall:.2f} s (x{duration / wall if wall > 0 else math.inf:.1f} real time) -> "
              f"{result.out}")
    return rc


def report_run(out_dir: Path, rc: int, mode: str, *, quiet: bool = False) -> int:
    """After a run that ended with ``rc``: its summary table on stdout (not when ``quiet``),
    one warning line on stderr per problem (even when quiet), and the run's exit code
    (:mod:`deploy.runreport`; docs/running.md "Exit codes"). A run that did not complete
    keeps its own code."""
    from deploy.exitcodes import ExitCode
    from deploy.runreport import conclude, distributed_lines, read_run, summary_table

    if rc not in (ExitCode.OK, ExitCode.NODE_DIED):
        return rc
    run = read_run(out_dir)
    if run is None:
        return rc
    summary, events = run
    if not quiet:
        lines = summary_table(summary)
        if mode != "inprocess":
            lines += distributed_lines(summary)
        print("\n".join(lines), flush=True)
    return conclude("run", summary, events, rc)


def run_inprocess(scenario: Scenario, out_dir: Path, **options: Any) -> RunResult:
    """Run ``scenario`` in process and write its outputs (with plots) to ``out_dir``:
    :func:`deploy.rig.run.run` with ``RunOptions(out=out_dir, plots=True, **options)``."""
    return run(scenario, RunOptions(out=out_dir, **{"plots": True, **options}))
