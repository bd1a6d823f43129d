"""``duallane report DIR``: redraw a run's plots from its recording, or its time series.

``DIR`` is a run directory (its ``recording.mcap`` is read) or an MCAP file from
``duallane record``. The time series is rebuilt from the recorded stream exactly as a run
builds it (``deploy.outputs.files.run_from_recording``), written as ``timeseries.npz`` next to the
plots, and drawn by ``deploy.outputs.plots`` with the recorded events marked. A run directory
without a recording (an in-process run without ``--record``) is drawn from its ``timeseries.npz``
and ``events.jsonl``, as ``duallane export`` reads it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bus.errors import UserError
from deploy.outputs.plots import FORMATS


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", type=Path, help="a run directory or an MCAP recording")
    parser.add_argument("--out", type=Path, default=None,
                        help="where to write the plots (default: the run directory, or the "
                        "recording's directory)")
    parser.add_argument("--prefix", default=None,
                        help="key prefix of the recorded rig (default: from the recording)")
    parser.add_argument("--format", dest="plot_format", choices=FORMATS, default="png",
                        help="file format of the plots (default png)")


def recording_path(source: Path) -> Path:
    path = source / "recording.mcap" if source.is_dir() else source
    if not path.is_file():
        raise UserError(f"{source}: no recording (expected a run directory with "
                        "recording.mcap or timeseries.npz, or an .mcap file)")
    return path


def main(args: argparse.Namespace) -> int:
    from deploy.outputs.files import load_run, run_from_recording, save_timeseries
    from deploy.outputs.plots import plot_run

    src = args.source
    if src.is_dir() and not (src / "recording.mcap").is_file() and (
            src / "timeseries.npz").is_file():
        path = src / "timeseries.npz"  # an in-process run without --record
        run = load_run(src)
        said = f"{len(run.ts)} keys, {len(run.events)} events from {path}"
    else:
        path = recording_path(src)
        run = run_from_recording(path, args.prefix)
        rejects = run.meta["recorder_rejects"]
        skipped = f", {sum(rejects.values())} undecodable skipped" if rejects else ""
        said = f"{run.meta['messages']} messages from {path}{skipped}"
    out = args.out or path.parent
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot write to {out}: {exc.strerror}") from None
    ts_path = out / "timeseries.npz"
    if ts_path.resolve() != path.resolve():
        save_timeseries(run.ts, ts_path)
    plots = plot_run(ts_path, out, events=run.events, fmt=args.plot_format)
    print(said)
    for p in plots:
        print(p)
    return 0
