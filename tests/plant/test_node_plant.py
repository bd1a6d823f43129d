"""The Plant node: frame 0, the fuel-source fallback chain, requests, scheduled faults, seeds."""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

import numpy as np
import pytest

from bus.codec import Invalid, KeyOrigin, Rejected, decode, encode, verdict
from bus.messages import WF_COMMAND_MAX_KGPS, Assignment, FaultRequest, LaneCommand, LoadRequest
from bus.signals import SIGNALS
from plant.node import Plant, PlantInputs, PlantOutputs
from plant.scenario import PlantConfig, scenario_from_table


def scenario(**extra: Any):
    table = {"name": "t", "description": "", "duration_s": 5.0, "seed": 1, **extra}
    return scenario_from_table(table, "t.toml")


def cmd(lane: str, k: int, wf: float, epoch: int = 0) -> LaneCommand:
    return LaneCommand(k=k, t=k * 0.01, src=f"lane_{lane}", lane=lane, wf_demand=wf,
                       mode="normal", role="active", epoch=epoch, limiter="speed")


def edge(c: LaneCommand) -> LaneCommand | Invalid:
    """The command as the plant is handed it: through the decoder, a rejection as its
    verdict."""
    payload, origin = encode(c), KeyOrigin(src=c.src, lane=c.lane)
    try:
        return decode(payload, LaneCommand, origin)
    except Rejected as r:
        v = verdict(payload, r, origin)
        assert v is not None
        return v


def assignment(lane: str, epoch: int = 1) -> Assignment:
    return Assignment(k=0, t=0.0, src="supervisor", epoch=epoch, active_lane=lane,
                      mode="normal", sources={}, kappa={}, channels={})


def kinds(out: PlantOutputs) -> list[str]:
    return [e.kind for e in out.events]


@pytest.fixture(scope="module")
def plant0() -> tuple[Plant, PlantOutputs]:
    p = Plant(scenario())
    return p, p.step(PlantInputs())


def test_frame0_is_the_trimmed_state(plant0: tuple[Plant, PlantOutputs]) -> None:
    p, out = plant0
    assert out.actuator.k == 0 and out.actuator.source == "trim"
    assert out.truth.values["load_frac"] == 1.0
    assert out.truth.values["pe"] == pytest.approx(p.params.rated_power_w, rel=1e-3)
    for ch in out.sensors:
        assert set(SIGNALS) <= set(ch.values) and {"t0", "p0", "pe"} <= set(ch.values)
        for s in SIGNALS:
            sigma = p.scenario.sensors.sigma(s)
            # trimmed: every reading within 6 sigma (plus pressure coupling) of the truth
            tol = 6 * sigma + (0.002 * out.truth.values[s] if s == "p3" else 0.0)
            assert abs(ch.values[s] - out.truth.values[s]) <= tol, s
    assert [c.channel for c in out.sensors] == [1, 2]


def test_fallback_chain_assigned_other_hold_shed_and_back() -> None:
    sc = dataclasses.replace(scenario(), plant=PlantConfig(hold_s=0.05, shed_frac=0.3,
                                                           shed_rate_frac_per_s=10.0))
    p = Plant(sc)
    p.step(PlantInputs())
    wf0 = p.wf_kgps
    both = lambda k: {"A": cmd("A", k, wf0), "B": cmd("B", k, wf0 * 0.99)}  # noqa: E731
    out = p.step(PlantInputs(commands=both(0)))
    assert (out.actuator.source, out.actuator.lane) == ("assigned", "A")
    assert out.actuator.wf_demand == wf0
    # A missing -> B
    out = p.step(PlantInputs(commands={"B": cmd("B", 1, wf0 * 0.99)}))
    assert (out.actuator.source, out.actuator.lane) == ("other_lane", "B")
    assert out.actuator.wf_demand == wf0 * 0.99
    ev = [e for e in out.events if e.kind == "fuel_source_changed"]
    assert len(ev) == 1 and "lane A: no command" in ev[0].detail["reason"]
    # A NaN (rejected at the edge), B stale -> hold the last good demand (B's)
    out = p.step(PlantInputs(commands={"A": edge(cmd("A", 2, math.nan)),
                                       "B": cmd("B", 0, wf0)}))
    assert out.actuator.source == "hold" and out.actuator.lane == ""
    assert out.actuator.wf_demand == wf0 * 0.99
    reason = next(e for e in out.events if e.kind == "fuel_source_changed").detail["reason"]
    assert "lane A: rejected at the edge (non_finite)" in reason and "stale" in reason
    # no command for longer than hold_s (5 frames) -> shed to the safe minimum
    sources = [p.step(PlantInputs()).actuator for _ in range(15)]
    assert [a.source for a in sources[:4]] == ["hold"] * 4
    assert {a.source for a in sources[4:]} == {"shed"}
    # shedding ramps down at the configured rate to the safe minimum, never below it
    wf_full = p.params.wf_full_load_kgps
    demands = [a.wf_demand for a in sources[3:]]
    assert demands[1] == pytest.approx(demands[0] - 10.0 * wf_full * 0.01)
    assert all(b <= a for a, b in itertools.pairwise(demands))
    assert demands[-1] == pytest.approx(0.3 * wf_full) and min(demands) >= 0.3 * wf_full - 1e-12
    # a fresh command from A again -> assigned, with an event
    out = p.step(PlantInputs(commands={"A": cmd("A", p.k, wf0)}))
    assert (out.actuator.source, out.actuator.lane) == ("assigned", "A")
    assert "fuel_source_changed" in kinds(out)


def test_no_event_while_the_source_does_not_change() -> None:
    p = Plant(scenario())
    p.step(PlantInputs())
    wf0 = p.wf_kgps
    p.step(PlantInputs(commands={"A": cmd("A", 0, wf0)}))
    for _ in range(5):
        out = p.step(PlantInputs(commands={"A": cmd("A", p.k, wf0)}))
        assert out.events == []


def test_assignment_selects_lane_b_and_epoch_is_reported() -> None:
    p = Plant(scenario())
    p.step(PlantInputs())
    wf0 = p.wf_kgps
    out = p.step(PlantInputs(commands={"A": cmd("A", 0, wf0), "B": cmd("B", 0, wf0, epoch=4)},
                             assignment=assignment("B", epoch=4)))
    assert (out.actuator.source, out.actuator.lane, out.actuator.epoch) == ("assigned", "B", 4)


@pytest.mark.parametrize("bad, why", [
    (-0.1, "out_of_range"), (WF_COMMAND_MAX_KGPS * 1.01, "out_of_range"),
    (math.nan, "non_finite"), (math.inf, "non_finite"),
])
def test_a_demand_rejected_at_the_edge_is_not_applied(bad: Any, why: str) -> None:
    p = Plant(scenario())
    p.step(PlantInputs())
    wf0 = p.wf_kgps
    out = p.step(PlantInputs(commands={"A": edge(cmd("A", 0, bad)), "B": cmd("B", 0, wf0)}))
    assert (out.actuator.source, out.actuator.wf_demand) == ("other_lane", wf0)
    reason = next(e for e in out.events if e.kind == "fuel_source_changed").detail["reason"]
    assert f"lane A: rejected at the edge ({why})" in reason


def test_a_stale_verdict_is_stale() -> None:
    """The frame-age checks are the plant's own: they apply to a verdict too."""
    p = Plant(scenario())
    p.step(PlantInputs())
    for _ in range(p.max_age_frames + 2):
        p.step(PlantInputs(commands={"B": cmd("B", p.k, p.wf_kgps)}))
    out = p.step(PlantInputs(commands={"A": edge(cmd("A", 0, math.nan))}))
    assert out.actuator.source == "hold"
    reason = next(e for e in out.events if e.kind == "fuel_source_changed").detail["reason"]
    assert reason.startswith("lane A: stale (frame 0, ")


def test_a_demand_beyond_the_valve_opens_it_fully() -> None:
    """Within the command limit but beyond the valve's travel: applied, the valve clamps."""
    p = Plant(scenario())
    p.step(PlantInputs())
    demand = 0.5 * (p.valve.wf_max_kgps + WF_COMMAND_MAX_KGPS)
    assert p.valve.wf_max_kgps < demand <= WF_COMMAND_MAX_KGPS
    applied = []
    for _ in range(60):
        out = p.step(PlantInputs(commands={"A": edge(cmd("A", p.k, demand))}))
        assert (out.actuator.source, out.actuator.wf_demand) == ("assigned", demand)
        applied.append(out.actuator.wf_applied)
    # the lag settles on the fully open valve, never beyond it
    assert max(applied) <= p.valve.wf_max_kgps
    assert applied[-1] == pytest.approx(p.valve.wf_max_kgps, abs=1e-4)


def test_future_commands_are_not_used() -> None:
    p = Plant(scenario())
    p.step(PlantInputs())
    wf0 = p.wf_kgps
    out = p.step(PlantInputs(commands={"A": cmd("A", 5, wf0), "B": cmd("B", 3, wf0)}))
    assert out.actuator.source == "hold"


def test_max_age_frames_tolerates_late_commands() -> None:
    sc = dataclasses.replace(scenario(), plant=PlantConfig(max_age_frames=2))
    p = Plant(sc)
    p.step(PlantInputs())
    wf0 = p.wf_kgps
    for _ in range(3):
        p.step(PlantInputs(commands={"A": cmd("A", p.k, wf0)}))
    out = p.step(PlantInputs(commands={"A": cmd("A", p.k - 2, wf0)}))  # two frames late
    assert out.actuator.source == "assigned"
    out = p.step(PlantInputs(commands={"A": cmd("A", p.k - 3, wf0)}))  # three: stale
    assert out.actuator.source == "hold"


def test_valve_lag_and_rate_limit_shape_the_applied_flow() -> None:
    p = Plant(scenario())
    p.step(PlantInputs())
    wf0 = p.wf_kgps
    target = 0.5 * wf0
    applied = [p.step(PlantInputs(commands={"A": cmd("A", p.k, target)})).actuator.wf_applied
               for _ in range(60)]
    steps = np.diff([wf0, *applied])
    assert np.all(steps <= 1e-12)  # monotone towards the demand
    assert np.max(np.abs(steps)) <= p.valve.max_step_kgps + 1e-12  # slew limit
    assert applied[-1] == pytest.approx(target, rel=1e-3)


def test_fault_and_load_requests_are_validated() -> None:
    p = Plant(scenario())
    p.step(PlantInputs())
    wf0 = p.wf_kgps
    bad = [
        FaultRequest(k=0, t=0.0, src="tool", fault={"signal": "egt", "kind": "bias",
                                                    "value": 1.0}),
        FaultRequest(k=0, t=0.0, src="tool", fault={"signal": "t3", "kind": "bias",
                                                    "value": math.nan}),
        FaultRequest(k=0, t=0.0, src="tool", fault="bias t3"),  # type: ignore[arg-type]
        LoadRequest(k=0, t=0.0, src="tool", load_frac=math.nan),
        LoadRequest(k=0, t=0.0, src="tool", load_frac=5.0),
        LoadRequest(k=0, t=0.0, src="tool", load_frac=0.5, ramp_s=-1.0),
        "not a request",
    ]
    out = p.step(PlantInputs(commands={"A": cmd("A", 0, wf0)}, requests=bad))
    rejected = [e for e in out.events if e.kind == "request_rejected"]
    assert len(rejected) == len(bad)
    assert all(e.detail["reason"] for e in rejected)
    # one answer per request, in order: refused, with the event that says so
    assert [a.accepted for a in out.answers] == [False] * len(bad)
    assert [a.event for a in out.answers] == rejected
    assert [a.why for a in out.answers] == [e.detail["reason"] for e in rejected]
    assert "signal" in rejected[0].detail["reason"]
    assert p.sensor_faults == [] and p.load_frac(p.t_s) == 1.0
    good = [FaultRequest(k=0, t=0.0, src="tool", fault={"signal": "t3", "kind": "bias",
                                                        "channel": "2", "value": 20.0}),
            LoadRequest(k=0, t=0.0, src="tool", load_frac=0.6, ramp_s=2.0)]
    later = FaultRequest(k=0, t=0.0, src="tool", fault={"signal": "p3", "kind": "bias",
                                                        "value": 1.0, "start_s": 99.0})
    out = p.step(PlantInputs(commands={"A": cmd("A", p.k, wf0)}, requests=[*good, later]))
    assert kinds(out).count("fault_injected") == 1 and "load_change" in kinds(out)
    assert [a.accepted for a in out.answers] == [True, True, True]
    assert [a.event.kind if a.event else None for a in out.answers] == [
        "fault_injected", "load_change", None]  # the later fault has no event yet
    assert out.truth.faults and out.truth.faults[0]["signal"] == "t3"
    t_req = out.truth.t
    for _ in range(50):
        out = p.step(PlantInputs(commands={"A": cmd("A", p.k, wf0)}))
    assert out.truth.values["load_frac"] == pytest.approx(1.0 - 0.4 * (out.truth.t - t_req) / 2)
    assert out.sensors[1].values["t3"] - out.sensors[0].values["t3"] > 15.0


def test_scheduled_fault_is_announced_at_its_frame_and_cleared() -> None:
    sc = scenario(sensor_faults=[{"signal": "npt", "kind": "stuck", "channel": "1",
                                  "start_s": 0.05, "end_s": 0.1}])
    p = Plant(sc)
    outs = [p.step(PlantInputs(commands={"A": cmd("A", k - 1, 0.87)})) for k in range(15)]
    injected = [o.actuator.k for o in outs if "fault_injected" in kinds(o)]
    cleared = [o.actuator.k for o in outs if "fault_cleared" in kinds(o)]
    assert injected == [5] and cleared == [10]
    held = [o.sensors[0].values["npt"] for o in outs[5:10]]
    assert len(set(held)) == 1 and held[0] == outs[4].sensors[0].values["npt"]
    assert outs[10].sensors[0].values["npt"] != held[0]
    assert [bool(o.truth.faults) for o in outs[4:11]] == [False] + [True] * 5 + [False]


def test_component_fault_changes_true_health() -> None:
    sc = scenario(component_faults=[{"param": "pt_eff", "kind": "step", "start_s": 0.02,
                                     "factor": 0.97}])
    p = Plant(sc)
    outs = [p.step(PlantInputs(commands={"A": cmd("A", k - 1, 0.87)})) for k in range(4)]
    assert outs[1].truth.health["pt_eff"] == 1.0
    assert outs[2].truth.health["pt_eff"] == pytest.approx(0.97)
    assert "fault_injected" in kinds(outs[2])


def readings(seed: int, frames: int = 40) -> np.ndarray:
    sc = dataclasses.replace(scenario(), seed=seed)
    p = Plant(sc, clock=lambda: 0.0)
    rows = []
    for k in range(frames):
        out = p.step(PlantInputs(commands={"A": cmd("A", k - 1, 0.8)}))
        rows.append([[ch.values[s] for s in SIGNALS] for ch in out.sensors])
    return np.array(rows)


def test_same_seed_identical_different_seed_different() -> None:
    a, b, c = readings(21), readings(21), readings(22)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_ambient_ramp_reaches_engine_and_sensors() -> None:
    sc = scenario(ambient={"t0_k": 288.15, "changes": [{"t_s": 0.0, "t0_k": 298.15,
                                                        "ramp_s": 0.5}]})
    p = Plant(sc)
    outs = [p.step(PlantInputs(commands={"A": cmd("A", k - 1, 0.87)})) for k in range(101)]
    t0 = [o.truth.values["t0"] for o in outs]
    assert t0[0] == pytest.approx(288.15) and t0[25] == pytest.approx(293.15)
    assert t0[-1] == pytest.approx(298.15)
    # the engine sees it (compressor delivery temperature rises) and so does the T0 sensor
    assert outs[-1].truth.values["t3"] > outs[0].truth.values["t3"] + 5.0
    assert 293.0 < outs[-1].sensors[0].values["t0"] < 298.15  # lagging, 0.7 s


def test_stuck_from_frame0_holds_the_first_reading() -> None:
    sc = scenario(sensor_faults=[{"signal": "t3", "kind": "stuck", "start_s": 0.0}])
    p = Plant(sc)
    outs = [p.step(PlantInputs(commands={"A": cmd("A", k - 1, 0.87)})) for k in range(5)]
    held = [o.sensors[1].values["t3"] for o in outs]
    assert held[0] > 600.0 and len(set(held)) == 1


def test_source_change_by_assignment_says_so() -> None:
    p = Plant(scenario())
    p.step(PlantInputs())
    wf0 = p.wf_kgps
    p.step(PlantInputs(commands={"A": cmd("A", 0, wf0)}))
    out = p.step(PlantInputs(commands={"A": cmd("A", 1, wf0), "B": cmd("B", 1, wf0)},
                             assignment=assignment("B")))
    ev = next(e for e in out.events if e.kind == "fuel_source_changed")
    assert (ev.detail["previous_lane"], ev.detail["lane"]) == ("A", "B")
    assert ev.detail["reason"] == "assignment names lane B"
