"""Secure profile on loopback: mTLS plus access control by certificate common name."""

from __future__ import annotations

import shutil
import threading
import time
from collections import defaultdict
from pathlib import Path

import pytest
import zenoh

from bus.errors import UserError
from bus.keys import Keys
from bus.secure import generate
from bus.session import free_port, open_session

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")

PREFIX = "sec/rig"


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("pki")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    configs = generate(base / "rig", endpoint=endpoint, prefix=PREFIX)
    # Same common name as a lane, but a CA the rig does not trust.
    foreign = generate(
        base / "foreign",
        ["plant", "lane_A"],
        endpoint=endpoint,
        prefix=PREFIX,
        ca_name="someone-else",
    )
    return {**configs, "foreign_lane_A": foreign["lane_A"]}


class Inbox:
    def __init__(self) -> None:
        self.got: dict[str, set[str]] = defaultdict(set)
        self.lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.got[str(sample.key_expr)].add(sample.payload.to_bytes().decode())

    def has(self, key: str, who: str) -> bool:
        with self.lock:
            return who in self.got[key]


def _wait(cond, timeout: float = 15.0) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return False


def test_only_allowed_identities_command_assign_or_inject(pki: dict[str, Path]) -> None:
    keys = Keys(PREFIX)
    plant = open_session(config_file=pki["plant"])
    clients: dict[str, zenoh.Session] = {}
    subs = []
    try:
        at_plant = Inbox()
        for key in (keys.lane_command("A"), keys.assignment, keys.inject_fault):
            subs.append(plant.declare_subscriber(key, at_plant))
        for who in ("lane_A", "lane_B", "supervisor", "tool", "observer", "foreign_lane_A"):
            clients[who] = open_session(config_file=pki[who])
        at_lane = Inbox()
        subs.append(clients["lane_A"].declare_subscriber(keys.sensors(1), at_lane))

        # The plant's data reaches an allowed reader once the links are up.
        def plant_heard() -> bool:
            plant.put(keys.sensors(1), "plant")
            return at_lane.has(keys.sensors(1), "plant")

        assert _wait(plant_heard), "mTLS link between the plant and lane A never came up"

        def everyone_puts() -> None:
            for who, s in clients.items():
                for key in (keys.lane_command("A"), keys.assignment, keys.inject_fault):
                    s.put(key, who)
                if who != "lane_A":  # a session's own puts reach its own subscribers
                    s.put(keys.sensors(1), who)

        # Repeat until every allowed message arrived, then give the others time to show up.
        def allowed_arrived() -> bool:
            everyone_puts()
            return (
                at_plant.has(keys.lane_command("A"), "lane_A")
                and at_plant.has(keys.assignment, "supervisor")
                and at_plant.has(keys.inject_fault, "tool")
            )

        assert _wait(allowed_arrived)
        everyone_puts()
        time.sleep(0.5)
        assert at_plant.got[keys.lane_command("A")] == {"lane_A"}
        assert at_plant.got[keys.assignment] == {"supervisor"}
        assert at_plant.got[keys.inject_fault] == {"tool"}
        # Nobody but the plant may publish sensor frames, not even a lane.
        assert at_lane.got[keys.sensors(1)] == {"plant"}
    finally:
        for sub in subs:
            sub.undeclare()
        for s in clients.values():
            s.close()
        plant.close()


def test_only_the_tool_asks_and_only_the_plant_answers_a_get(pki: dict[str, Path]) -> None:
    keys = Keys(PREFIX)
    sessions = {who: open_session(config_file=pki[who]) for who in ("plant", "lane_A", "tool")}
    asked: dict[str, set[str]] = defaultdict(set)  # answerer -> who asked it

    def answer_as(who: str):  # type: ignore[no-untyped-def]
        def cb(query: zenoh.Query) -> None:
            with query:
                if query.payload is not None:
                    asked[who].add(query.payload.to_bytes().decode())
                query.reply(keys.inject_fault, who)

        return cb

    # lane A stands in for a spoofer that would answer the tool's requests
    queryables = [sessions[who].declare_queryable(keys.inject_fault, answer_as(who))
                  for who in ("plant", "lane_A")]
    answers: dict[str, set[str]] = defaultdict(set)

    def ask(who: str) -> None:
        for reply in sessions[who].get(keys.inject_fault, payload=who, timeout=2.0):
            if reply.ok is not None:
                answers[who].add(reply.ok.payload.to_bytes().decode())

    try:
        assert _wait(lambda: ask("tool") or "plant" in answers["tool"]), "no answer to the tool"
        ask("lane_A")
        ask("tool")
        assert answers["tool"] == {"plant"}  # never the spoofer's answer
        assert asked["plant"] == {"tool"}  # lane A may not ask (inject)
        assert "plant" not in answers["lane_A"]
    finally:
        for q in queryables:
            q.undeclare()
        for s in sessions.values():
            s.close()


def test_template_is_not_a_config() -> None:
    with pytest.raises(UserError, match="secure template"):
        open_session(profile="secure")


def test_a_rig_runs_over_the_secure_profile_and_spoofed_commands_never_arrive(
    tmp_path: Path,
) -> None:
    import bus_toy as toy
    from bus_harness import run_toy_rig

    from bus.codec import encode
    from bus.messages import FaultRequest, LaneCommand

    endpoint = f"tls/127.0.0.1:{free_port()}"
    prefix = f"{PREFIX}{free_port()}"
    keys = Keys(prefix)
    nodes = ("plant", "lane_A", "lane_B")
    configs = generate(
        tmp_path,
        (*nodes, "observer", "tool"),
        endpoint=endpoint,
        rendezvous="observer",
        prefix=prefix,
    )
    frames = 30

    def spoof(hub: zenoh.Session, keys: Keys) -> None:
        # A tool may inject, but not command. Its lane A commands for every frame go out
        # before frame 0 (the plant waits for the tool's token), so without access control
        # they would win over the real ones and change the whole run.
        tool = open_session(config_file=configs["tool"])
        seen = threading.Event()
        sub = tool.liveliness().declare_subscriber(
            keys.alive("plant"), lambda s: seen.set(), history=True
        )
        try:
            assert seen.wait(15.0), "the tool never connected"
            for k in range(frames):
                cmd = LaneCommand(
                    k=k,
                    t=k * 0.01,
                    src="lane_A",
                    lane="A",
                    wf_demand=1.9,
                    mode="normal",
                    role="active",
                    epoch=0,
                    limiter="spoof",
                )
                tool.put(keys.lane_command("A"), encode(cmd))
            request = FaultRequest(k=0, t=0.0, src="tool", fault={"signal": "p3"})
            tool.put(keys.inject_fault, encode(request))
            token = tool.liveliness().declare_token(keys.alive("tool"))
            time.sleep(2.0)
            token.undeclare()
        finally:
            sub.undeclare()
            tool.close()

    result = run_toy_rig(
        frames,
        nodes,
        "lockstep",
        keys=keys,
        during=spoof,
        config_files={"hub": configs["observer"], **{n: configs[n] for n in nodes}},
        wait_for=("recorder", "tool"),
    )
    got = [(k, toy.strip_wall(msg)) for k, msg in result.stream if k == keys.lane_command("A")]
    want = [
        (k, toy.strip_wall(msg))
        for k, msg in toy.reference_run(frames, nodes, keys)
        if k == keys.lane_command("A")
    ]
    assert got == want  # nobody, the recorder (observer) included, saw a spoofed command
    plant = result.reports["plant"]
    assert plant.frames_stepped == frames and plant.rejects["total"] == 0
    assert [r.src for r in result.nodes["plant"].requests_seen] == ["tool"]  # may inject
