"""The in-process rig: every node in one process, run by :class:`bus.graph.Scheduler` over
the rig's frame graph (:func:`bus.graph.rig_graph`, docs/architecture.md "One frame"), each
publication handed to a sink ``(key, msg) -> None``.

:func:`build_rig` composes the plant and its lanes (both by default), and the virtual sensor
and supervisor when asked for (``duallane run`` asks for the full rig unless ``--nodes``
names a part of it). Without a supervisor the rig uses a fixed assignment (lane A active,
normal mode, own sources, epoch 0) that every node applies locally and nobody publishes (as
in a distributed run without a supervisor, so both give the same stream).
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import msgspec
from msgspec import Struct

from bus.graph import NodeBinding, Scheduler, Sink, rig_graph
from bus.keys import Keys
from bus.messages import (
    Actuator,
    Assignment,
    Diagnosis,
    Event,
    FaultRequest,
    LaneCommand,
    LaneStatus,
    LoadRequest,
    SensorFrame,
    Truth,
    VirtualEstimate,
)
from bus.rig import PLANT, RESUMER, SUPERVISOR, VIRTUAL_SENSOR, lane_node
from bus.signals import LANES, SIGNALS
from deploy.rig.build import make_node
from plant.node import Plant
from plant.scenario import Scenario


class RigFrame(Struct):
    """Everything published in one frame, plus the latest earlier messages the lanes and the
    plant acted on (a struct: one is built every frame)."""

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


def fixed_assignment(t_wall: float = 0.0) -> Assignment:
    """Lane A active, normal mode, every lane on its own channel, epoch 0."""
    own = {s: "own" for s in SIGNALS}
    return Assignment(k=0, t=0.0, src="rig", t_wall=t_wall, epoch=0, active_lane="A",
                      mode="normal", sources={lane: dict(own) for lane in LANES},
                      kappa={s: 1.0 for s in SIGNALS}, channels={s: (1, 2) for s in SIGNALS})


class Rig:
    """Runs the rig's frame graph (:func:`bus.graph.rig_graph`) over ``nodes`` (node id ->
    :class:`NodeBinding`, replaceable between frames); see the module docstring."""

    def __init__(self, scenario: Scenario, nodes: dict[str, NodeBinding], *,
                 keys: Keys | None = None, sink: Sink | None = None) -> None:
        self.scenario = scenario
        self.keys = keys or Keys()
        self.sink: Sink = sink or (lambda key, msg: None)
        defaults = {} if RESUMER in nodes else {self.keys.assignment: fixed_assignment()}
        self.scheduler = Scheduler(rig_graph(self.keys), nodes, self.sink, defaults)
        self.nodes = self.scheduler.nodes
        self._lanes = tuple((x, lane_node(x)) for x in LANES if lane_node(x) in nodes)
        self._assignment_key, self._virtual_key = self.keys.assignment, self.keys.virtual
        self._plant_requests: list[FaultRequest | LoadRequest] = []
        self._other_requests: list[Any] = []
        self.frame: RigFrame | None = None  # the record of the latest frame run by step()

    @property
    def k(self) -> int:
        """Index of the next frame to run."""
        return self.scheduler.k

    @property
    def plant(self) -> Plant:
        return self.nodes[PLANT].node

    @property
    def assignment(self) -> Assignment | None:
        """The latest assignment (what the next frame's plant and lanes act on)."""
        latest = self.scheduler.latest(self._assignment_key)
        return self.scheduler.defaults.get(self._assignment_key) if latest is None else latest

    @assignment.setter
    def assignment(self, value: Assignment) -> None:
        """A stand-in for the supervisor: the assignment of a run without one."""
        self.scheduler.defaults[self._assignment_key] = value

    def inject(self, request: Any) -> None:
        """Queue a request for the next frame: fault/load requests go to the plant, the rest
        (e.g. a supervisor reset) to the supervisor. Published on the bus as they are applied."""
        if isinstance(request, FaultRequest | LoadRequest):
            self._plant_requests.append(request)
        else:
            self._other_requests.append(request)

    def _advance(self) -> tuple[dict[str, Any], list[Any]]:
        """Run one frame of the graph: each node's outputs, and the supervisor's requests."""
        plant_requests, self._plant_requests = self._plant_requests, []
        other_requests, self._other_requests = self._other_requests, []
        for req in plant_requests:
            keys = self.keys
            self.sink(keys.inject_load if isinstance(req, LoadRequest) else keys.inject_fault,
                      req)
        return (self.scheduler.step({PLANT: plant_requests, SUPERVISOR: other_requests}),
                other_requests)

    def step(self) -> RigFrame:
        """Run one frame (plant, lanes, virtual sensor, supervisor) and return its record."""
        assignment, virtual_prev = self.assignment, self.scheduler.latest(self._virtual_key)
        outs, requests = self._advance()
        p, sup = outs[PLANT], outs.get(SUPERVISOR)
        lanes = [(x, outs[n]) for x, n in self._lanes]
        fr = RigFrame(k=p.actuator.k, sensors=p.sensors, actuator=p.actuator, truth=p.truth,
                      assignment=assignment, virtual_prev=virtual_prev, requests=requests,
                      commands={x: o.command for x, o in lanes},
                      statuses={x: o.status for x, o in lanes},
                      virtual=outs.get("virtual_sensor"), events=list(p.events))
        for _, o in lanes:
            fr.events.extend(getattr(o, "events", ()))
        if sup is not None:
            fr.diagnosis, fr.new_assignment = sup.diagnosis, sup.assignment
            fr.events.extend(sup.events)
        self.frame = fr
        return fr

    def run(self, frames: int | None = None,
            progress: Callable[[int, int], None] | None = None,
            requests: Sequence[tuple[int, Any]] = ()) -> int:
        """Run ``frames`` frames (default: the whole scenario); ``requests`` are ``(frame,
        request)`` injections; ``progress(done, total)`` is called about every 1 % of the
        frames and after the last (:class:`deploy.progress.RunProgress` decides what to
        show). Returns the number of frames run."""
        total = self.scenario.frames if frames is None else frames
        pending = sorted(requests, key=lambda r: r[0])[::-1]  # popped from the end
        every = max(1, total // 100)
        with rare_collections():
            for i in range(total):
                while pending and pending[-1][0] <= self.k:
                    self.inject(pending.pop()[1])
                self._advance()  # the frame's record is the sink's
                if progress is not None and ((i + 1) % every == 0 or i + 1 == total):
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
    plant_fmu: Any = None,
) -> Rig:
    """The rig for ``scenario``: plant, ``lanes`` (default A and B), and optionally the
    virtual sensor and the supervisor, each built by :func:`deploy.rig.build.make_node`
    (``plant_fmu``: a :class:`plant.fmu.FmuPlant` as the plant's engine)."""
    names = [PLANT, *(lane_node(x) for x in LANES if x in lanes)]
    names += [VIRTUAL_SENSOR] * with_virtual + [SUPERVISOR] * with_supervisor
    nodes = {n: make_node(n, scenario, clock=clock, plant_fmu=plant_fmu) for n in names}
    return Rig(scenario, nodes, keys=keys, sink=sink)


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
    plant_fmu: Any = None,
) -> Rig:
    """Run the whole scenario in process; ``requests`` are ``(frame, request)`` injections."""
    rig = build_rig(scenario, with_virtual=with_virtual, with_supervisor=with_supervisor,
                    lanes=lanes, sink=sink, keys=keys, plant_fmu=plant_fmu)
    rig.run(progress=progress, requests=requests)
    return rig

