"""The frame graph, declared once: for each node its inputs (key, frame offset, producer), its
outputs and its trigger (:func:`rig_graph`). Every mode runs it:

- ``inprocess``: :class:`Scheduler` steps the nodes in the graph's order over an in-memory
  transport and hands each publication to a sink;
- ``lockstep`` / ``realtime``: :mod:`bus.runner` subscribes a node to its inputs' keys,
  waits for :meth:`NodeSpec.needs` (lockstep) or its trigger (realtime), then reads its
  store by frame index.

Both read a node's inputs with the one :meth:`NodeSpec.assemble` (over a :class:`Source`:
the runner's store, the scheduler's in-memory frame) and publish with the same
:meth:`NodeSpec.publications`, so ``inprocess`` and ``lockstep`` hand every node the same
inputs by construction (``tests/bus/test_runner.py`` compares them message for message).
The rig's frame order (docs/architecture.md, "One frame"):

====================  =========================================================  =============
node                  frame k reads                                              trigger
====================  =========================================================  =============
plant                 commands(k-1) of both lanes, assignment(k-1)               (the clock)
lane X                own sensors(k), other sensors(k), actuator(k);             own sensors(k)
                      assignment(k-1), estimate(k-1)
virtual_sensor        sensors(k) 1 + 2, actuator(k); assignment(k-1)             actuator(k)
supervisor            sensors(k) 1 + 2, actuator(k), estimate(k), lane           actuator(k)
                      commands(k) and status(k)
====================  =========================================================  =============

"(k-1)" is the latest message of a frame <= k-1: in ``realtime`` the newest one the node has.
Lockstep waits only for inputs whose producer is in the run and alive.

Validation happens once, at the edge: over zenoh every payload is decoded against its key
(:func:`bus.codec.decode`); in process the nodes are the project's own code and are trusted,
except those bound ``checked`` (a stand-in for a broken process), whose publications go
through the same decoder. Inputs marked ``verdicts`` (the lane commands the plant and the
supervisor read) get the decoder's :class:`bus.codec.Invalid` for a frame whose payload was
rejected, in place of the message; every other input gets only valid messages.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Literal, Protocol

from bus.codec import Invalid, RejectCounter, Rejected, decode, encode, verdict
from bus.keys import Keys, KeySpec
from bus.messages import Envelope
from bus.signals import LANE_CHANNEL, LANES

CURRENT: Final = 0
"""Frame offset of an input of the frame being computed."""
PREVIOUS: Final = -1
"""Frame offset of an input taken from an earlier frame (assignment, estimate, commands)."""


@dataclass(frozen=True, slots=True)
class Input:
    """Field ``field`` of a node's inputs: the latest message on ``keys`` of a frame no later
    than ``k + offset``, made by ``producers`` (one per key). ``shape``: ``"one"`` key, a
    ``"tuple"`` of keys, or a ``"map"`` ``names[i] -> keys[i]``. ``exact``: the message of
    frame k itself (the trigger). ``verdicts``: a frame whose payload the edge rejected
    arrives as its :class:`bus.codec.Invalid` (else nothing arrives for it); every input
    reading a key asks the same."""

    field: str
    keys: tuple[str, ...]
    producers: tuple[str, ...]
    offset: int = CURRENT
    shape: Literal["one", "tuple", "map"] = "one"
    names: tuple[str, ...] = ()
    exact: bool = False
    verdicts: bool = False


_ONE, _TUPLE, _MAP, _EXACT = range(4)
_SHAPES: Final = {"one": _ONE, "tuple": _TUPLE, "map": _MAP}


@dataclass(frozen=True, slots=True)
class Output:
    """Attribute ``attr`` of a node's outputs (``""``: the outputs themselves; ``index``: an
    element of a tuple; ``many``: a list of messages) goes to ``key``. ``first``: put before
    the others over zenoh (what the next node waits for)."""

    attr: str
    key: str
    index: int = -1
    many: bool = False
    first: bool = False


@dataclass(frozen=True, slots=True)
class Need:
    """Input ``key`` of frame ``k + offset``, awaited only when ``node`` is in the run."""

    key: str
    offset: int
    node: str


class Source(Protocol):
    """What :meth:`NodeSpec.assemble` reads from: ``bus.runner.Store`` over zenoh, the
    in-memory transport of :class:`Scheduler` in process."""

    def reader(self, at_most: int) -> Callable[[str], Envelope | Invalid | None]:
        """``key ->`` the message of the highest frame on ``key`` no higher than ``at_most``
        (None: none yet). Asked once per frame offset and frame, so its calls are cheap."""
        ...


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: its inputs, outputs, trigger and request keys (the requests
    arrive in the inputs' ``requests`` field)."""

    node: str
    inputs: tuple[Input, ...]
    outputs: tuple[Output, ...]
    trigger: str | None = None
    request_keys: tuple[str, ...] = ()
    subscriptions: tuple[str, ...] = field(init=False)
    verdict_keys: frozenset[str] = field(init=False)
    need_list: tuple[Need, ...] = field(init=False)
    put_order: tuple[Output, ...] = field(init=False)
    _plan: tuple[tuple[Any, ...], ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        subs = dict.fromkeys(key for i in self.inputs for key in i.keys)
        needs = tuple(Need(key, i.offset, p) for i in self.inputs
                      for key, p in zip(i.keys, i.producers, strict=True) if key != self.trigger)
        order = sorted(self.outputs, key=lambda o: not o.first)
        object.__setattr__(self, "subscriptions", tuple(subs))
        object.__setattr__(self, "verdict_keys",
                           frozenset(key for i in self.inputs if i.verdicts for key in i.keys))
        object.__setattr__(self, "need_list", needs)
        object.__setattr__(self, "put_order", tuple(order))
        # grouped by frame offset, one Source.reader each; the trigger is of frame k itself
        plan: dict[int, list[tuple[Any, ...]]] = {}
        for i in self.inputs:
            plan.setdefault(CURRENT if i.exact else i.offset, []).append(
                (i.field, _EXACT if i.exact else _SHAPES[i.shape], i.keys,
                 tuple(zip(i.names, i.keys, strict=True)) if i.shape == "map" else ()))
        object.__setattr__(self, "_plan", tuple((o, tuple(e)) for o, e in plan.items()))

    def needs(self, k: int, present: Iterable[str]) -> list[tuple[str, int]]:
        """``(key, frame)`` pairs frame k waits for, given the nodes in the run and alive."""
        alive = set(present)
        return [(n.key, k + n.offset) for n in self.need_list
                if n.node in alive and k + n.offset >= 0]

    def assemble(self, store: Source, k: int, lockstep: bool, requests: Sequence[Any],
                 defaults: Mapping[str, Envelope]) -> dict[str, Any]:
        """Keyword arguments of the node's inputs for frame k. ``lockstep``: the frame
        offsets hold (realtime: the newest of everything). ``defaults``: a single-key input's
        message when none arrived (the fixed assignment of a run without a supervisor)."""
        kw: dict[str, Any] = {}
        for offset, inputs in self._plan:
            get = store.reader(k + offset if lockstep else k)
            for name, shape, keys, names in inputs:
                if shape == _ONE:
                    v = get(keys[0])
                    kw[name] = defaults.get(keys[0]) if v is None else v
                elif shape == _EXACT:
                    v = get(keys[0])
                    kw[name] = v if v is not None and v.k == k else None
                elif shape == _TUPLE:
                    kw[name] = tuple([get(key) for key in keys])
                else:
                    kw[name] = {n: get(key) for n, key in names}
        if self.request_keys:
            kw["requests"] = list(requests)
        return kw

    def publications(self, outputs: Any, order: Sequence[Output] | None = None
                     ) -> Iterator[tuple[str, Envelope]]:
        """``(key, message)`` for every message in ``outputs``, in ``order`` (default: the
        declared order, the in-process one; ``put_order`` over zenoh)."""
        for o in self.outputs if order is None else order:
            v = getattr(outputs, o.attr, None) if o.attr else outputs
            if v is None:
                continue
            if o.many:
                for e in v:
                    yield o.key, e
            else:
                yield o.key, (v[o.index] if o.index >= 0 else v)


@dataclass(frozen=True)
class FrameGraph:
    """Nodes in frame order: every current-frame input is made by an earlier node. ``keys``:
    the rig's keys (the decoder's origin of each, for checked nodes in process)."""

    nodes: tuple[NodeSpec, ...]
    keys: Keys = field(default_factory=Keys)

    def __post_init__(self) -> None:
        seen: set[str] = set()
        wants: dict[str, bool] = {}
        for spec in self.nodes:
            for i in spec.inputs:
                late = [p for p in i.producers if i.offset == CURRENT and p not in seen]
                if late:
                    raise ValueError(f"{spec.node}.{i.field}: produced later in the frame by "
                                     f"{', '.join(late)}")
                for key in i.keys:
                    # in process one newest message per key serves every reader
                    if wants.setdefault(key, i.verdicts) != i.verdicts:
                        raise ValueError(f"{spec.node}.{i.field}: {key} is read with and "
                                         "without verdicts")
            seen.add(spec.node)

    def verdict_keys(self) -> frozenset[str]:
        """The keys whose readers get verdicts."""
        return frozenset().union(*(s.verdict_keys for s in self.nodes))

    def node(self, name: str) -> NodeSpec:
        for spec in self.nodes:
            if spec.node == name:
                return spec
        known = ", ".join(s.node for s in self.nodes)
        raise ValueError(f"unknown node {name!r}; expected one of {known}")


def rig_graph(keys: Keys | None = None) -> FrameGraph:
    """The rig's frame graph (the table of the module docstring)."""
    k = keys or Keys()
    s12, sensors = (k.sensors(1), k.sensors(2)), ("plant", "plant")
    lane_ids = tuple(f"lane_{x}" for x in LANES)
    cmd = tuple(k.lane_command(x) for x in LANES)
    status = tuple(k.lane_status(x) for x in LANES)
    actuator = Input("actuator", (k.actuator,), ("plant",))
    assignment = Input("assignment", (k.assignment,), ("supervisor",), PREVIOUS)

    def lane(x: str) -> NodeSpec:
        own, other = k.sensors(LANE_CHANNEL[x]), k.sensors(3 - LANE_CHANNEL[x])
        return NodeSpec(
            f"lane_{x}",
            inputs=(Input("own", (own,), ("plant",), exact=True),
                    Input("other", (other,), ("plant",)), actuator, assignment,
                    Input("virtual", (k.virtual,), ("virtual_sensor",), PREVIOUS)),
            outputs=(Output("command", k.lane_command(x)), Output("status", k.lane_status(x)),
                     Output("events", k.event, many=True)),
            trigger=own)

    plant = NodeSpec(
        "plant",
        inputs=(Input("commands", cmd, lane_ids, PREVIOUS, "map", LANES, verdicts=True),
                assignment),
        # the actuator first over zenoh: a lane needs it and both channels, and steps when
        # its own channel (the trigger) is in, so this order wakes it with the most in hand
        outputs=(Output("sensors", s12[0], index=0), Output("sensors", s12[1], index=1),
                 Output("actuator", k.actuator, first=True), Output("truth", k.truth),
                 Output("events", k.event, many=True)),
        request_keys=(k.inject_fault, k.inject_load))
    virtual = NodeSpec(
        "virtual_sensor",
        inputs=(Input("sensors", s12, sensors, shape="tuple"),
                Input("actuator", (k.actuator,), ("plant",), exact=True), assignment),
        outputs=(Output("", k.virtual),),
        trigger=k.actuator)
    supervisor = NodeSpec(
        "supervisor",
        inputs=(Input("sensors", s12, sensors, shape="tuple"),
                Input("virtual", (k.virtual,), ("virtual_sensor",)),
                Input("lane_commands", cmd, lane_ids, shape="map", names=LANES, verdicts=True),
                Input("lane_status", status, lane_ids, shape="map", names=LANES),
                Input("actuator", (k.actuator,), ("plant",), exact=True)),
        outputs=(Output("diagnosis", k.diagnosis), Output("assignment", k.assignment, first=True),
                 Output("events", k.event, many=True)),
        trigger=k.actuator,
        request_keys=(k.inject_reset,))
    return FrameGraph((plant, *(lane(x) for x in LANES), virtual, supervisor), k)


@dataclass(frozen=True, slots=True)
class NodeBinding:
    """A node object and the constructor of its inputs (``make_inputs(**kwargs)``).
    ``checked``: in process, its publications go through the decoder as over zenoh (a
    stand-in for a broken process); over zenoh everything is."""

    node: Any
    make_inputs: Callable[..., Any]
    checked: bool = False


class _Frame:
    """The in-memory transport as a :class:`Source` for frame ``k``: ``now`` holds the newest
    message per key, ``before`` the same at the frame's start. In graph order an offset of -1
    reads ``before`` and 0 reads ``now`` (so in process an offset is 0 or -1). ``reader`` is
    bound once per frame: a node's inputs cost a dict lookup each."""

    __slots__ = ("reader",)

    def __init__(self, now: dict[str, Envelope], before: dict[str, Envelope], k: int) -> None:
        readers: dict[int, Callable[[str], Envelope | None]] = {k: now.get, k - 1: before.get}
        self.reader: Callable[[int], Callable[[str], Envelope | None]] = readers.__getitem__


def _inprocess(spec: NodeSpec) -> NodeSpec:
    """``spec``, checked for what :class:`_Frame` can serve."""
    bad = [i.field for i in spec.inputs if i.offset not in (CURRENT, PREVIOUS)]
    if bad:
        raise ValueError(f"{spec.node}.{bad[0]}: in process a frame offset is 0 or -1")
    return spec


Sink = Callable[[str, Envelope], None]


class Scheduler:
    """Steps ``nodes`` (node id -> :class:`NodeBinding`, a subset of ``graph``) one frame at
    a time in the graph's order over an in-memory transport (the newest message per key),
    each publication handed to ``sink``. ``nodes`` may be replaced
    between frames (a stand-in for a node); ``defaults`` between frames too.

    A ``checked`` node's publications are encoded and decoded against their key: a rejected
    one is counted in ``rejects``, goes to no sink and, on a key read with verdicts, leaves
    its :class:`bus.codec.Invalid` as the key's newest message. The others are trusted."""

    def __init__(self, graph: FrameGraph, nodes: Mapping[str, NodeBinding], sink: Sink,
                 defaults: Mapping[str, Envelope] | None = None) -> None:
        unknown = set(nodes) - {s.node for s in graph.nodes}
        if unknown:
            raise ValueError(f"not in the frame graph: {', '.join(sorted(unknown))}")
        self.nodes = dict(nodes)
        self.specs = tuple(s for s in graph.nodes if s.node in nodes)
        self.sink = sink
        self.defaults = dict(defaults or {})
        self.k = 0
        self.rejects = RejectCounter()
        self._now: dict[str, Any] = {}  # key -> newest Envelope (or Invalid)
        self._plan = tuple(_inprocess(s) for s in self.specs)
        self._catalog: dict[str, KeySpec] = {s.key: s for s in graph.keys.catalog()}
        self._verdict_keys = graph.verdict_keys()


    def latest(self, key: str) -> Envelope | Invalid | None:
        """The newest message on ``key`` (of the frames run so far)."""
        return self._now.get(key)

    def step(self, requests: Mapping[str, Sequence[Any]] | None = None) -> dict[str, Any]:
        """Run frame ``k``; ``requests`` per node id. Returns each node's outputs."""
        k, now, sink, defaults, nodes = self.k, self._now, self.sink, self.defaults, self.nodes
        frame, reqs = _Frame(now, now.copy(), k), requests or {}
        outs: dict[str, Any] = {}
        for spec in self._plan:
            node_id = spec.node
            b = nodes[node_id]
            out = outs[node_id] = b.node.step(b.make_inputs(
                **spec.assemble(frame, k, True, reqs.get(node_id, ()), defaults)))
            if b.checked:
                self._through_edge(spec, out)
                continue
            for key, msg in spec.publications(out):
                now[key] = msg
                sink(key, msg)
        self.k = k + 1
        return outs

    def _through_edge(self, spec: NodeSpec, out: Any) -> None:
        """A checked node's publications, as a receiver over zenoh admits them."""
        now = self._now
        for key, msg in spec.publications(out):
            ks = self._catalog[key]
            payload = encode(msg)
            try:
                admitted = decode(payload, ks.msg_type, ks.origin)
            except Rejected as r:
                self.rejects.count(r.reason, key)
                if key in self._verdict_keys:
                    v = verdict(payload, r, ks.origin)
                    held = now.get(key)
                    if v is not None and (held is None or type(held) is Invalid
                                          or held.k != v.k):
                        now[key] = v
                continue
            now[key] = admitted
            self.sink(key, admitted)
