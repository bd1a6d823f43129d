"""The in-process rig: every node in one process, stepped in the frame order of
docs/architecture.md "One frame", each publication handed to a sink ``(key, msg) -> None``.

:func:`build_rig` composes the plant and its lanes (both by default), and the virtual sensor
and supervisor when asked for (``duallane run`` asks for the full rig unless ``--nodes``
names a part of it). Those two are *slots*: a callable that takes the :class:`RigFrame` built so
far and returns its node's output, so wiring a node in is a few lines in
:func:`_virtual_slot` / :func:`_supervisor_slot`. Without a supervisor the rig uses a fixed
assignment (lane A active, normal mode, own sources, epoch 0) that every node applies locally
and nobody publishes (as in a distributed run without a supervisor, so both give the same
stream).
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import msgspec
from msgspec import Struct

from bus.keys import Keys
from bus.messages import (
    Actuator,
    Assignment,
    Diagnosis,
    Envelope,
    Event,
    FaultRequest,
    LaneCommand,
    LaneStatus,
    LoadRequest,
    SensorFrame,
    Truth,
    VirtualEstimate,
)
from bus.signals import LANE_CHANNEL, LANES, SIGNALS
from deploy.nodes import make_node
from plant.node import Plant, PlantInputs
from plant.scenario import Scenario

Sink = Callable[[str, Envelope], None]


class RigFrame(Struct):
    """Everything published in one frame so far, plus the latest earlier messages (a struct:
    one is built every frame)."""

    k: int
    sensors: tuple[SensorFrame, SensorFrame]
    actuator: Actuator
    truth: Truth
    assignment: Assignment | None  # latest, frame <= k-1 (what lanes and plant act on)
    virtual_prev: VirtualEstimate | None  # latest, frame <= k-1 (what lanes see)
    requests: list[Any] = msgspec.field(default_factory=list)  # requests for the supervisor
    commands: dict[str, LaneCommand] = msgspec.field(default_factory=dict)
    statuses: dict[str, LaneStatus] = msgspec.field(default_factory=dict)
    virtual: VirtualEstimate | None = None  # frame k (what the supervisor sees)
    diagnosis: Diagnosis | None = None
    new_assignment: Assignment | None = None
    events: list[Event] = msgspec.field(default_factory=list)


LaneSlot = Callable[[RigFrame], tuple[LaneCommand, LaneStatus]]
VirtualSlot = Callable[[RigFrame], VirtualEstimate | None]
SupervisorSlot = Callable[[RigFrame], tuple[Diagnosis | None, Assignment | None, list[Event]]]


def fixed_assignment(t_wall: float = 0.0) -> Assignment:
    """Lane A active, normal mode, every lane on its own channel, epoch 0."""
    own = {s: "own" for s in SIGNALS}
    return Assignment(k=0, t=0.0, src="rig", t_wall=t_wall, epoch=0, active_lane="A",
                      mode="normal", sources={lane: dict(own) for lane in LANES},
                      kappa={s: 1.0 for s in SIGNALS}, channels={s: (1, 2) for s in SIGNALS})


class Rig:
    """Steps the nodes of one rig in frame order; see the module docstring."""

    def __init__(
        self,
        scenario: Scenario,
        plant: Plant,
        lanes: dict[str, LaneSlot],
        *,
        virtual: VirtualSlot | None = None,
        supervisor: SupervisorSlot | None = None,
        keys: Keys | None = None,
        sink: Sink | None = None,
    ) -> None:
        self.scenario = scenario
        self.plant = plant
        self.lanes = lanes
        self.virtual = virtual
        self.supervisor = supervisor
        self.keys = keys or Keys()
        k = self.keys
        # The keys a frame publishes on, formed once.
        self._sensor_keys = (k.sensors(1), k.sensors(2))
        self._lane_keys = {name: (k.lane_command(name), k.lane_status(name)) for name in lanes}
        self._actuator_key, self._truth_key, self._event_key = k.actuator, k.truth, k.event
        self._virtual_key, self._diagnosis_key = k.virtual, k.diagnosis
        self._assignment_key = k.assignment
        self.sink: Sink = sink or (lambda key, msg: None)
        self.assignment: Assignment | None = None if supervisor else fixed_assignment()
        self.virtual_estimate: VirtualEstimate | None = None
        self.commands: dict[str, LaneCommand | None] = {}
        self._plant_requests: list[FaultRequest | LoadRequest] = []
        self._other_requests: list[Any] = []
        self.frame: RigFrame | None = None

    @property
    def k(self) -> int:
        """Index of the next frame to run."""
        return 0 if self.frame is None else self.frame.k + 1

    def inject(self, request: Any) -> None:
        """Queue a request for the next frame: fault/load requests go to the plant, the rest
        (e.g. a supervisor reset) to the supervisor. Published on the bus as they are applied."""
        if isinstance(request, FaultRequest | LoadRequest):
            self._plant_requests.append(request)
        else:
            self._other_requests.append(request)

    def step(self) -> RigFrame:
        """Run one frame: plant, lanes, virtual sensor, supervisor."""
        keys, sink, event_key = self.keys, self.sink, self._event_key
        plant_requests, self._plant_requests = self._plant_requests, []
        other_requests, self._other_requests = self._other_requests, []
        for req in plant_requests:
            sink(keys.inject_load if isinstance(req, LoadRequest) else keys.inject_fault, req)
        # 1. plant, on the frame-(k-1) commands and assignment
        out = self.plant.step(PlantInputs(commands=self.commands, assignment=self.assignment,
                                          requests=plant_requests))
        fr = RigFrame(k=out.actuator.k, sensors=out.sensors, actuator=out.actuator,
                      truth=out.truth, assignment=self.assignment,
                      virtual_prev=self.virtual_estimate, requests=other_requests)
        sink(self._sensor_keys[0], out.sensors[0])
        sink(self._sensor_keys[1], out.sensors[1])
        sink(self._actuator_key, out.actuator)
        sink(self._truth_key, out.truth)
        for ev in out.events:
            sink(event_key, ev)
        fr.events.extend(out.events)
        # 2. lanes, on sensors(k), assignment and estimate of frame <= k-1
        for name, lane in self.lanes.items():
            cmd, status = lane(fr)
            fr.commands[name] = cmd
            fr.statuses[name] = status
            command_key, status_key = self._lane_keys[name]
            sink(command_key, cmd)
            sink(status_key, status)
        # 3. virtual sensor, on sensors(k), actuator(k), latest assignment
        if self.virtual is not None:
            fr.virtual = self.virtual(fr)
            if fr.virtual is not None:
                sink(self._virtual_key, fr.virtual)
                self.virtual_estimate = fr.virtual
        # 4. supervisor, on sensors(k), estimate(k), lane commands and status (k)
        if self.supervisor is not None:
            diagnosis, assignment, events = self.supervisor(fr)
            fr.diagnosis, fr.new_assignment = diagnosis, assignment
            if diagnosis is not None:
                sink(self._diagnosis_key, diagnosis)
            if assignment is not None:
                sink(self._assignment_key, assignment)
                self.assignment = assignment
            for ev in events:
                sink(event_key, ev)
            fr.events.extend(events)
        # 5. the plant's next step applies command(k) of the lane assignment(k) names
        self.commands = dict(fr.commands)
        self.frame = fr
        return fr

    def run(self, frames: int | None = None,
            progress: Callable[[int, int], None] | None = None) -> int:
        """Run ``frames`` frames (default: the whole scenario); ``progress(done, total)`` is
        called about every 10 % of the frames. Returns the number of frames run."""
        total = self.scenario.frames if frames is None else frames
        with rare_collections():
            for i in range(total):
                self.step()
                if progress is not None and _tenth(i + 1, total):
                    progress(i + 1, total)
        return total


YOUNG_THRESHOLD = 10_000
"""Allocations between the garbage collector's young-generation passes during a run (700 by
default): a frame makes and drops hundreds of small containers, almost none in cycles."""


@contextmanager
def rare_collections() -> Iterator[None]:
    """The garbage collector's passes made rare for a run: what exists before it (modules,
    the built rig) is frozen out of the full passes, which otherwise walk it all again, and the
    young generation is collected every :data:`YOUNG_THRESHOLD` allocations. Both are
    restored after (a freeze made by someone else is theirs to undo). No result depends on it
    (docs/performance.md, "Throughput", says what it saves)."""
    old = gc.get_threshold()
    ours = gc.get_freeze_count() == 0
    if ours:
        gc.freeze()
    gc.set_threshold(max(old[0], YOUNG_THRESHOLD), *old[1:])
    try:
        yield
    finally:
        gc.set_threshold(*old)
        if ours:
            gc.unfreeze()


# --------------------------------------------------------------------------------- factory


def build_rig(
    scenario: Scenario,
    *,
    with_virtual: bool = False,
    with_supervisor: bool = False,
    lanes: Sequence[str] = LANES,
    sink: Sink | None = None,
    keys: Keys | None = None,
    clock: Callable[[], float] = time.time,
) -> Rig:
    """The rig for ``scenario``: plant, ``lanes`` (default A and B), and optionally the
    virtual sensor and the supervisor (their slots are built by :func:`_virtual_slot` /
    :func:`_supervisor_slot`).
    """
    plant = make_node("plant", scenario, clock=clock).node
    slots = {name: _lane_slot(name, scenario) for name in LANES if name in lanes}
    virtual = _virtual_slot(scenario) if with_virtual else None
    supervisor = _supervisor_slot(scenario) if with_supervisor else None
    return Rig(scenario, plant, slots, virtual=virtual, supervisor=supervisor, keys=keys,
               sink=sink)


def _lane_slot(name: str, scenario: Scenario) -> LaneSlot:
    """Lane ``name`` on sensors(k), actuator(k), assignment and estimate of frame <= k-1."""
    b = make_node(f"lane_{name}", scenario)
    lane, make_inputs = b.node, b.make_inputs
    own_i = LANE_CHANNEL[name] - 1

    def step(fr: RigFrame) -> tuple[LaneCommand, LaneStatus]:
        out = lane.step(make_inputs(own=fr.sensors[own_i], other=fr.sensors[1 - own_i],
                                    virtual=fr.virtual_prev, assignment=fr.assignment,
                                    actuator=fr.actuator))
        return out.command, out.status

    return step


def _virtual_slot(scenario: Scenario) -> VirtualSlot:
    """The virtual sensor on sensors(k), actuator(k) and the assignment of frame <= k-1."""
    b = make_node("virtual_sensor", scenario)
    vs, make_inputs = b.node, b.make_inputs

    def step(fr: RigFrame) -> VirtualEstimate | None:
        return vs.step(make_inputs(sensors=fr.sensors, actuator=fr.actuator,
                                   assignment=fr.assignment))

    return step


def _supervisor_slot(scenario: Scenario) -> SupervisorSlot:
    """The supervisor on sensors(k), estimate(k), lane commands and status of frame k."""
    b = make_node("supervisor", scenario)
    sup, make_inputs = b.node, b.make_inputs

    def step(fr: RigFrame) -> tuple[Diagnosis | None, Assignment | None, list[Event]]:
        # The frame's maps as they are: nothing changes them after the lanes' step.
        out = sup.step(make_inputs(sensors=fr.sensors, virtual=fr.virtual,
                                   lane_commands=fr.commands, lane_status=fr.statuses,
                                   actuator=fr.actuator, requests=fr.requests))
        return out.diagnosis, out.assignment, out.events

    return step


def run_scenario(
    scenario: Scenario,
    sink: Sink,
    *,
    with_virtual: bool = False,
    with_supervisor: bool = False,
    lanes: Sequence[str] = LANES,
    requests: Sequence[tuple[int, Any]] = (),
    progress: Callable[[int, int], None] | None = None,
    keys: Keys | None = None,
) -> Rig:
    """Run the whole scenario in process; ``requests`` are ``(frame, request)`` injections."""
    rig = build_rig(scenario, with_virtual=with_virtual, with_supervisor=with_supervisor,
                    lanes=lanes, sink=sink, keys=keys)
    pending = sorted(requests, key=lambda r: r[0])
    total = scenario.frames
    i = 0
    with rare_collections():
        for k in range(total):
            while i < len(pending) and pending[i][0] <= k:
                rig.inject(pending[i][1])
                i += 1
            rig.step()
            if progress is not None and _tenth(k + 1, total):
                progress(k + 1, total)
    return rig


def _tenth(done: int, total: int) -> bool:
    """True when ``done`` frames first reach another tenth of ``total``."""
    return done * 10 // total != (done - 1) * 10 // total
