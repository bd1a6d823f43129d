"""The supervisor's frame: what :meth:`supervisor.node.Supervisor.step` takes and returns."""

from __future__ import annotations

from typing import Any

import msgspec
from msgspec import Struct

from bus.codec import Invalid
from bus.messages import (
    Actuator,
    Assignment,
    Diagnosis,
    Event,
    LaneCommand,
    LaneStatus,
    SensorFrame,
    VirtualEstimate,
)
from bus.requests import Answer


class SupervisorInputs(Struct, frozen=True):
    """What the supervisor sees at frame k (the latest of each, None when nothing arrived).
    (A struct: one is built every frame.)"""

    sensors: tuple[SensorFrame | None, SensorFrame | None]
    virtual: VirtualEstimate | None = None
    # a frame whose command the edge rejected arrives as its verdict (bus.codec.Invalid)
    lane_commands: dict[str, LaneCommand | Invalid | None] = msgspec.field(default_factory=dict)
    lane_status: dict[str, LaneStatus | None] = msgspec.field(default_factory=dict)
    actuator: Actuator | None = None
    requests: list[Any] = msgspec.field(default_factory=list)  # ResetRequest; others ignored
    alive: dict[str, bool] | None = None
    """Liveliness of the other nodes (``lane_A`` ...) over zenoh; None in process. A token
    that was seen and is gone means the process died: a lane fault at once, without waiting
    for the command deadline (a hung process keeps its token: the deadlines catch that)."""
    now_wall: float | None = None
    """Wall-clock time at which the runner stepped the frame (realtime only; None in process
    and lockstep): how the host's own lateness is seen (supervisor/rig_timing.py)."""


class SupervisorOutputs(Struct, frozen=True):
    diagnosis: Diagnosis
    assignment: Assignment
    events: list[Event]
    answers: list[Answer] = msgspec.field(default_factory=list)  # one per request, in order
