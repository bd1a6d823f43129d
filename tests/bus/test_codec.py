"""Codec: round trip of every message type, and every rejection reason."""

from __future__ import annotations

import dataclasses
import math
import pickle
import typing
from typing import Any

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import messages as m
from bus.codec import (
    _FAST,
    MAX_PAYLOAD_BYTES,
    MEASUREMENT_BOUNDS,
    REASONS,
    Freshness,
    KeyOrigin,
    RejectCounter,
    Rejected,
    _from_map_checked,
    decode,
    encode,
    to_map,
    unpack,
)
from bus.keys import Keys
from bus.signals import HEALTH_PARAMS, LANES, MODES, ROLES, SENSOR_STATES, SIGNAL_SPECS, SIGNALS

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
non_neg = st.floats(min_value=0.0, max_value=1e9, allow_nan=False)
count = st.integers(min_value=0, max_value=2**40)
signals = st.sampled_from(SIGNALS)
health = st.dictionaries(st.sampled_from(HEALTH_PARAMS), st.floats(0.5, 1.5))
kappa = st.dictionaries(signals, st.floats(0.0, 1.0))
text = st.text(max_size=20)
any_value = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**50), 2**50) | finite | text,
    lambda inner: st.lists(inner, max_size=4).map(tuple) | st.dictionaries(text, inner, max_size=4),
    max_leaves=10,
)


def _measurements() -> st.SearchStrategy[dict[str, float]]:
    # Readings anywhere in a wide band around the sensor range: faults must pass.
    def one(name: str) -> st.SearchStrategy[float]:
        lo, hi = MEASUREMENT_BOUNDS[name]
        return st.floats(lo, hi)

    return st.fixed_dictionaries({}, optional={n: one(n) for n in MEASUREMENT_BOUNDS})


FIELD_STRATEGIES: dict[str, st.SearchStrategy[Any]] = {
    "k": count,
    "t": non_neg,
    "t_wall": non_neg,
    "src": text,
    "v": st.just(m.SCHEMA_VERSION),
    "epoch": count,
    "heartbeat": count,
    "mode": st.sampled_from(MODES),
    "role": st.sampled_from(ROLES),
    "lane": st.sampled_from(LANES),
    "active_lane": st.sampled_from(LANES),
    "limiter": text,
    "channel": st.sampled_from((1, 2)),
    "wf_demand": st.floats(0.0, 2.0),
    "wf_applied": st.floats(0.0, 2.0),
    "source": st.sampled_from(("trim", "assigned", "other_lane", "hold", "shed")),
    "kind": text,
    "detail": st.dictionaries(text, any_value, max_size=4),
    "extra": st.dictionaries(text, any_value, max_size=4),
    "fault": st.dictionaries(text, any_value, max_size=4),
    "faults": st.lists(st.dictionaries(text, any_value, max_size=3), max_size=3),
    "health": health,
    "indices": st.dictionaries(st.sampled_from(HEALTH_PARAMS), st.floats(-50.0, 50.0)),
    "kappa": kappa,
    "status": st.sampled_from(("init", "tuning", "frozen", "degraded")),
    "r_cc": st.dictionaries(signals, st.floats(0.0, 1e6)),
    "r_a": st.dictionaries(signals, st.tuples(st.floats(0.0, 1e6), st.floats(0.0, 1e6))),
    "state": st.dictionaries(
        signals, st.tuples(st.sampled_from(SENSOR_STATES), st.sampled_from(SENSOR_STATES))
    ),
    "channels": st.dictionaries(signals, st.lists(st.sampled_from((1, 2)), max_size=2).map(tuple)),
    "load_frac": st.floats(0.0, 1.0),
    "ramp_s": st.floats(0.0, 100.0),
    "what": st.sampled_from(("all", "sensors", "lanes", *SIGNALS)),
    "id": st.text(max_size=64),
    "accepted": st.booleans(),
    "reason": st.sampled_from(("", *REASONS)),
    "why": text,
    "event": st.dictionaries(text, any_value, max_size=4),
}
SOURCE_MAP = st.dictionaries(signals, st.sampled_from(("own", "other", "virtual")))
TYPE_FIELD_STRATEGIES: dict[tuple[str, str], st.SearchStrategy[Any]] = {
    ("SensorFrame", "values"): _measurements(),
    ("VirtualEstimate", "values"): _measurements(),
    ("Truth", "values"): st.dictionaries(text, finite, max_size=6),
    ("LaneStatus", "sources"): SOURCE_MAP,
    ("LaneStatus", "fallbacks"): st.dictionaries(
        signals, st.sampled_from(("other", "virtual", "hold"))
    ),
    ("Assignment", "sources"): st.dictionaries(st.sampled_from(LANES), SOURCE_MAP),
    ("ResetRequest", "channel"): st.sampled_from((0, 1, 2)),
}


def message_strategy(cls: type[m.Envelope]) -> st.SearchStrategy[m.Envelope]:
    kwargs = {}
    for f in dataclasses.fields(cls):
        strat = TYPE_FIELD_STRATEGIES.get((cls.__name__, f.name))
        if strat is None:
            strat = FIELD_STRATEGIES.get(f.name)
        assert strat is not None, f"no test strategy for {cls.__name__}.{f.name}: add one"
        kwargs[f.name] = strat
    return st.builds(cls, **kwargs)


any_message = st.sampled_from(m.MESSAGE_TYPES).flatmap(message_strategy)


@settings(max_examples=150, deadline=None)
@given(any_message)
def test_round_trip_every_message_type(msg: m.Envelope) -> None:
    payload = encode(msg)
    assert isinstance(msgpack.unpackb(payload, raw=False), dict)
    assert decode(payload, type(msg)) == msg


@pytest.mark.parametrize("cls", m.MESSAGE_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_each_type_round_trips_with_every_field(cls: type[m.Envelope], data: st.DataObject) -> None:
    msg = data.draw(message_strategy(cls))
    assert decode(encode(msg), cls) == msg
    assert set(to_map(msg)) == {f.name for f in dataclasses.fields(cls)}


def _sensor(**over: Any) -> dict[str, Any]:
    base = to_map(
        m.SensorFrame(
            k=5, t=0.05, src="plant", t_wall=1.0, channel=1, values={"ngg": 9000.0, "t0": 288.15}
        )
    )
    base.update(over)
    return base


def _pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _reason(
    payload: bytes, cls: type[m.Envelope] = m.SensorFrame, origin: KeyOrigin | None = None
) -> str:
    with pytest.raises(Rejected) as info:
        decode(payload, cls, origin)
    return info.value.reason


def _assignment(**over: Any) -> dict[str, Any]:
    base = to_map(
        m.Assignment(
            k=3,
            t=0.03,
            src="supervisor",
            epoch=2,
            active_lane="A",
            mode="normal",
            sources={"A": {"p3": "own"}},
            kappa={"p3": 1.0},
            channels={"p3": (1, 2)},
        )
    )
    base.update(over)
    return base


BAD_PAYLOADS: list[tuple[str, bytes, type[m.Envelope]]] = [
    ("too_large", b"\x80" * (MAX_PAYLOAD_BYTES + 1), m.SensorFrame),
    ("malformed", b"\xc1\xc1\xc1", m.SensorFrame),
    ("malformed", _pack(_sensor())[:-3], m.SensorFrame),
    ("not_a_map", _pack([1, 2, 3]), m.SensorFrame),
    ("wrong_version", _pack(_sensor(v=2)), m.SensorFrame),
    ("wrong_version", _pack({k: v for k, v in _sensor().items() if k != "v"}), m.SensorFrame),
    ("missing_field", _pack({k: v for k, v in _sensor().items() if k != "values"}), m.SensorFrame),
    ("extra_field", _pack(_sensor(speed=3.0)), m.SensorFrame),
    ("wrong_type", _pack(_sensor(k="5")), m.SensorFrame),
    ("wrong_type", _pack(_sensor(k=5.0)), m.SensorFrame),
    ("wrong_type", _pack(_sensor(k=True)), m.SensorFrame),
    ("wrong_type", _pack(_sensor(values=[1.0])), m.SensorFrame),
    ("wrong_type", _pack(_sensor(values={"ngg": "fast"})), m.SensorFrame),
    ("non_finite", _pack(_sensor(values={"ngg": math.nan})), m.SensorFrame),
    ("non_finite", _pack(_sensor(t=math.inf)), m.SensorFrame),
    ("out_of_range", _pack(_sensor(values={"ngg": 1e12})), m.SensorFrame),
    ("out_of_range", _pack(_sensor(k=-1)), m.SensorFrame),
    ("out_of_range", _pack(_sensor(t=-0.01)), m.SensorFrame),
    ("out_of_range", _pack(_sensor(channel=3)), m.SensorFrame),
    ("out_of_range", _pack(_sensor(k=2**60)), m.SensorFrame),
    ("unknown_signal", _pack(_sensor(values={"rpm": 1.0})), m.SensorFrame),
    ("out_of_range", _pack(_assignment(epoch=-2)), m.Assignment),
    ("out_of_range", _pack(_assignment(kappa={"p3": 1.5})), m.Assignment),
    ("unknown_signal", _pack(_assignment(kappa={"nope": 0.5})), m.Assignment),
    ("wrong_lane", _pack(_assignment(active_lane="C")), m.Assignment),
    ("wrong_lane", _pack(_assignment(sources={"C": {}})), m.Assignment),
    ("bad_value", _pack(_assignment(mode="turbo")), m.Assignment),
    ("bad_value", _pack(_assignment(sources={"A": {"p3": "guess"}})), m.Assignment),
    (
        "non_finite",
        _pack(
            {
                **to_map(m.Event(k=1, t=0.0, src="plant", kind="x")),
                "detail": {"a": [1.0, {"b": math.nan}]},
            }
        ),
        m.Event,
    ),
]


@pytest.mark.parametrize(
    ("reason", "payload", "cls"),
    BAD_PAYLOADS,
    ids=[f"{r}-{i}" for i, (r, _, _) in enumerate(BAD_PAYLOADS)],
)
def test_bad_payload_is_rejected_with_its_reason(
    reason: str, payload: bytes, cls: type[m.Envelope]
) -> None:
    assert _reason(payload, cls) == reason


def test_out_of_range_sensor_fault_still_passes() -> None:
    # A reading outside the calibrated range is a sensor fault for the supervisor, not garbage.
    spec = SIGNAL_SPECS["texh"]
    for value in (spec.range_max * 1.5, spec.range_min - 150.0, -10.0):
        msg = decode(_pack(_sensor(values={"texh": value})), m.SensorFrame)
        assert msg.values["texh"] == value


def test_origin_checks() -> None:
    lane_cmd = to_map(
        m.LaneCommand(
            k=1,
            t=0.0,
            src="lane_A",
            lane="A",
            wf_demand=0.5,
            mode="normal",
            role="active",
            epoch=0,
            limiter="speed",
        )
    )
    origin = KeyOrigin(src="lane_B", lane="B")
    assert _reason(_pack(lane_cmd), m.LaneCommand, origin) == "wrong_src"
    assert _reason(_pack({**lane_cmd, "src": "lane_B"}), m.LaneCommand, origin) == "wrong_lane"
    assert (
        _reason(_pack(_sensor()), m.SensorFrame, KeyOrigin(src="plant", channel=2))
        == "wrong_channel"
    )
    assert decode(_pack(_sensor()), m.SensorFrame, KeyOrigin(src="plant", channel=1)).k == 5


def test_float_fields_accept_integers_and_return_floats() -> None:
    msg = decode(_pack(_sensor(t=1, values={"ngg": 9000})), m.SensorFrame)
    assert isinstance(msg.t, float) and isinstance(msg.values["ngg"], float)


def test_freshness_rejects_old_frames_and_epochs() -> None:
    f = Freshness()
    s = m.SensorFrame(k=10, t=0.1, src="plant", channel=1, values={})
    f.admit("s1", s)
    f.admit("s1", s)  # the same frame again is not older
    f.admit("s2", dataclasses.replace(s, k=3))  # per key
    with pytest.raises(Rejected) as info:
        f.admit("s1", dataclasses.replace(s, k=9))
    assert info.value.reason == "stale_frame"
    a = m.Assignment(
        k=4,
        t=0.04,
        src="supervisor",
        epoch=3,
        active_lane="B",
        mode="normal",
        sources={},
        kappa={},
        channels={},
    )
    f.admit("asg", a)
    with pytest.raises(Rejected) as info:
        f.admit("asg", dataclasses.replace(a, k=5, epoch=2))
    assert info.value.reason == "stale_epoch"
    f.admit("asg", dataclasses.replace(a, k=6, epoch=3))
    assert f.epoch == 3


def test_reject_counter_by_reason_and_key() -> None:
    c = RejectCounter()
    for _, payload, cls in BAD_PAYLOADS:
        try:
            decode(payload, cls)
        except Rejected as r:
            c.count(r.reason, f"key/{cls.__name__}")
    d = c.as_dict()
    assert d["total"] == len(BAD_PAYLOADS)
    expected: dict[str, int] = {}
    for reason, _, _ in BAD_PAYLOADS:
        expected[reason] = expected.get(reason, 0) + 1
    assert d["by_reason"] == dict(sorted(expected.items()))
    assert sum(d["by_key"]["key/Assignment"].values()) == sum(
        1 for _, _, cls in BAD_PAYLOADS if cls is m.Assignment
    )
    assert set(d["by_reason"]) <= set(REASONS)


@pytest.mark.parametrize("cls", m.MESSAGE_TYPES, ids=lambda c: c.__name__)
@settings(max_examples=5, deadline=None)
@given(data=st.data())
def test_schema_follows_type_hints(cls: type[m.Envelope], data: st.DataObject) -> None:
    # Every typed field of every type is checked: garbage in any one of them is rejected.
    hints = typing.get_type_hints(cls)
    msg = data.draw(message_strategy(cls))
    for f in dataclasses.fields(cls):
        if hints[f.name] is Any or f.name in ("detail", "extra", "fault"):
            continue  # free-form maps: any msgpack-native map is fine
        bad = {**to_map(msg), f.name: {"\0": b"\xff" * 2000}}
        with pytest.raises(Rejected):
            decode(_pack(bad), cls)


def _tuples(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return tuple(_tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: _tuples(v) for k, v in value.items()}
    return value


def _free_form_as_decoded(msg: m.Envelope) -> m.Envelope:
    """``msg`` with arrays inside free-form fields as tuples (the documented decoding)."""
    free = {"detail", "extra", "fault"}
    changes = {
        f.name: _tuples(getattr(msg, f.name)) for f in dataclasses.fields(msg) if f.name in free
    }
    if isinstance(msg, m.Truth):
        changes["faults"] = [_tuples(f) for f in msg.faults]
    return dataclasses.replace(msg, **changes)


def test_every_message_of_a_real_inprocess_run_passes() -> None:
    # The codec must accept everything the real nodes publish (a rejection here would drop
    # a legitimate message on the bus).
    from bus.config import read_toml
    from deploy.inprocess import run_scenario
    from plant.scenario import resolve_scenario_path, scenario_from_table

    keys_seen: dict[str, int] = {}
    specs = {s.key: s for s in Keys().catalog()}

    def sink(key: str, msg: m.Envelope) -> None:
        spec = specs[key]
        origin = spec.origin if msg.src != "rig" else None  # the rig's fixed assignment
        assert decode(encode(msg), spec.msg_type, origin) == _free_form_as_decoded(msg)
        keys_seen[key] = keys_seen.get(key, 0) + 1

    # Sensor faults from the start, an out-of-range one too: faulty readings must pass.
    table = read_toml(resolve_scenario_path("single_channel_hard"))
    table["duration_s"] = 0.5
    table["sensor_faults"] = [
        {"signal": "p3", "channel": 1, "kind": "bias", "start_s": 0.05, "value_pct": -40.0},
        {"signal": "texh", "channel": 2, "kind": "out_of_range", "start_s": 0.05},
        {"signal": "ngg", "channel": 1, "kind": "noise", "start_s": 0.1, "value": 50.0},
    ]
    run_scenario(scenario_from_table(table, "test"), sink, with_virtual=True, with_supervisor=True)
    assert {s.key for s in Keys().catalog() if s.key.split("/")[-2] != "inject"} <= set(keys_seen)


# Payloads written by the encoder of the first wire format (schema version 1), kept as bytes:
# today's codec must write exactly these bytes and read them back as the same messages.
GOLDEN: list[tuple[m.Envelope, str]] = [
    (
        m.SensorFrame(
            k=1234,
            t=12.34,
            src="plant",
            t_wall=1.7e9,
            channel=2,
            values={"ngg": 11000.0, "p3": 1.6e6, "t0": 288.15},
        ),
        "87a16bcd04d2a174cb4028ae147ae147aea3737263a5706c616e74a6745f77616c6ccb41d954fc40000000"
        "a17601a76368616e6e656c02a676616c75657383a36e6767cb40c57c0000000000a27033cb41386a000000"
        "0000a27430cb4072026666666666",
    ),
    (
        m.Actuator(
            k=7,
            t=0.07,
            src="plant",
            t_wall=1.5,
            wf_demand=1.2,
            wf_applied=1.19,
            lane="",
            epoch=3,
            source="hold",
        ),
        "8aa16b07a174cb3fb1eb851eb851eca3737263a5706c616e74a6745f77616c6ccb3ff8000000000000a176"
        "01a977665f64656d616e64cb3ff3333333333333aa77665f6170706c696564cb3ff30a3d70a3d70aa46c61"
        "6e65a0a565706f636803a6736f75726365a4686f6c64",
    ),
    (
        m.LaneCommand(
            k=8,
            t=0.08,
            src="lane_B",
            lane="B",
            wf_demand=0.5,
            mode="conservative",
            role="standby",
            epoch=2,
            limiter="texh_max",
        ),
        "8ba16b08a174cb3fb47ae147ae147ba3737263a66c616e655f42a6745f77616c6ccb0000000000000000a1"
        "7601a46c616e65a142a977665f64656d616e64cb3fe0000000000000a46d6f6465ac636f6e736572766174"
        "697665a4726f6c65a77374616e646279a565706f636802a76c696d69746572a8746578685f6d6178",
    ),
    (
        m.LaneStatus(
            k=9,
            t=0.09,
            src="lane_A",
            lane="A",
            role="active",
            mode="normal",
            epoch=1,
            sources={"p3": "own", "ngg": "virtual"},
            heartbeat=9,
            limiter="speed",
            fallbacks={"texh": "hold"},
        ),
        "8da16b09a174cb3fb70a3d70a3d70aa3737263a66c616e655f41a6745f77616c6ccb0000000000000000a1"
        "7601a46c616e65a141a4726f6c65a6616374697665a46d6f6465a66e6f726d616ca565706f636801a7736f"
        "757263657382a27033a36f776ea36e6767a77669727475616ca968656172746265617409a76c696d697465"
        "72a57370656564a966616c6c6261636b7381a474657868a4686f6c64",
    ),
    (
        m.Diagnosis(
            k=3,
            t=0.03,
            src="supervisor",
            r_cc={"p3": 0.5},
            r_a={"p3": (0.25, 4.0)},
            state={"p3": ("ok", "hard")},
            extra={"c": (1, 2.5, None)},
        ),
        "89a16b03a174cb3f9eb851eb851eb8a3737263aa73757065727669736f72a6745f77616c6ccb0000000000"
        "000000a17601a4725f636381a27033cb3fe0000000000000a3725f6181a2703392cb3fd000000000000"
        "0cb4010000000000000a5737461746581a2703392a26f6ba468617264a5657874726181a1639301cb4004"
        "000000000000c0",
    ),
    (
        m.Assignment(
            k=4,
            t=0.04,
            src="supervisor",
            epoch=5,
            active_lane="B",
            mode="normal",
            sources={"A": {"p3": "other"}},
            kappa={"p3": 0.75},
            channels={"p3": (2,)},
        ),
        "8ba16b04a174cb3fa47ae147ae147ba3737263aa73757065727669736f72a6745f77616c6ccb0000000000"
        "000000a17601a565706f636805ab6163746976655f6c616e65a142a46d6f6465a66e6f726d616ca7736f75"
        "7263657381a14181a27033a56f74686572a56b6170706181a27033cb3fe8000000000000a86368616e6e65"
        "6c7381a270339102",
    ),
    (
        m.Truth(
            k=5,
            t=0.05,
            src="plant",
            values={"t4": 1400.0},
            health={},
            faults=[{"signal": "p3", "value": -1.0}],
        ),
        "88a16b05a174cb3fa999999999999aa3737263a5706c616e74a6745f77616c6ccb0000000000000000a176"
        "01a676616c75657381a27434cb4095e00000000000a66865616c746880a66661756c74739182a67369676e"
        "616ca27033a576616c7565cbbff0000000000000",
    ),
    (
        m.ResetRequest(k=0, t=0.0, src="tool"),  # the optional request id last: ""
        "88a16b00a174cb0000000000000000a3737263a4746f6f6ca6745f77616c6ccb0000000000000000a17601"
        "a477686174a3616c6ca76368616e6e656c00a26964a0",
    ),
]


@pytest.mark.parametrize(("msg", "hexed"), GOLDEN, ids=lambda x: type(x).__name__)
def test_wire_format_is_unchanged(msg: m.Envelope, hexed: str) -> None:
    payload = bytes.fromhex(hexed)
    assert encode(msg) == payload
    back = decode(payload, type(msg))
    assert back == msg
    assert type(back) is type(msg)
    assert all(type(getattr(back, n)) is type(getattr(msg, n)) for n in to_map(msg))


# The fast decoders (one generated function per message type) must accept exactly what the
# reference validation accepts, build the same message, and leave every rejection to it.

JUNK_KEYS = st.sampled_from((*SIGNALS, *HEALTH_PARAMS, "t0", "A", "B", "C", "nope", "")) | (
    st.integers(-3, 3)
)
junk = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=4),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(JUNK_KEYS, inner, max_size=3),
    max_leaves=6,
)
ENUM_WORDS = (*LANES, *MODES, *ROLES, *SENSOR_STATES, "own", "other", "virtual", "hold", "", "C")
EDGE_FLOATS = (math.inf, -math.inf, math.nan, -0.0, -1e-9, 0.0, 1.0, 1.5, -20.0, 1e7, 1e300)
EDGE_INTS = (-1, 0, 1, 2, 3, 2**53, 2**53 + 1, 2**60, -(2**53) - 1)


def near(value: Any) -> st.SearchStrategy[Any]:
    """Values close to ``value``: the same type at or past its bounds, or a neighbouring type."""
    if isinstance(value, bool) or value is None:
        return junk
    if isinstance(value, float):
        return st.sampled_from((*EDGE_FLOATS, True, 1, 0, int(min(abs(value), 1e15)))) | (
            st.floats() | st.floats(value - abs(value) * 20 - 1, value + abs(value) * 20 + 1)
        )
    if isinstance(value, int):
        return st.sampled_from((*EDGE_INTS, True, False, float(value), value + 1)) | st.integers(
            -(2**63), 2**63
        )
    if isinstance(value, str):
        return st.sampled_from((*ENUM_WORDS, value + "x", "x" * 1025, b"A")) | st.text(max_size=3)
    if isinstance(value, dict):
        keys = sorted(value, key=str)
        one = st.sampled_from(keys) if keys else JUNK_KEYS
        sample = value[keys[0]] if keys else 1.0
        return (
            st.tuples(one, st.deferred(lambda: near(sample))).map(
                lambda kv: {**value, kv[0]: kv[1]}
            )
            | st.tuples(JUNK_KEYS, st.just(sample)).map(lambda kv: {**value, kv[0]: kv[1]})
            | st.just([*value.values()])
        )
    if isinstance(value, tuple | list):
        if not value:
            return st.sampled_from(([1], [1.0], [3], [True], ["ok"], [None], {}))
        i = st.integers(0, len(value) - 1)
        return (
            st.tuples(i, st.deferred(lambda: near(value[0]))).map(
                lambda iv: [*value[: iv[0]], iv[1], *value[iv[0] + 1 :]]
            )
            | st.just([*value, value[0]])
            | st.just(list(value[:-1]))
            | st.just({"0": value[0]})
        )
    return junk


def _origin_of(cls: type[m.Envelope]) -> st.SearchStrategy[KeyOrigin | None]:
    own = [s.origin for s in Keys().catalog() if s.msg_type is cls]
    return st.sampled_from([None, *own]) | st.sampled_from(ALL_ORIGINS)


ALL_ORIGINS = [None, *(s.origin for s in Keys().catalog())]


def _outcome(fn: Any) -> tuple[Any, ...]:
    try:
        return ("ok", fn())
    except Rejected as r:
        return ("rejected", r.reason, r.detail)


def _reference(payload: bytes, cls: type[m.Envelope], origin: KeyOrigin | None) -> tuple:
    return _outcome(lambda: _from_map_checked(unpack(payload), cls, origin))


@st.composite
def mutated_map(
    draw: st.DrawFn,
) -> tuple[type[m.Envelope], dict[Any, Any], KeyOrigin | None]:
    """A valid message's map with one thing changed (a value, a map entry, an item, a field
    dropped or added), and a key origin: most often the type's own, sometimes any."""
    msg = draw(any_message)
    cls = type(msg)
    obj: dict[Any, Any] = to_map(msg)
    name = draw(st.sampled_from(sorted(obj)))
    how = draw(st.sampled_from(("near", "near", "near", "nested", "junk", "delete", "extra")))
    value = obj[name]
    if how == "near":
        obj[name] = draw(near(value))
    elif how == "nested" and isinstance(value, dict) and value:
        key = draw(st.sampled_from(sorted(value, key=str)))
        obj[name] = {**value, key: draw(near(value[key]))}
    elif how == "delete":
        del obj[name]
    elif how == "extra":
        obj[draw(st.text(max_size=6) | st.integers(0, 3))] = draw(junk)
    elif how != "none":
        obj[name] = draw(junk)
    return cls, obj, draw(_origin_of(cls))


@settings(max_examples=1000, deadline=None)
@given(mutated_map())
def test_decode_matches_the_reference_validation_on_altered_payloads(
    case: tuple[type[m.Envelope], dict[Any, Any], KeyOrigin | None],
) -> None:
    cls, obj, origin = case
    payload = _pack(obj)
    got = _outcome(lambda: decode(payload, cls, origin))
    assert got == _reference(payload, cls, origin)
    if got[0] == "ok":
        assert all(
            type(getattr(got[1], f.name))
            is type(getattr(_reference(payload, cls, origin)[1], f.name))
            for f in dataclasses.fields(cls)
        )


EDGE_VALUES: tuple[Any, ...] = (
    *(None, True, False, b"A", "", "x" * 1025, *ENUM_WORDS[:-1]),
    *EDGE_INTS,
    *EDGE_FLOATS,
    *([], [1.0], [1.0, 2.0], [1, 2], [1, 2.0], ["ok", "ok"], ["ok", 1], [1.0, 2.0, 3.0], [[1]]),
    *({}, {"p3": 1.0}, {"nope": 1.0}, {1: 1.0}, {"p3": "own"}, {"A": {}}, {"p3": [1, 2]}),
)
EDGE_KEYS: tuple[Any, ...] = ("p3", "t0", "nope", "A", "C", "", 1, "x" * 1025)


def _variants(value: Any, depth: int = 0) -> list[Any]:
    """``value`` changed in one place: replaced by an edge value, or one entry/item of it
    replaced (recursively), added or dropped."""
    out = list(EDGE_VALUES)
    if isinstance(value, dict):
        for key, inner in value.items():
            out += [{**value, key: w} for w in _variants(inner, depth + 1)]
            rest = {k: v for k, v in value.items() if k != key}
            out.append(rest)
        sample = next(iter(value.values()), 1.0)
        out += [{**value, key: sample} for key in EDGE_KEYS]
        out.append({**value, **{f"k{i}": sample for i in range(129)}})  # more than any map
    elif isinstance(value, tuple | list) and depth < 3:
        items = list(value)
        for i, inner in enumerate(items):
            out += [[*items[:i], w, *items[i + 1 :]] for w in _variants(inner, depth + 1)]
        out += [items[:-1], [*items, *items[:1]], items * 40]
    return out


def _sample_messages() -> list[m.Envelope]:
    from bus.bench import sample_messages

    return [
        *sample_messages().values(),
        *(msg for msg, _ in GOLDEN),
        m.Event(k=2, t=0.02, src="supervisor", kind="x", detail={"a": [1.0, {"b": 2}]}),
        m.FaultRequest(k=0, t=0.0, src="inject", fault={"signal": "p3", "value": 1.0}),
        m.LoadRequest(k=0, t=0.0, src="inject", load_frac=0.5, ramp_s=2.0),
    ]


def test_decode_matches_the_reference_validation_field_by_field() -> None:
    # Every field of every sample message, every map entry and array item in it, through a
    # list of edge values (bounds, NaN, bools, wrong types, oversize): decode must answer
    # exactly what the reference validation answers (message, or reason and detail).
    checked, accepted = 0, 0
    for msg in _sample_messages():
        cls = type(msg)
        origins = [None, *(s.origin for s in Keys().catalog() if s.msg_type is cls)]
        origins += [KeyOrigin(src=msg.src, lane="A"), KeyOrigin(src=msg.src, channel=1)]
        base = to_map(msg)
        changed = [{k: v for k, v in base.items() if k != name} for name in base]
        changed += [{**base, name: w} for name, value in base.items() for w in _variants(value)]
        changed += [{**base, extra: 1.0} for extra in EDGE_KEYS]
        for obj in changed:
            payload = _pack(obj)
            for origin in origins:
                got = _outcome(lambda p=payload, c=cls, o=origin: decode(p, c, o))
                assert got == _reference(payload, cls, origin), (cls.__name__, obj, origin)
                checked += 1
                accepted += got[0] == "ok"
    # Enough of both outcomes that the comparison means something.
    assert checked > 5000 and 0.05 < accepted / checked < 0.6, (checked, accepted)


@settings(max_examples=200, deadline=None)
@given(any_message, st.sampled_from(ALL_ORIGINS))
def test_fast_decoder_takes_every_message_the_encoder_writes(
    msg: m.Envelope, origin: KeyOrigin | None
) -> None:
    # Valid input never needs the reference path (else the fast path would buy nothing),
    # and whatever it builds is the reference's message, origin checks included.
    obj = unpack(encode(msg))
    ref = _reference(encode(msg), type(msg), origin)
    fast = _FAST[type(msg)](obj, origin)
    if ref[0] == "ok":
        assert fast is not None
        assert fast == ref[1] == _free_form_as_decoded(msg)
    else:
        assert fast is None  # a mismatching origin: deferred, the reference names it


def test_fast_built_messages_keep_frozen_dataclass_semantics() -> None:
    from bus.bench import sample_messages

    specs = {s.key: s for s in Keys().catalog()}
    for rel, msg in sample_messages().items():
        spec = specs[f"{Keys().prefix}/{rel}"]
        obj = unpack(encode(msg))
        fast = _FAST[type(msg)](obj, spec.origin)
        assert fast is not None, rel
        ref = _from_map_checked(unpack(encode(msg)), spec.msg_type, spec.origin)
        assert fast == ref == msg and repr(fast) == repr(ref)
        assert dataclasses.asdict(fast) == dataclasses.asdict(ref)
        assert dataclasses.replace(fast) == fast
        assert pickle.loads(pickle.dumps(fast)) == fast
        with pytest.raises(dataclasses.FrozenInstanceError):
            fast.k = 0  # type: ignore[misc]
        # The message owns its maps: changing the decoded map later does not reach it.
        for name, value in obj.items():
            if isinstance(value, dict):
                assert getattr(fast, name) is not value
                value.clear()
        assert fast == msg


def test_optional_fields_absent_get_their_defaults() -> None:
    status = to_map(
        m.LaneStatus(
            k=1,
            t=0.0,
            src="lane_A",
            lane="A",
            role="active",
            mode="normal",
            epoch=0,
            sources={},
            heartbeat=1,
            limiter="speed",
        )
    )
    del status["fallbacks"], status["t_wall"]
    msg = decode(_pack(status), m.LaneStatus)
    assert msg.fallbacks == {} and msg.t_wall == 0.0
    other = decode(_pack(status), m.LaneStatus)
    assert other.fallbacks is not msg.fallbacks  # a fresh default each time


@settings(max_examples=150, deadline=None)
@given(any_message)
def test_encode_writes_the_field_ordered_map(msg: m.Envelope) -> None:
    fields = {f.name: getattr(msg, f.name) for f in dataclasses.fields(msg)}
    assert to_map(msg) == fields and list(to_map(msg)) == list(fields)
    assert encode(msg) == msgpack.packb(fields, use_bin_type=True)


def test_encode_refuses_what_is_not_a_message() -> None:
    with pytest.raises(TypeError, match="Envelope is not a bus message type"):
        encode(m.Envelope(k=0, t=0.0, src="x"))
