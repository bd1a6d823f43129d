"""Requests answered by a reply (bus/requests.py): the desk's bookkeeping, then the runner
over zenoh with the real plant, in lockstep and in realtime."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import msgspec
import pytest
from bus_harness import run_toy_rig

from bus.codec import ENCODING, RejectCounter, decode, encode, to_map
from bus.keys import Keys
from bus.messages import Event, LoadRequest, RequestReply
from bus.requests import Answer, RequestDesk, request
from bus.session import free_port
from plant.node import Plant, PlantInputs
from plant.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent.parent
KEY = "rig/inject/load"


class FakeQuery:
    """What the desk uses of a zenoh Query: reply, then drop."""

    def __init__(self, fail: bool = False) -> None:
        self.replies: list[RequestReply] = []
        self.dropped = False
        self.fail = fail

    def reply(self, key: str, payload: bytes, encoding: str | None = None) -> None:
        assert key == KEY and encoding == ENCODING
        if self.fail:
            raise RuntimeError("the querier has gone")
        self.replies.append(decode(payload, RequestReply))

    def drop(self) -> None:
        self.dropped = True


def _load(frac: float, rid: str = "") -> LoadRequest:
    return LoadRequest(k=0, t=0.0, src="tool", load_frac=frac, id=rid)


def _event(frac: float) -> Event:
    return Event(k=7, t=0.07, src="plant", kind="load_change", detail={"frac": frac})


def test_each_request_is_answered_in_order_and_its_query_dropped() -> None:
    rejects = RejectCounter()
    desk = RequestDesk("plant", rejects)
    queries = [FakeQuery(), FakeQuery()]
    assert desk.offer(KEY, _load(0.2, "a"), queries[0])
    assert desk.offer(KEY, _load(0.3), queries[1])
    assert desk.offer(KEY, _load(0.4))  # a bare put: applied, nobody to reply to
    batch = desk.take()
    assert [p.msg.load_frac for p in batch] == [0.2, 0.3, 0.4]
    desk.answer(batch, [Answer(True, _event(0.2)), Answer(False, why="too much")], 7, 0.07)
    first, second = queries[0].replies[0], queries[1].replies[0]
    assert (first.accepted, first.id, first.k, first.src) == (True, "a", 7, "plant")
    assert first.event["detail"] == {"frac": 0.2} and first.reason == ""
    assert (second.accepted, second.reason, second.why) == (False, "refused", "too much")
    assert all(q.dropped for q in queries) and desk.replies == 2
    # the node's refusal is counted; the put it gave no answer to is not (not bad input)
    assert rejects.as_dict()["by_key"] == {KEY: {"refused": 1}}


def test_a_known_id_is_answered_again_and_never_applied_again() -> None:
    desk = RequestDesk("plant", RejectCounter())
    q1, q2, q3 = FakeQuery(), FakeQuery(), FakeQuery()
    desk.offer(KEY, _load(0.2, "x"), q1)
    desk.offer(KEY, _load(0.2, "x"), q2)  # a retry while the first is pending: joins it
    desk.offer(KEY, _load(0.2, "x"))  # the same id by put
    batch = desk.take()
    assert len(batch) == 1
    desk.answer(batch, [Answer(True, _event(0.2))], 7, 0.07)
    desk.offer(KEY, _load(0.2, "x"), q3)  # after the answer: the same answer at once
    assert desk.take() == []
    assert len(q1.replies) == len(q2.replies) == len(q3.replies) == 1
    # the repeats get the first answer, marked as a repeat (a tool can say it was a replay)
    assert not q1.replies[0].repeat and q2.replies[0].repeat and q3.replies[0].repeat
    first = to_map(q1.replies[0])
    assert to_map(q2.replies[0]) == to_map(q3.replies[0]) == dict(first, repeat=True)
    assert desk.repeated == 3
    desk.offer("rig/inject/fault", _load(0.2, "x"))  # ids are per key
    assert len(desk.take()) == 1


def test_the_window_of_remembered_ids_is_bounded() -> None:
    desk = RequestDesk("plant", RejectCounter(), remember=3)
    for i in range(4):
        desk.offer(KEY, _load(0.2, f"id{i}"))
        desk.answer(desk.take(), [Answer(True)], i, 0.0)
    desk.offer(KEY, _load(0.2, "id3"))
    assert desk.take() == []  # still remembered
    desk.offer(KEY, _load(0.2, "id0"))
    assert len(desk.take()) == 1  # forgotten: the oldest of four with room for three


def test_a_full_desk_refuses_and_a_reply_that_fails_is_counted() -> None:
    desk = RequestDesk("plant", RejectCounter(), max_pending=1)
    assert desk.offer(KEY, _load(0.2))
    assert not desk.offer(KEY, _load(0.3))
    gone = FakeQuery(fail=True)
    desk.reject(gone, KEY, "wrong_type", "load_frac: expected a number", 3, 0.03)
    assert desk.reply_errors == 1 and desk.replies == 0 and gone.dropped


def test_closing_refuses_what_is_still_pending() -> None:
    rejects = RejectCounter()
    desk = RequestDesk("supervisor", rejects)
    q = FakeQuery()
    desk.offer(KEY, _load(0.2, "late"), q)
    desk.close(99, 0.99)
    (reply,) = q.replies
    assert not reply.accepted and reply.reason == "refused" and "ended" in reply.why
    assert (reply.src, reply.k, reply.id) == ("supervisor", 99, "late")
    assert rejects.total == 0  # not bad input: the node stopped first


@pytest.mark.parametrize(("mode", "frames"), [("lockstep", 1000), ("realtime", 400)])
def test_the_plant_answers_gets_applies_an_id_once_and_counts_rejections(
        mode: str, frames: int) -> None:
    keys = Keys(f"test/requests{free_port()}")
    answers: dict[str, Any] = {}

    def tool(hub: Any, keys: Keys) -> None:
        def ask(name: str, payload: bytes, key: str = keys.inject_load) -> None:
            answers[name] = request(hub, key, payload, timeout_s=20.0)

        good = encode(_load(0.55, "once"))
        ask("good", good)
        ask("again", good)
        hub.put(keys.inject_load, good, encoding=ENCODING)  # the same id by put: not applied
        ask("garbage", b"\x92\x01\x02")  # msgpack, but not a map
        ask("refused", encode(_load(1.4, "too-much")))
        ask("no_payload", b"")

    plant = Plant(load_scenario(ROOT / "scenarios" / "no_fault.toml"))
    result = run_toy_rig(frames, ("plant", "lane_A"), mode, keys=keys, during=tool,
                         overrides={"plant": (plant, PlantInputs)})
    good, again = answers["good"], answers["again"]
    assert good is not None and good.accepted and good.id == "once"
    assert good.event["kind"] == "load_change" and good.event["detail"]["frac"] == 0.55
    assert not good.repeat and again.repeat  # the first answer again, marked as a repeat
    assert again == msgspec.structs.replace(good, repeat=True)
    assert (answers["garbage"].accepted, answers["garbage"].reason) == (False, "not_a_map")
    refused = answers["refused"]
    assert (refused.accepted, refused.reason) == (False, "refused")
    assert refused.event["kind"] == "request_rejected" and "load_frac" in refused.why
    assert answers["no_payload"].reason == "malformed"  # an empty payload is no msgpack
    applied = [m for key, m in result.stream if key == keys.event and m.kind == "load_change"
               and m.detail.get("frac") == 0.55]
    assert len(applied) == 1 and applied[0].k == good.k
    report = result.reports["plant"]
    assert report.rejects["by_key"][keys.inject_load] == {
        "not_a_map": 1, "refused": 1, "malformed": 1}
    assert report.requests_repeated == 2  # one get, one put
    assert report.requests_answered == 5 and report.reply_errors == 0
