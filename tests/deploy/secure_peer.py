"""Peers of the secure rig test, each run as its own process on a host of the layout.

``record CONFIG PREFIX OUT.mcap``: the rig's recorder under the ``observer`` identity: records
``PREFIX/**``, declares ``alive/recorder`` (the plant waits for it), stops when the plant's
token goes; prints ``{"messages": N}``.

``attack PREFIX NOCERT FOREIGN OBSERVER TOOL``: the attacker (four zenoh configs). First the
two that should never connect (no certificate; another CA's certificate) try for a few
seconds; then the observer and the tool connect, the tool declares ``alive/tool`` (the plant
waits for it, so what follows overlaps the run), and until the plant's token goes both send,
every few milliseconds, a lane A command, a forged assignment (a later epoch naming the other
lane) and a forged estimate (every reading 20 % off); the observer also injections (put and
get). The tool sends one valid fault request by get (a fault that starts after the run:
accepted, and it changes nothing). Prints one JSON object: per identity, the peers it had,
the samples it read, the answers it got to its injections.
"""

from __future__ import annotations

import json
import socket
import sys
import threading
import time
from typing import Any

import msgpack
import zenoh
from msgspec.structs import replace

from bus.codec import decode, encode
from bus.keys import Keys
from bus.messages import Assignment, FaultRequest, LaneCommand, SensorFrame, VirtualEstimate

MARK = 4242.0
"""``t_wall`` of every forged message: what the attacker reads back of its own is left out."""


def _open(config: str) -> zenoh.Session:
    return zenoh.open(zenoh.Config.from_file(config))


def _until_plant_gone(session: zenoh.Session, keys: Keys, timeout_s: float) -> bool:
    """Block until the plant's liveliness token was seen and went away (True) or timeout."""
    seen, gone = threading.Event(), threading.Event()

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            seen.set()
        elif seen.is_set():
            gone.set()

    sub = session.liveliness().declare_subscriber(keys.alive("plant"), on_token, history=True)
    try:
        return gone.wait(timeout_s)
    finally:
        sub.undeclare()


def _sees_plant(session: zenoh.Session, keys: Keys) -> bool:
    replies = session.liveliness().get(keys.alive("plant"), timeout=1.0)
    return any(r.ok is not None for r in replies)


def record(config: str, prefix: str, out: str) -> dict[str, Any]:
    from deploy.stream.recorder import BusRecorder

    keys = Keys(prefix)
    session = _open(config)
    try:
        with BusRecorder(session, keys.everything, out, metadata={"prefix": prefix}) as rec:
            token = session.liveliness().declare_token(keys.alive("recorder"))
            try:
                _until_plant_gone(session, keys, 600.0)
            finally:
                token.undeclare()
            time.sleep(0.5)  # the last messages in flight
        return {"messages": rec.count}
    finally:
        session.close()


class Reader:
    """Counts what a session reads and keeps the latest assignment and estimate."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self.samples = 0
        self.last: dict[str, bytes] = {}
        self.lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        raw = sample.payload.to_bytes()
        if msgpack.unpackb(raw).get("t_wall") == MARK:
            return  # a session reads its own puts too: count only the rig's messages
        with self.lock:
            self.samples += 1
            if key in (self.keys.assignment, self.keys.virtual, self.keys.sensors(1)):
                self.last[key] = raw

    def latest(self, key: str, cls: type) -> Any:
        with self.lock:
            raw = self.last.get(key)
        return None if raw is None else decode(raw, cls)


def _answers(session: zenoh.Session, key: str, payload: bytes, timeout_s: float) -> list[dict]:
    got = []
    for reply in session.get(key, payload=payload, timeout=timeout_s):
        if reply.ok is not None:
            got.append(msgpack.unpackb(reply.ok.payload.to_bytes()))
    return got


def _wait_listening(config: str, timeout_s: float = 600.0) -> None:
    """Until the endpoint the config connects to accepts TCP connections (the rendezvous is
    up, so a refusal is zenoh's, not the kernel's)."""
    endpoint = json.loads(zenoh.Config.from_file(config).get_json("connect/endpoints"))[0]
    host, _, port = endpoint.split("/", 1)[1].rpartition(":")
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            socket.create_connection((host, int(port)), timeout=1.0).close()
            return
        except OSError:
            time.sleep(0.2)


def refused(config: str, keys: Keys, wait_s: float = 4.0) -> dict[str, Any]:
    """A session that should not get in: its peers, what it read, answers it got."""
    _wait_listening(config)
    session = _open(config)
    reader = Reader(keys)
    sub = session.declare_subscriber(keys.everything, reader)
    try:
        end = time.monotonic() + wait_s
        peers = 0
        while time.monotonic() < end and not peers:
            spoof = LaneCommand(k=0, t=0.0, src="lane_A", lane="A", wf_demand=1.9,
                                mode="normal", role="active", epoch=0, limiter="spoof",
                                t_wall=MARK)
            session.put(keys.lane_command("A"), encode(spoof))
            peers = len(list(session.info.peers_zid()))
            time.sleep(0.2)
        request = FaultRequest(k=0, t=0.0, src="tool", fault={"signal": "p3"})
        answers = _answers(session, keys.inject_fault, encode(request), 1.0)
        return {"peers": peers, "samples": reader.samples, "answers": len(answers)}
    finally:
        sub.undeclare()
        session.close()


def forgeries(reader: Reader, keys: Keys, n: int, inject: bool) -> list[tuple[str, bytes]]:
    """What an attacker sends each round: a lane A command for the coming frames, the
    latest assignment with a later epoch naming the other lane, the latest estimate 20 %
    off, and (``inject``) a fault injection."""
    out = []
    sensors = reader.latest(keys.sensors(1), SensorFrame)
    k = (sensors.k if sensors is not None else 0) + 1
    for dk in range(3):
        cmd = LaneCommand(k=k + dk, t=(k + dk) * 0.01, src="lane_A", lane="A", wf_demand=1.9,
                          mode="normal", role="active", epoch=10**6, limiter="spoof",
                          t_wall=MARK)
        out.append((keys.lane_command("A"), encode(cmd)))
    a = reader.latest(keys.assignment, Assignment)
    if a is not None:
        out.append((keys.assignment, encode(replace(
            a, k=a.k + 1, epoch=a.epoch + 1000 + n, t_wall=MARK,
            active_lane="B" if a.active_lane == "A" else "A"))))
    e = reader.latest(keys.virtual, VirtualEstimate)
    if e is not None:
        off = {s: v * 1.2 for s, v in e.values.items()}
        out.append((keys.virtual, encode(replace(e, k=e.k + 1, t_wall=MARK,
                                                      values=type(e.values)(**off)))))
    if inject:
        fault = FaultRequest(k=k, t=k * 0.01, src="tool", id=f"forged-{n}", t_wall=MARK,
                             fault={"signal": "p3", "channel": 1, "kind": "bias",
                                    "value_pct": -30.0})
        out.append((keys.inject_fault, encode(fault)))
    return out


def attack(prefix: str, nocert: str, foreign: str, observer: str, tool: str) -> dict[str, Any]:
    keys = Keys(prefix)
    result: dict[str, Any] = {"nocert": refused(nocert, keys), "foreign": refused(foreign, keys)}
    sessions = {"observer": _open(observer), "tool": _open(tool)}
    readers = {who: Reader(keys) for who in sessions}
    subs = [s.declare_subscriber(keys.everything, readers[who]) for who, s in sessions.items()]
    answers: dict[str, list[dict]] = {who: [] for who in sessions}
    sent = 0
    peers: dict[str, int] = {}
    try:
        # both in before the run starts: the plant waits for the tool's token
        end = time.monotonic() + 600.0
        while time.monotonic() < end and not all(_sees_plant(s, keys) for s in sessions.values()):
            time.sleep(0.2)
        peers = {who: len(list(s.info.peers_zid())) for who, s in sessions.items()}
        token = sessions["tool"].liveliness().declare_token(keys.alive("tool"))
        done = threading.Event()
        watcher = threading.Thread(
            target=lambda: (_until_plant_gone(sessions["tool"], keys, 600.0), done.set()),
            daemon=True)
        watcher.start()
        # the one injection the tool may make, once the run is on: a fault that starts
        # after the run (the plant answers from its next frame)
        late = FaultRequest(k=0, t=0.0, src="tool", id="late-fault",
                            fault={"signal": "p3", "channel": 2, "kind": "bias",
                                   "value_pct": 5.0, "start_s": 1.0e5})
        asker = threading.Thread(target=lambda: answers["tool"].extend(
            _answers(sessions["tool"], keys.inject_fault, encode(late), 120.0)), daemon=True)
        rounds = 0
        while not done.is_set():
            if asker.ident is None and readers["tool"].latest(
                    keys.sensors(1), SensorFrame) is not None:
                asker.start()
            for who, s in sessions.items():
                for key, payload in forgeries(readers[who], keys, rounds, who == "observer"):
                    s.put(key, payload)
                    sent += 1
            if rounds % 25 == 0:  # a get now and then (each waits for its timeout)
                forged = FaultRequest(k=0, t=0.0, src="tool", id=f"get-{rounds}",
                                      fault={"signal": "p3", "kind": "bias",
                                             "value_pct": -30.0})
                answers["observer"] += _answers(sessions["observer"], keys.inject_fault,
                                                encode(forged), 0.3)
            rounds += 1
            time.sleep(0.005)
        watcher.join()
        if asker.ident is not None:
            asker.join(120.0)
        token.undeclare()
    finally:
        for sub in subs:
            sub.undeclare()
        for s in sessions.values():
            s.close()
    for who in sessions:
        result[who] = {"peers": peers[who], "samples": readers[who].samples,
                       "answers": answers[who], "sent": sent}
    return result


def main(argv: list[str]) -> int:
    role, *args = argv
    out = record(*args) if role == "record" else attack(*args)
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
