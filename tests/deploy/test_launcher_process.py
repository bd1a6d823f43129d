"""Launcher process management with stand-in nodes: completion, deaths, Ctrl-C, taken port.

The stand-ins (this file run as a script) speak the real bus but no engine: the plant sends
frames, lane A answers each with a command, the others only wait. They let these tests check
the launcher itself; the five real nodes are tested in test_distributed*.py.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from bus.errors import UserError
from bus.session import free_port
from deploy.exitcodes import ExitCode
from deploy.rig.launcher import run_distributed
from deploy.rig.options import DistributedOptions
from deploy.stream.mcap import read_recording

HERE = Path(__file__).resolve()


def _opts(tmp_path: Path, **kw: object) -> DistributedOptions:
    scenario = tmp_path / "stub.toml"
    scenario.write_text('name = "stub"\ndescription = "stand-in nodes"\nduration_s = 1.0\n'
                        'seed = 1\n')
    base: dict[str, object] = dict(
        scenario=scenario, mode="realtime", out=tmp_path / "out",
        endpoint=f"tcp/127.0.0.1:{free_port()}", prefix="test/launcher",
        node_program=(sys.executable, str(HERE)), grace_s=1.0, timeout_s=60.0, quiet=True,
        plots=False,
        nodes=("plant", "lane_A", "lane_B"),
    )
    base.update(kw)
    return DistributedOptions(**base)  # type: ignore[arg-type]


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ", 1)[1].startswith("Z")  # a zombie is dead
    except FileNotFoundError:
        return True


def _session_groups(sid: int) -> dict[int, list[int]]:
    """Live (not zombie) processes of session ``sid`` by process group."""
    groups: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(") ", 1)[1].split()
        except (OSError, IndexError):
            continue  # gone meanwhile
        state, pgid, session = fields[0], int(fields[2]), int(fields[3])
        if session == sid and state != "Z":
            groups.setdefault(pgid, []).append(int(stat.parent.name))
    return groups


def _reap(proc: subprocess.Popen[Any], settle_s: float = 10.0) -> list[int]:
    """On a test's way out, however it ends: stop a launcher started with
    ``start_new_session=True`` and everything left of its session, and wait for it.

    The launcher is killed if it still runs (a test that timed out: it cannot clean up, and a
    node that ignores SIGTERM would outlive it); its nodes, each in its own process group in
    the launcher's session, get ``settle_s`` to end on their own (a clean run has nothing
    left), then every group of the session gets SIGKILL (``kill -- -PGID``). Returns the pids
    that had to be killed that way.
    """
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # the launcher's own group (pgid == its pid)
        proc.wait()
    end = time.monotonic() + settle_s
    while _session_groups(proc.pid) and time.monotonic() < end:
        time.sleep(0.05)
    left = _session_groups(proc.pid)
    for pgid in left:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pgid, signal.SIGKILL)
    return sorted(pid for pids in left.values() for pid in pids)


def _wait_gone(pids: list[int], timeout_s: float = 10.0) -> list[int]:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        left = [p for p in pids if not _gone(p)]
        if not left:
            return []
        time.sleep(0.05)
    return [p for p in pids if not _gone(p)]


def test_run_completes_records_and_stops_lingering_nodes(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("STUB_FRAMES", "30")
    opts = _opts(tmp_path)
    assert run_distributed(opts) == 0
    out = opts.out
    summary = json.loads((out / "summary.json").read_text())
    dist = summary["distributed"]
    assert dist["completed"] and not dist["interrupted"] and dist["node_deaths"] == []
    assert dist["nodes"]["plant"]["returncode"] == 0
    # lane B only waits: the launcher stopped it after the grace period
    assert dist["nodes"]["lane_B"]["stopped_by"] == "SIGTERM"
    assert dist["frames"] == 30 and dist["fallback_frames"] == 0
    assert dist["late_frames"] == 0 and dist["node_rejects"] == {"plant": 0}
    lat = dist["latency_ms"]
    assert lat["n"] == 29 and lat["p50"] > 0.0 and lat["max"] < 1000.0
    keys = {r.key for r in read_recording(out / "recording.mcap")}
    assert {"test/launcher/plant/sensors/1", "test/launcher/lane/A/command"} <= keys
    assert (out / "events.jsonl").exists() and (out / "timeseries.npz").exists()
    assert not (out / "pids.json").exists()
    assert (out / "logs" / "plant.log").exists()


def test_a_node_that_dies_is_reported_and_the_run_goes_on(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("STUB_FRAMES", "60")
    monkeypatch.setenv("STUB_DIE", "lane_B")
    opts = _opts(tmp_path, quiet=False)
    # the run completes, and its exit code says that a node died
    assert run_distributed(opts) == ExitCode.NODE_DIED
    dist = json.loads((opts.out / "summary.json").read_text())["distributed"]
    assert [d["node"] for d in dist["node_deaths"]] == ["lane_B"]
    assert dist["node_deaths"][0]["returncode"] == 3
    assert "node lane_B died (exit code 3" in capsys.readouterr().err


def _start_stub_launcher(opts: DistributedOptions
                         ) -> tuple[subprocess.Popen[bytes], dict[str, int]]:
    """A launcher process (its own session) running the stand-ins until stopped, lane B
    deaf to SIGTERM; returns it once every stand-in has its signal handling in place, with
    the stand-ins' pids by name."""
    code = (
        "import sys; from pathlib import Path; from deploy.rig.launcher import *; "
        f"sys.exit(run_distributed(DistributedOptions(scenario=Path({str(opts.scenario)!r}), "
        f"mode='realtime', out=Path({str(opts.out)!r}), endpoint={opts.endpoint!r}, "
        f"prefix={opts.prefix!r}, node_program={opts.node_program!r}, grace_s=0.5, "
        "nodes=('plant', 'lane_A', 'lane_B'))))"
    )
    env = dict(os.environ, STUB_FRAMES="1000000", STUB_IGNORE_TERM="lane_B")
    launcher = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        pids_file = opts.out / "pids.json"
        ready = [opts.out / "nodes" / f"{n}.ready" for n in ("plant", "lane_A", "lane_B")]
        end = time.monotonic() + 30
        while not (pids_file.exists() and all(r.exists() for r in ready)):
            if launcher.poll() is not None or time.monotonic() > end:
                raise AssertionError(f"stand-ins not ready (launcher: {launcher.poll()})")
            time.sleep(0.05)
        pids = json.loads(pids_file.read_text())
    except BaseException:
        _reap(launcher)
        raise
    return launcher, {name: pid for name, pid in pids.items() if name != "launcher"}


def test_sigint_to_the_launcher_leaves_no_process_behind(tmp_path: Path) -> None:
    opts = _opts(tmp_path, grace_s=0.5)
    launcher, children = _start_stub_launcher(opts)
    try:
        time.sleep(1.0)  # let the rig run a little
        launcher.send_signal(signal.SIGINT)
        out, _ = launcher.communicate(timeout=30)
        left = _wait_gone(list(children.values()))  # judged below, after the clean-up
    finally:
        killed = _reap(launcher)
    assert launcher.returncode == 130, out.decode()
    assert len(children) == 3
    assert left == [] and killed == []
    summary = json.loads((opts.out / "summary.json").read_text())["distributed"]
    assert summary["interrupted"] and not summary["completed"]
    assert summary["nodes"]["lane_B"]["stopped_by"] == "SIGKILL"  # it ignored SIGTERM


def test_a_taken_port_is_a_clear_error_and_starts_nothing(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        opts = _opts(tmp_path, endpoint=f"tcp/127.0.0.1:{port}")
        with pytest.raises(UserError, match="taken"):
            run_distributed(opts)
    assert not (opts.out / "logs").exists()


def test_reaping_a_launcher_killed_mid_run_leaves_no_stand_in(tmp_path: Path) -> None:
    """What a test's clean-up does when it times out: the launcher gets SIGKILL and cannot
    stop its nodes; the kernel's SIGTERM (PR_SET_PDEATHSIG) does not stop lane B, which
    ignores it. Reaping the launcher's session stops every stand-in all the same."""
    opts = _opts(tmp_path, grace_s=0.5)
    launcher, children = _start_stub_launcher(opts)
    killed = _reap(launcher, settle_s=2.0)
    assert launcher.returncode == -signal.SIGKILL
    assert killed == [children["lane_B"]]  # the others stopped on the kernel's SIGTERM
    assert _wait_gone(list(children.values())) == []


@pytest.mark.parametrize("kw, match", [
    ({"mode": "inprocess"}, "mode"),
    ({"nodes": ("plant", "lane_C")}, "unknown lane_C"),
    ({"nodes": ("lane_A",)}, "plant"),
    ({"priority": "high"}, "priority"),
])
def test_bad_options_are_user_errors(tmp_path: Path, kw: dict[str, object], match: str) -> None:
    with pytest.raises(UserError, match=match):
        run_distributed(_opts(tmp_path, **kw))


# --------------------------------------------------------------------- the stand-in nodes


def _stub(argv: list[str]) -> int:
    import argparse

    from bus.codec import encode
    from bus.keys import Keys
    from bus.messages import Actuator, LaneCommand, SensorFrame
    from bus.session import open_session

    p = argparse.ArgumentParser()
    p.add_argument("name")
    for opt in ("--scenario", "--mode", "--endpoint", "--prefix", "--nodes", "--wait-for",
                "--report", "--rt-priority", "--progress"):
        p.add_argument(opt)
    args = p.parse_args(argv)
    if args.name == os.environ.get("STUB_DIE"):
        time.sleep(0.5)
        return 3
    if args.name == os.environ.get("STUB_IGNORE_TERM"):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    Path(args.report).with_suffix(".ready").touch()  # signal handling is in place
    keys = Keys(args.prefix)
    session = open_session(endpoint=args.endpoint)
    if args.name == "lane_A":
        from bus.codec import decode

        def answer(sample: object) -> None:
            f = decode(sample.payload.to_bytes(), SensorFrame)  # type: ignore[attr-defined]
            session.put(keys.lane_command("A"), encode(LaneCommand(
                k=f.k, t=f.t, src="lane_A", t_wall=f.t_wall, lane="A", wf_demand=0.5,
                mode="normal", role="active", epoch=0, limiter="speed")))

        # before its token: the plant, which starts once it sees the token, never sends a
        # frame this lane is not yet subscribed to (a loaded host may pause it in between)
        session.declare_subscriber(keys.sensors(1), answer)
    token = session.liveliness().declare_token(keys.alive(args.name))
    try:
        if args.name == "lane_A":
            while True:
                time.sleep(0.1)
        if args.name != "plant":
            while True:
                time.sleep(0.1)
        pub = session.declare_publisher(keys.sensors(1))
        end = time.monotonic() + 20
        while not pub.matching_status.matching and time.monotonic() < end:
            time.sleep(0.02)  # the launcher's recorder, once connected
        while "lane_A" not in {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in
                               session.liveliness().get(keys.alive("*"), timeout=1.0) if r.ok}:
            time.sleep(0.05)
        time.sleep(0.3)
        for k in range(int(os.environ.get("STUB_FRAMES", "20"))):
            source = "assigned" if k else "hold"
            session.put(keys.actuator, encode(Actuator(
                k=k, t=k * 0.02, src="plant", t_wall=time.time(), wf_demand=0.5,
                wf_applied=0.5, lane="A" if k else "", epoch=0, source=source)))
            pub.put(encode(SensorFrame(k=k, t=k * 0.02, src="plant", t_wall=time.time(),
                                       channel=1, values={"ngg": 9000.0})))
            time.sleep(0.02)
        time.sleep(0.3)
        Path(args.report).write_text(json.dumps({"node": "plant", "late_frames": 0,
                                                 "rejects": {"total": 0}}))
        return 0
    finally:
        token.undeclare()
        session.close()


if __name__ == "__main__":
    sys.exit(_stub(sys.argv[1:]))
