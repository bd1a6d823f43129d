"""Message types exchanged by the nodes; the same types go on the bus (see docs/interfaces.md).

Every message is a frozen :class:`msgspec.Struct`. The types, ``Literal`` sets and
:class:`msgspec.Meta` bounds below are the contract: the codec (:mod:`bus.codec`) decodes
with them, and the JSON Schema and the field tables of docs/interfaces.md are generated from
them (:mod:`bus.contract`). What types cannot say (origin against key, free-form data) is
the codec's one post-check.

Every message carries the envelope: ``v`` schema version, ``k`` frame index, ``t`` simulated
time [s], ``src`` node id. Messages that belong to a frame also carry ``t_wall`` [s, epoch
wall clock]: when that frame's sensors were sampled, so latency can be measured end to end.
In ``inprocess`` mode ``t_wall`` is the wall clock too; it is never used by node logic, so
runs stay deterministic.

Per-signal values are structs with one field per signal of :data:`bus.signals.SIGNALS`
(absent fields are :data:`msgspec.UNSET` and are not sent); they read like the maps they
are on the wire (``v["p3"]``, ``v.get``, ``in``, ``items()``, ``len``), and a constructor
given a plain dict for one of them converts it; they are built by name or by position in
field order (``Measurements(*row)``, SIGNALS first). Per-lane maps are keyed by ``"A"``/``"B"``;
per-channel pairs are ``(channel 1, channel 2)``.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Annotated, Any, Final, Literal

from msgspec import UNSET, Meta, Struct, UnsetType, defstruct, field
from msgspec.structs import force_setattr

from bus.signals import (
    SIGNAL_SPECS,
    SIGNALS,
    HealthParam,
    Lane,
    Mode,
    Role,
    SensorState,
    SignalName,
    Source,
)

SCHEMA_VERSION: Final = 1
MAX_REQUEST_ID: Final = 64
"""Longest request ``id`` (characters): the node remembers recent ids, so they stay short."""

RejectReason = Literal[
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
]
"""Every rejection reason (``bus.codec.REASONS``, docs/interfaces.md "Rejection reasons")."""
MAX_STRING: Final = 1024
MAX_INT: Final = 2**53
"""Integers beyond this do not survive a round trip through float-based tools."""
FLOAT_MAX: Final = 1.7976931348623157e308
"""Largest finite float: a bound of ±FLOAT_MAX lets every number through but NaN and inf."""

# Measurements a frame may carry besides the redundant SIGNALS: (unit, plausible min, max).
EXTRA_MEASUREMENTS: Final = {
    "t0": ("K", 200.0, 350.0),
    "p0": ("Pa", 5.0e4, 1.2e5),
    "pe": ("W", 0.0, 3.0e7),
    "t4": ("K", 200.0, 2000.0),
    "t45": ("K", 200.0, 1600.0),
    "p45": ("Pa", 0.0, 1.0e6),
    "lvdt": ("1", 0.0, 1.0),
    "coil": ("mA", -50.0, 50.0),
}
"""Non-redundant measurements (docs/architecture.md "Sensor frames"), extra stations, and each
channel's own actuator loop readings: ``lvdt`` the fuel valve position on that channel's LVDT
(fraction of stroke), ``coil`` that lane's torque-motor coil current (plant/actuator.py)."""


def _bounds(lo: float, hi: float) -> tuple[float, float]:
    """Plausibility bound: ten spans beyond the calibrated range on either side."""
    span = hi - lo
    return lo - 10.0 * span, hi + 10.0 * span


MEASUREMENT_BOUNDS: Final[dict[str, tuple[float, float]]] = {
    **{n: _bounds(s.range_min, s.range_max) for n, s in SIGNAL_SPECS.items()},
    **{n: _bounds(lo, hi) for n, (_, lo, hi) in EXTRA_MEASUREMENTS.items()},
}
"""Values beyond these are not a sensor fault but garbage on the bus."""

HEALTH_BOUNDS: Final = (0.0, 10.0)
INDEX_BOUNDS: Final = (-100.0, 900.0)  # I = 100*(h - 1) over HEALTH_BOUNDS
RESIDUAL_MAX: Final = 1.0e9
WF_COMMAND_MAX_KGPS: Final = 2.0
"""The fuel system's command limit [kg/s]: a lane command outside [0, this] is not a command
but garbage, rejected by the codec (the valve's own, lower position limit then clamps what
it is told, plant/actuator.py)."""

# Field types: the bounds every decoded value is checked against (NaN and inf fail them all).
Finite = Annotated[float, Meta(ge=-FLOAT_MAX, le=FLOAT_MAX)]
NonNeg = Annotated[float, Meta(ge=0.0, le=FLOAT_MAX)]
Count = Annotated[int, Meta(ge=0, le=MAX_INT)]
Text = Annotated[str, Meta(max_length=MAX_STRING)]
Kappa = Annotated[float, Meta(ge=0.0, le=1.0)]
Residual = Annotated[float, Meta(ge=0.0, le=RESIDUAL_MAX)]
Health = Annotated[float, Meta(ge=HEALTH_BOUNDS[0], le=HEALTH_BOUNDS[1])]
HealthIndex = Annotated[float, Meta(ge=INDEX_BOUNDS[0], le=INDEX_BOUNDS[1])]
FuelFlow = Annotated[float, Meta(ge=MEASUREMENT_BOUNDS["wf"][0], le=MEASUREMENT_BOUNDS["wf"][1])]
FuelCommand = Annotated[float, Meta(ge=0.0, le=WF_COMMAND_MAX_KGPS)]
ChannelNo = Annotated[int, Meta(ge=1, le=2)]
Fallback = Literal["other", "virtual", "hold"]
ActuatorSource = Literal["trim", "assigned", "other_lane", "hold", "shed"]
VirtualStatus = Literal["init", "tuning", "frozen", "degraded"]
ResetWhat = Literal["all", "sensors", "lanes", SignalName]
FreeForm = Annotated[dict[str, Any], Meta(max_length=256)]
RequestId = Annotated[str, Meta(max_length=MAX_REQUEST_ID)]
TrueValues = Annotated[dict[Text, Finite], Meta(max_length=128)]
FaultList = Annotated[list[FreeForm], Meta(max_length=64)]


def _reading(name: str) -> Any:
    """The type of one measurement: a number within its plausibility bound."""
    lo, hi = MEASUREMENT_BOUNDS[name]
    return Annotated[float, Meta(ge=lo, le=hi)]


class PerSignal(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of the per-signal structs: read access like the map they are on the wire.

    Fields that are :data:`msgspec.UNSET` are absent: not a key, not sent.
    """

    def __getitem__(self, name: str) -> Any:
        value = getattr(self, name, UNSET) if isinstance(name, str) else UNSET
        if value is UNSET:
            raise KeyError(name)
        return value

    def get(self, name: str, default: Any = None) -> Any:
        try:  # the hot path: nodes read their signals with it, by name
            value = getattr(self, name)
        except (AttributeError, TypeError):  # not a field; not a string
            return default
        return default if value is UNSET else value

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and getattr(self, name, UNSET) is not UNSET

    def keys(self) -> list[str]:
        return [n for n in self.__struct_fields__ if getattr(self, n) is not UNSET]

    def values(self) -> list[Any]:
        return [v for n in self.__struct_fields__ if (v := getattr(self, n)) is not UNSET]

    def items(self) -> list[tuple[str, Any]]:
        return [(n, v) for n in self.__struct_fields__ if (v := getattr(self, n)) is not UNSET]

    def __iter__(self) -> Iterator[str]:
        return iter(self.keys())

    def __len__(self) -> int:
        return sum(getattr(self, n) is not UNSET for n in self.__struct_fields__)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, dict):  # equal to the map it stands for
            return dict(self.items()) == other
        return Struct.__eq__(self, other)

    __hash__ = Struct.__hash__


Mapping.register(PerSignal)  # isinstance(x, Mapping) holds, as it did for the dicts


def _per_signal(name: str, doc: str, types: Mapping[str, Any]) -> type[PerSignal]:
    """A per-signal struct ``name``: one optional field per key of ``types``, of that type.

    Values may also be given by position, in field order (``Measurements(*row)``): a node
    that forms a frame's readings in that order builds the struct without a map first."""
    cls = defstruct(
        name,
        [(signal, kind | UnsetType, UNSET) for signal, kind in types.items()],
        bases=(PerSignal,),
        module=__name__,
        frozen=True,
        kw_only=False,
        forbid_unknown_fields=True,
    )
    cls.__doc__ = doc
    return cls


def _each(kind: Any) -> dict[str, Any]:
    return dict.fromkeys(SIGNALS, kind)


ResidualPair = tuple[Residual, Residual]
StatePair = tuple[SensorState, SensorState]
Channels = Annotated[tuple[ChannelNo, ...], Meta(max_length=64)]

Measurements = _per_signal(
    "Measurements",
    "Readings per signal, each within ten spans of its sensor range (SIGNAL_SPECS).",
    {name: _reading(name) for name in (*SIGNALS, *EXTRA_MEASUREMENTS)},
)
SignalSources = _per_signal(
    "SignalSources",
    "Where each signal is read from: ``own`` channel, the ``other`` lane's, ``virtual``.",
    _each(Source),
)
SignalFallbacks = _per_signal(
    "SignalFallbacks",
    "Signals not on their assigned source, and what is used instead.",
    _each(Fallback),
)
SignalKappa = _per_signal(
    "SignalKappa", "Tuner correction factor per signal, 0..1 (seed 1 eq. 28).", _each(Kappa)
)
SignalResiduals = _per_signal(
    "SignalResiduals", "A normalised residual per signal.", _each(Residual)
)
SignalResidualPairs = _per_signal(
    "SignalResidualPairs",
    "A normalised residual per signal and channel, (channel 1, channel 2).",
    _each(ResidualPair),
)
SignalStates = _per_signal(
    "SignalStates",
    "Sensor state per signal and channel, (channel 1, channel 2).",
    _each(StatePair),
)
SignalChannels = _per_signal(
    "SignalChannels", "Hardware channels the tuner may use, per signal.", _each(Channels)
)


def _convert(msg: Struct, name: str, cls: type[PerSignal]) -> None:
    """A plain dict given to a constructor becomes the struct ``cls`` (as built, unchecked:
    the decoder checks what comes from outside). Every ``__post_init__`` below does this for
    its per-signal fields; decoded messages pay one type test per field."""
    value = getattr(msg, name)
    if type(value) is dict:
        force_setattr(msg, name, cls(**value))


class Envelope(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Fields every message carries (docs/interfaces.md "Envelope")."""

    # Declared first so that encoded messages start with it (the codec's version check).
    v: Literal[1] = SCHEMA_VERSION
    k: Count
    t: NonNeg
    src: Text
    t_wall: NonNeg = 0.0


class SensorFrame(Envelope, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One hardware channel's readings for frame k (key ``plant/sensors/<channel>``)."""

    channel: ChannelNo
    values: Measurements

    def __post_init__(self) -> None:
        if type(self.values) is dict:  # the hot path (every frame, every reader): inline
            force_setattr(self, "values", Measurements(**self.values))


class Actuator(Envelope, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Fuel flow the plant applied during frame k (key ``plant/actuator``).

    ``source`` says where it came from: ``"assigned"`` (the lane the assignment names),
    ``"other_lane"`` (fallback to the other lane's fresh command), ``"hold"`` (last good
    value, fail-fixed), ``"shed"`` (safe minimum) or ``"trim"`` (the initial trim).
    """

    wf_demand: FuelFlow  # kg/s, what the actuator was told
    wf_applied: FuelFlow  # kg/s, actuator output after its lag
    lane: Literal["A", "B", ""]  # "" when no lane's command was used
    epoch: Count  # assignment epoch the command was issued under
    source: ActuatorSource


class Truth(Envelope, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """True engine values and active faults (key ``plant/truth``); never read by control."""

    values: TrueValues  # true signals plus extra stations (t4, t45, p45, power_w, load_w)
    health: dict[HealthParam, Health]  # true health multipliers
    faults: FaultList = field(default_factory=list)  # active faults, as specified
    surge_margin_pct: Finite | None = None  # compressor surge margin (PR_surge - PR) / PR x 100
    # at the operating point's corrected flow [%] (docs/engine.md "Surge line"); none: the
    # engine gives none (an FMU without it)
    surged: bool = False  # the compressor has crossed its surge line (margin <= 0) in this
    # run; latched (event `surge`)


class LaneCommand(Envelope, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A lane's fuel demand for frame k (key ``lane/<A|B>/command``)."""

    lane: Lane
    wf_demand: FuelCommand  # kg/s, within the fuel system's command limit
    mode: Mode
    role: Role
    epoch: Count  # assignment epoch this lane last acted on
    limiter: Text  # loop in charge: "speed", "ngg_max", "accel", "decel", "p3_max", ...


class LaneStatus(Envelope, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Heartbeat of a lane (key ``lane/<A|B>/status``)."""

    lane: Lane
    role: Role
    mode: Mode
    epoch: Count
    sources: SignalSources  # signal -> "own" | "other" | "virtual"
    heartbeat: Count  # increments every frame the lane computes
    limiter: Text
    fallbacks: SignalFallbacks = field(default_factory=SignalFallbacks)  # signal -> "other" |
    # "virtual" | "hold" for signals not on their assigned source (missing/invalid reading);
    # empty = none

    def __post_init__(self) -> None:
        if type(self.sources) is dict or type(self.fallbacks) is dict:  # one test a message
            _convert(self, "sources", SignalSources)
            _convert(self, "fallbacks", SignalFallbacks)


class VirtualEstimate(Envelope, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Virtual signals and tuner state (key ``virtual/estimate``)."""

    values: Measurements  # virtual measurement of every signal, sensor lag included
    health: dict[HealthParam, Health]  # estimated health multipliers
    indices: dict[HealthParam, HealthIndex]  # health indices I = 100*(h - 1) [%] (seed 1 eq. 33)
    kappa: SignalKappa  # correction factor in use per signal (seed 1 eq. 28)
    status: VirtualStatus
    surge_margin_pct: Finite | None = None  # the real-time model's compressor surge margin,
    # (PR_surge - PR) / PR x 100 [%]; none before the model is initialised

    def __post_init__(self) -> None:
        if type(self.values) is dict or type(self.kappa) is dict:  # one test a message
            _convert(self, "values", Measurements)
            _convert(self, "kappa", SignalKappa)


class Diagnosis(Envelope, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Residuals and per-signal, per-channel state (key ``supervisor/diagnosis``)."""

    r_cc: SignalResiduals  # cross-check residual |z1 - z2| / sigma, per signal
    r_a: SignalResidualPairs  # analytical residual per channel, normalised
    state: SignalStates  # "ok" | "soft" | "hard" per channel
    extra: FreeForm = field(default_factory=dict)  # e.g. coefficient diagnostics

    def __post_init__(self) -> None:
        if dict in (type(self.r_cc), type(self.r_a), type(self.state)):  # one test a message
            _convert(self, "r_cc", SignalResiduals)
            _convert(self, "r_a", SignalResidualPairs)
            _convert(self, "state", SignalStates)


class Assignment(Envelope, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The supervisor's decision (key ``supervisor/assignment``); epoch rises with every change."""

    epoch: Count
    active_lane: Lane
    mode: Mode
    sources: dict[Lane, SignalSources]  # lane -> signal -> "own" | "other" | "virtual"
    kappa: SignalKappa  # tuner correction factor per signal, 0..1
    channels: SignalChannels  # signal -> hardware channels the tuner may use
    reacquire: bool = False  # a component fault was called: the tuner re-acquires (larger Q)
    lvdt: dict[Lane, Source] = field(default_factory=dict)  # lane -> the valve position its
    # servo loop closes on: "own" LVDT channel (absent: own), the "other" lane's, "virtual"
    # (the valve model); set when an LVDT channel is isolated (plant/actuator.py)

    def __post_init__(self) -> None:
        _convert(self, "kappa", SignalKappa)
        _convert(self, "channels", SignalChannels)
        if any(type(s) is dict for s in self.sources.values()):
            force_setattr(
                self,
                "sources",
                {n: SignalSources(**s) if type(s) is dict else s for n, s in self.sources.items()},
            )


class Event(Envelope, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A discrete event (key ``supervisor/event``): fault injected, detected, confirmed, ..."""

    kind: Text
    detail: FreeForm = field(default_factory=dict)


class FaultRequest(Envelope, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A fault to inject (key ``inject/fault``); ``fault`` has the scenario file's fault schema."""

    fault: FreeForm
    id: RequestId = ""  # the tool's request id: the same id twice is applied once, answered twice


class LoadRequest(Envelope, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A load change (key ``inject/load``): target fraction of rated power, optional ramp."""

    load_frac: Annotated[float, Meta(ge=-10.0, le=11.0)]  # 10 spans around [0, 1]
    ramp_s: Annotated[float, Meta(ge=0.0, le=1.0e6)] = 0.0
    id: RequestId = ""  # the tool's request id: the same id twice is applied once, answered twice


class ResetRequest(Envelope, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Ask the supervisor to clear latched faults (key ``inject/reset``).

    ``what``: ``"all"``, ``"sensors"``, ``"lanes"`` or one signal name; ``channel``: 1, 2 or
    0 for both. A latched fault is cleared only when its residuals are back in band; the
    answer is a ``reset_accepted`` / ``reset_rejected`` event.
    """

    what: ResetWhat = "all"
    channel: Annotated[int, Meta(ge=0, le=2)] = 0
    id: RequestId = ""  # the tool's request id: the same id twice is applied once, answered twice


class RequestReply(Envelope, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The answer to a request sent with ``get`` on ``inject/*`` (the reply's payload).

    ``k``/``t``: the frame at which the node applied (or refused) the request; ``src``: the
    node that answered. ``event``: the event the request produced (``fault_injected``,
    ``load_change``, ``reset_accepted``; ``request_rejected`` / ``reset_rejected`` when the node
    refused it), an empty map when there is none (a fault that starts later, a request
    rejected before it reached the node). ``repeat``: the node knew the id (a retry, or the
    same request sent again), so it did not apply it again and this is the first answer.
    """

    id: RequestId = ""  # the request's id, echoed ("" when it had none)
    accepted: bool  # true: the node carried the request out
    reason: Literal["", RejectReason] = ""  # "" when accepted, else a rejection reason
    why: Text = ""  # the rejection in words
    event: FreeForm = field(default_factory=dict)
    # true: the id was known, so this is the first request's answer again (not applied again)
    repeat: bool = False


MESSAGE_TYPES: tuple[type[Envelope], ...] = (
    SensorFrame,
    Actuator,
    Truth,
    LaneCommand,
    LaneStatus,
    VirtualEstimate,
    Diagnosis,
    Assignment,
    Event,
    FaultRequest,
    LoadRequest,
    ResetRequest,
    RequestReply,
)
