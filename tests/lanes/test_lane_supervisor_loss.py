"""A lane whose supervisor goes silent holds the last assignment on its conservative settings."""

from __future__ import annotations

from bus.messages import Assignment
from lanes import Lane, LaneConfig, LaneInputs
from tests.lanes.test_lane_unit import actuator, frame

DEADLINE = LaneConfig().supervisor_deadline_frames


def assignment(k: int, active: str = "B", epoch: int = 4) -> Assignment:
    return Assignment(k=k, t=k / 100.0, src="supervisor", epoch=epoch, active_lane=active,
                      mode="normal", sources={}, kappa={}, channels={})


def test_silent_supervisor_conservative_hold_then_back() -> None:
    lane = Lane("A")
    seen = []
    for k in range(1, 120):
        # the supervisor answers until frame 30, is silent until 80, then answers again
        a = assignment(k - 1) if k <= 30 else assignment(29) if k < 80 else assignment(
            k - 1, epoch=5)
        out = lane.step(LaneInputs(own=frame(k), assignment=a, actuator=actuator(k, lane="B")))
        seen.append((k, out.command.mode, out.command.role, out.command.epoch,
                     [e.kind for e in out.events]))
    lost = [s for s in seen if s[4]]
    assert [(k, ev) for k, *_, ev in lost] == [(30 + DEADLINE, ["supervisor_lost"]),
                                              (80, ["supervisor_back"])]
    by_k = {s[0]: s for s in seen}
    assert by_k[30 + DEADLINE - 1][1:4] == ("normal", "standby", 4)
    assert by_k[30 + DEADLINE][1:4] == ("conservative", "standby", 4)  # held, conservative
    assert by_k[79][1:4] == ("conservative", "standby", 4)
    assert by_k[80][1:4] == ("normal", "standby", 5)


def test_token_gone_is_immediate_and_events_name_the_lane() -> None:
    lane = Lane("B")
    up = {"supervisor": True, "plant": True}
    for k in range(1, 10):
        out = lane.step(LaneInputs(own=frame(k, 2), assignment=assignment(k - 1),
                                   actuator=actuator(k, lane="B"), alive=up))
        assert out.events == []
    out = lane.step(LaneInputs(own=frame(10, 2), assignment=assignment(9),
                               actuator=actuator(10, lane="B"),
                               alive={"supervisor": False, "plant": True}))
    assert [(e.kind, e.src, e.k) for e in out.events] == [("supervisor_lost", "lane_B", 10)]
    assert out.command.mode == "conservative" and out.command.role == "active"
