"""How each node's inputs are assembled from the bus and its outputs published.

One :class:`Wiring` per node id of :data:`bus.signals.NODES`, built by :func:`wiring`. It
names the keys the node subscribes to, the key whose arrival makes the node step (its
*trigger*; the plant has none: it drives the frames), the inputs frame k needs
(:meth:`Wiring.needs`), how the inputs are put together (:meth:`Wiring.assemble`, keyword
arguments of the node's inputs dataclass) and which key each output goes to
(:meth:`Wiring.publications`, in the order they are put: the critical path first).

The frame order of docs/architecture.md, which lockstep waits for exactly:

====================  =========================================================  =============
node                  frame k waits for                                          trigger
====================  =========================================================  =============
plant                 commands(k-1) of the lanes in the run, assignment(k-1)     (the clock)
                      when the supervisor is in the run (nothing for k = 0)
lane X                sensors(k) own + other, actuator(k); assignment(k-1),      own sensors(k)
                      estimate(k-1) when their nodes are in the run
virtual_sensor        sensors(k) 1 + 2, actuator(k); assignment(k-1)             actuator(k)
supervisor            sensors(k) 1 + 2, actuator(k), estimate(k), lane           actuator(k)
                      commands(k) and status(k)
====================  =========================================================  =============

A lane uses the latest assignment and estimate of frame <= k-1 (never estimate(k), which may
already have arrived), so lockstep and inprocess runs see the same inputs. In ``realtime``
the same lists are only *preferred*: the node waits a fraction of a frame for them, then uses
the latest of everything it has.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

from bus.keys import Keys
from bus.messages import Envelope
from bus.signals import LANE_CHANNEL, LANES, NODES

PREVIOUS: Final = -1
"""Frame offset of an input taken from the previous frame (assignment, estimate)."""
CURRENT: Final = 0


@dataclass(frozen=True, slots=True)
class Need:
    """Input ``key`` of frame ``k + offset``, required only when ``node`` is in the run."""

    key: str
    offset: int
    node: str


class Store:
    """The messages a node has admitted, per key and frame (a short history)."""

    def __init__(self, history: int = 32) -> None:
        self._history = history
        self._by_key: dict[str, dict[int, Envelope]] = {}
        self._newest: dict[str, int] = {}

    def add(self, key: str, msg: Envelope) -> None:
        frames = self._by_key.setdefault(key, {})
        if msg.k in frames:
            return  # the first message of a frame wins; duplicates change nothing
        frames[msg.k] = msg
        if msg.k > self._newest.get(key, -1):
            self._newest[key] = msg.k
        if len(frames) > self._history:
            del frames[min(frames)]

    def has(self, key: str, k: int) -> bool:
        return k in self._by_key.get(key, ())

    def at(self, key: str, k: int) -> Envelope | None:
        return self._by_key.get(key, {}).get(k)

    def newest_frame(self, key: str) -> int:
        return self._newest.get(key, -1)

    def latest(self, key: str, at_most: int | None = None) -> Envelope | None:
        """The message of the highest frame on ``key`` (no higher than ``at_most``)."""
        frames = self._by_key.get(key)
        if not frames:
            return None
        if at_most is None or self._newest[key] <= at_most:
            return frames[self._newest[key]]
        best = max((f for f in frames if f <= at_most), default=None)
        return None if best is None else frames[best]

    def frames(self, key: str) -> list[int]:
        return sorted(self._by_key.get(key, ()))


@dataclass(frozen=True, slots=True)
class Publication:
    """One output attribute path (``"sensors.0"``, ``"events.*"``) and its key."""

    attr: str
    key: str


@dataclass(frozen=True)
class Wiring:
    """Bus side of one node (see the module docstring)."""

    node: str
    keys: Keys
    subscriptions: tuple[str, ...]
    request_keys: tuple[str, ...]
    trigger: str | None
    need_list: tuple[Need, ...]
    outputs: tuple[Publication, ...]
    assembler: Callable[[Store, int, bool, list[Any]], dict[str, Any]] = field(repr=False)

    def needs(self, k: int, present: Iterable[str]) -> list[tuple[str, int]]:
        """``(key, frame)`` pairs frame k waits for, given the nodes in the run and alive."""
        alive = set(present)
        return [
            (n.key, k + n.offset) for n in self.need_list if n.node in alive and k + n.offset >= 0
        ]

    def assemble(self, store: Store, k: int, lockstep: bool, requests: list[Any]) -> dict[str, Any]:
        """Keyword arguments of the node's inputs dataclass for frame k."""
        return self.assembler(store, k, lockstep, requests)

    def publications(self, outputs: Any) -> list[tuple[str, Envelope]]:
        """``(key, message)`` for every message in ``outputs``, in publication order."""
        out: list[tuple[str, Envelope]] = []
        for p in self.outputs:
            obj = outputs
            head, _, tail = p.attr.partition(".")
            if head:
                # a node without the optional event list (e.g. a lane stand-in) publishes none
                obj = getattr(obj, head, None) if tail == "*" else getattr(obj, head)
            if tail == "*":
                out.extend((p.key, e) for e in obj or ())
            elif tail:
                out.append((p.key, obj[int(tail)]))
            elif obj is not None:
                out.append((p.key, obj))
        return out


def _other_lane(lane: str) -> str:
    return LANES[1 - LANES.index(lane)]


def _plant(keys: Keys) -> Wiring:
    cmd = {lane: keys.lane_command(lane) for lane in LANES}

    def assemble(store: Store, k: int, lockstep: bool, requests: list[Any]) -> dict[str, Any]:
        return {
            "commands": {lane: store.latest(cmd[lane], k - 1) for lane in LANES},
            "assignment": store.latest(keys.assignment, k - 1),
            "requests": list(requests),
        }

    return Wiring(
        node="plant",
        keys=keys,
        subscriptions=(*cmd.values(), keys.assignment),
        request_keys=(keys.inject_fault, keys.inject_load),
        trigger=None,
        need_list=(
            *(Need(cmd[lane], PREVIOUS, f"lane_{lane}") for lane in LANES),
            Need(keys.assignment, PREVIOUS, "supervisor"),
        ),
        outputs=(
            # actuator first: a lane needs it and both channels, and steps when its own
            # channel (the trigger) is in, so this order wakes it with the most in hand
            Publication("actuator", keys.actuator),
            Publication("sensors.0", keys.sensors(1)),
            Publication("sensors.1", keys.sensors(2)),
            Publication("truth", keys.truth),
            Publication("events.*", keys.event),
        ),
        assembler=assemble,
    )


def _lane(keys: Keys, lane: str) -> Wiring:
    own = keys.sensors(LANE_CHANNEL[lane])
    other = keys.sensors(LANE_CHANNEL[_other_lane(lane)])

    def assemble(store: Store, k: int, lockstep: bool, requests: list[Any]) -> dict[str, Any]:
        # Lockstep takes exactly the previous frame's assignment and estimate (frame order);
        # realtime the newest it has.
        prev = k - 1 if lockstep else k
        return {
            "own": store.at(own, k),
            "other": store.latest(other, k),
            "virtual": store.latest(keys.virtual, prev),
            "assignment": store.latest(keys.assignment, prev),
            "actuator": store.latest(keys.actuator, k),
        }

    return Wiring(
        node=f"lane_{lane}",
        keys=keys,
        subscriptions=(own, other, keys.actuator, keys.virtual, keys.assignment),
        request_keys=(),
        trigger=own,
        need_list=(
            Need(other, CURRENT, "plant"),
            Need(keys.actuator, CURRENT, "plant"),
            Need(keys.assignment, PREVIOUS, "supervisor"),
            Need(keys.virtual, PREVIOUS, "virtual_sensor"),
        ),
        outputs=(
            Publication("command", keys.lane_command(lane)),
            Publication("status", keys.lane_status(lane)),
            Publication("events.*", keys.event),
        ),
        assembler=assemble,
    )


def _virtual(keys: Keys) -> Wiring:
    s1, s2 = keys.sensors(1), keys.sensors(2)

    def assemble(store: Store, k: int, lockstep: bool, requests: list[Any]) -> dict[str, Any]:
        return {
            "sensors": (store.latest(s1, k), store.latest(s2, k)),
            "actuator": store.at(keys.actuator, k),
            "assignment": store.latest(keys.assignment, k - 1 if lockstep else k),
        }

    return Wiring(
        node="virtual_sensor",
        keys=keys,
        subscriptions=(s1, s2, keys.actuator, keys.assignment),
        request_keys=(),
        trigger=keys.actuator,
        need_list=(
            Need(s1, CURRENT, "plant"),
            Need(s2, CURRENT, "plant"),
            Need(keys.assignment, PREVIOUS, "supervisor"),
        ),
        outputs=(Publication("", keys.virtual),),
        assembler=assemble,
    )


def _supervisor(keys: Keys) -> Wiring:
    s1, s2 = keys.sensors(1), keys.sensors(2)
    cmd = {lane: keys.lane_command(lane) for lane in LANES}
    status = {lane: keys.lane_status(lane) for lane in LANES}

    def assemble(store: Store, k: int, lockstep: bool, requests: list[Any]) -> dict[str, Any]:
        return {
            "sensors": (store.latest(s1, k), store.latest(s2, k)),
            "virtual": store.latest(keys.virtual, k),
            "lane_commands": {lane: store.latest(cmd[lane], k) for lane in LANES},
            "lane_status": {lane: store.latest(status[lane], k) for lane in LANES},
            "actuator": store.at(keys.actuator, k),
            "requests": list(requests),
        }

    return Wiring(
        node="supervisor",
        keys=keys,
        subscriptions=(s1, s2, keys.actuator, keys.virtual, *cmd.values(), *status.values()),
        request_keys=(keys.inject_reset,),
        trigger=keys.actuator,
        need_list=(
            Need(s1, CURRENT, "plant"),
            Need(s2, CURRENT, "plant"),
            Need(keys.virtual, CURRENT, "virtual_sensor"),
            *(Need(cmd[lane], CURRENT, f"lane_{lane}") for lane in LANES),
            *(Need(status[lane], CURRENT, f"lane_{lane}") for lane in LANES),
        ),
        outputs=(
            Publication("assignment", keys.assignment),
            Publication("diagnosis", keys.diagnosis),
            Publication("events.*", keys.event),
        ),
        assembler=assemble,
    )


def wiring(node: str, keys: Keys | None = None) -> Wiring:
    """The :class:`Wiring` of node id ``node`` (one of :data:`bus.signals.NODES`)."""
    keys = keys or Keys()
    if node == "plant":
        return _plant(keys)
    if node in ("lane_A", "lane_B"):
        return _lane(keys, node[-1])
    if node == "virtual_sensor":
        return _virtual(keys)
    if node == "supervisor":
        return _supervisor(keys)
    raise ValueError(f"unknown node {node!r}; expected one of {', '.join(NODES)}")


def missing(store: Store, needs: Sequence[tuple[str, int]]) -> list[tuple[str, int]]:
    """The ``(key, frame)`` pairs of ``needs`` not in ``store`` yet."""
    return [(key, k) for key, k in needs if not store.has(key, k)]
