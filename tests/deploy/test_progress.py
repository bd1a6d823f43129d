"""Progress of a run: one reporter for every mode (deploy/progress.py), plain lines off a
terminal, a live line on one, none with --quiet; a lockstep run's launcher shows the plant's
frames."""

from __future__ import annotations

import io
import re
from pathlib import Path
from types import SimpleNamespace

import msgpack
import pytest

from bus.session import free_port
from deploy.cli import main as cli
from deploy.exitcodes import ExitCode
from deploy.progress import FrameWatch, RunProgress, progress_writer

LINE = re.compile(r"^no_fault: +(\d+\.\d) % \((\d+)/51 frames, t (\d+\.\d) s, ")


@pytest.mark.parametrize("quiet", [False, True])
def test_a_lockstep_run_prints_progress_lines(quiet: bool, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli(["run", "no_fault", "--mode", "lockstep", "--duration", "0.5",
              "--nodes", "plant,lane_A", "--prefix", f"test/progress/{free_port()}",
              "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--no-plots",
              "--out", str(tmp_path / "o"), *(["--quiet"] if quiet else [])])
    err = capsys.readouterr().err
    assert rc == ExitCode.OK, err
    lines = [m for m in map(LINE.match, err.splitlines()) if m]
    if quiet:
        assert lines == [] and err == ""
        return
    # how many tenths show depends on when the launcher polls against how fast 51 frames run
    # (a 0.5 s lockstep run may end between two polls); the last state is always said
    assert len(lines) >= 1
    assert [int(m[2]) for m in lines] == sorted(int(m[2]) for m in lines)
    assert lines[-1][1] == "100.0" and lines[-1][2] == "51" and lines[-1][3] == "0.5"
    assert "late" not in err  # lockstep has no deadlines


def test_plain_lines_are_one_per_tenth_and_the_last_state_at_close() -> None:
    out = io.StringIO()
    p = RunProgress("x", 100, 10.0, stream=out, live=False)
    for done in range(1, 56):
        p.update(done, late=3)
    p.close()  # interrupted at 55 %: the state it ended in is said
    lines = out.getvalue().splitlines()
    assert [ln.split(" (")[0] for ln in lines] == [
        f"x: {pct:5.1f} %" for pct in (10, 20, 30, 40, 50, 55)]
    assert lines[-1].startswith("x:  55.0 % (55/100 frames, t 5.5 s, ") and \
        lines[-1].endswith(", late 3)")
    full = io.StringIO()
    q = RunProgress("y", 100, 10.0, stream=full, live=False)
    for done in range(1, 101):
        q(done, 100)  # the in-process rig's callback
    q.close()
    assert len(full.getvalue().splitlines()) == 10


def test_the_live_line_on_a_terminal() -> None:
    from rich.console import Console

    screen = io.StringIO()
    p = RunProgress("demo", 100, 50.0, console=Console(file=screen, force_terminal=True,
                                                       width=120))
    assert p.live
    p.update(40, late=2)
    p.close()
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", screen.getvalue())
    assert "40/100" in text and "t 0.8/2.0 s" in text and "late 2" in text


def test_the_launcher_reads_frames_from_the_stream_and_late_frames_from_the_plant(
        tmp_path: Path) -> None:
    file = tmp_path / "plant.progress"
    watch = FrameWatch("p/r", file, realtime=True)

    def msg(key: str, payload: bytes) -> SimpleNamespace:
        return SimpleNamespace(key=key, payload=payload)

    watch.on_message(msg("p/r/plant/sensors/1", msgpack.packb({"k": 41, "t": 0.41})))
    watch.on_message(msg("p/r/plant/sensors/2", msgpack.packb({"k": 90})))  # not this key
    watch.on_message(msg("p/r/plant/sensors/1", b"\xc1garbage"))  # ignored
    p = RunProgress("r", 100, 100.0, stream=io.StringIO(), live=False)
    watch.report(p, force=True)
    assert (p.done, p.late) == (42, None)  # no file yet
    progress_writer(file)(50, 7)  # what the plant's runner calls
    watch.report(p, force=True)
    assert (p.done, p.late) == (50, 7)
    lockstep = FrameWatch("p/r", file, realtime=False)
    q = RunProgress("r", 100, 100.0, stream=io.StringIO(), live=False)
    lockstep.report(q, force=True)
    assert (q.done, q.late) == (50, None)
