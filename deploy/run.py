"""``duallane run SCENARIO --mode inprocess --out DIR``: run a scenario and write its outputs.

Outputs in DIR (default ``runs/<scenario name>``): ``timeseries.npz``, ``events.jsonl``,
``summary.json`` and PNG plots (``npt.png``, ``fuel.png``, ``signals.png``), all derived from
the run's message stream by :mod:`deploy.outputs` and :mod:`deploy.plots`; with ``--record``
also ``recording.mcap`` (the stream, bus-encoded), with ``--csv`` a CSV file per key.

``--mode lockstep|realtime`` hands over to :func:`deploy.launcher.run_distributed`
(``run_distributed(scenario, args) -> int``), which runs the nodes as processes over zenoh.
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
from bus.signals import LANES, NODES
from deploy.nodes import add_nodes_argument, nodes_from_args, parse_nodes
from deploy.priority import add_priority_argument
from plant.scenario import Scenario, load_scenario

MODES = ("inprocess", "lockstep", "realtime")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario name (scenarios/<name>.toml) or a TOML path")
    parser.add_argument("--mode", choices=MODES, default="inprocess",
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
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument("--record", action="store_true",
                        help="inprocess: also record the message stream to recording.mcap "
                             "(as a distributed run does; `duallane report` redraws from it)")
    parser.add_argument("--csv", action="store_true",
                        help="also write the time series as CSV, one file per key (csv/)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    add_priority_argument(parser)


def prepare_scenario(args: argparse.Namespace) -> Scenario:
    """Load the scenario and apply the command-line overrides (bad values: UserError)."""
    sc = load_scenario(args.scenario)
    if args.duration is not None:
        if not (math.isfinite(args.duration) and args.duration > 0.0):
            raise UserError(f"--duration: expected a duration > 0 s, got {args.duration!r}")
        sc = sc.with_duration(args.duration)
    if args.seed is not None:
        if args.seed < 0:
            raise UserError(f"--seed: expected an integer >= 0, got {args.seed}")
        sc = dataclasses.replace(sc, seed=args.seed)
    return sc


def main(args: argparse.Namespace) -> int:
    scenario = prepare_scenario(args)
    if args.mode != "inprocess":
        from deploy.launcher import run_distributed

        return int(run_distributed(scenario, args) or 0)
    out_dir = Path(args.out) if args.out else Path("runs") / scenario.name
    if args.endpoint is not None:
        raise UserError("--endpoint: only for --mode lockstep or realtime")
    make_out_dir(out_dir)
    result = run_inprocess(scenario, out_dir, nodes=nodes_from_args(args), plots=not args.no_plots,
                           progress=not args.quiet, prefix=args.prefix or DEFAULT_PREFIX,
                           csv=args.csv, record=args.record)
    print(f"{scenario.name}: {result['frames']} frames in {result['wall_s']:.2f} s "
          f"(x{result['realtime_factor']:.1f} real time) -> {out_dir}")
    return 0


def make_out_dir(out_dir: Path) -> None:
    """Create the output directory before the run, so a bad ``--out`` costs nothing."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out_dir}: cannot create the directory "
                        f"({exc.strerror or exc})") from None


def _recording_sink(path: Path, rec: Callable[[str, Any], None], prefix: str,
                    scenario: Scenario) -> tuple[Any, Callable[[str, Any], None]]:
    """An MCAP writer and a sink that feeds both it (bus encoding) and ``rec``."""
    from bus.codec import encode
    from deploy.recording import McapWriter, RecordedMessage

    writer = McapWriter(path, metadata={"prefix": prefix, "mode": "inprocess",
                                        "scenario": scenario.path or scenario.name})
    last = [0]

    def sink(key: str, msg: Any) -> None:
        rec(key, msg)
        # Strictly increasing log times keep the publication order on read-back.
        now = max(time.time_ns(), last[0] + 1)
        last[0] = now
        writer.write(RecordedMessage(key, encode(msg), now, now))

    return writer, sink


def _progress(name: str, t_start: float):  # type: ignore[no-untyped-def]
    def report(done: int, total: int) -> None:
        pct = 100.0 * done / total
        print(f"{name}: {pct:5.1f} % ({done}/{total} frames, {time.perf_counter() - t_start:.1f}"
              " s)", file=sys.stderr, flush=True)

    return report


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
) -> dict[str, Any]:
    """Run ``scenario`` in process with ``nodes`` (default the full rig; checked by
    :func:`deploy.nodes.parse_nodes`) and write its outputs to ``out_dir``.

    Returns facts about the run (frames, wall time, real-time factor, output paths).
    """
    from deploy.inprocess import run_scenario
    from deploy.outputs import RunRecorder, write_outputs

    nodes = parse_nodes(nodes)
    keys = Keys(prefix)
    rec = RunRecorder(keys)
    sink: Callable[[str, Any], None] = rec
    writer = None
    if record:
        writer, sink = _recording_sink(out_dir / "recording.mcap", rec, prefix, scenario)
    t0 = time.perf_counter()
    interrupted = False
    try:
        run_scenario(scenario, sink, with_virtual="virtual_sensor" in nodes,
                     with_supervisor="supervisor" in nodes,
                     lanes=[lane for lane in LANES if f"lane_{lane}" in nodes],
                     progress=_progress(scenario.name, t0) if progress else None, keys=keys)
    except KeyboardInterrupt:
        # Keep what ran: the outputs of the frames so far are written, then the interrupt
        # goes on (exit code 130).
        interrupted = True
    finally:
        if writer is not None:
            writer.close()
    wall = time.perf_counter() - t0
    meta = {"scenario": scenario.name, "description": scenario.description,
            "scenario_path": scenario.path, "seed": scenario.seed, "mode": "inprocess",
            "duration_s": scenario.duration_s, "frame_rate_hz": scenario.frame_rate_hz,
            "prefix": prefix, "lanes": dict(scenario.lanes),
            "nodes": list(nodes),
            "wall_s": wall, "interrupted": interrupted}
    paths: dict[str, Any] = dict(write_outputs(rec, out_dir, meta))
    if interrupted:
        print(f"{scenario.name}: interrupted; the frames so far are in {out_dir}",
              file=sys.stderr)
        raise KeyboardInterrupt
    if csv:
        from deploy.outputs import load_timeseries, save_csv

        paths["csv"] = save_csv(load_timeseries(paths["timeseries"]), out_dir / "csv")
    if plots:
        from deploy.plots import plot_run

        paths["plots"] = plot_run(paths["timeseries"], out_dir)
    frames = scenario.frames
    return {"frames": frames, "wall_s": wall,
            "realtime_factor": scenario.duration_s / wall if wall > 0 else math.inf,
            "paths": paths}
