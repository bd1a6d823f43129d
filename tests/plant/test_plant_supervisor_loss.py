"""The plant says when the supervisor is lost, and keeps applying the last assignment."""

from __future__ import annotations

from bus.messages import Assignment
from plant.node import Plant, PlantInputs
from tests.plant.test_node_plant import cmd, scenario


def test_supervisor_lost_alarm_and_the_last_assignment_held() -> None:
    p = Plant(scenario(plant={"supervisor_deadline_frames": 5}))
    wf0 = p.step(PlantInputs()).actuator.wf_demand
    events, lanes = [], []
    for _ in range(40):
        k = p.k + 1
        a_k = k - 1 if k <= 10 else 9  # the supervisor goes silent after frame 9
        a = Assignment(k=a_k, t=a_k / 100, src="supervisor", epoch=3, active_lane="B",
                       mode="normal", sources={}, kappa={}, channels={})
        out = p.step(PlantInputs(commands={"A": cmd("A", k - 1, wf0), "B": cmd("B", k - 1, wf0,
                                 epoch=3)}, assignment=a))
        events += [(e.k, e.kind, e.detail.get("active_lane")) for e in out.events
                   if e.kind.startswith("supervisor_")]
        lanes.append((out.actuator.lane, out.actuator.source))
    assert events == [(15, "supervisor_lost", "B")]
    assert set(lanes) == {("B", "assigned")}


def test_a_bad_deadline_is_a_config_error() -> None:
    import pytest

    from bus.errors import ConfigError

    with pytest.raises(ConfigError, match="supervisor_deadline_frames"):
        scenario(plant={"supervisor_deadline_frames": 0})
