"""The runner's inbox: zenoh callbacks that only enqueue, and the loop side that decodes,
filters order and admits what arrives into the :class:`Store` (requests to the request desk,
liveliness changes to the set of nodes alive). A mixin of :class:`bus.runner._Runner`."""

from __future__ import annotations

import queue
import time
from collections.abc import Callable, Sequence
from typing import Any, Final

import zenoh

from bus.codec import Invalid, Rejected, decode, verdict
from bus.keys import KeySpec
from bus.messages import Envelope
from bus.rig import DRIVER

_ALIVE: Final = "\0alive"  # inbox tag of liveliness changes (never a key)


class Store:
    """The messages a node has admitted over zenoh, per key and frame (a short history), and
    the verdicts on frames rejected (:meth:`add_verdict`); what
    :meth:`bus.graph.NodeSpec.assemble` reads from."""

    def __init__(self, history: int = 32) -> None:
        self._history = history
        self._by_key: dict[str, dict[int, Envelope | Invalid]] = {}
        self._newest: dict[str, int] = {}

    def add(self, key: str, msg: Envelope) -> None:
        frames = self._by_key.setdefault(key, {})
        if msg.k in frames and type(frames[msg.k]) is not Invalid:
            return  # the first message of a frame wins; duplicates change nothing
        self._put(key, frames, msg)

    def add_verdict(self, key: str, v: Invalid) -> None:
        """The edge's verdict on frame ``v.k`` of ``key``, unless that frame is already in."""
        frames = self._by_key.setdefault(key, {})
        if v.k not in frames:
            self._put(key, frames, v)

    def _put(self, key: str, frames: dict[int, Envelope | Invalid],
             msg: Envelope | Invalid) -> None:
        frames[msg.k] = msg
        if msg.k > self._newest.get(key, -1):
            self._newest[key] = msg.k
        if len(frames) > self._history:
            del frames[min(frames)]

    def has(self, key: str, k: int) -> bool:
        """Whether a valid message of frame ``k`` is in: lockstep waits on for one even when
        the frame has a verdict, so garbage published on a key (by anyone) never pre-empts
        the real message of that frame."""
        m = self._by_key.get(key, {}).get(k)
        return m is not None and type(m) is not Invalid

    def latest(self, key: str, at_most: int | None = None) -> Envelope | Invalid | None:
        """The message of the highest frame on ``key`` (no higher than ``at_most``)."""
        frames = self._by_key.get(key)
        if not frames:
            return None
        if at_most is None or self._newest[key] <= at_most:
            return frames[self._newest[key]]
        best = max((f for f in frames if f <= at_most), default=None)
        return None if best is None else frames[best]

    def at(self, key: str, k: int) -> Envelope | Invalid | None:
        """What came in for frame ``k`` of ``key`` exactly: its message, its verdict, or None."""
        return self._by_key.get(key, {}).get(k)

    def reader(self, at_most: int) -> Callable[[str], Envelope | Invalid | None]:
        return lambda key: self.latest(key, at_most)

    def frames(self, key: str) -> list[int]:
        return sorted(self._by_key.get(key, ()))



def missing(store: Store, needs: Sequence[tuple[str, int]]) -> list[tuple[str, int]]:
    """The ``(key, frame)`` pairs of ``needs`` not in ``store`` yet."""
    return [(key, k) for key, k in needs if not store.has(key, k)]


class Inbox:
    """The inbox side of :class:`bus.runner._Runner` (its state is the runner's)."""

    inbox: queue.Queue[tuple[str, Any]]

    def _data_cb(self, key: str) -> Callable[[zenoh.Sample], None]:
        inbox, rejects = self.inbox, self.rejects

        def cb(sample: zenoh.Sample) -> None:
            try:
                inbox.put_nowait((key, (sample.payload.to_bytes(), time.time())))
            except queue.Full:
                rejects.count("overflow", key)
            except Exception:  # a callback must never raise into zenoh
                rejects.count("malformed", key)

        return cb

    def _query_cb(self, key: str) -> Callable[[zenoh.Query], None]:
        inbox, rejects = self.inbox, self.rejects

        def cb(query: zenoh.Query) -> None:
            # The inbox holds the Query until the loop has replied: it must not be finalized
            # (garbage collected) unanswered.
            try:
                payload = query.payload
                data = payload.to_bytes() if payload is not None else None
                inbox.put_nowait((key, (data, time.time(), query)))
            except queue.Full:
                rejects.count("overflow", key)
                self.desk.reject(query, key, "overflow", "the node's inbox is full", 0, 0.0)
            except Exception:  # a callback must never raise into zenoh
                rejects.count("malformed", key)

        return cb

    def _alive_cb(self, sample: zenoh.Sample) -> None:
        try:
            node = str(sample.key_expr).rsplit("/", 1)[-1]
            self.inbox.put_nowait((_ALIVE, (node, sample.kind == zenoh.SampleKind.PUT)))
        except Exception:
            self.rejects.count("overflow", self.keys.alive("*"))

    def _frame_now(self) -> tuple[int, float]:
        k = self.report.last_frame if self.report.last_frame is not None else 0
        return k, k * self.dt

    def answer_pending(self) -> None:
        """Answer the requests still pending, and the gets still in the inbox: this node
        will not step again."""
        k, t = self._frame_now()
        self.desk.close(k, t)
        while True:
            try:
                key, data = self.inbox.get_nowait()
            except queue.Empty:
                return
            if len(data) == 3 and data[2] is not None:  # (payload, arrival, query)
                self.desk.reject(data[2], key, "refused",
                                 "the node stopped before the request was applied", k, t)

    def _admit_request(self, key: str, spec: KeySpec, payload: bytes | None,
                       query: zenoh.Query | None) -> None:
        try:
            if payload is None:
                raise Rejected("missing_field", "no payload: the request is the get's payload")
            msg = decode(payload, spec.msg_type, spec.origin)
            if not self.desk.offer(key, msg, query):
                raise Rejected("overflow", "too many pending requests")
        except Rejected as r:
            self.rejects.count(r.reason, key)
            if query is not None:
                self.desk.reject(query, key, r.reason, r.detail, *self._frame_now())

    def _admit(self, key: str, payload: bytes | None, t_arrival: float,
               query: zenoh.Query | None = None) -> None:
        spec = self.specs.get(key)
        if spec is None:
            return
        if key in self.spec.request_keys:
            self._admit_request(key, spec, payload, query)
            return
        assert payload is not None
        t_start = time.perf_counter()
        try:
            msg = decode(payload, spec.msg_type, spec.origin)
        except Rejected as r:
            self.rejects.count(r.reason, key)
            if key in self.verdict_keys:
                v = verdict(payload, r, spec.origin, self.frames)
                if v is not None:
                    self.store.add_verdict(key, v)
            return
        self.decode_times.add(time.perf_counter() - t_start)
        try:
            if msg.k >= self.frames:
                raise Rejected("out_of_range", f"frame {msg.k} beyond the run's {self.frames}")
            self.fresh.admit(key, msg)
        except Rejected as r:
            self.rejects.count(r.reason, key)
            return
        self.late.discard(msg.src)
        self.store.add(key, msg)
        if key == self.keys.assignment:
            self.retained = payload
        if key == self.spec.trigger:
            self._triggered[msg.k] = t_arrival
            if len(self._triggered) > self.config.history_frames:
                del self._triggered[min(self._triggered)]
        if self.loop is not None and key in self.loop.lane_of:
            self.loop.arrived(key, msg, t_arrival)

    def _handle(self, item: tuple[str, Any]) -> None:
        # (key, (payload, arrival)), (key, (payload, arrival, query)) or a liveliness change
        tag, data = item
        if tag == _ALIVE:
            node, up = data
            if up:
                self.alive.add(node)
                self.plant_seen |= node == DRIVER
            else:
                self.alive.discard(node)
                self.plant_gone |= node == DRIVER and self.plant_seen
        else:
            self._admit(tag, *data)

    def pump(self, timeout: float) -> None:
        """Process arrivals: block up to ``timeout`` for the first, then drain."""
        try:
            item = (
                self.inbox.get(timeout=max(0.0, timeout))
                if timeout > 0
                else self.inbox.get_nowait()
            )
        except queue.Empty:
            return
        self._handle(item)
        while True:
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return
            self._handle(item)

    def wait_until(self, done: Callable[[], bool], deadline: float) -> bool:
        while not done():
            now = self.clock()
            if now >= deadline or self.stop.is_set():
                return done()
            self.pump(min(deadline - now, 0.05))
        return True

    def present(self) -> set[str]:
        """Nodes to wait for: in the run, alive, and not late (see :meth:`_wait_inputs`)."""
        return {n for n in self.nodes if n == self.name or (n in self.alive and n not in self.late)}
