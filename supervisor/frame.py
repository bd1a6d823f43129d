"""The supervisor's frame: what :meth:`supervisor.node.Supervisor.step` takes and returns."""

from __future__ import annotations

import math
from operator import attrgetter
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
    PerSignal,
    SensorFrame,
    VirtualEstimate,
)
from bus.requests import Answer
from bus.signals import SIGNALS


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


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def number(x: Any, missing: float | None) -> float | None:
    """``x`` as a float when it is a finite number (not a bool), else ``missing``."""
    if type(x) is float:  # what the plant sends: the check of _finite in one test
        return x if math.isfinite(x) else missing
    return float(x) if _finite(x) else missing


_SIGNAL_FIELDS = attrgetter(*SIGNALS)


def readings(values: Any, missing: float | None) -> tuple[float | None, ...] | None:
    """Every signal of SIGNALS in a frame's values, each as :func:`number` reads it (None
    without values). A per-signal struct is read in one call (absent fields are UNSET, which
    :func:`number` turns into ``missing`` like an absent key)."""
    if values is None:
        return None
    raw = (_SIGNAL_FIELDS(values) if isinstance(values, PerSignal)
           else [values.get(s) for s in SIGNALS])
    # x - x == 0.0: a finite float, returned as it is (the float path of _number inline).
    return tuple([x if type(x) is float and x - x == 0.0 else number(x, missing)
                  for x in raw])
