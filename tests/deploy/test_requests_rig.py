"""One-shot requests from outside processes against a running multi-process rig.

The rig is ``duallane run --nodes plant,lane_A,lane_B`` in realtime (launcher, plant, two
lanes; at 20 Hz, which is light on a shared machine and leaves little recording to turn into
outputs at the end: a request is applied at the next frame whatever the rate). Every tool here is a
separate process that opens a zenoh session, sends one request as the payload of a get and
closes, as a zenoh client (the one-shot tool of ``instruments/benchmarks/requests.py``: plain
zenoh and msgpack, as docs/interfaces.md shows). A watcher process records
``supervisor/event``, so what was applied is checked from the plant's own events, not from
the replies alone.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from test_launcher_process import _reap

from bus.session import free_port
from instruments.benchmarks import rig_scenario

ROOT = Path(__file__).resolve().parent.parent.parent
TOOL = [sys.executable, "-m", "instruments.benchmarks.requests"]
AT_ONCE = 5  # one-shot processes running at a time (the machine has 2 cores)


@dataclass
class Rig:
    endpoint: str
    prefix: str
    events: Path

    def key(self, rest: str) -> str:
        return f"{self.prefix}/{rest}"

    def seen(self, pred: Any, timeout_s: float = 5.0) -> list[dict[str, Any]]:
        """The watched events that satisfy ``pred`` (waiting a little for late ones)."""
        end = time.monotonic() + timeout_s
        while True:
            lines = self.events.read_text().splitlines() if self.events.exists() else []
            found = [e for e in map(json.loads, lines) if pred(e)]
            if found or time.monotonic() > end:
                return found
            time.sleep(0.1)


def _request(**fields: Any) -> str:
    return json.dumps({"v": 1, "k": 0, "t": 0.0, "src": "one-shot", **fields})


def _get(rig: Rig, rest: str, request: str) -> subprocess.Popen[str]:
    return subprocess.Popen([*TOOL, "get", "client", rig.endpoint, rig.key(rest), request],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _answer(proc: subprocess.Popen[str]) -> dict[str, Any] | None:
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err[-2000:]
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    tmp = tmp_path_factory.mktemp("requests_rig")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"test/requests{free_port()}"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    scenario = rig_scenario(tmp, "requests", duration_s=600.0, rate_hz=20.0, load_step=False)
    launcher = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "run", str(scenario), "--mode", "realtime",
         "--endpoint", endpoint, "--prefix", prefix, "--out",
         str(tmp / "out"), "--no-plots", "--quiet", "--priority", "normal",
         "--nodes", "plant,lane_A,lane_B"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT,
        start_new_session=True)
    watcher = None
    try:
        r = Rig(endpoint, prefix, tmp / "events.jsonl")
        watcher = subprocess.Popen(
            [*TOOL, "watch", endpoint, r.key("supervisor/event"), str(r.events)],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        assert watcher.stdout is not None and watcher.stdout.readline().startswith("watching")
        # `duallane inject` waits for the rig: it repeats its get (same id) until answered.
        warm = subprocess.run(
            [sys.executable, "-m", "deploy.cli", "inject", "load", "--frac", "0.8",
             "--timeout-s", "90", "--endpoint", endpoint, "--prefix", prefix],
            capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
        assert warm.returncode == 0, warm.stdout + warm.stderr
        assert warm.stdout.startswith("accepted: load_change"), warm.stdout
        yield r
    finally:
        for proc in (watcher, launcher):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in (watcher, launcher):
            if proc is None:
                continue
            try:
                proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
        _reap(launcher)  # and whatever is left of its nodes


def test_fifty_one_shot_requests_are_all_answered_and_applied(rig: Rig) -> None:
    fracs = [round(0.30 + 0.01 * i, 2) for i in range(50)]
    answers: list[dict[str, Any] | None] = []
    t0 = time.monotonic()
    for start in range(0, len(fracs), AT_ONCE):
        procs = [_get(rig, "inject/load", _request(id=f"one-shot-{i}", load_frac=fracs[i]))
                 for i in range(start, min(start + AT_ONCE, len(fracs)))]
        answers += [_answer(p) for p in procs]
    wall_s = time.monotonic() - t0
    assert all(a is not None for a in answers), f"{answers.count(None)} of 50 unanswered"
    assert [a["accepted"] for a in answers] == [True] * 50  # type: ignore[index]
    assert [a["id"] for a in answers] == [f"one-shot-{i}" for i in range(50)]  # type: ignore[index]
    assert [a["event"]["detail"]["frac"] for a in answers] == fracs  # type: ignore[index]
    applied = rig.seen(lambda e: e["kind"] == "load_change" and e["detail"].get("requested")
                       and e["detail"]["frac"] in fracs)
    deadline = time.monotonic() + 5.0
    while len(applied) < 50 and time.monotonic() < deadline:
        time.sleep(0.2)
        applied = rig.seen(lambda e: e["kind"] == "load_change" and
                           e["detail"].get("requested") and e["detail"]["frac"] in fracs)
    assert sorted(e["detail"]["frac"] for e in applied) == fracs  # each applied exactly once
    print(f"50 one-shot requests, {AT_ONCE} at a time: {wall_s:.1f} s")


def test_a_bad_request_by_get_is_answered_with_its_rejection(rig: Rig) -> None:
    garbage = _answer(_get(rig, "inject/load", _request(id="bad-1", load_frac="high")))
    assert garbage is not None and not garbage["accepted"]
    assert garbage["reason"] == "wrong_type" and "load_frac" in garbage["why"]
    refused = _answer(_get(rig, "inject/fault", _request(
        id="bad-2", fault={"type": "sensor", "signal": "p3", "kind": "wobble", "value": 1.0})))
    assert refused is not None and not refused["accepted"] and refused["reason"] == "refused"
    assert refused["event"]["kind"] == "request_rejected"
    assert "kind" in refused["why"]


def test_a_repeated_id_is_applied_once_and_answered_twice(rig: Rig) -> None:
    req = _request(id="twice-1", load_frac=0.91)
    first = _answer(_get(rig, "inject/load", req))
    second = _answer(_get(rig, "inject/load", req))
    assert first is not None and first["accepted"] and not first.get("repeat")
    assert second == dict(first, repeat=True)  # the same answer (frame, event), a repeat
    time.sleep(0.5)
    applied = rig.seen(lambda e: e["kind"] == "load_change" and e["detail"]["frac"] == 0.91)
    assert len(applied) == 1


def _inject(rig: Rig, *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "deploy.cli", "inject", *argv, "--timeout-s", "30",
         "--endpoint", rig.endpoint, "--prefix", rig.prefix],
        capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=ROOT,
        timeout=90)


def test_inject_says_a_repeated_id_was_a_replay(rig: Rig) -> None:
    first = _inject(rig, "load", "--frac", "0.92", "--id", "replay-1")
    second = _inject(rig, "load", "--frac", "0.92", "--id", "replay-1")
    assert first.returncode == second.returncode == 0, first.stderr + second.stderr
    assert first.stdout.startswith("accepted: load_change"), first.stdout
    assert second.stdout.startswith("accepted (a replay: request id 'replay-1' was answered "
                                    "before; not applied again"), second.stdout
    # the same frame and event as the first answer
    assert first.stdout.split(": ", 1)[1] == second.stdout.split("): ", 1)[1]
    time.sleep(0.5)
    assert len(rig.seen(lambda e: e["kind"] == "load_change"
                        and e["detail"]["frac"] == 0.92)) == 1


def test_inject_warns_that_a_start_in_the_past_became_now(rig: Rig) -> None:
    out = _inject(rig, "fault", "--signal", "t3", "--channel", "2", "--type", "noise",
                  "--value", "1.5", "--start-s", "0.5")
    assert out.returncode == 0, out.stderr
    started = json.loads(out.stdout.split(") ", 1)[1])["fault"]["start_s"]
    assert started > 0.5
    assert (f"warning: --start-s 0.5 was in the past (the rig was at t = {started:.3f} s): "
            f"the fault starts now, at {started:.3f} s") in out.stderr


PEER_TRIES = 10


def test_peer_mode_requests_are_answered_every_time(
        rig: Rig, capsys: pytest.CaptureFixture[str]) -> None:
    """A peer session (the local profile `duallane inject` opens) sends its get once a
    queryable matches: each fresh session is answered, on its first get; and so is
    `duallane inject` (in this process, a session of its own each time)."""
    from bus.codec import encode
    from bus.messages import LoadRequest
    from bus.requests import send_request
    from bus.session import open_session
    from deploy.cli import main

    outcomes = []
    for i in range(PEER_TRIES):
        session = open_session(profile="local", endpoint=rig.endpoint)
        try:
            req = LoadRequest(k=0, t=0.0, src="peer-test", load_frac=0.60 + 0.01 * i,
                              id=f"peer-{i}")
            outcomes.append(send_request(session, rig.key("inject/load"), encode(req), 20.0))
        finally:
            session.close()
    assert [o.reply is not None and o.reply.accepted for o in outcomes] == [True] * PEER_TRIES
    assert [o.attempts for o in outcomes] == [1] * PEER_TRIES  # no get went unanswered
    codes = [main(["inject", "load", "--frac", f"{0.70 + 0.01 * i:.2f}", "--timeout-s", "20",
                   "--endpoint", rig.endpoint, "--prefix", rig.prefix])
             for i in range(PEER_TRIES)]
    lines = capsys.readouterr().out.splitlines()
    assert codes == [0] * PEER_TRIES
    assert [x.split(" at frame")[0] for x in lines] == ["accepted: load_change"] * PEER_TRIES


def test_the_hook_example_as_a_peer_is_answered_every_time(rig: Rig, tmp_path: Path) -> None:
    """docs/examples/hook.py with a peer config (zenoh's default mode): 10 of 10."""
    conf = tmp_path / "peer.json5"
    conf.write_text(json.dumps({"mode": "peer", "scouting": {"multicast": {"enabled": False}},
                                "listen": {"endpoints": ["tcp/127.0.0.1:0"]},
                                "connect": {"endpoints": [rig.endpoint]}}))
    answers = []
    for _ in range(PEER_TRIES):
        hook = subprocess.run(
            [sys.executable, str(ROOT / "docs" / "examples" / "hook.py"), rig.endpoint,
             rig.prefix, "--zenoh-config", str(conf)],
            capture_output=True, text=True, timeout=90, cwd=ROOT)
        answers.append(hook.stdout.strip().splitlines()[-1] if hook.stdout.strip() else "")
    assert answers == ["answer: fault_injected"] * PEER_TRIES, answers


def test_zenoh_cli_get_is_answered(rig: Rig) -> None:
    cli = shutil.which("zenoh", path=str(Path(sys.executable).parent))
    if cli is None:
        pytest.skip("zenoh-cli is not installed (pip install zenoh-cli, or the test extra)")
    out = subprocess.run(
        [cli, "--mode", "client", "--connect", rig.endpoint, "--cfg",
         "scouting/multicast/enabled:false", "get", "-s", rig.key("inject/load"),
         "--encoder", "msgpack", "--decoder", "msgpack",
         "-v", _request(id="cli-1", load_frac=0.93)],
        capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    answer = json.loads(out.stdout.strip().splitlines()[-1])
    assert answer["accepted"] and answer["event"]["detail"]["frac"] == 0.93
    assert len(rig.seen(lambda e: e["kind"] == "load_change" and
                        e["detail"]["frac"] == 0.93)) == 1
