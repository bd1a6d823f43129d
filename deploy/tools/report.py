"""``duallane report DIR``: redraw a run's plots from its recording.

``DIR`` is a run directory (its ``recording.mcap`` is read) or an MCAP file from
``duallane record``. The time series is rebuilt from the recorded stream exactly as a run
builds it (``deploy.outputs``), written as ``timeseries.npz`` next to the plots, and drawn by
``deploy.plots``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bus.errors import UserError
from bus.keys import Keys
from deploy.recording import decoded_stream, read_metadata, read_recording


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", type=Path, help="a run directory or an MCAP recording")
    parser.add_argument("--out", type=Path, default=None,
                        help="where to write the plots (default: the run directory, or the "
                        "recording's directory)")
    parser.add_argument("--prefix", default=None,
                        help="key prefix of the recorded rig (default: from the recording)")


def recording_path(source: Path) -> Path:
    path = source / "recording.mcap" if source.is_dir() else source
    if not path.is_file():
        raise UserError(f"{source}: no recording (expected a run directory with "
                        "recording.mcap, or an .mcap file)")
    return path


def main(args: argparse.Namespace) -> int:
    from deploy.outputs import RunRecorder, save_timeseries
    from deploy.plots import plot_run

    path = recording_path(args.source)
    prefix = args.prefix or read_metadata(path).get("prefix")
    if not prefix:
        raise UserError(f"{path}: the recording does not name its prefix; give --prefix")
    out = args.out or path.parent
    sink = RunRecorder(Keys(prefix))
    rejects: dict[str, int] = {}
    for _key, msg, rec in decoded_stream(read_recording(path), prefix, rejects):
        sink(rec.key, msg)
    if not sink.messages:
        raise UserError(f"{path}: no message under the prefix {prefix!r}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot write to {out}: {exc.strerror}") from None
    ts_path = out / "timeseries.npz"
    save_timeseries(sink.timeseries(), ts_path)
    plots = plot_run(ts_path, out)
    skipped = f", {sum(rejects.values())} undecodable skipped" if rejects else ""
    print(f"{sink.messages} messages from {path}{skipped}")
    for p in plots:
        print(p)
    return 0
