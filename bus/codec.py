"""Wire format of the bus: msgpack maps with the envelope, validated on the way in.

Public API (stable; the launcher and outside tools rely on it)::

    from bus.codec import encode, decode, Rejected, RejectCounter, Freshness
    payload: bytes = encode(msg)          # msgpack map: envelope fields + message fields
    msg = decode(payload, SensorFrame)    # the dataclass, or raises Rejected(reason, detail)
    msg = decode(payload, SensorFrame, origin=KeyOrigin(src="plant", channel=1))

Every message is one msgpack map (``use_bin_type=True``) whose keys are the dataclass field
names of :mod:`bus.messages`; on zenoh it is put with the encoding :data:`ENCODING`.
Tuples travel as arrays and are turned back into tuples by :func:`decode`.

:func:`decode` never trusts its input. The schema is derived from the type hints of the
message dataclass, plus the plausibility rules of :data:`FIELD_RULES`; every failure raises
:class:`Rejected` with one of :data:`REASONS`:

- ``too_large``: payload over :data:`MAX_PAYLOAD_BYTES`;
- ``malformed``: not msgpack; ``not_a_map``: msgpack, but not a map;
- ``wrong_version``: ``v`` absent or not :data:`bus.messages.SCHEMA_VERSION`;
- ``missing_field`` / ``extra_field`` / ``wrong_type``: schema mismatch;
- ``non_finite``: NaN or infinity anywhere, nested maps included;
- ``out_of_range``: negative frame, time or epoch, a value beyond the plausibility bound
  (a signal more than 10 spans outside its sensor range of :data:`bus.signals.SIGNAL_SPECS`,
  so an out-of-range *sensor fault* still passes), kappa outside [0, 1], ...;
- ``unknown_signal``: a per-signal map key that is not a known signal or health parameter;
- ``wrong_lane``: a lane name other than ``A``/``B`` (or one that does not match the key);
- ``bad_value``: an enumerated string (mode, role, source, state, ...) not in its set;
- ``wrong_src`` / ``wrong_channel``: the envelope does not match the key it came on.

Speed: every node decodes every message it reads, so :func:`decode` first tries a fast
decoder generated per message type from the same checkers (straight-line exact-type tests,
the frozen dataclass filled through its slots). It accepts only what the checkers accept
and builds the same message; on anything else it steps aside and the checkers run in
order, so every rejection, reason and detail, comes from them (``docs/performance.md``,
"Codec").

Ordering is checked by :class:`Freshness` (``stale_frame``, ``stale_epoch``), which keeps
per-key state and so lives in each node. :class:`RejectCounter` counts rejections by reason
and key; callers count, they never let :class:`Rejected` escape a zenoh callback.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import typing
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from types import MappingProxyType, MemberDescriptorType
from typing import Any, Final, TypeVar

import msgpack

from bus import messages as m
from bus.messages import SCHEMA_VERSION, Envelope
from bus.signals import (
    CHANNELS,
    HEALTH_PARAMS,
    LANES,
    MODES,
    ROLES,
    SENSOR_STATES,
    SIGNAL_SPECS,
    SIGNALS,
    SOURCES,
)

T = TypeVar("T", bound=Envelope)

ENCODING: Final = "application/msgpack"
MAX_PAYLOAD_BYTES: Final = 256 * 1024
"""Larger payloads are rejected unread (the biggest real message is a few kB)."""
MAX_STRING: Final = 1024
MAX_DEPTH: Final = 8
MAX_INT: Final = 2**53
"""Integers beyond this do not survive a round trip through float-based tools."""

REASONS: Final = (
    "too_large",
    "malformed",
    "not_a_map",
    "wrong_version",
    "missing_field",
    "extra_field",
    "wrong_type",
    "non_finite",
    "out_of_range",
    "unknown_signal",
    "wrong_lane",
    "bad_value",
    "wrong_src",
    "wrong_channel",
    "stale_frame",
    "stale_epoch",
    "overflow",
    "refused",
)
"""Every rejection reason; ``overflow`` is counted by the runner when its queue is full,
``refused`` when a node would not carry out a well-formed request (``bus.requests``)."""
MAX_REQUEST_ID: Final = 64
"""Longest request ``id`` (characters): the node remembers recent ids, so they stay short."""

# Measurements a frame may carry besides the redundant SIGNALS: (unit, plausible min, max).
EXTRA_MEASUREMENTS: Final = {
    "t0": ("K", 200.0, 350.0),
    "p0": ("Pa", 5.0e4, 1.2e5),
    "pe": ("W", 0.0, 3.0e7),
    "t4": ("K", 200.0, 2000.0),
    "t45": ("K", 200.0, 1600.0),
    "p45": ("Pa", 0.0, 1.0e6),
}
"""Non-redundant measurements (docs/architecture.md "Sensor frames") and extra stations."""


def _bounds(lo: float, hi: float) -> tuple[float, float]:
    """Plausibility bound: ten spans beyond the calibrated range on either side."""
    span = hi - lo
    return lo - 10.0 * span, hi + 10.0 * span


MEASUREMENT_BOUNDS: Final[dict[str, tuple[float, float]]] = {
    **{n: _bounds(s.range_min, s.range_max) for n, s in SIGNAL_SPECS.items()},
    **{n: _bounds(lo, hi) for n, (_, lo, hi) in EXTRA_MEASUREMENTS.items()},
}
"""Values beyond these are not a sensor fault but garbage on the bus."""

ACTUATOR_SOURCES: Final = ("trim", "assigned", "other_lane", "hold", "shed")
VIRTUAL_STATUSES: Final = ("init", "tuning", "frozen", "degraded")
WF_BOUNDS: Final = MEASUREMENT_BOUNDS["wf"]
HEALTH_BOUNDS: Final = (0.0, 10.0)
INDEX_BOUNDS: Final = (-100.0, 900.0)  # I = 100*(h - 1) over HEALTH_BOUNDS
RESIDUAL_MAX: Final = 1.0e9


class Rejected(Exception):
    """A payload that must not reach node logic; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason, self.detail = reason, detail
        super().__init__(f"{reason}: {detail}" if detail else reason)


# ---------------------------------------------------------------------------------------------
# Encoding


def to_map(msg: Envelope) -> dict[str, Any]:
    """The message as a plain dict (field name -> value), in dataclass field order."""
    try:
        as_map = _TO_MAP[type(msg)]
    except KeyError:
        raise TypeError(f"{type(msg).__name__} is not a bus message type") from None
    return as_map(msg)


def encode(msg: Envelope) -> bytes:
    """Serialise one message as a msgpack map (tuples become arrays)."""
    return msgpack.packb(to_map(msg), use_bin_type=True)


def _build_to_map(names: tuple[str, ...]) -> Callable[[Envelope], dict[str, Any]]:
    """``lambda o: {"k": o.k, ...}`` for these fields: a dict display, no loop, no getattr."""
    assert all(n.isidentifier() for n in names), names
    text = "lambda o: {" + ", ".join(f"{n!r}: o.{n}" for n in names) + "}"
    return eval(compile(text, "<bus.codec to_map>", "eval"))  # names checked above


# ---------------------------------------------------------------------------------------------
# Schema: one checker per field, compiled once per message type from its type hints.

Checker = Callable[[Any, str], Any]


def _doc(check: Checker, text: str) -> Checker:
    """Attach what a checker accepts (``check.accepts``), for docs/interfaces.md."""
    check.accepts = text  # type: ignore[attr-defined]
    return check


def _shape(check: Checker, kind: str, *params: Any) -> Checker:
    """Attach what a checker tests (``check.shape``), from which the fast decoders are built.

    A checker whose test changes must change its shape (and :class:`_FastSource`) with it;
    tests/bus/test_codec.py compares both paths field by field on edge values.
    """
    check.shape = (kind, *params)  # type: ignore[attr-defined]
    return check


def accepts(check: Checker) -> str:
    """Plain-words description of the values ``check`` lets through."""
    return str(getattr(check, "accepts", ""))


def _num(x: float) -> str:
    return f"{x:.6g}"


def _fail(reason: str, where: str, what: str) -> typing.NoReturn:
    raise Rejected(reason, f"{where}: {what}")


def _nested(check: Checker, value: Any, where: str, sub: str) -> Any:
    """``check(value)`` inside container ``where``; the path is built only on failure."""
    try:
        return check(value, sub)
    except Rejected as r:
        raise Rejected(r.reason, f"{where}{'' if sub.startswith('[') else '.'}{r.detail}") from None


def _check_float(lo: float = -math.inf, hi: float = math.inf) -> Checker:
    def check(value: Any, where: str) -> float:
        if type(value) is float and lo <= value <= hi and math.isfinite(value):
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            _fail("wrong_type", where, f"expected a number, got {type(value).__name__}")
        x = float(value)
        if not math.isfinite(x):
            _fail("non_finite", where, repr(x))
        if not lo <= x <= hi:
            _fail("out_of_range", where, f"{x!r} outside [{lo:g}, {hi:g}]")
        return x

    _shape(check, "float", lo, hi)
    if math.isinf(lo) and math.isinf(hi):
        return _doc(check, "finite number")
    if math.isinf(hi):
        return _doc(check, f"number ≥ {_num(lo)}")
    return _doc(check, f"number in [{_num(lo)}, {_num(hi)}]")


def _check_int(lo: int = -MAX_INT, hi: int = MAX_INT) -> Checker:
    def check(value: Any, where: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail("wrong_type", where, f"expected an integer, got {type(value).__name__}")
        if not lo <= value <= hi:
            _fail("out_of_range", where, f"{value} outside [{lo}, {hi}]")
        return value

    _shape(check, "int", lo, hi)
    if lo == -MAX_INT and hi == MAX_INT:
        return _doc(check, "integer")
    if hi == MAX_INT:
        return _doc(check, f"integer ≥ {lo}")
    return _doc(check, f"integer in [{lo}, {hi}]")


def _check_str(allowed: tuple[str, ...] | None = None, reason: str = "bad_value") -> Checker:
    def check(value: Any, where: str) -> str:
        if not isinstance(value, str):
            _fail("wrong_type", where, f"expected a string, got {type(value).__name__}")
        if len(value) > MAX_STRING:
            _fail("out_of_range", where, f"string of {len(value)} characters")
        if allowed is not None and value not in allowed:
            _fail(reason, where, f"{value!r} not one of {', '.join(allowed)}")
        return value

    _shape(check, "str", allowed)
    if allowed is None:
        return _doc(check, f"string (≤ {MAX_STRING} characters)")
    return _doc(check, "one of " + ", ".join(f'"{a}"' for a in allowed))


def _check_tuple(items: tuple[Checker, ...] | None, each: Checker | None = None) -> Checker:
    """A fixed-length tuple (``items``) or a variable one (``each``), sent as an array."""

    def check(value: Any, where: str) -> tuple[Any, ...]:
        if not isinstance(value, list | tuple):
            _fail("wrong_type", where, f"expected an array, got {type(value).__name__}")
        if items is not None:
            if len(value) != len(items):
                _fail("wrong_type", where, f"expected {len(items)} items, got {len(value)}")
            pairs = enumerate(zip(items, value, strict=True))
            return tuple(_nested(c, v, where, f"[{i}]") for i, (c, v) in pairs)
        assert each is not None
        if len(value) > 64:
            _fail("out_of_range", where, f"array of {len(value)} items")
        return tuple(_nested(each, v, where, "[]") for v in value)

    _shape(check, "tuple", items, each)
    if items is not None:
        return _doc(check, "array [" + "; ".join(accepts(c) for c in items) + "]")
    return _doc(check, f"array (≤ 64) of {accepts(each)}")  # type: ignore[arg-type]


def _check_dict(
    value_check: Checker,
    keys: tuple[str, ...] | None = None,
    key_reason: str = "unknown_signal",
    max_items: int = 64,
) -> Checker:
    """A map with string keys (from ``keys`` when given) and checked values."""

    def check(value: Any, where: str) -> dict[str, Any]:
        if not isinstance(value, dict):
            _fail("wrong_type", where, f"expected a map, got {type(value).__name__}")
        if len(value) > max_items:
            _fail("out_of_range", where, f"map of {len(value)} items")
        out: dict[str, Any] = {}
        for k, v in value.items():
            if not isinstance(k, str):
                _fail("wrong_type", where, f"map key {k!r} is not a string")
            if keys is not None and k not in keys:
                _fail(key_reason, f"{where}.{k}", "unknown name")
            out[k] = _nested(value_check, v, where, k)
        return out

    _shape(check, "dict", value_check, keys, max_items)
    names = "string" if keys is None else "/".join(keys)
    return _doc(check, f"map {names} → {accepts(value_check)}")


@partial(_shape, kind="measurements")
@partial(_doc, text="map signal → number within 10 spans of its sensor range (see below)")
def _check_measurements(value: Any, where: str) -> dict[str, float]:
    """Per-signal readings: known names, finite, within :data:`MEASUREMENT_BOUNDS`."""
    if not isinstance(value, dict):
        _fail("wrong_type", where, f"expected a map, got {type(value).__name__}")
    if len(value) > 64:
        _fail("out_of_range", where, f"map of {len(value)} items")
    out: dict[str, float] = {}
    for k, v in value.items():
        bounds = MEASUREMENT_BOUNDS.get(k) if isinstance(k, str) else None
        if bounds is None:
            _fail("unknown_signal", f"{where}.{k}", "not a measured signal")
        # The common case inline (hot path: every sensor frame); the checker explains failures.
        if type(v) is float and bounds[0] <= v <= bounds[1]:
            out[k] = v
        else:
            out[k] = _nested(_check_float(*bounds), v, where, k)
    return out


@partial(
    _doc,
    text="free-form msgpack data: finite numbers, bounded size and depth; arrays decode as tuples",
)
def _check_any(value: Any, where: str, depth: int = 0) -> Any:
    """Free-form data (event details, fault specs): msgpack-native, finite, bounded."""
    if depth > MAX_DEPTH:
        _fail("out_of_range", where, "nested too deep")
    if value is None or isinstance(value, bool | int):
        if isinstance(value, int) and not isinstance(value, bool) and abs(value) > MAX_INT:
            _fail("out_of_range", where, f"integer {value}")
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            _fail("non_finite", where, repr(value))
        return value
    if isinstance(value, str):
        if len(value) > MAX_STRING:
            _fail("out_of_range", where, f"string of {len(value)} characters")
        return value
    if isinstance(value, bytes):
        if len(value) > MAX_STRING:
            _fail("out_of_range", where, f"{len(value)} bytes")
        return value
    if isinstance(value, list | tuple):
        if len(value) > 256:
            _fail("out_of_range", where, f"array of {len(value)} items")
        # Arrays come back as tuples (fixed records, as the nodes write them).
        return tuple(_check_any(v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value))
    if isinstance(value, dict):
        if len(value) > 256:
            _fail("out_of_range", where, f"map of {len(value)} items")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                _fail("wrong_type", where, f"map key {k!r} is not a string")
            out[k] = _check_any(v, f"{where}.{k}", depth + 1)
        return out
    _fail("wrong_type", where, f"unsupported {type(value).__name__}")


def _check_bool(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        _fail("wrong_type", where, f"expected true or false, got {type(value).__name__}")
    return value


def _check_request_id(value: Any, where: str) -> str:
    if not isinstance(value, str):
        _fail("wrong_type", where, f"expected a string, got {type(value).__name__}")
    if len(value) > MAX_REQUEST_ID:
        _fail("out_of_range", where, f"id of {len(value)} characters")
    return value


_doc(_check_bool, "true or false")
_doc(_check_request_id, f"string (≤ {MAX_REQUEST_ID} characters)")
_FINITE = _check_float()
_NON_NEG = _check_float(0.0)
_RESIDUAL = _check_float(0.0, RESIDUAL_MAX)
_KAPPA = _check_float(0.0, 1.0)
_WF = _check_float(*WF_BOUNDS)
_LANE = _check_str(LANES, "wrong_lane")
_MODE = _check_str(MODES)
_ROLE = _check_str(ROLES)
_SOURCE = _check_str(SOURCES)
_STATE = _check_str(SENSOR_STATES)
_COUNT = _check_int(0)

FIELD_RULES: Final[dict[tuple[str, str], Checker]] = {
    # envelope (every message type)
    ("*", "k"): _COUNT,
    ("*", "t"): _NON_NEG,
    ("*", "t_wall"): _NON_NEG,
    ("*", "src"): _check_str(),
    ("*", "v"): _doc(_check_int(), f"{SCHEMA_VERSION} (schema version; anything else is rejected)"),
    ("*", "epoch"): _COUNT,
    ("*", "mode"): _MODE,
    ("*", "role"): _ROLE,
    ("*", "lane"): _LANE,
    ("*", "limiter"): _check_str(),
    ("SensorFrame", "channel"): _check_int(min(CHANNELS), max(CHANNELS)),
    ("SensorFrame", "values"): _check_measurements,
    ("Actuator", "wf_demand"): _WF,
    ("Actuator", "wf_applied"): _WF,
    ("Actuator", "lane"): _check_str((*LANES, ""), "wrong_lane"),
    ("Actuator", "source"): _check_str(ACTUATOR_SOURCES),
    ("Truth", "values"): _check_dict(_FINITE, max_items=128),
    ("Truth", "health"): _check_dict(_check_float(*HEALTH_BOUNDS), HEALTH_PARAMS),
    ("Truth", "faults"): _doc(
        lambda v, w: list(_check_tuple(None, _check_any)(v, w)), "array of fault maps"
    ),
    ("LaneCommand", "wf_demand"): _WF,
    ("LaneStatus", "sources"): _check_dict(_SOURCE, SIGNALS),
    ("LaneStatus", "heartbeat"): _COUNT,
    ("LaneStatus", "fallbacks"): _check_dict(_check_str((*SOURCES, "hold")), SIGNALS),
    ("VirtualEstimate", "values"): _check_measurements,
    ("VirtualEstimate", "health"): _check_dict(_check_float(*HEALTH_BOUNDS), HEALTH_PARAMS),
    ("VirtualEstimate", "indices"): _check_dict(_check_float(*INDEX_BOUNDS), HEALTH_PARAMS),
    ("VirtualEstimate", "kappa"): _check_dict(_KAPPA, SIGNALS),
    ("VirtualEstimate", "status"): _check_str(VIRTUAL_STATUSES),
    ("Diagnosis", "r_cc"): _check_dict(_RESIDUAL, SIGNALS),
    ("Diagnosis", "r_a"): _check_dict(_check_tuple((_RESIDUAL, _RESIDUAL)), SIGNALS),
    ("Diagnosis", "state"): _check_dict(_check_tuple((_STATE, _STATE)), SIGNALS),
    ("Diagnosis", "extra"): _check_any,
    ("Assignment", "active_lane"): _LANE,
    ("Assignment", "sources"): _check_dict(
        _check_dict(_SOURCE, SIGNALS), LANES, key_reason="wrong_lane"
    ),
    ("Assignment", "kappa"): _check_dict(_KAPPA, SIGNALS),
    ("Assignment", "channels"): _check_dict(
        _check_tuple(None, _check_int(min(CHANNELS), max(CHANNELS))), SIGNALS
    ),
    ("Event", "kind"): _check_str(),
    ("Event", "detail"): _check_any,
    ("FaultRequest", "fault"): _check_any,
    ("LoadRequest", "load_frac"): _check_float(-10.0, 11.0),  # 10 spans around [0, 1]
    ("LoadRequest", "ramp_s"): _check_float(0.0, 1.0e6),
    ("ResetRequest", "what"): _check_str(("all", "sensors", "lanes", *SIGNALS)),
    ("ResetRequest", "channel"): _check_int(0, max(CHANNELS)),
    ("*", "id"): _check_request_id,
    ("RequestReply", "accepted"): _check_bool,
    ("RequestReply", "reason"): _check_str(("", *REASONS)),
    ("RequestReply", "event"): _check_any,
}
"""Plausibility rule per (message type, field); ``"*"`` applies to every type."""


def _generic(tp: Any) -> Checker:
    """A checker from the type hint alone, for fields without a specific rule."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is float:
        return _FINITE
    if tp is int:
        return _check_int()
    if tp is str:
        return _check_str()
    if tp is Any:
        return _check_any
    if origin is dict:
        return _check_dict(_generic(args[1]))
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return _check_tuple(None, _generic(args[0]))
        return _check_tuple(tuple(_generic(a) for a in args))
    if origin is list:
        inner = _generic(args[0])
        return _doc(
            lambda v, w: list(_check_tuple(None, inner)(v, w)), f"array of {accepts(inner)}"
        )
    raise TypeError(f"no codec rule for type {tp!r}")


@dataclass(frozen=True, slots=True)
class _Schema:
    cls: type[Envelope]
    checks: tuple[tuple[str, bool, Checker], ...]  # (field, required, checker)
    names: frozenset[str]


def _build_schema(cls: type[Envelope]) -> _Schema:
    hints = typing.get_type_hints(cls)
    checks = []
    for f in dataclasses.fields(cls):
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        rule = FIELD_RULES.get((cls.__name__, f.name)) or FIELD_RULES.get(("*", f.name))
        checks.append((f.name, required, rule or _generic(hints[f.name])))
    return _Schema(cls, tuple(checks), frozenset(n for n, _, _ in checks))


_SCHEMAS: Final = MappingProxyType({c: _build_schema(c) for c in m.MESSAGE_TYPES})
_ORDERED: Final = MappingProxyType(
    {c: tuple(f.name for f in dataclasses.fields(c)) for c in m.MESSAGE_TYPES}
)
_TO_MAP: Final = MappingProxyType({c: _build_to_map(names) for c, names in _ORDERED.items()})


# ---------------------------------------------------------------------------------------------
# Decoding


@dataclass(frozen=True, slots=True)
class KeyOrigin:
    """What the key a payload came on implies about its envelope (``None``: anything)."""

    src: str | None = None
    lane: str | None = None
    channel: int | None = None


def unpack(payload: bytes | bytearray | memoryview) -> dict[str, Any]:
    """msgpack bytes -> dict, or :class:`Rejected` (``too_large``, ``malformed``, ...)."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise Rejected("too_large", f"{len(payload)} bytes")
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise Rejected("malformed", type(exc).__name__) from None
    if not isinstance(obj, dict):
        raise Rejected("not_a_map", type(obj).__name__)
    return obj


def _from_map_checked(obj: dict[str, Any], cls: type[T], origin: KeyOrigin | None = None) -> T:
    """The reference validation: every rule in order, the first failure raised with its detail.

    The fast decoders below only ever accept what this accepts, and build the same message;
    whatever they are not sure of comes here, so every rejection is raised by this function.
    """
    schema: _Schema = _SCHEMAS[cls]
    v = obj.get("v")
    if isinstance(v, bool) or v != SCHEMA_VERSION:
        raise Rejected("wrong_version", f"v={v!r}, expected {SCHEMA_VERSION}")
    extra = [k for k in obj if k not in schema.names]
    if extra:
        raise Rejected("extra_field", ", ".join(map(str, extra[:5])))
    kwargs: dict[str, Any] = {}
    for name, required, check in schema.checks:
        if name not in obj:
            if required:
                raise Rejected("missing_field", name)
            continue
        kwargs[name] = check(obj[name], name)
    if origin is not None:
        if origin.src is not None and kwargs["src"] != origin.src:
            raise Rejected("wrong_src", f"src={kwargs['src']!r}, key expects {origin.src!r}")
        if origin.lane is not None and kwargs.get("lane") != origin.lane:
            raise Rejected("wrong_lane", f"lane={kwargs.get('lane')!r} on {origin.lane}'s key")
        if origin.channel is not None and kwargs.get("channel") != origin.channel:
            raise Rejected("wrong_channel", f"channel={kwargs.get('channel')!r}")
    return cls(**kwargs)


# ---------------------------------------------------------------------------------------------
# Fast decoders: one function per message type, generated once from the same checkers.
#
# Per call the reference path pays a Python call per field and per map entry, builds the
# error path strings it might need and constructs the frozen dataclass through its keyword
# __init__. A fast decoder is the same rules as straight-line code: exact-type tests and
# chained comparisons inline, loops only over maps and arrays, the dataclass filled through
# its slot descriptors. It never rejects: on anything unusual (a missing or optional field,
# an int where a float is due, a value out of range, ...) it returns None and the reference
# path decides, so reasons and details stay those of :func:`_from_map_checked`.

_FLOAT_MAX: Final = sys.float_info.max  # bounds clamped to it also reject inf and NaN


class _FastSource:
    """Source lines and constants of one generated decoder."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.env: dict[str, Any] = {}
        self._n = 0

    def const(self, value: Any) -> str:
        name = f"_c{len(self.env)}"
        self.env[name] = value
        return name

    def var(self, stem: str) -> str:
        self._n += 1
        return f"{stem}{self._n}"

    def add(self, indent: int, line: str) -> None:
        self.lines.append("    " * indent + line)

    def loop_body(self, check: Checker, src: str, indent: int, where: str) -> tuple[str, list[str]]:
        """:meth:`value` for the body of a loop: its result and its lines, not yet added."""
        mark = len(self.lines)
        result = self.value(check, src, indent, where)
        body = self.lines[mark:]
        del self.lines[mark:]
        return result, body

    def value(self, check: Checker, src: str, indent: int, where: str) -> str:
        """Emit the test of ``src`` against ``check``; returns the expression of its result.

        The result is ``src`` itself when the checker returns its input unchanged.
        """
        shape = getattr(check, "shape", None)
        kind = shape[0] if shape else None
        if kind == "float":
            lo, hi = self.const(max(-_FLOAT_MAX, shape[1])), self.const(min(_FLOAT_MAX, shape[2]))
            self.add(indent, f"if type({src}) is not float or not {lo} <= {src} <= {hi}:")
            self.add(indent + 1, "return None")
            return src
        if kind == "int":
            lo, hi = self.const(shape[1]), self.const(shape[2])
            self.add(indent, f"if type({src}) is not int or not {lo} <= {src} <= {hi}:")
            self.add(indent + 1, "return None")
            return src
        if kind == "str":
            if shape[1] is None:
                cond = f"len({src}) > {MAX_STRING}"
            else:
                cond = f"{src} not in {self.const(frozenset(shape[1]))}"
            self.add(indent, f"if type({src}) is not str or {cond}:")
            self.add(indent + 1, "return None")
            return src
        if kind == "measurements":
            bounds, k, v, b = (
                self.const(MEASUREMENT_BOUNDS),
                self.var("k"),
                self.var("v"),
                self.var("b"),
            )
            self.add(indent, f"if type({src}) is not dict or len({src}) > 64:")
            self.add(indent + 1, "return None")
            self.add(indent, f"for {k}, {v} in {src}.items():")
            self.add(indent + 1, f"{b} = {bounds}.get({k})")
            self.add(
                indent + 1,
                f"if {b} is None or type({v}) is not float or not {b}[0] <= {v} <= {b}[1]:",
            )
            self.add(indent + 2, "return None")
            return f"dict({src})"
        if kind == "dict":
            return self._dict(src, indent, where, *shape[1:])
        if kind == "tuple":
            return self._tuple(src, indent, where, *shape[1:])
        # Anything else (free-form data, ...): the checker itself; a Rejected means "defer".
        out = self.var("r")
        self.add(indent, f"{out} = {self.const(check)}({src}, {where!r})")
        return out

    def _dict(
        self, src: str, indent: int, where: str, each: Checker, keys: Any, max_items: int
    ) -> str:
        self.add(indent, f"if type({src}) is not dict or len({src}) > {max_items}:")
        self.add(indent + 1, "return None")
        if keys is not None:  # a set of strings: other keys, strings or not, defer
            self.add(indent, f"if not {src}.keys() <= {self.const(frozenset(keys))}:")
            self.add(indent + 1, "return None")
        k, v, out = self.var("k"), self.var("v"), self.var("d")
        result, body = self.loop_body(each, v, indent + 1, where)
        if result == v:  # values unchanged: test them, then copy the map
            if keys is None:
                self.add(indent, f"for {k}, {v} in {src}.items():")
                self.add(indent + 1, f"if type({k}) is not str:")
                self.add(indent + 2, "return None")
            else:
                self.add(indent, f"for {v} in {src}.values():")
            self.lines += body
            return f"dict({src})"
        self.add(indent, f"{out} = {{}}")
        self.add(indent, f"for {k}, {v} in {src}.items():")
        if keys is None:
            self.add(indent + 1, f"if type({k}) is not str:")
            self.add(indent + 2, "return None")
        self.lines += body
        self.add(indent + 1, f"{out}[{k}] = {result}")
        return out

    def _tuple(self, src: str, indent: int, where: str, items: Any, each: Checker | None) -> str:
        if items is not None:
            self.add(indent, f"if type({src}) is not list or len({src}) != {len(items)}:")
            self.add(indent + 1, "return None")
            parts = []
            for i, item in enumerate(items):
                e = self.var("e")
                self.add(indent, f"{e} = {src}[{i}]")
                parts.append(self.value(item, e, indent, where))
            return "(" + "".join(f"{p}, " for p in parts) + ")"
        assert each is not None
        self.add(indent, f"if type({src}) is not list or len({src}) > 64:")
        self.add(indent + 1, "return None")
        e = self.var("e")
        result, body = self.loop_body(each, e, indent + 1, where)
        if result != e:  # items that change (nested arrays): the checker builds them
            out = self.var("r")
            self.add(indent, f"{out} = {self.const(_check_tuple(None, each))}({src}, {where!r})")
            return out
        self.add(indent, f"for {e} in {src}:")
        self.lines += body
        return f"tuple({src})"


def _build_fast(cls: type[Envelope]) -> Callable[[dict[str, Any], KeyOrigin | None], Any]:
    """Generate the fast decoder of ``cls``: ``(map, origin) -> message``, or None to defer."""
    schema = _SCHEMAS[cls]
    src = _FastSource()
    names = [name for name, _, _ in schema.checks]
    assert all(n.isidentifier() for n in names), names
    src.add(1, f"if obj.keys() != {src.const(schema.names)}:  # optional fields absent: defer")
    src.add(2, "return None")
    src.add(1, "x = obj['v']")
    src.add(1, f"if type(x) is not int or x != {src.const(SCHEMA_VERSION)}:")
    src.add(2, "return None")
    results = {"v": "x"}  # the version test is stricter than the field's own
    for name, _, check in schema.checks:
        if name == "v":
            continue
        var = f"f_{name}"
        src.add(1, f"{var} = obj[{name!r}]")
        results[name] = src.value(check, var, 1, name)
    src.add(1, "if origin is not None:")
    for attr in ("src", "lane", "channel"):
        if attr in results:
            test = f"origin.{attr} is not None and {results[attr]} != origin.{attr}"
        else:  # the reference path rejects any expectation on a field the type lacks
            test = f"origin.{attr} is not None"
        src.add(2, f"if {test}:")
        src.add(3, "return None")
    slotted = all(isinstance(getattr(cls, n, None), MemberDescriptorType) for n in names)
    if slotted and not hasattr(cls, "__post_init__"):
        # What the frozen __init__ does, minus its argument handling: object.__new__, then
        # each slot set through its descriptor (frozen classes block only __setattr__).
        src.add(1, f"o = {src.const(object.__new__)}({src.const(cls)})")
        for name in names:
            src.add(1, f"{src.const(getattr(cls, name).__set__)}(o, {results[name]})")
        src.add(1, "return o")
    else:
        args = ", ".join(f"{n}={results[n]}" for n in names)
        src.add(1, f"return {src.const(cls)}({args})")
    text = "def fast(obj, origin):\n" + "\n".join(src.lines) + "\n"
    env = dict(src.env)
    exec(compile(text, f"<bus.codec fast decoder of {cls.__name__}>", "exec"), env)
    fast = env["fast"]
    fast.source = text
    return fast


_FAST: Final = MappingProxyType({c: _build_fast(c) for c in m.MESSAGE_TYPES})


def from_map(obj: dict[str, Any], cls: type[T], origin: KeyOrigin | None = None) -> T:
    """Validate a decoded map against the schema of ``cls`` and build the message."""
    fast = _FAST.get(cls)
    if fast is not None:
        try:
            msg = fast(obj, origin)
        except Exception:
            msg = None
        if msg is not None:
            return msg
    return _from_map_checked(obj, cls, origin)


def decode(
    payload: bytes | bytearray | memoryview, cls: type[T], origin: KeyOrigin | None = None
) -> T:
    """Bytes -> validated message of type ``cls``; raises :class:`Rejected` on anything bad."""
    return from_map(unpack(payload), cls, origin)


# ---------------------------------------------------------------------------------------------
# Ordering and counting (per node)


class Freshness:
    """Rejects frames older than the newest seen on a key, and assignment epochs that go back.

    Frames are tracked per ``(key, src)`` so that a key with two producers (events) works;
    equal frames pass (several events in one frame). Only :class:`bus.messages.Assignment`
    carries the epoch that is checked: an epoch lower than the newest assignment's is stale.
    """

    def __init__(self) -> None:
        self._frame: dict[tuple[str, str], int] = {}
        self._epoch = -1

    def admit(self, key: str, msg: Envelope) -> None:
        """Accept ``msg`` (and remember it) or raise ``Rejected('stale_frame'|'stale_epoch')``."""
        slot = (key, msg.src)
        newest = self._frame.get(slot, -1)
        if msg.k < newest:
            raise Rejected("stale_frame", f"frame {msg.k} after {newest}")
        if isinstance(msg, m.Assignment):
            if msg.epoch < self._epoch:
                raise Rejected("stale_epoch", f"epoch {msg.epoch} after {self._epoch}")
            self._epoch = msg.epoch
        self._frame[slot] = msg.k

    @property
    def epoch(self) -> int:
        """Newest assignment epoch admitted (-1 before the first)."""
        return self._epoch


class RejectCounter:
    """Counts rejections by reason and by key; safe to call from zenoh callbacks."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[tuple[str, str], int] = {}

    def count(self, reason: str, key: str, n: int = 1) -> None:
        with self._lock:
            self._counts[(reason, key)] = self._counts.get((reason, key), 0) + n

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())

    def by_reason(self) -> dict[str, int]:
        out: dict[str, int] = {}
        with self._lock:
            for (reason, _), n in self._counts.items():
                out[reason] = out.get(reason, 0) + n
        return dict(sorted(out.items()))

    def as_dict(self) -> dict[str, Any]:
        """``{"total": n, "by_reason": {reason: n}, "by_key": {key: {reason: n}}}``."""
        by_key: dict[str, dict[str, int]] = {}
        with self._lock:
            items = sorted(self._counts.items())
        for (reason, key), n in items:
            by_key.setdefault(key, {})[reason] = n
        return {"total": sum(n for _, n in items), "by_reason": self.by_reason(), "by_key": by_key}
