"""Wire format of the bus: msgpack maps with the envelope, validated on the way in.

Public API (stable; the launcher and outside tools rely on it)::

    from bus.codec import encode, decode, Rejected, RejectCounter, Freshness
    payload: bytes = encode(msg)          # msgpack map: envelope fields + message fields
    msg = decode(payload, SensorFrame)    # the message, or raises Rejected(reason, detail)
    msg = decode(payload, SensorFrame, origin=KeyOrigin(src="plant", channel=1))

Every message is one msgpack map whose keys are the field names of the message struct of
:mod:`bus.messages` (absent per-signal fields are left out); on zenoh it is put with the
encoding :data:`ENCODING`. Tuples travel as arrays and come back as tuples.

:func:`decode` never trusts its input. A typed msgspec decoder per message type checks
everything the types of :mod:`bus.messages` express (fields, types, ``Literal`` sets,
bounds, so NaN and inf too); one post-check (:func:`_post_check`) adds what they cannot:
that ``v`` was sent, the envelope against the key's origin, and free-form data (finite,
bounded, arrays as tuples). Every failure raises :class:`Rejected` with one of
:data:`REASONS` (docs/interfaces.md "Rejection reasons"):

- ``too_large``: payload over :data:`MAX_PAYLOAD_BYTES`;
- ``malformed``: not msgpack; ``not_a_map``: msgpack, but not a map;
- ``wrong_version``: ``v`` absent or not :data:`bus.messages.SCHEMA_VERSION`;
- ``missing_field`` / ``extra_field`` / ``wrong_type``: schema mismatch;
- ``non_finite``: NaN or infinity anywhere, nested maps included;
- ``out_of_range``: a value beyond its bound (negative frame, time or epoch, a signal more
  than 10 spans outside its sensor range, kappa outside [0, 1], oversize strings, maps,
  arrays or nesting);
- ``unknown_signal``: a per-signal map key that is not a known signal or health parameter;
- ``wrong_lane``: a lane name other than ``A``/``B`` (or one that does not match the key);
- ``bad_value``: an enumerated string (mode, role, source, state, ...) not in its set;
- ``wrong_src`` / ``wrong_channel``: the envelope does not match the key it came on.

The reason is read from the decoder's error (its message and the path of the field); the
detail is that message.

A rejected payload never reaches node logic as a message. On the keys whose readers ask for
it (the lane commands: :attr:`bus.graph.Input.verdicts`) the decoder's verdict does, in band:
an :class:`Invalid` for the frame the payload names (:func:`verdict`), standing where the
message would be, so a lane that sends garbage is told apart from one that sends nothing.

Ordering is checked by :class:`Freshness` (``stale_frame``, ``stale_epoch``), which keeps
per-key state and so lives in each node. :class:`RejectCounter` counts rejections by reason
and key; callers count, they never let :class:`Rejected` escape a zenoh callback.
"""

from __future__ import annotations

import math
import re
import threading
from dataclasses import dataclass
from typing import Any, Final, TypeVar, get_args

import msgpack
import msgspec
from msgspec.structs import force_setattr

from bus import messages as m
from bus.messages import MAX_INT, MAX_STRING, SCHEMA_VERSION, Envelope
from bus.messages import MAX_REQUEST_ID as MAX_REQUEST_ID  # re-exported for the tools

T = TypeVar("T", bound=Envelope)

ENCODING: Final = "application/msgpack"
MAX_PAYLOAD_BYTES: Final = 256 * 1024
"""Larger payloads are rejected unread (the biggest real message is a few kB)."""
MAX_DEPTH: Final = 8
MAX_ITEMS: Final = 256
"""Bounds of free-form data (event details, fault specs): nesting depth, items per level."""

REASONS: Final[tuple[str, ...]] = get_args(m.RejectReason)
"""Every rejection reason; ``overflow`` is counted by the runner when its queue is full,
``refused`` when a node would not carry out a well-formed request (``bus.requests``)."""

FREE_FORM: Final[dict[type[Envelope], tuple[str, ...]]] = {
    m.Truth: ("faults",),
    m.Diagnosis: ("extra",),
    m.Event: ("detail",),
    m.FaultRequest: ("fault",),
    m.RequestReply: ("event",),
}
"""Fields typed ``Any`` inside: the post-check walks them."""
LANE_FIELDS: Final = frozenset({"lane", "active_lane"})


class Rejected(Exception):
    """A payload that must not reach node logic; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason, self.detail = reason, detail
        super().__init__(f"{reason}: {detail}" if detail else reason)


@dataclass(frozen=True, slots=True)
class Invalid:
    """The edge's verdict on frame ``k`` of a key: its payload was rejected for ``reason``
    (one of :data:`REASONS`, ``detail`` the decoder's message). ``src``: the node the key
    belongs to. Handed to inputs that ask for verdicts in place of the message."""

    k: int
    src: str
    reason: str
    detail: str = ""


@dataclass(frozen=True, slots=True)
class KeyOrigin:
    """What the key a payload came on implies about its envelope (``None``: anything)."""

    src: str | None = None
    lane: str | None = None
    channel: int | None = None


# ---------------------------------------------------------------------------------------------
# Encoding


def encode(msg: Envelope) -> bytes:
    """Serialise one message as a msgpack map (tuples become arrays)."""
    return msgspec.msgpack.encode(msg)


def to_map(msg: Envelope) -> dict[str, Any]:
    """The message as plain msgpack-native data (field name -> value; arrays as lists)."""
    return msgspec.to_builtins(msg)


# ---------------------------------------------------------------------------------------------
# Decoding

_DECODERS: Final = {cls: msgspec.msgpack.Decoder(cls) for cls in m.MESSAGE_TYPES}
_V_KEY: Final = b"\xa1v"  # the key "v" as msgpack writes it (a fixstr of one byte)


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


def decode(
    payload: bytes | bytearray | memoryview, cls: type[T], origin: KeyOrigin | None = None
) -> T:
    """Bytes -> validated message of type ``cls``; raises :class:`Rejected` on anything bad."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise Rejected("too_large", f"{len(payload)} bytes")
    if type(payload) is not bytes:
        payload = bytes(payload)
    try:
        msg = _DECODERS[cls].decode(payload)
    except msgspec.ValidationError as exc:
        raise _reject(str(exc), payload) from None
    except msgspec.DecodeError as exc:
        raise Rejected("malformed", str(exc)) from None
    _post_check(msg, payload, origin)
    return msg


def verdict(payload: bytes | bytearray | memoryview, rejected: Rejected,
            origin: KeyOrigin | None = None, frames: int | None = None) -> Invalid | None:
    """The :class:`Invalid` for a rejected payload, or None when its frame cannot be read (not
    a msgpack map, ``k`` not an integer in ``[0, frames)``). ``src`` is the key's producer
    (``origin``), else the payload's ``src`` when it is a short string."""
    try:
        obj = unpack(payload)
    except Rejected:
        return None
    k = obj.get("k")
    if type(k) is not int or k < 0 or k > (MAX_INT if frames is None else frames - 1):
        return None
    src = origin.src if origin is not None else None
    if src is None:
        s = obj.get("src")
        src = s if isinstance(s, str) and len(s) <= MAX_STRING else ""
    return Invalid(k, src, rejected.reason, rejected.detail[:MAX_STRING])


def _post_check(msg: Envelope, payload: bytes, origin: KeyOrigin | None) -> None:
    """What the types cannot express: ``v`` present, origin against key, free-form data."""
    # The constructor defaults v, so the decoder does too; the wire must carry it. encode()
    # writes it first, right after the map header (messages have < 16 fields: one byte);
    # a map from another encoder is unpacked to look.
    if not payload.startswith(_V_KEY, 1) and "v" not in unpack(payload):
        raise Rejected("wrong_version", f"v missing, expected {SCHEMA_VERSION}")
    if origin is not None:
        if origin.src is not None and msg.src != origin.src:
            raise Rejected("wrong_src", f"src={msg.src!r}, key expects {origin.src!r}")
        if origin.lane is not None and getattr(msg, "lane", None) != origin.lane:
            raise Rejected(
                "wrong_lane", f"lane={getattr(msg, 'lane', None)!r} on {origin.lane}'s key"
            )
        if origin.channel is not None and getattr(msg, "channel", None) != origin.channel:
            raise Rejected("wrong_channel", f"channel={getattr(msg, 'channel', None)!r}")
    for name in FREE_FORM.get(type(msg), ()):
        value = getattr(msg, name)
        checked = _free_form(value, name, 0)
        # Arrays come back as tuples (fixed records, as the nodes write them); the list of
        # fault maps stays a list.
        force_setattr(msg, name, list(checked) if isinstance(value, list) else checked)


def _free_form(value: Any, where: str, depth: int) -> Any:
    """Free-form data: msgpack-native, finite, bounded in size and depth; arrays as tuples."""
    if depth > MAX_DEPTH:
        raise Rejected("out_of_range", f"{where}: nested too deep")
    if isinstance(value, float):
        if not math.isfinite(value):
            raise Rejected("non_finite", f"{where}: {value!r}")
        return value
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, int):
        if abs(value) > MAX_INT:
            raise Rejected("out_of_range", f"{where}: integer {value}")
        return value
    if isinstance(value, str | bytes):
        if len(value) > MAX_STRING:
            raise Rejected("out_of_range", f"{where}: {len(value)} characters or bytes")
        return value
    if isinstance(value, list):
        if len(value) > MAX_ITEMS:
            raise Rejected("out_of_range", f"{where}: array of {len(value)} items")
        return tuple(_free_form(v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value))
    if isinstance(value, dict):
        if len(value) > MAX_ITEMS:
            raise Rejected("out_of_range", f"{where}: map of {len(value)} items")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise Rejected("wrong_type", f"{where}: map key {k!r} is not a string")
            out[k] = _free_form(v, f"{where}.{k}", depth + 1)
        return out
    raise Rejected("wrong_type", f"{where}: unsupported {type(value).__name__}")


_BOUND: Final = re.compile(r"^Expected `\w+`( of length)? [<>]=")
_STEP: Final = re.compile(r"\.(\w+)|\[(\d+)\]|\[\.\.\.\]")


def _reject(error: str, payload: Any) -> Rejected:
    """The :class:`Rejected` for one msgspec validation error (its message and path)."""
    text, _, path = error.partition(" - at ")
    key_of = path.startswith("`key` in ")  # the error is about a map key
    path = path.removeprefix("`key` in ").strip("`")
    last = path.rsplit(".", 1)[-1]
    if path == "$.v":
        reason = "wrong_version"
    elif not path and text.startswith("Expected `object`"):
        reason = "not_a_map"
    elif text.startswith("Object missing required field"):
        reason = "missing_field"
    elif text.startswith("Object contains unknown field"):
        reason = "unknown_signal" if path else "extra_field"
    elif text.startswith("Invalid enum value"):
        if key_of:
            reason = "wrong_lane" if last == "sources" else "unknown_signal"
        else:
            reason = "wrong_lane" if last in LANE_FIELDS else "bad_value"
    elif _BOUND.match(text) or text.startswith("Integer value out of range"):
        reason = "non_finite" if _non_finite_at(payload, path) else "out_of_range"
    else:
        reason = "wrong_type"
    return Rejected(reason, error)


def _non_finite_at(payload: Any, path: str) -> bool:
    """Whether the value the error ``path`` names (``$.r_a.ngg[0]``) holds a NaN or inf."""
    try:
        node = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception:
        return False
    for name, index in (step.groups() for step in _STEP.finditer(path)):
        if name is not None and isinstance(node, dict) and name in node:
            node = node[name]
        elif index is not None and isinstance(node, list) and int(index) < len(node):
            node = node[int(index)]
        else:  # "[...]": some value of a map; look at all of them
            break
    return _has_non_finite(node)


def _has_non_finite(value: Any) -> bool:
    if isinstance(value, float):
        return not math.isfinite(value)
    if isinstance(value, dict):
        return any(_has_non_finite(v) for v in value.values())
    if isinstance(value, list):
        return any(_has_non_finite(v) for v in value)
    return False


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

    # copied and pickled with what holds it (an in-process rig forked or sent to a worker)
    def __getstate__(self) -> dict[tuple[str, str], int]:
        with self._lock:
            return dict(self._counts)

    def __setstate__(self, counts: dict[tuple[str, str], int]) -> None:
        self._lock = threading.Lock()
        self._counts = dict(counts)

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
