"""Small test-only nodes that follow the node contract of docs/architecture.md.

Each output records which frames of its inputs it was computed from (in free-form string or
map fields), and the plant's state depends on the commands it applied, so a run over zenoh
equals the in-process reference only if every node saw exactly the same inputs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

from msgspec.structs import replace

from bus.codec import Invalid
from bus.graph import NodeBinding, Scheduler, rig_graph
from bus.keys import Keys
from bus.messages import (
    Actuator,
    Assignment,
    Diagnosis,
    Envelope,
    Event,
    LaneCommand,
    LaneStatus,
    SensorFrame,
    Truth,
    VirtualEstimate,
)
from bus.signals import LANES, SIGNALS

DT = 0.01


def _k(msg: Envelope | None) -> int:
    return -1 if msg is None else msg.k


@dataclass(frozen=True)
class PlantIn:
    commands: dict[str, LaneCommand | Invalid | None] = field(default_factory=dict)
    assignment: Assignment | None = None
    requests: list[Any] = field(default_factory=list)


@dataclass(frozen=True)
class PlantOut:
    sensors: tuple[SensorFrame, SensorFrame]
    actuator: Actuator
    truth: Truth
    events: list[Event]


class ToyPlant:
    def __init__(self) -> None:
        self.k = -1
        self.x = 100.0
        self.wf = 0.5
        self.requests_seen: list[Any] = []

    def step(self, inputs: PlantIn) -> PlantOut:
        self.k += 1
        k, t = self.k, self.k * DT
        a = inputs.assignment
        lane = a.active_lane if a is not None else "A"
        cmd = inputs.commands.get(lane)
        source = "assigned"
        if cmd is None or type(cmd) is Invalid or cmd.k != k - 1:
            lane, source = "", "hold"
        else:
            self.wf = cmd.wf_demand
        self.requests_seen.extend(inputs.requests)
        self.x += 0.05 * (self.wf * 400.0 - self.x)
        values = {
            "ngg": 9000.0 + self.x,
            "npt": 6000.0 + 0.5 * self.x,
            "p3": 1.2e6,
            "t3": 650.0,
            "texh": 780.0,
            "wf": self.wf,
            "t0": 288.15,
            "p0": 101325.0,
        }
        now = time.time()  # the sample time, as the real plant stamps it
        s1 = SensorFrame(k=k, t=t, src="plant", t_wall=now, channel=1, values=values)
        s2 = SensorFrame(
            k=k, t=t, src="plant", t_wall=now, channel=2,
            values={**values, "ngg": values["ngg"] + 1.0},
        )
        act = Actuator(
            k=k,
            t=t,
            src="plant",
            t_wall=now,
            wf_demand=self.wf,
            wf_applied=self.wf,
            lane=lane,
            epoch=a.epoch if a is not None else 0,
            source=source,
        )
        truth = Truth(k=k, t=t, src="plant", values={"x": self.x}, health={})
        events = [Event(k=k, t=t, src="plant", kind="tick")] if k % 10 == 0 else []
        events += [
            Event(k=k, t=t, src="plant", kind="request", detail={"n": 1}) for _ in inputs.requests
        ]
        return PlantOut((s1, s2), act, truth, events)


@dataclass(frozen=True)
class LaneIn:
    own: SensorFrame
    other: SensorFrame | None = None
    virtual: VirtualEstimate | None = None
    assignment: Assignment | None = None
    actuator: Actuator | None = None


@dataclass(frozen=True)
class LaneOut:
    command: LaneCommand
    status: LaneStatus


class ToyLane:
    def __init__(self, name: str) -> None:
        self.name = name
        self.beats = 0

    def step(self, i: LaneIn) -> LaneOut:
        k, t = i.own.k, i.own.t
        a = i.assignment
        v = i.virtual.values["ngg"] if i.virtual is not None else 9000.0
        wf = 0.5 + 0.2 * math.sin(0.05 * k) + 1e-5 * (i.own.values["ngg"] - v)
        wf = min(max(wf, 0.0), 2.0)
        role = "active" if (a.active_lane if a else "A") == self.name else "standby"
        seen = f"o{i.own.k}x{_k(i.other)}v{_k(i.virtual)}a{_k(a)}u{_k(i.actuator)}"
        epoch = a.epoch if a is not None else 0
        src = f"lane_{self.name}"
        self.beats += 1
        cmd = LaneCommand(
            k=k,
            t=t,
            src=src,
            t_wall=i.own.t_wall,
            lane=self.name,
            wf_demand=wf,
            mode="normal",
            role=role,
            epoch=epoch,
            limiter=seen,
        )
        st = LaneStatus(
            k=k,
            t=t,
            src=src,
            lane=self.name,
            role=role,
            mode="normal",
            epoch=epoch,
            sources={s: "own" for s in SIGNALS},
            heartbeat=self.beats,
            limiter=seen,
        )
        return LaneOut(cmd, st)


@dataclass(frozen=True)
class VirtualIn:
    sensors: tuple[SensorFrame | None, SensorFrame | None]
    actuator: Actuator | None = None
    assignment: Assignment | None = None


class ToyVirtual:
    def __init__(self) -> None:
        self.est = 9000.0

    def step(self, i: VirtualIn) -> VirtualEstimate:
        s1, s2 = i.sensors
        assert i.actuator is not None
        k, t = i.actuator.k, i.actuator.t
        if s1 is not None and s2 is not None:
            self.est += 0.3 * (0.5 * (s1.values["ngg"] + s2.values["ngg"]) - self.est)
        return VirtualEstimate(
            k=k,
            t=t,
            src="virtual_sensor",
            values={
                "ngg": self.est,
                "npt": 1000.0 + _k(i.assignment),
                "wf": i.actuator.wf_applied,
                "t3": 300.0 + _k(s1) % 500,
                "texh": 300.0 + _k(s2) % 500,
            },
            health={},
            indices={},
            kappa={s: 1.0 for s in SIGNALS},
            status="tuning",
        )


@dataclass(frozen=True)
class SupIn:
    sensors: tuple[SensorFrame | None, SensorFrame | None]
    virtual: VirtualEstimate | None = None
    lane_commands: dict[str, LaneCommand | Invalid | None] = field(default_factory=dict)
    lane_status: dict[str, LaneStatus | None] = field(default_factory=dict)
    actuator: Actuator | None = None
    requests: list[Any] = field(default_factory=list)


@dataclass(frozen=True)
class SupOut:
    diagnosis: Diagnosis
    assignment: Assignment
    events: list[Event]


class ToySupervisor:
    def __init__(self) -> None:
        # As the real supervisor: its first assignment is epoch 1, so the rogue's epoch-0
        # assignment is stale from the start (not only after the first switch).
        self.epoch = 1
        self.active = "A"

    def step(self, i: SupIn) -> SupOut:
        assert i.actuator is not None
        k, t = i.actuator.k, i.actuator.t
        events = []
        # Switch when the applied fuel crosses a level: depends on the whole loop's history.
        if k > 0 and k % 7 == 0 and i.actuator.wf_applied > 0.45:
            self.epoch += 1
            self.active = "B" if self.active == "A" else "A"
            events.append(
                Event(
                    k=k,
                    t=t,
                    src="supervisor",
                    kind="lane_switched",
                    detail={"to": self.active, "epoch": self.epoch},
                )
            )
        s1, s2 = i.sensors
        r = abs(s1.values["ngg"] - s2.values["ngg"]) if s1 and s2 else 0.0
        seen = {
            "v": _k(i.virtual),
            "s1": _k(s1),
            "s2": _k(s2),
            **{f"c{x}": _k(i.lane_commands.get(x)) for x in LANES},
            **{f"h{x}": _k(i.lane_status.get(x)) for x in LANES},
        }
        diag = Diagnosis(k=k, t=t, src="supervisor", r_cc={"ngg": r}, r_a={}, state={}, extra=seen)
        own = {s: "own" for s in SIGNALS}
        asg = Assignment(
            k=k,
            t=t,
            src="supervisor",
            epoch=self.epoch,
            active_lane=self.active,
            mode="normal",
            sources={x: dict(own) for x in LANES},
            kappa={s: 1.0 for s in SIGNALS},
            channels={s: (1, 2) for s in SIGNALS},
        )
        return SupOut(diag, asg, events)


def build(name: str) -> tuple[Any, type]:
    """``(node, inputs class)`` of toy node ``name``."""
    if name == "plant":
        return ToyPlant(), PlantIn
    if name.startswith("lane_"):
        return ToyLane(name[-1]), LaneIn
    if name == "virtual_sensor":
        return ToyVirtual(), VirtualIn
    return ToySupervisor(), SupIn


def reference_run(frames: int, nodes: tuple[str, ...], keys: Keys) -> list[tuple[str, Envelope]]:
    """The toy nodes run in process over the rig's frame graph (docs/architecture.md)."""
    out: list[tuple[str, Envelope]] = []
    bindings = {name: NodeBinding(*build(name)) for name in nodes}
    scheduler = Scheduler(rig_graph(keys), bindings, lambda key, msg: out.append((key, msg)))
    for _ in range(frames):
        scheduler.step()
    return out


def strip_wall(msg: Envelope) -> Envelope:
    return replace(msg, t_wall=0.0)
