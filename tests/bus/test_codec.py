"""Codec: what the typed decoder accepts is what the JSON Schema says, and every rejection
reason is reachable with its documented cause.

Valid payloads are generated from the published schema (docs/interfaces.schema.json, built
by bus.contract), not from the codec, so a decoder and a schema that disagree fail here.
"""

from __future__ import annotations

import copy
import math
import pickle
from typing import Any

import msgpack
import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus import messages as m
from bus.codec import (
    MAX_PAYLOAD_BYTES,
    REASONS,
    Freshness,
    Invalid,
    KeyOrigin,
    RejectCounter,
    Rejected,
    decode,
    encode,
    verdict,
)
from bus.contract import schema_document
from bus.keys import Keys
from instruments.benchmarks.bus import sample_messages

DOC = schema_document()
DEFS = DOC["$defs"]
KEYS = {s.key[len(Keys().prefix) + 1 :]: s for s in Keys().catalog()}

free_form = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**50), 2**50)
    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner,
                                                                max_size=3),
    max_leaves=8,
)


def from_schema(prop: dict[str, Any], top: bool = False) -> st.SearchStrategy[Any]:
    """Values a JSON Schema property allows (the subset this contract uses)."""
    if "$ref" in prop:
        return from_schema(DEFS[prop["$ref"].rsplit("/", 1)[-1]], top)
    if "const" in prop:
        return st.just(prop["const"])
    if "enum" in prop:
        return st.sampled_from(prop["enum"])
    if "anyOf" in prop:  # an optional field: float | None
        return st.one_of(*(from_schema(p) for p in prop["anyOf"]))
    kind = prop.get("type")
    if kind == "null":
        return st.none()
    if kind == "boolean":
        return st.booleans()
    if kind == "integer":
        return st.integers(prop.get("minimum", -(2**53)), prop.get("maximum", 2**53))
    if kind == "number":
        return st.floats(prop.get("minimum"), prop.get("maximum"), allow_nan=False,
                         allow_infinity=False)
    if kind == "string":
        return st.text(max_size=min(prop.get("maxLength", 16), 16))
    if kind == "array":
        if "prefixItems" in prop:
            return st.tuples(*(from_schema(p) for p in prop["prefixItems"])).map(list)
        return st.lists(from_schema(prop["items"]), max_size=min(prop.get("maxItems", 4), 4))
    if kind == "object" and "properties" in prop:
        props = prop["properties"]
        if top:  # a message: every field, so that re-encoding gives the same map
            return st.fixed_dictionaries({n: from_schema(p) for n, p in props.items()})
        return st.fixed_dictionaries({}, optional={n: from_schema(p) for n, p in props.items()})
    if kind == "object" and "additionalProperties" in prop:
        names = prop.get("propertyNames", {})
        keys = st.sampled_from(names["enum"]) if "enum" in names else st.text(max_size=8)
        return st.dictionaries(keys, from_schema(prop["additionalProperties"]), max_size=4)
    if kind == "object":
        return st.dictionaries(st.text(max_size=8), free_form, max_size=4)
    return free_form


def wire(msg: m.Envelope) -> dict[str, Any]:
    """What a tool with only msgpack sees."""
    return msgpack.unpackb(encode(msg))


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), key=st.sampled_from(sorted(KEYS)))
def test_every_map_the_schema_allows_decodes_and_round_trips(data: st.DataObject,
                                                             key: str) -> None:
    obj = data.draw(from_schema(DOC["keys"][key], top=True))
    spec = KEYS[key]
    msg = decode(pack(obj), spec.msg_type, spec.origin)
    assert type(msg) is spec.msg_type
    assert wire(msg) == msgpack.unpackb(pack(obj))  # same fields, same values
    assert decode(encode(msg), spec.msg_type, spec.origin) == msg


@settings(max_examples=400, deadline=None)
@given(payload=st.binary(max_size=300), cls=st.sampled_from(m.MESSAGE_TYPES))
def test_garbage_bytes_raise_only_rejected(payload: bytes, cls: type[m.Envelope]) -> None:
    try:
        msg = decode(payload, cls)
    except Rejected as r:
        assert r.reason in REASONS
    else:
        assert type(msg) is cls


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), key=st.sampled_from(sorted(KEYS)),
       value=free_form | st.floats() | st.binary(max_size=4))
def test_one_altered_field_is_rejected_or_still_valid(data: st.DataObject, key: str,
                                                      value: Any) -> None:
    obj = data.draw(from_schema(DOC["keys"][key], top=True))
    name = data.draw(st.sampled_from([*obj, "zz"]))
    obj[name] = value
    spec = KEYS[key]
    try:
        msg = decode(pack(obj), spec.msg_type, spec.origin)
    except Rejected as r:
        assert r.reason in REASONS and r.reason not in ("stale_frame", "stale_epoch")
    else:  # the new value happens to be valid: it is what was sent
        assert wire(msg)[name] == msgpack.unpackb(pack(obj))[name]


def _sample(key: str) -> dict[str, Any]:
    return wire(sample_messages()[key])


def _with(key: str, **changes: Any) -> dict[str, Any]:
    return {**_sample(key), **changes}


def _without(key: str, name: str) -> dict[str, Any]:
    obj = _sample(key)
    del obj[name]
    return obj


def _nested(key: str, name: str, sub: str, value: Any) -> dict[str, Any]:
    obj = _sample(key)
    obj[name] = {**obj[name], sub: value}
    return obj


S1, CMD, ASG, VIRT, DIAG = (
    "plant/sensors/1", "lane/A/command", "supervisor/assignment", "virtual/estimate",
    "supervisor/diagnosis")
EV = {"v": 1, "k": 3, "t": 0.03, "src": "plant", "kind": "x", "detail": {}}
deep: Any = 1.0
for _ in range(12):
    deep = {"d": deep}

CASES: list[tuple[str, Any, str | None]] = [
    ("too_large", b"\x80" * (MAX_PAYLOAD_BYTES + 1), S1),
    ("malformed", b"\xc1", S1),
    ("malformed", pack(_sample(S1)) + b"\x00", S1),  # trailing bytes
    ("not_a_map", pack([1, 2, 3]), S1),
    ("wrong_version", _with(S1, v=2), S1),
    ("wrong_version", _without(S1, "v"), S1),
    ("wrong_version", _with(S1, v=True), S1),
    ("missing_field", _without(S1, "channel"), S1),
    ("extra_field", _with(S1, colour="red"), S1),
    ("wrong_type", _with(S1, k=5.0), S1),
    ("wrong_type", _with(S1, k=True), S1),
    ("wrong_type", _with(CMD, wf_demand="1.2"), CMD),
    ("wrong_type", _nested(DIAG, "r_a", "ngg", [0.1, 0.2, 0.3]), DIAG),
    ("wrong_type", {**EV, "detail": {"a": {1: 2}}}, "supervisor/event"),
    ("non_finite", _nested(S1, "values", "p3", math.nan), S1),
    ("non_finite", _nested(VIRT, "kappa", "t3", math.inf), VIRT),
    ("non_finite", _with(S1, t=-math.inf), S1),
    ("non_finite", _nested("plant/truth", "values", "load_w", math.nan), "plant/truth"),
    ("non_finite", {**EV, "detail": {"a": [1.0, {"b": math.nan}]}}, "supervisor/event"),
    ("out_of_range", _with(S1, k=-1), S1),
    ("out_of_range", _nested(S1, "values", "p3", 1e9), S1),
    ("out_of_range", _nested(VIRT, "kappa", "t3", 1.5), VIRT),
    ("out_of_range", _with(CMD, limiter="x" * 2000), CMD),
    ("out_of_range", _nested(ASG, "channels", "p3", [1] * 65), ASG),
    ("out_of_range", {**EV, "detail": deep}, "supervisor/event"),
    ("out_of_range", {**EV, "detail": {"n": 2**60}}, "supervisor/event"),
    ("unknown_signal", _nested(S1, "values", "zz", 1.0), S1),
    ("unknown_signal", _nested(VIRT, "health", "fan_eff", 1.0), VIRT),
    ("wrong_lane", _with(CMD, lane="C"), None),  # decoded against the type alone
    ("wrong_lane", _with(ASG, active_lane="C"), ASG),
    ("wrong_lane", _nested(ASG, "sources", "C", {}), ASG),
    ("wrong_lane", _with(CMD, lane="B"), CMD),  # B's command on A's key
    ("bad_value", _with(CMD, mode="reckless"), CMD),
    ("bad_value", _nested(ASG, "kappa", "ngg", 1.0) | {"mode": "x"}, ASG),
    ("bad_value", _nested("lane/A/status", "sources", "p3", "psychic"), "lane/A/status"),
    ("wrong_src", _with(S1, src="lane_A"), S1),
    ("wrong_channel", _with(S1, channel=2), S1),
]


@pytest.mark.parametrize(("reason", "payload", "key"), CASES,
                         ids=[f"{r}-{i}" for i, (r, _, _) in enumerate(CASES)])
def test_each_rejection_reason_and_its_cause(reason: str, payload: Any, key: str | None) -> None:
    raw = payload if isinstance(payload, bytes) else pack(payload)
    cls, origin = (m.LaneCommand, None) if key is None else (KEYS[key].msg_type, KEYS[key].origin)
    with pytest.raises(Rejected) as info:
        decode(raw, cls, origin)
    assert info.value.reason == reason, info.value.detail


def test_every_decoder_reason_is_reachable() -> None:
    # Freshness; the runner's queue; a node refusing a well-formed request
    runner_only = {"stale_frame", "stale_epoch", "overflow", "refused"}
    assert {r for r, _, _ in CASES} == set(REASONS) - runner_only


def test_the_map_a_tool_writes_with_msgpack_alone_is_read() -> None:
    for key, msg in sample_messages().items():
        obj = wire(msg)
        assert set(obj) == set(type(msg).__struct_fields__)
        backwards = dict(reversed(obj.items()))  # field order is free: v last
        spec = KEYS[key]
        assert decode(pack(backwards), spec.msg_type, spec.origin) == msg


def test_sensor_faults_out_of_the_sensor_range_still_pass() -> None:
    spec = m.SIGNAL_SPECS["texh"]
    obj = _nested(S1, "values", "texh", spec.range_max * 1.5)
    assert decode(pack(obj), m.SensorFrame).values["texh"] == spec.range_max * 1.5


def test_integers_for_numbers_come_back_as_floats_and_arrays_as_tuples() -> None:
    obj = _nested(S1, "values", "ngg", 9000) | {"t": 1}
    msg = decode(pack(obj), m.SensorFrame)
    assert type(msg.t) is float and type(msg.values["ngg"]) is float
    ev = decode(pack({**EV, "detail": {"pair": [1, [2, 3]]}}), m.Event)
    assert ev.detail == {"pair": (1, (2, 3))}
    diag = decode(encode(sample_messages()[DIAG]), m.Diagnosis)
    assert type(diag.r_a["ngg"]) is tuple


def test_per_signal_struct_reads_like_the_map_it_was_built_from() -> None:
    values = {"ngg": 1.0, "p3": 2.0e5}
    frame = m.SensorFrame(k=0, t=0.0, src="plant", channel=1, values=values)
    v = frame.values
    assert isinstance(v, m.Measurements) and v == values and dict(v) == values
    assert v["p3"] == 2.0e5 and v.get("t3") is None and v.get("t3", 7.0) == 7.0
    assert "ngg" in v and "t3" not in v and 3 not in v
    assert list(v) == list(v.keys()) == ["ngg", "p3"] and len(v) == 2
    assert v.items() == [("ngg", 1.0), ("p3", 2.0e5)] and v.values() == [1.0, 2.0e5]
    with pytest.raises(KeyError):
        v["t3"]
    assert wire(frame)["values"] == values  # absent signals are not sent
    status = m.LaneStatus(k=0, t=0.0, src="lane_A", lane="A", role="active", mode="normal",
                          epoch=0, sources={}, heartbeat=0, limiter="speed")
    assert not status.fallbacks and wire(status)["fallbacks"] == {}
    with pytest.raises(TypeError):  # a name that is not a signal is a programming error
        m.SensorFrame(k=0, t=0.0, src="plant", channel=1, values={"zz": 1.0})


def test_messages_are_frozen() -> None:
    msg = sample_messages()[CMD]
    with pytest.raises(AttributeError):
        msg.wf_demand = 0.0  # type: ignore[misc]
    assert msgspec.structs.replace(msg, wf_demand=0.5).wf_demand == 0.5


def test_freshness_rejects_old_frames_and_epochs() -> None:
    f = Freshness()
    s = m.SensorFrame(k=10, t=0.1, src="plant", channel=1, values={})
    f.admit("s1", s)
    f.admit("s1", s)  # the same frame again is not older
    f.admit("s2", msgspec.structs.replace(s, k=3))  # per key
    with pytest.raises(Rejected) as info:
        f.admit("s1", msgspec.structs.replace(s, k=9))
    assert info.value.reason == "stale_frame"
    a = sample_messages()[ASG]
    f.admit("asg", a)
    with pytest.raises(Rejected) as info:
        f.admit("asg", msgspec.structs.replace(a, k=a.k + 1, epoch=a.epoch - 1))
    assert info.value.reason == "stale_epoch"
    f.admit("asg", msgspec.structs.replace(a, k=a.k + 2))
    assert f.epoch == a.epoch


def test_reject_counter_by_reason_and_key() -> None:
    c = RejectCounter()
    for reason, payload, _ in CASES:
        try:
            decode(payload if isinstance(payload, bytes) else pack(payload), m.SensorFrame,
                   KeyOrigin(src="plant", channel=1))
        except Rejected as r:
            c.count(r.reason, "k1")
        c.count(reason, "k2")
    d = c.as_dict()
    assert d["total"] == c.total == 2 * len(CASES)
    assert sum(d["by_key"]["k2"].values()) == len(CASES)
    assert d["by_reason"]["non_finite"] >= 5
    assert d["by_key"]["k2"]["wrong_lane"] == 4


def test_a_reject_counter_is_copied_with_its_counts_and_a_lock_of_its_own() -> None:
    """An in-process rig holds one (checked nodes): it is forked and sent to workers."""
    c = RejectCounter()
    c.count("non_finite", "k")
    for twin in (copy.deepcopy(c), pickle.loads(pickle.dumps(c))):
        assert twin.as_dict() == c.as_dict()
        twin.count("malformed", "k")
        assert (twin.total, c.total) == (2, 1)


def test_a_verdict_names_the_frame_of_a_rejected_map() -> None:
    cmd = m.LaneCommand(k=7, t=0.07, src="lane_A", lane="A", wf_demand=math.nan,
                        mode="normal", role="active", epoch=0, limiter="speed")
    payload = encode(cmd)
    with pytest.raises(Rejected) as e:
        decode(payload, m.LaneCommand, KeyOrigin(src="lane_A", lane="A"))
    v = verdict(payload, e.value, KeyOrigin(src="lane_A", lane="A"), frames=10)
    assert v == Invalid(7, "lane_A", "non_finite", e.value.detail)
    assert verdict(payload, e.value, frames=7) is None  # beyond the run
    spoofed = encode(msgspec.structs.replace(cmd, src="x" * 2000))
    assert verdict(spoofed, e.value).src == ""  # no origin, an oversize src: none
    for junk in (b"\xc1", pack([7]), pack({"k": True}), pack({"k": -1}), pack({"k": 7.0})):
        assert verdict(junk, e.value) is None
