"""``duallane run SCENARIO --mode inprocess --out DIR``: run a scenario and write its outputs.

Outputs in DIR (default ``runs/<scenario name>``): ``timeseries.npz``, ``events.jsonl``,
``summary.json`` and PNG plots (``npt.png``, ``fuel.png``, ``signals.png``), all derived from
the run's message stream by :mod:`deploy.outputs.files` and :mod:`deploy.outputs.plots`; with
``--record`` also ``recording.mcap`` (the stream; ``--encoding json|msgpack``), with ``--csv`` a
CSV file per key (every mode).

``--mode lockstep|realtime`` hands over to :func:`deploy.rig.launcher.run_distributed`
(``run_distributed(scenario, args) -> int``), which runs the nodes as processes over zenoh.

Every mode ends with the run's summary table (not with ``--quiet``) and is judged by
:mod:`deploy.runreport`: lanes lost, critical time missed and (realtime) the host overloading
the rig are each a warning line on stderr and an exit code (docs/running.md "Exit codes").
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from bus.errors import UserError
from bus.keys import DEFAULT_PREFIX, Keys
from bus.rig import RUN_MODES
from bus.signals import LANES, NODES
from deploy.outputs.plots import FORMATS
from deploy.priority import add_priority_argument
from deploy.progress import RunProgress
from deploy.rig.build import (
    add_fmu_arguments,
    add_nodes_argument,
    fmu_from_args,
    nodes_from_args,
    parse_nodes,
)
from deploy.rig.external import add_external_arguments
from deploy.stream.mcap import ENCODINGS, add_encoding_argument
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


def prepare_scenario(args: argparse.Namespace) -> Scenario:
    """Load the scenario and apply the command-line overrides (bad values: UserError)."""
    return with_overrides(load_scenario(args.scenario), args.duration, args.seed, "--")


def with_overrides(sc: Scenario, duration: float | None, seed: int | None,
                   flag: str = "") -> Scenario:
    """``sc`` with its duration [s] and seed replaced where given; a bad value is a
    UserError naming ``flag + "duration"`` or ``flag + "seed"``."""
    if duration is not None:
        if not (math.isfinite(duration) and duration > 0.0):
            raise UserError(f"{flag}duration: expected a duration > 0 s, got {duration!r}")
        sc = sc.with_duration(duration)
    if seed is not None:
        if seed < 0:
            raise UserError(f"{flag}seed: expected an integer >= 0, got {seed}")
        sc = dataclasses.replace(sc, seed=seed)
    return sc


def main(args: argparse.Namespace) -> int:
    scenario = prepare_scenario(args)
    plant_fmu = fmu_from_args(args)  # a bad FMU or map stops here, before anything starts
    if plant_fmu is not None:
        plant_fmu.check_scenario(scenario)
    if args.mode != "inprocess":
        from deploy.rig.launcher import run_distributed
        from deploy.rig.options import DistributedOptions

        opts = DistributedOptions.from_args(scenario, args)
        rc = int(run_distributed(scenario, opts) or 0)
        return report_run(opts.out, rc, args.mode, quiet=args.quiet)
    out_dir = Path(args.out) if args.out else Path("runs") / scenario.name
    for flag, value in (("--endpoint", args.endpoint), ("--secure", args.secure),
                        ("--external", args.external)):
        if value:
            raise UserError(f"{flag}: only for --mode lockstep or realtime")
    made = not out_dir.exists()
    nodes = nodes_from_args(args)
    make_out_dir(out_dir)
    try:
        result = run_inprocess(scenario, out_dir, nodes=nodes, plots=not args.no_plots,
                               progress=not args.quiet, prefix=args.prefix or DEFAULT_PREFIX,
                               csv=args.csv, record=args.record, plot_format=args.plot_format,
                               encoding=args.encoding, plant_fmu=plant_fmu)
    except UserError:
        if made:
            from deploy.rig.launcher import remove_if_empty

            remove_if_empty(out_dir)  # a refused run leaves no empty output folder
        raise
    rc = report_run(out_dir, 0, "inprocess", quiet=args.quiet)
    print(f"{scenario.name}: {result['frames']} frames in {result['wall_s']:.2f} s "
          f"(x{result['realtime_factor']:.1f} real time) -> {out_dir}")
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


def make_out_dir(out_dir: Path) -> None:
    """Create the output directory before the run, so a bad ``--out`` costs nothing."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out_dir}: cannot create the directory "
                        f"({exc.strerror or exc})") from None


def _recording_sink(path: Path, rec: Callable[[str, Any], None], prefix: str,
                    scenario: Scenario, encoding: str) -> tuple[Any, Callable[[str, Any], None]]:
    """An MCAP writer (message ``encoding``) and a sink that feeds both it and ``rec``."""
    from bus.codec import encode
    from deploy.stream.mcap import McapWriter, RecordedMessage

    writer = McapWriter(path, metadata={"prefix": prefix, "mode": "inprocess",
                                        "scenario": scenario.path or scenario.name},
                        encoding=encoding)
    last = [0]

    def sink(key: str, msg: Any) -> None:
        rec(key, msg)
        # Strictly increasing log times keep the publication order on read-back.
        now = max(time.time_ns(), last[0] + 1)
        last[0] = now
        writer.write(RecordedMessage(key, encode(msg), now, now), msg)

    return writer, sink


def simulate_inprocess(
    scenario: Scenario,
    *,
    nodes: Sequence[str] = NODES,
    progress: bool = False,
    prefix: str = DEFAULT_PREFIX,
    recording: Path | None = None,
    encoding: str = ENCODINGS[0],
    plant_fmu: Any = None,
) -> tuple[Any, dict[str, Any]]:
    """Run ``scenario`` in process with ``nodes`` (default the full rig; checked by
    :func:`deploy.rig.build.parse_nodes`) into memory: the
    :class:`deploy.outputs.files.ColumnSink` that
    kept the stream, and the run's facts (the ``meta`` of its summary). With ``recording``,
    the stream also goes to that MCAP file, its messages ``encoding`` (json or msgpack,
    :data:`deploy.stream.mcap.ENCODINGS`). ``plant_fmu``: a :class:`plant.fmu.FmuPlant` as
    the plant's engine. Ctrl-C stops the run and keeps the
    frames so far (``meta["interrupted"]``)."""
    from deploy.outputs.files import ColumnSink
    from deploy.rig.inprocess import run_scenario

    nodes = parse_nodes(nodes)
    keys = Keys(prefix)
    rec = ColumnSink(keys)
    sink: Callable[[str, Any], None] = rec
    writer = None
    if recording is not None:
        writer, sink = _recording_sink(recording, rec, prefix, scenario, encoding)
    t0 = time.perf_counter()
    interrupted = False
    shown = RunProgress(scenario.name, scenario.frames, scenario.frame_rate_hz) if progress \
        else None
    try:
        run_scenario(scenario, sink, with_virtual="virtual_sensor" in nodes,
                     with_supervisor="supervisor" in nodes,
                     lanes=[lane for lane in LANES if f"lane_{lane}" in nodes],
                     progress=shown, keys=keys, plant_fmu=plant_fmu)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if shown is not None:
            shown.close()
        if writer is not None:
            writer.close()
    meta = {"scenario": scenario.name, "description": scenario.description,
            "scenario_path": scenario.path, "seed": scenario.seed, "mode": "inprocess",
            "duration_s": scenario.duration_s, "frame_rate_hz": scenario.frame_rate_hz,
            "prefix": prefix, "lanes": dict(scenario.lanes),
            "nodes": list(nodes),
            **({"plant_fmu": plant_fmu.fmu_path, "fmu_map": plant_fmu.map_path}
               if plant_fmu is not None else {}),
            "wall_s": time.perf_counter() - t0, "interrupted": interrupted}
    return rec, meta


def run_inprocess(
    scenario: Scenario,
    out_dir: Path,
    *,
    nodes: Sequence[str] = NODES,
    plots: bool = True,
    progress: bool = False,
    prefix: str = DEFAULT_PREFIX,
    csv: bool = False,
    record: bool = False,
    plot_format: str = "png",
    encoding: str = ENCODINGS[0],
    plant_fmu: Any = None,
) -> dict[str, Any]:
    """Run ``scenario`` in process with ``nodes`` and write its outputs to ``out_dir``.

    Returns facts about the run (frames, wall time, real-time factor, output paths).
    """
    from deploy.outputs.summary import write_outputs

    rec, meta = simulate_inprocess(scenario, nodes=nodes, progress=progress, prefix=prefix,
                                   recording=out_dir / "recording.mcap" if record else None,
                                   encoding=encoding, plant_fmu=plant_fmu)
    paths: dict[str, Any] = dict(write_outputs(rec, out_dir, meta))
    if meta["interrupted"]:
        # the outputs of the frames so far are written; the interrupt goes on (exit code 130)
        print(f"{scenario.name}: interrupted; the frames so far are in {out_dir}",
              file=sys.stderr)
        raise KeyboardInterrupt
    if csv:
        from deploy.outputs.files import load_timeseries, save_csv

        paths["csv"] = save_csv(load_timeseries(paths["timeseries"]), out_dir / "csv")
    if plots:
        from deploy.outputs.plots import plot_run

        paths["plots"] = plot_run(paths["timeseries"], out_dir, events=rec.events,
                                  fmt=plot_format)
    wall = meta["wall_s"]
    return {"frames": scenario.frames, "wall_s": wall,
            "realtime_factor": scenario.duration_s / wall if wall > 0 else math.inf,
            "paths": paths}
