"""Message types exchanged by the nodes; the same types go on the bus (see docs/interfaces.md).

Every message carries the envelope: ``v`` schema version, ``k`` frame index, ``t`` simulated
time [s], ``src`` node id. Messages that belong to a frame also carry ``t_wall`` [s, epoch
wall clock]: when that frame's sensors were sampled, so latency can be measured end to end.
In ``inprocess`` mode ``t_wall`` is the wall clock too; it is never used by node logic, so
runs stay deterministic.

Per-signal maps are keyed by the names in :data:`bus.signals.SIGNALS`; per-lane maps by
``"A"``/``"B"``; per-channel pairs are ``(channel 1, channel 2)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

SCHEMA_VERSION = 1


@dataclass(frozen=True, slots=True, kw_only=True)
class Envelope:
    k: int
    t: float
    src: str
    t_wall: float = 0.0
    v: int = SCHEMA_VERSION


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorFrame(Envelope):
    """One hardware channel's readings for frame k (key ``plant/sensors/<channel>``)."""

    channel: int
    values: dict[str, float]


@dataclass(frozen=True, slots=True, kw_only=True)
class Actuator(Envelope):
    """Fuel flow the plant applied during frame k (key ``plant/actuator``).

    ``source`` says where it came from: ``"assigned"`` (the lane the assignment names),
    ``"other_lane"`` (fallback to the other lane's fresh command), ``"hold"`` (last good
    value, fail-fixed) or ``"shed"`` (safe minimum).
    """

    wf_demand: float  # kg/s, what the actuator was told
    wf_applied: float  # kg/s, actuator output after its lag
    lane: str  # "A", "B" or "" when no lane's command was used
    epoch: int  # assignment epoch the command was issued under
    source: str


@dataclass(frozen=True, slots=True, kw_only=True)
class Truth(Envelope):
    """True engine values and active faults (key ``plant/truth``); never read by control."""

    values: dict[str, float]  # true signals plus extra stations (t4, t45, p45, power_w, load_w)
    health: dict[str, float]  # true health multipliers
    faults: list[dict[str, Any]] = field(default_factory=list)  # active faults, as specified


@dataclass(frozen=True, slots=True, kw_only=True)
class LaneCommand(Envelope):
    """A lane's fuel demand for frame k (key ``lane/<A|B>/command``)."""

    lane: str
    wf_demand: float  # kg/s
    mode: str  # "normal" | "conservative"
    role: str  # "active" | "standby"
    epoch: int  # assignment epoch this lane last acted on
    limiter: str  # loop in charge: "speed", "ngg_max", "accel", "decel", "p3_max", "texh_max", ...


@dataclass(frozen=True, slots=True, kw_only=True)
class LaneStatus(Envelope):
    """Heartbeat of a lane (key ``lane/<A|B>/status``)."""

    lane: str
    role: str
    mode: str
    epoch: int
    sources: dict[str, str]  # signal -> "own" | "other" | "virtual"
    heartbeat: int  # increments every frame the lane computes
    limiter: str
    fallbacks: dict[str, str] = field(default_factory=dict)  # signal -> "other" | "virtual" |
    # "hold" for signals not on their assigned source (missing/invalid reading); empty = none


@dataclass(frozen=True, slots=True, kw_only=True)
class VirtualEstimate(Envelope):
    """Virtual signals and tuner state (key ``virtual/estimate``)."""

    values: dict[str, float]  # virtual measurement of every signal, sensor lag included
    health: dict[str, float]  # estimated health multipliers
    indices: dict[str, float]  # health indices I = 100*(h - 1) [%] (seed 1 eq. 33)
    kappa: dict[str, float]  # correction factor in use per signal (seed 1 eq. 28)
    status: str  # "init" | "tuning" | "frozen" | "degraded"


@dataclass(frozen=True, slots=True, kw_only=True)
class Diagnosis(Envelope):
    """Residuals and per-signal, per-channel state (key ``supervisor/diagnosis``)."""

    r_cc: dict[str, float]  # cross-check residual |z1 - z2| / sigma, per signal
    r_a: dict[str, tuple[float, float]]  # analytical residual per channel, normalised
    state: dict[str, tuple[str, str]]  # "ok" | "soft" | "hard" per channel
    extra: dict[str, Any] = field(default_factory=dict)  # e.g. coefficient diagnostics


@dataclass(frozen=True, slots=True, kw_only=True)
class Assignment(Envelope):
    """The supervisor's decision (key ``supervisor/assignment``); epoch rises with every change."""

    epoch: int
    active_lane: str  # "A" | "B"
    mode: str  # "normal" | "conservative"
    sources: dict[str, dict[str, str]]  # lane -> signal -> "own" | "other" | "virtual"
    kappa: dict[str, float]  # tuner correction factor per signal, 0..1
    channels: dict[str, tuple[int, ...]]  # signal -> hardware channels the tuner may use


@dataclass(frozen=True, slots=True, kw_only=True)
class Event(Envelope):
    """A discrete event (key ``supervisor/event``): fault injected, detected, confirmed, ..."""

    kind: str
    detail: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True, kw_only=True)
class FaultRequest(Envelope):
    """A fault to inject (key ``inject/fault``); ``fault`` has the scenario file's fault schema."""

    fault: dict[str, Any]
    id: str = ""  # the tool's request id: the same id twice is applied once, answered twice


@dataclass(frozen=True, slots=True, kw_only=True)
class LoadRequest(Envelope):
    """A load change (key ``inject/load``): target fraction of rated power, optional ramp."""

    load_frac: float
    ramp_s: float = 0.0
    id: str = ""  # the tool's request id: the same id twice is applied once, answered twice


@dataclass(frozen=True, slots=True, kw_only=True)
class ResetRequest(Envelope):
    """Ask the supervisor to clear latched faults (key ``inject/reset``).

    ``what``: ``"all"``, ``"sensors"``, ``"lanes"`` or one signal name; ``channel``: 1, 2 or
    0 for both. A latched fault is cleared only when its residuals are back in band; the
    answer is a ``reset_accepted`` / ``reset_rejected`` event.
    """

    what: str = "all"
    channel: int = 0
    id: str = ""  # the tool's request id: the same id twice is applied once, answered twice


@dataclass(frozen=True, slots=True, kw_only=True)
class RequestReply(Envelope):
    """The answer to a request sent with ``get`` on ``inject/*`` (the reply's payload).

    ``k``/``t``: the frame at which the node applied (or refused) the request; ``src``: the
    node that answered. ``event``: the event the request produced (``fault_injected``,
    ``load_change``, ``reset_accepted``; ``request_rejected`` / ``reset_rejected`` when the node
    refused it), an empty map when there is none (a fault that starts later, a request
    rejected before it reached the node).
    """

    id: str = ""  # the request's id, echoed ("" when it had none)
    accepted: bool  # true: the node carried the request out
    reason: str = ""  # "" when accepted, else a rejection reason (the table below)
    why: str = ""  # the rejection in words
    event: dict[str, Any] = field(default_factory=dict)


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
