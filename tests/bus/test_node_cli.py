"""``duallane node``: clear errors for bad input, a run to the end, a clean stop on SIGINT."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from bus.keys import Keys
from bus.session import free_port, open_session
from deploy.cli import main

ROOT = Path(__file__).resolve().parent.parent.parent


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["node", "lane_C", "--scenario", "no_fault"], "unknown node"),
        (["node", "plant", "--scenario", "no_such_scenario"], "not found"),
        (["node", "plant", "--scenario", "no_fault", "--mode", "fast"], "--mode"),
        (["node", "plant", "--scenario", "no_fault", "--prefix", "a/*/b"], "prefix"),
        (["node", "plant", "--scenario", "no_fault", "--nodes", "plant,ghost"], "ghost"),
        (["node", "plant", "--scenario", "no_fault", "--endpoint", "tcp/1.2.3.4:7447"], "loopback"),
        (["node", "plant", "--scenario", "no_fault", "--zenoh-config", "/nope.json5"], "not found"),
        (["node", "plant", "--scenario", "no_fault", "--timeout", "-1"], "--timeout"),
        (["node", "plant", "--scenario", "no_fault", "--rt-priority", "0"], "--rt-priority"),
        (["node", "plant", "--scenario", "no_fault", "--rt-priority", "100"], "1..99"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    argv: list[str], match: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1, err


def test_unreadable_scenario_and_unwritable_report(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["node", "plant", "--scenario", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "directory" in err and len(err.strip().splitlines()) == 1, err
    blocker = tmp_path / "file"
    blocker.write_text("")
    argv = ["node", "plant", "--scenario", "no_fault", "--report", str(blocker / "r.json")]
    assert main(argv) == 2
    assert "--report" in capsys.readouterr().err


def test_bad_zenoh_config_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "z.json5"
    bad.write_text("{ mode: 'peer', listen: 12 }")
    assert main(["node", "plant", "--scenario", "no_fault", "--zenoh-config", str(bad)]) == 2
    assert "does not load" in capsys.readouterr().err


def _node(*args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "node", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
    )


def test_plant_alone_runs_to_the_end_and_reports(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    report = tmp_path / "out" / "plant.json"
    proc = _node(
        "plant",
        "--scenario",
        "no_fault",
        "--duration",
        "0.2",
        "--nodes",
        "plant",
        "--listen",
        "--endpoint",
        endpoint,
        "--report",
        str(report),
    )
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    data = json.loads(report.read_text())
    assert data["node"] == "plant" and data["stopped_by"] == "end"
    assert data["frames_stepped"] == data["frames_total"] == 21
    # stdout: the summary and where the report went, not the report
    assert out == (f"duallane node plant: 21 of 21 frames stepped, stopped by end, 0 step "
                   f"errors, 0 messages rejected; report in {report}\n")
    assert data["rejects"]["total"] == 0


def test_sigint_stops_a_node_cleanly_and_its_token_goes_away() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"cli/rig{free_port()}"
    keys = Keys(prefix)
    watcher = open_session(endpoint=endpoint, listen=True)  # the node connects to it
    changes: list[bool] = []
    frames: list[int] = []
    live = watcher.liveliness().declare_subscriber(
        keys.alive("plant"), lambda s: changes.append(s.kind == zenoh.SampleKind.PUT), history=True
    )
    sub = watcher.declare_subscriber(keys.actuator, lambda s: frames.append(1))
    proc = _node(
        "plant",
        "--scenario",
        "no_fault",
        "--mode",
        "realtime",
        "--duration",
        "300",
        "--nodes",
        "plant",
        "--endpoint",
        endpoint,
        "--prefix",
        prefix,
    )
    try:
        end = time.monotonic() + 60.0
        while not frames and time.monotonic() < end and proc.poll() is None:
            time.sleep(0.05)
        assert frames, "the plant never published"
        assert changes == [True]
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
        end = time.monotonic() + 10.0
        while len(changes) < 2 and time.monotonic() < end:
            time.sleep(0.05)
    finally:
        sub.undeclare()
        live.undeclare()
        watcher.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    # one summary line, not the whole report (that is --report FILE's)
    (line,) = out.splitlines()
    found = re.fullmatch(r"duallane node plant: (\d+) of (\d+) frames stepped, stopped by "
                         r"stop, 0 step errors, \d+ messages rejected.*", line)
    assert found and 0 < int(found[1]) < int(found[2]), line
    assert changes == [True, False]


def test_sigterm_sets_the_stop_event() -> None:
    import threading

    from deploy.stopping import on_stop_signals

    stop = threading.Event()
    with on_stop_signals(lambda *_: stop.set()):
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(5.0)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    # off the main thread the handlers stay as they are (and nothing raises)
    seen: list[object] = []

    def off_main() -> None:
        with on_stop_signals(lambda *_: stop.set()):
            seen.append(signal.getsignal(signal.SIGTERM))

    t = threading.Thread(target=off_main)
    t.start()
    t.join()
    assert seen == [signal.SIG_DFL]
