"""inject and monitor: request building, answer matching, the terminal view (no rig needed)."""

from __future__ import annotations

import argparse
import re

import pytest

from bus.codec import to_map
from bus.errors import UserError
from bus.messages import (
    Actuator,
    Assignment,
    Diagnosis,
    Event,
    LaneCommand,
    RequestReply,
    SensorFrame,
    Truth,
)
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
    (("fault", "--signal", "p3", "--type", "wobble", "--value", "1"), "--type"),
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


def test_every_request_carries_an_id_and_a_given_one_is_kept() -> None:
    load = inject.build_request(_parse("load", "--frac", "0.2"))
    again = inject.build_request(_parse("load", "--frac", "0.2"))
    assert load.id.startswith("inject-") and again.id != load.id  # random, so never reused
    mine = inject.build_request(_parse("load", "--frac", "0.2", "--id", "retry-7"))
    assert mine.id == "retry-7"
    reset = inject.build_request(_parse("reset", "--what", "p3", "--channel", "1"))
    assert (reset.what, reset.channel) == ("p3", 1)
    with pytest.raises(UserError, match="--id"):
        inject.build_request(_parse("load", "--frac", "0.2", "--id", "x" * 65))


def test_the_answer_is_one_line_with_verdict_event_and_reason() -> None:
    ev = Event(k=5, t=0.05, src="plant", kind="load_change", detail={"frac": 0.2})
    ok = RequestReply(k=5, t=0.05, src="plant", id="a", accepted=True, event=to_map(ev))
    assert inject.describe(ok).startswith("accepted: load_change at frame 5")
    assert '"frac": 0.2' in inject.describe(ok)
    later = RequestReply(k=5, t=0.05, src="plant", id="a", accepted=True)
    assert "no event yet" in inject.describe(later)
    no = RequestReply(k=5, t=0.05, src="plant", accepted=False, reason="refused",
                      why="load outside the envelope")
    assert inject.describe(no) == ("rejected (refused) at frame 5 (t = 0.050 s): "
                                   "load outside the envelope")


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


@pytest.mark.parametrize("argv, flag, wire", [
    (("fault", "--signal", "p3", "--type", "bias"), "--value or --value-pct: expected a number",
     "fault.value"),
    (("fault", "--param", "comp_eff", "--type", "step"), "--factor: expected exactly one of "
     "--factor or --value, got neither", "fault.factor"),
    (("fault", "--param", "comp_eff", "--type", "deterioration"), "--rate-per-h",
     "rate_per_h"),
    (("fault", "--signal", "p3", "--type", "bias", "--value", "1", "--start-s", "4",
      "--end-s", "2"), "--end-s: expected a time after --start-s (4.0 s), got 2.0",
     "fault.end_s"),
    (("fault", "--signal", "p3", "--type", "wobble", "--value", "1"), "--type: expected one of",
     "fault.kind"),
])
def test_fault_errors_name_the_command_options_not_the_wire_fields(
        argv: tuple[str, ...], flag: str, wire: str) -> None:
    with pytest.raises(UserError) as err:
        inject.main(_parse(*argv))
    text = str(err.value)
    assert flag in text and wire not in text and "field '" not in text
    assert len(text.splitlines()) == 1


def test_channel_with_a_component_fault_is_refused() -> None:
    with pytest.raises(UserError, match=r"--channel applies to a sensor fault \(--signal\), "
                                        r"not to a component fault \(--param comp_eff\)"):
        inject.main(_parse("fault", "--param", "comp_eff", "--type", "step", "--factor",
                           "0.97", "--channel", "1"))
    # without --channel a sensor fault is on both channels, as before
    req = inject.build_request(_parse("fault", "--signal", "p3", "--type", "bias",
                                      "--value", "1"))
    assert req.fault["channel"] == "both"


def test_the_load_range_of_the_help_and_of_the_error_is_the_plant_s() -> None:
    from plant.scenario import LOAD_FRAC_MAX

    parser = build_parser(["inject", "load"])
    sub = next(a for a in parser._actions if a.dest == "command").choices["inject"]
    load = next(a for a in sub._actions if a.dest == "what").choices["load"]
    frac_help = next(a.help for a in load._actions if a.dest == "frac")
    span = f"[0, {LOAD_FRAC_MAX:g}]"
    assert span in frac_help
    over = LOAD_FRAC_MAX + 0.05
    with pytest.raises(UserError, match=re.escape(span)):
        inject.build_request(_parse("load", "--frac", str(over)))
    assert inject.build_request(_parse("load", "--frac", str(LOAD_FRAC_MAX))).load_frac \
        == LOAD_FRAC_MAX


def test_a_repeated_id_is_reported_as_a_replay() -> None:
    ev = Event(k=5, t=0.05, src="plant", kind="load_change", detail={"frac": 0.2})
    first = RequestReply(k=5, t=0.05, src="plant", id="r-1", accepted=True, event=to_map(ev))
    again = RequestReply(k=5, t=0.05, src="plant", id="r-1", accepted=True, event=to_map(ev),
                         repeat=True)
    assert "replay" not in inject.describe(first)
    line = inject.describe(again)
    assert line.startswith("accepted (a replay: request id 'r-1' was answered before; "
                           "not applied again")
    assert "load_change at frame 5" in line
    # after retries of its own, the command cannot tell: it says the request applied once
    assert "applied once" in inject.describe(again, attempts=2)
    assert "replay" not in inject.describe(again, attempts=2)


def test_a_start_in_the_past_gives_a_warning_that_it_starts_now() -> None:
    req = inject.build_request(_parse("fault", "--signal", "p3", "--type", "bias",
                                      "--value", "1", "--start-s", "5"))
    fault = {**req.fault, "start_s": 17.04, "value_pct": None}
    ev = Event(k=1704, t=17.04, src="plant", kind="fault_injected", detail={"fault": fault})
    reply = RequestReply(k=1704, t=17.04, src="plant", accepted=True, event=to_map(ev))
    warning = inject.moved_start(req, reply)
    assert warning == ("warning: --start-s 5 was in the past (the rig was at t = 17.040 s): "
                       "the fault starts now, at 17.040 s")
    on_time = {**fault, "start_s": 5.0}
    ev = Event(k=500, t=5.0, src="plant", kind="fault_injected", detail={"fault": on_time})
    assert inject.moved_start(req, RequestReply(k=500, t=5.0, src="plant", accepted=True,
                                                event=to_map(ev))) is None


def test_a_refusal_by_the_plant_names_the_options_too() -> None:
    no = RequestReply(k=5, t=0.05, src="plant", accepted=False, reason="refused",
                      why="inject/fault: field 'fault.value_pct': expected a reading outside "
                          "the sensor range [0.0, 900.0] (after % of full load), got 5.0")
    assert inject.describe(no) == (
        "rejected (refused) at frame 5 (t = 0.050 s): inject/fault: --value-pct: expected a "
        "reading outside the sensor range [0.0, 900.0] (after % of full load), got 5.0")


def test_monitor_names_the_limit_that_caps_the_power_and_the_surge_margin() -> None:
    view = RigView("duallane/rig0")
    view.update("plant/actuator", Actuator(k=5, t=0.1, src="plant", wf_demand=1.0,
                                           wf_applied=1.0, lane="A", epoch=1,
                                           source="assigned"), now=0.1)
    view.update("plant/truth", Truth(k=5, t=0.1, src="plant", values={}, health={},
                                     surge_margin_pct=14.25), now=0.1)

    def command(limiter: str) -> LaneCommand:
        return LaneCommand(k=5, t=0.1, src="lane_A", lane="A", wf_demand=1.0, mode="normal",
                           role="active", epoch=1, limiter=limiter)

    view.update("lane/A/command", command("texh_max"), now=0.1)
    assert "in charge: texh_max" in view.render(now=0.1)
    assert "surge margin 14.25 %" in view.render(now=0.1)
    assert "power limited" not in view.render(now=0.1)
    view.update("supervisor/event", Event(k=5, t=0.1, src="plant", kind="power_limited",
                                          detail={"limit": "texh_max"}), now=0.1)
    assert "power limited by texh_max (since k=5)" in view.render(now=0.1)
    view.update("lane/A/command", command("speed"), now=0.1)  # the limit let go
    assert "power limited" not in view.render(now=0.1)


def test_monitor_view_counts_the_frames_the_host_made_late() -> None:
    view = RigView("duallane/rig0")
    vals = {s: 1.0 for s in SIGNALS}

    def frame(k: int) -> None:
        view.update("plant/sensors/1", SensorFrame(k=k, t=k / 100, src="plant", channel=1,
                                                   values=vals), now=k / 100)

    def event(k: int, kind: str, **detail: object) -> None:
        view.update("supervisor/event", Event(k=k, t=k / 100, src="supervisor", kind=kind,
                                              detail=detail), now=k / 100)

    frame(0)
    assert "rig timing" not in view.render(now=0.0)
    event(10, "rig_overloaded", late_frames=1)
    frame(14)
    assert "1 overload episode(s), 0 frames marked, overloaded now: 5 frames marked" in (
        view.render(now=0.14))
    event(40, "rig_timing_ok", marked_frames=31, late_frames=11)
    frame(41)
    text = view.render(now=0.41)
    assert "1 overload episode(s), 31 frames marked" in text and "overloaded now" not in text
