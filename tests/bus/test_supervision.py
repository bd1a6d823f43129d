"""The plant's and the lanes' watch on the supervisor (bus/supervision.py)."""

from __future__ import annotations

from bus.messages import Assignment
from bus.supervision import BACK, LOST, SupervisorWatch


def assignment(k: int, epoch: int = 3, src: str = "supervisor") -> Assignment:
    return Assignment(k=k, t=k / 100.0, src=src, epoch=epoch, active_lane="B",
                      mode="normal", sources={}, kappa={}, channels={})


def test_deadline_on_assignments_then_back() -> None:
    w = SupervisorWatch("plant", 100.0, deadline_frames=10)
    kinds = []
    for k in range(1, 60):
        # the supervisor answers frame k-1 until frame 20, then hangs until frame 40
        a = assignment(min(k - 1, 19) if k < 40 else k - 1)
        kinds += [(k, e.kind, e.src) for e in w.step(k, a, None, 0.0)]
    assert kinds == [(30, LOST, "plant"), (40, BACK, "plant")]


def test_token_gone_is_lost_at_once() -> None:
    w = SupervisorWatch("lane_A", 100.0, deadline_frames=10)
    assert w.step(5, assignment(4), {"supervisor": True}, 0.0) == []
    ev = w.step(6, assignment(5), {"supervisor": False}, 0.0)
    assert [e.kind for e in ev] == [LOST]
    assert "liveliness" in ev[0].detail["reason"]
    assert ev[0].detail["epoch"] == 3 and ev[0].detail["active_lane"] == "B"
    # a fresh assignment is not enough while the token is still gone
    assert w.step(7, assignment(6), {"supervisor": False}, 0.0) == []
    assert [e.kind for e in w.step(8, assignment(7, epoch=4), {"supervisor": True}, 0.0)] == [
        BACK]


def test_rig_assignment_never_arms_the_watch() -> None:
    w = SupervisorWatch("plant", 100.0, deadline_frames=10)
    fixed = assignment(0, epoch=0, src="rig")
    assert all(w.step(k, fixed, None, 0.0) == [] for k in range(500))
    assert all(w.step(k, None, {"supervisor": False}, 0.0) == [] for k in range(500, 600))
