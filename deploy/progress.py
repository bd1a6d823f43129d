"""Progress of a run, one reporter for every mode (``duallane run``, ``duallane demo``).

:class:`RunProgress` shows the frame, the simulated time and, in realtime, the late frames:
on a terminal as one live line (``rich``), otherwise as a plain line on stderr at each tenth
of the run (ten lines per run, so logs stay short). ``--quiet`` makes none.

An in-process run calls :meth:`RunProgress.update` itself. A lockstep or realtime run's
launcher learns the plant's progress from the stream it records and from the plant itself:
:class:`FrameWatch` reads the frame index of each ``plant/sensors/1`` message (in the
recorder's writer thread, off the session's callbacks) and the plant's own late-frame count
from the small file the plant rewrites about once a second.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import msgpack

PLAIN_STEPS = 10
"""Plain lines per run: one at each tenth."""


class RunProgress:
    """Progress of one run of ``total`` frames at ``frame_rate_hz``, on ``stream`` (stderr).

    ``live`` (default: ``stream`` is a terminal) draws a ``rich`` progress line that
    :meth:`update` refreshes; otherwise a plain line is printed each time the run passes
    another tenth, and at :meth:`close` if the last one was not printed (a run that ended
    early). ``late`` is shown when given (realtime)."""

    def __init__(self, name: str, total: int, frame_rate_hz: float, *,
                 stream: TextIO | None = None, live: bool | None = None,
                 console: Any = None) -> None:
        self.name, self.total, self.dt = name, max(1, total), 1.0 / frame_rate_hz
        self.stream = stream if stream is not None else sys.stderr
        self.live = (console is not None or self._isatty()) if live is None else live
        self.t0 = time.perf_counter()
        self.done = 0
        self.late: int | None = None
        self._printed = 0  # tenths printed (plain)
        self._printed_done = 0  # frames done at the last plain line
        self._progress: Any = None
        if self.live:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            self._progress = Progress(
                TextColumn(f"{name}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("frames  t {task.fields[t]}  {task.fields[late]}"),
                TimeElapsedColumn(),
                console=console or Console(file=self.stream), transient=False)
            self._task = self._progress.add_task(name, total=self.total, t=self._t(0),
                                                 late="")
            self._progress.start()

    def _isatty(self) -> bool:
        try:
            return self.stream.isatty()
        except (AttributeError, ValueError):
            return False

    def _t(self, done: int) -> str:
        return f"{done * self.dt:.1f}/{self.total * self.dt:.1f} s"

    def line(self) -> str:
        """The plain line of the current state."""
        late = "" if self.late is None else f", late {self.late}"
        return (f"{self.name}: {100.0 * self.done / self.total:5.1f} % ({self.done}/"
                f"{self.total} frames, t {self.done * self.dt:.1f} s, "
                f"{time.perf_counter() - self.t0:.1f} s{late})")

    def update(self, done: int, late: int | None = None) -> None:
        """``done`` frames run so far (``late`` of them late, realtime)."""
        if done and not self.done:
            self.t0 = time.perf_counter()  # wall time from the first frame, not the start-up
        self.done = min(max(done, self.done), self.total)
        if late is not None:
            self.late = late
        if self._progress is not None:
            self._progress.update(self._task, completed=self.done, t=self._t(self.done),
                                  late="" if self.late is None else f"late {self.late}")
            return
        tenth = self.done * PLAIN_STEPS // self.total
        if tenth > self._printed:
            self._printed = tenth
            self._print()

    def _print(self) -> None:
        self._printed_done = self.done
        print(self.line(), file=self.stream, flush=True)

    def close(self) -> None:
        """End the display (the live line stays on screen, with its last state)."""
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
        elif self.done != self._printed_done and self._printed < PLAIN_STEPS:
            self._print()

    # the in-process rig's callback: progress(done, total)
    def __call__(self, done: int, total: int) -> None:
        self.update(done)


class FrameWatch:
    """The plant's progress during a lockstep or realtime run: the frames its
    ``plant/sensors/1`` messages have reached in the recorded stream, and (realtime) the late
    frames the plant counts itself, from the file it keeps (``duallane node --progress``:
    the same count as ``late_frames`` in ``summary.json`` at the end).
    """

    def __init__(self, prefix: str, progress_file: Path | None, realtime: bool) -> None:
        self.key = f"{prefix.rstrip('/')}/plant/sensors/1"
        self.file = progress_file
        self.realtime = realtime
        self.frames = 0  # highest frame index seen + 1
        self.late: int | None = None
        self._read_at = 0.0

    def on_message(self, msg: Any) -> None:
        """For :class:`deploy.stream.recorder.BusRecorder`'s ``on_message`` (a RecordedMessage)."""
        if msg.key != self.key:
            return
        try:
            k = msgpack.unpackb(msg.payload).get("k")
        except Exception:  # garbage on the key: the recorder counts it, progress ignores it
            return
        if isinstance(k, int) and k >= 0:
            self.frames = max(self.frames, k + 1)  # one writer thread; readers take a copy

    def report(self, progress: RunProgress, *, force: bool = False) -> None:
        """Pass the state on to ``progress`` (the plant's file read at most 4 times a
        second, or now with ``force``)."""
        now = time.monotonic()
        if self.file is not None and (force or now - self._read_at >= 0.25):
            self._read_at = now
            got = read_progress(self.file)
            if got is not None:
                self.frames = max(self.frames, got[0])
                if self.realtime:
                    self.late = got[1]
        progress.update(self.frames, self.late)


def progress_writer(path: Path) -> Callable[[int, int], None]:
    """``on_progress`` of the plant's runner: ``"FRAMES LATE\n"`` to ``path``, replaced
    whole (a reader never sees half a line); a write that fails is skipped (progress only)."""
    tmp = path.with_name(path.name + ".tmp")

    def write(done: int, late: int) -> None:
        try:
            tmp.write_text(f"{done} {late}\n")
            tmp.replace(path)
        except OSError:
            pass

    return write



def read_progress(path: Path) -> tuple[int, int] | None:
    """What :func:`progress_writer` wrote last: (frames done, late frames), or None."""
    try:
        done, late = path.read_text().split()
        return int(done), int(late)
    except (OSError, ValueError):
        return None
