"""The frame graph: what it derives for the zenoh runner, what it refuses, how the in-memory
scheduler reads frame offsets, and the package layering it lets the runtime keep."""

from __future__ import annotations

import ast
import math
from pathlib import Path
from typing import Any

import pytest

from bus.codec import Invalid
from bus.graph import (
    PREVIOUS,
    FrameGraph,
    Input,
    NodeBinding,
    NodeSpec,
    Output,
    Scheduler,
    _Frame,
    rig_graph,
)
from bus.keys import Keys
from bus.messages import Event, LaneCommand, LaneStatus
from bus.runner import Store

ROOT = Path(__file__).resolve().parents[2]


def test_rig_graph_derives_what_lockstep_waits_for() -> None:
    k = Keys("t")
    g = rig_graph(k)
    lane = g.node("lane_A")
    assert lane.trigger == k.sensors(1)
    # the trigger is not waited for; the previous frame's inputs only when their node runs
    assert set(lane.needs(5, ["plant", "supervisor"])) == {
        (k.sensors(2), 5), (k.actuator, 5), (k.assignment, 4)}
    assert g.node("plant").needs(0, ["lane_A", "supervisor"]) == []  # nothing before frame 0
    assert set(g.node("plant").needs(3, ["lane_A"])) == {(k.lane_command("A"), 2)}
    sup = g.node("supervisor")
    assert k.virtual in sup.subscriptions and sup.request_keys == (k.inject_reset,)
    # over zenoh the plant puts the actuator first; in process the declared order holds
    assert [o.key for o in g.node("plant").put_order][:2] == [k.actuator, k.sensors(1)]
    assert [o.key for o in g.node("plant").outputs][:2] == [k.sensors(1), k.sensors(2)]
    with pytest.raises(ValueError, match="unknown node"):
        g.node("lane_C")


def test_a_current_frame_input_made_later_in_the_frame_is_refused() -> None:
    a = NodeSpec("a", inputs=(Input("x", ("kb",), ("b",)),), outputs=(Output("", "ka"),))
    b = NodeSpec("b", inputs=(), outputs=(Output("", "kb"),))
    with pytest.raises(ValueError, match=r"a\.x: produced later in the frame by b"):
        FrameGraph((a, b))
    late = NodeSpec("a", inputs=(Input("x", ("kb",), ("b",), PREVIOUS),), outputs=a.outputs)
    FrameGraph((late, b))  # the previous frame's: fine


class _Counter:
    def __init__(self) -> None:
        self.k = -1

    def step(self, inputs: dict) -> Event:
        self.k += 1
        return Event(k=self.k, t=0.0, src="b", kind="tick", detail=dict(inputs))


def test_scheduler_hands_each_node_its_frame_offsets() -> None:
    b = NodeSpec("b", inputs=(), outputs=(Output("", "kb"),))
    now = Input("now", ("kb",), ("b",))
    before = Input("before", ("kb",), ("b",), PREVIOUS)
    a = NodeSpec("a", inputs=(now, before), outputs=(Output("", "ka"),))
    seen: list[tuple[int, int]] = []

    class Reader:
        def step(self, inputs: dict) -> None:
            seen.append((inputs["now"].k, -1 if inputs["before"] is None else inputs["before"].k))

    sink: list[str] = []
    s = Scheduler(FrameGraph((b, a)), {"a": NodeBinding(Reader(), dict),
                                       "b": NodeBinding(_Counter(), dict)},
                  lambda key, msg: sink.append(key))
    for _ in range(3):
        s.step()
    assert seen == [(0, -1), (1, 0), (2, 1)]
    assert sink == ["kb"] * 3  # a's None output publishes nothing
    with pytest.raises(ValueError, match="not in the frame graph: c"):
        Scheduler(FrameGraph((b,)), {"c": NodeBinding(_Counter(), dict)}, print)


def test_store_and_in_memory_frame_give_assemble_the_same_inputs() -> None:
    trig = Input("trig", ("kt",), ("t",), exact=True)
    prev = Input("prev", ("kp",), ("p",), PREVIOUS)
    pair = Input("pair", ("kt", "kp"), ("t", "p"), shape="map", names=("t", "p"))
    spec = NodeSpec("a", inputs=(trig, prev, pair), outputs=(Output("", "ka"),))
    store, now = Store(), {}
    for key, k in (("kp", 0), ("kt", 0), ("kp", 1)):  # frame 1: no trigger yet
        m = Event(k=k, t=0.0, src=key, kind="x")
        store.add(key, m)
        before = dict(now)
        now[key] = m
    zenoh_side = spec.assemble(store, 1, True, (), {})
    assert zenoh_side == spec.assemble(_Frame(now, before, 1), 1, True, (), {})
    assert zenoh_side["trig"] is None  # frame 0's trigger is not frame 1's
    assert zenoh_side["prev"].k == 0 and zenoh_side["pair"]["p"].k == 1
    assert spec.assemble(store, 1, False, (), {})["prev"].k == 1  # realtime: the newest
    far = NodeSpec("f", inputs=(Input("x", ("kp",), ("p",), -2),), outputs=spec.outputs)
    p = NodeSpec("p", inputs=(), outputs=(Output("", "kp"),))
    with pytest.raises(ValueError, match=r"f\.x: in process a frame offset is 0 or -1"):
        Scheduler(FrameGraph((p, far)), {"f": NodeBinding(_Counter(), dict)}, print)
class _Lane:
    """Lane A's command and status each frame; the command's demand (and frame) from lists,
    a NaN demand with an oversize status."""

    def __init__(self, wf: list[float], ks: list[int] | None = None) -> None:
        self.wf, self.ks, self.k = wf, ks, -1

    def step(self, inputs: dict) -> Any:
        self.k += 1
        k = self.k if self.ks is None else self.ks[self.k]
        cmd = LaneCommand(k=k, t=0.0, src="lane_A", lane="A", wf_demand=self.wf[self.k],
                          mode="normal", role="active", epoch=0, limiter="speed")
        status = LaneStatus(k=self.k, t=0.0, src="lane_A", lane="A", role="active",
                            mode="normal", epoch=0, sources={}, heartbeat=self.k,
                            limiter="speed" if self.wf[self.k] == self.wf[self.k] else "x" * 2000)
        return cmd, status


def _edge_rig(lane: _Lane, checked: bool) -> tuple[Scheduler, list[dict], list[str]]:
    k = Keys("t")
    cmd, status = k.lane_command("A"), k.lane_status("A")
    a = NodeSpec("lane_A", inputs=(), outputs=(Output("", cmd, index=0),
                                               Output("", status, index=1)))
    reader = NodeSpec("plant", inputs=(Input("cmd", (cmd,), ("lane_A",), verdicts=True),
                                       Input("status", (status,), ("lane_A",))), outputs=())
    seen: list[dict] = []

    class Reader:
        def step(self, inputs: dict) -> None:
            seen.append(inputs)

    sink: list[str] = []
    s = Scheduler(FrameGraph((a, reader), k),
                  {"lane_A": NodeBinding(lane, dict, checked=checked),
                   "plant": NodeBinding(Reader(), dict)},
                  lambda key, msg: sink.append(key.rsplit("/", 1)[-1]))
    return s, seen, sink


def test_a_checked_node_publishes_through_the_edge() -> None:
    """In process a checked node's output is decoded as over zenoh: a rejected command
    reaches its verdict-reading input as an Invalid of its frame, a rejected message on
    another input leaves the previous one, the sink gets only what was admitted; an
    unchecked node is trusted."""
    wf = [0.5, math.nan, 0.6, 9.0]
    s, seen, sink = _edge_rig(_Lane(wf), checked=True)
    for _ in wf:
        s.step()
    cmds = [i["cmd"] for i in seen]
    assert [type(c) for c in cmds] == [LaneCommand, Invalid, LaneCommand, Invalid]
    assert [c.k for c in cmds] == [0, 1, 2, 3]
    assert (cmds[1].src, cmds[1].reason, cmds[3].reason) == ("lane_A", "non_finite",
                                                             "out_of_range")
    assert "wf_demand" in cmds[1].detail
    # frame 1's status (an oversize limiter) was rejected: frame 0's stays
    assert [i["status"].k for i in seen] == [0, 0, 2, 3]
    assert sink == ["command", "status", "command", "status", "status"]
    assert s.rejects.as_dict()["by_key"] == {
        "t/lane/A/command": {"non_finite": 1, "out_of_range": 1},
        "t/lane/A/status": {"out_of_range": 1}}
    trusted, seen, sink = _edge_rig(_Lane(wf), checked=False)
    for _ in wf:
        trusted.step()
    assert all(type(i["cmd"]) is LaneCommand for i in seen)
    assert math.isnan(seen[1]["cmd"].wf_demand) and len(sink) == 2 * len(wf)
    assert trusted.rejects.total == 0


def test_a_verdict_needs_a_frame_and_never_displaces_a_valid_message() -> None:
    # frame 1's command is garbage without a readable frame (-1): nothing arrives for it;
    # frame 2's garbage names frame 2 while frame 2's valid command is already in
    s, seen, _ = _edge_rig(_Lane([0.5, math.nan, 0.6, math.nan], ks=[0, -1, 2, 2]), True)
    for _ in range(4):
        s.step()
    assert [(type(i["cmd"]), i["cmd"].k) for i in seen] == [
        (LaneCommand, 0), (LaneCommand, 0), (LaneCommand, 2), (LaneCommand, 2)]
    assert s.rejects.as_dict()["by_key"]["t/lane/A/command"] == {"non_finite": 1,
                                                                 "out_of_range": 1}


def test_a_key_is_read_with_verdicts_or_without() -> None:
    b = NodeSpec("b", inputs=(), outputs=(Output("", "kb"),))
    a = NodeSpec("a", inputs=(Input("x", ("kb",), ("b",), verdicts=True),
                              Input("y", ("kb",), ("b",))), outputs=())
    with pytest.raises(ValueError, match=r"a\.y: kb is read with and without verdicts"):
        FrameGraph((b, a))
    g = rig_graph(Keys("t"))
    assert g.verdict_keys() == {"t/lane/A/command", "t/lane/B/command"}
    assert g.node("plant").verdict_keys == g.node("supervisor").verdict_keys == g.verdict_keys()


def _imports(package: str) -> set[str]:
    found: set[str] = set()
    for path in (ROOT / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.add(node.module.split(".")[0])
            elif isinstance(node, ast.Import):
                found.update(a.name.split(".")[0] for a in node.names)
    return found


@pytest.mark.parametrize("package,allowed", [("bus", {"bus"}), ("plant", {"bus", "plant"}),
                                             ("lanes", {"bus", "lanes"})])
def test_packages_import_only_what_the_readme_allows(package: str, allowed: set[str]) -> None:
    project = {"bus", "plant", "lanes", "virtual_sensor", "supervisor", "deploy", "studies"}
    assert _imports(package) & project <= allowed
