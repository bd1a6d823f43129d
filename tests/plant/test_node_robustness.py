"""The plant never breaks on bad input: arbitrary requests and commands (property tests)."""

from __future__ import annotations

import math
from typing import Any

import msgpack
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus.codec import Invalid, Rejected, decode, encode, verdict
from bus.messages import (
    WF_COMMAND_MAX_KGPS,
    Actuator,
    Event,
    FaultRequest,
    LaneCommand,
    LoadRequest,
    SensorFrame,
    Truth,
)
from bus.signals import HEALTH_PARAMS, SIGNALS
from plant.faults import SENSOR_FAULT_KINDS
from plant.node import Plant, PlantInputs
from plant.scenario import scenario_from_table

SCENARIO = scenario_from_table({"name": "fuzz", "description": "", "duration_s": 1.0,
                                "seed": 3}, "fuzz")

anything = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                     st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
                     st.lists(st.integers(-10**6, 10**6), max_size=2))
fault_keys = st.sampled_from(["type", "signal", "param", "kind", "channel", "start_s", "end_s",
                              "value", "value_pct", "factor", "rate_per_h", "rate_per_s",
                              "bogus"])
fault_values = st.one_of(anything, st.sampled_from(
    ["sensor", "component", "t3", "p3", "pt_eff", "bias", "drift", "stuck", "scale", "noise",
     "out_of_range", "step", "deterioration", "1", "2", "both"]))
numbers = st.one_of(st.floats(-2e6, 2e6), st.floats(allow_nan=True, allow_infinity=True))
near_valid = st.one_of(
    st.fixed_dictionaries(
        {"signal": st.sampled_from(SIGNALS), "kind": st.sampled_from(SENSOR_FAULT_KINDS)},
        optional={"channel": st.sampled_from(["1", "2", "both", 1, 2, 3]), "value": numbers,
                  "value_pct": numbers, "start_s": numbers, "end_s": numbers}),
    st.fixed_dictionaries(
        {"param": st.sampled_from(HEALTH_PARAMS),
         "kind": st.sampled_from(["step", "deterioration"])},
        optional={"factor": numbers, "value": numbers, "rate_per_h": numbers,
                  "rate_per_s": numbers, "start_s": numbers, "end_s": numbers}))
fault_tables = st.one_of(near_valid, st.dictionaries(fault_keys, fault_values, max_size=8),
                         anything)
requests = st.lists(st.one_of(
    st.builds(lambda f: FaultRequest(k=0, t=0.0, src="fuzz", fault=f), fault_tables),
    st.builds(lambda a, b: LoadRequest(k=0, t=0.0, src="fuzz", load_frac=a, ramp_s=b),
              anything, anything),
    anything), max_size=4)


def command(k: Any, wf: Any, lane: Any, epoch: Any) -> LaneCommand | Invalid | None:
    """A command as a node gets it: through the decoder, garbage as its verdict (None when
    not even its frame can be read)."""
    payload = msgpack.packb({"v": 1, "k": k, "t": 0.0, "src": "fuzz", "lane": lane,
                             "wf_demand": wf, "mode": "normal", "role": "active",
                             "epoch": epoch, "limiter": "speed"})
    try:
        return decode(payload, LaneCommand)
    except Rejected as r:
        return verdict(payload, r)


commands = st.dictionaries(
    st.sampled_from(["A", "B"]),
    st.one_of(st.none(), st.builds(
        command, st.one_of(st.integers(-2, 4), anything),
        st.one_of(st.floats(-1.0, 3.0), anything), st.sampled_from(["A", "B", "x"]),
        st.one_of(st.integers(0, 3), anything))),
    max_size=2)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frames=st.lists(st.tuples(requests, commands), min_size=1, max_size=4))
def test_arbitrary_requests_and_commands_never_raise(frames: list) -> None:
    p = Plant(SCENARIO)
    p.step(PlantInputs())
    for reqs, cmds in frames:
        out = p.step(PlantInputs(commands=cmds, requests=reqs))
        # every request gets an answer; a refusal also says why on the bus (a fault that
        # starts later has its fault_injected event when it starts)
        assert len(out.answers) == len(reqs)
        for ans in out.answers:
            assert ans.accepted or (ans.why and ans.event is not None
                                    and ans.event.kind == "request_rejected")
        a = out.actuator
        assert math.isfinite(a.wf_demand) and 0.0 <= a.wf_demand <= WF_COMMAND_MAX_KGPS
        assert p.valve.wf_min_kgps <= a.wf_applied <= p.valve.wf_max_kgps
        assert a.source in ("assigned", "other_lane", "hold", "shed")
        assert all(math.isfinite(v) for ch in out.sensors for v in ch.values.values())
        assert 0.0 <= out.truth.values["load_frac"] <= 1.2
        # every message is valid on the bus, however wild the injected faults
        for msg, cls in ((out.sensors[0], SensorFrame), (out.sensors[1], SensorFrame),
                         (out.actuator, Actuator), (out.truth, Truth),
                         *((ev, Event) for ev in out.events)):
            decode(encode(msg), cls)
