"""inject and monitor: request building, answer matching, the terminal view (no rig needed)."""

from __future__ import annotations

import argparse

import pytest

from bus.errors import UserError
from bus.messages import Actuator, Assignment, Diagnosis, Event, LoadRequest, SensorFrame
from bus.signals import SIGNALS
from deploy.cli import build_parser
from deploy.tools import inject
from deploy.tools.monitor import RigView


def _parse(*argv: str) -> argparse.Namespace:
    return build_parser(["inject", *argv]).parse_args(["inject", *argv])


def test_fault_request_follows_the_fault_schema() -> None:
    args = _parse("fault", "--signal", "p3", "--channel", "1", "--type", "bias",
                  "--value-pct", "-10")
    req = inject.build_request(args)
    assert req.fault == {"type": "sensor", "kind": "bias", "signal": "p3", "channel": "1",
                         "value_pct": -10.0}
    comp = inject.build_request(_parse("fault", "--param", "comp_eff", "--type", "step",
                                       "--factor", "0.97"))
    assert comp.fault == {"type": "component", "kind": "step", "param": "comp_eff",
                          "factor": 0.97}


@pytest.mark.parametrize("argv, match", [
    (("fault", "--signal", "p3", "--type", "bias"), "value"),  # a bias needs a size
    (("fault", "--signal", "p3", "--type", "wobble", "--value", "1"), "kind"),
    (("fault", "--signal", "p3", "--type", "bias", "--factor", "2"), "--factor"),
    (("fault", "--param", "comp_eff", "--type", "step"), "factor"),
    (("load", "--frac", "7"), "--frac"),
    (("load", "--frac", "0.5", "--ramp-s", "-1"), "--ramp-s"),
])
def test_bad_requests_are_user_errors_before_anything_is_sent(argv: tuple[str, ...],
                                                              match: str) -> None:
    args = _parse(*argv)
    with pytest.raises(UserError, match=match):
        inject.main(args)  # fails before opening a session: no rig is needed


def _event(kind: str, **detail: object) -> Event:
    return Event(k=5, t=0.05, src="plant", kind=kind, detail=dict(detail))


def test_answers_are_matched_to_their_request() -> None:
    fault = inject.build_request(_parse("fault", "--signal", "p3", "--channel", "1",
                                        "--type", "bias", "--value", "1000"))
    mine = _event("fault_injected", fault={"type": "sensor", "signal": "p3", "kind": "bias",
                                           "channel": "1", "value": 1000.0})
    other = _event("fault_injected", fault={"type": "sensor", "signal": "t3", "kind": "bias",
                                            "channel": "1", "value": 5.0})
    assert inject.is_answer("fault", mine, fault)
    assert not inject.is_answer("fault", other, fault)
    assert inject.is_answer("fault", _event("request_rejected", request={"type": "fault"}), fault)
    assert not inject.is_answer("fault", _event("request_rejected", request={"type": "load"}),
                                fault)
    load = LoadRequest(k=0, t=0.0, src="inject", load_frac=0.2)
    assert inject.is_answer("load", _event("load_change", requested=True, frac=0.2), load)
    assert not inject.is_answer("load", _event("load_change", frac=0.2), load)  # scheduled


def test_monitor_view_shows_lane_states_fallback_frames_and_rejects() -> None:
    view = RigView("duallane/rig0", alive={"plant", "lane_A"})
    vals = {s: 1.0 for s in SIGNALS}
    for k in range(10):
        view.update("plant/sensors/1", SensorFrame(k=k, t=k / 100, src="plant", channel=1,
                                                   values=vals), now=k / 100)
        source = "hold" if k in (4, 5) else "assigned"
        view.update("plant/actuator", Actuator(k=k, t=k / 100, src="plant", wf_demand=1.0,
                                               wf_applied=1.0, lane="B", epoch=2,
                                               source=source), now=k / 100)
    view.update("supervisor/assignment", Assignment(
        k=9, t=0.09, src="supervisor", epoch=2, active_lane="B", mode="conservative",
        sources={"A": {}, "B": {"p3": "virtual"}}, kappa={}, channels={}), now=0.09)
    view.update("supervisor/diagnosis", Diagnosis(
        k=9, t=0.09, src="supervisor", r_cc={"p3": 12.5}, r_a={"p3": (30.0, 0.5)},
        state={"p3": ("hard", "ok")}), now=0.09)
    view.reject("lane/A/command")
    text = view.render(now=0.09)
    assert "active lane B" in text and "conservative" in text and "epoch 2" in text
    assert "fallback frames 2" in text
    assert "rejected messages: 1" in text and "lane/A/command 1" in text
    p3 = next(line for line in text.splitlines() if line.startswith("p3 "))
    assert "12.50" in p3 and "hard/ok" in p3 and "-/virtual" in p3
    assert view.frame_rate(now=0.09) == pytest.approx(100.0)
    assert "\x1b[" not in text and "\x1b[" in view.render(now=0.09, colour=True)
