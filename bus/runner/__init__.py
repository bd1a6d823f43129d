"""Run one node's ``step()`` over zenoh: subscriptions in, publications out, in one loop.

Public API (stable; ``duallane node`` and the launcher use it)::

    from bus.runner import run_node, NodeBinding, RunnerConfig, NodeReport
    report = run_node("lane_A", scenario_path="scenarios/no_fault.toml", mode="lockstep",
                      session=session, keys=Keys(prefix), stop=threading.Event(),
                      binding=NodeBinding(node, LaneInputs))
    report.as_dict()   # JSON-ready: frames, timeouts, late frames, step times, rejects, ...

``binding`` pairs the node object (``step(inputs) -> outputs``, docs/architecture.md) with
the constructor of its inputs dataclass; ``deploy.cli.node.build_binding`` builds it from a
scenario the way the in-process rig does. ``scenario_path`` gives the run's length and frame
rate (``duration_s``, ``frame_rate_hz``) unless ``frames``/``frame_rate_hz`` are passed.

How it works:

- Zenoh callbacks only enqueue ``(key, bytes)`` on a bounded :class:`queue.Queue` (a full
  queue counts an ``overflow`` reject); the loop decodes (:func:`bus.codec.decode`, against
  the key's origin), filters order (:class:`bus.codec.Freshness`), counts every rejection
  (:class:`bus.codec.RejectCounter`) and never lets bad input reach the node. On a key read
  with verdicts (``Input.verdicts``: the lane commands) a payload the decoder rejects whose
  frame can be read leaves its :class:`bus.codec.Invalid` for that frame (a valid message of
  the frame wins, and lockstep still waits for one; order state is not advanced), so a node
  that steps without a valid message of the frame is told the frame was bad.
- Requests (``NodeSpec.request_keys``: the plant's ``inject/fault`` and ``inject/load``, the
  supervisor's ``inject/reset``): a subscriber for bare puts and a queryable for gets on
  each. The query callback only enqueues the ``Query`` (kept referenced until replied); the
  loop decodes it, the next step gets the request, and the reply (the node's answer) goes
  out after that step's publications; see :mod:`bus.requests`.
- Start: subscribers (and queryables), then publishers, then the liveliness token
  ``alive/<node>``. The plant waits until every other node of the run (``nodes``) and
  ``wait_for`` show a token, so no frame is published before its readers exist.
- ``lockstep``: each node waits, with ``RunnerConfig.lockstep_timeout_s``, for exactly the
  inputs of :mod:`bus.graph` (frame order of docs/architecture.md). A node whose token
  is gone is not waited for, nor one that let a wait time out until it is heard from
  again. ``realtime``: an inputs dataclass with an ``alive`` field also gets
  ``{node: token present}`` for the other nodes of the run, one with a ``now_wall`` field
  the wall-clock time of the step (how late the host made it); the plant paces frame k at
  ``t0 + k/rate`` on the monotonic clock and counts late frames (outputs published after
  the frame's period ended); the others step on their trigger, wait at most
  ``gather_frac`` of a frame for the rest of that frame's upstream outputs (never for an
  earlier frame's) and use the newest of everything else; a follower a few frames behind
  steps each of them in order (``catch_up_frames``), one further behind skips to the newest
  frame.
- Timing: a step is its inputs read, ``node.step`` timed as one span (``step_us``), then
  its outputs encoded and put one at a time in put order (critical path first), timed as
  one span (``publish_us``, encoding included), then the observers. Every arrival is
  stamped (wall clock) in zenoh's callback: the plant's :class:`LoopLatency` times each
  applied lane command from its frame's sample (``NodeReport.loop_latency_us``,
  ``loop_misses``), a follower the time from its trigger's arrival to just after its first
  put (``react_us``). A step that raised is counted (``step_errors``), not timed. In
  realtime the node's start-up objects are moved out of the garbage collector's scans
  (``gc.freeze``) and the GIL switch interval is 0.5 ms.
- Restarts: the plant answers zenoh queries on ``supervisor/assignment`` with the newest
  assignment it admitted (:meth:`_Runner.serve_retained`); a supervisor asks for it before
  its first frame and hands it to ``node.resume`` (:meth:`_Runner.fetch_retained`), so a
  supervisor started into a running rig continues its epochs (``NodeReport.resumed_epoch``).
- Stop: after the last frame, on ``stop`` (SIGINT/SIGTERM), or when the plant's token goes
  away. The node publishes a ``node_report`` event (its counters) on ``supervisor/event``,
  then undeclares the token, publishers and subscribers. The session belongs to the caller,
  who closes it (``deploy.cli.node`` does).
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import queue
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import zenoh

from bus.codec import (
    ENCODING,
    Freshness,
    Invalid,
    RejectCounter,
    Rejected,
    decode,
    encode,
    verdict,
)
from bus.config import read_toml
from bus.errors import ConfigError
from bus.graph import NodeBinding, NodeSpec, rig_graph
from bus.keys import Keys, KeySpec
from bus.messages import Assignment, Envelope, Event
from bus.requests import RequestDesk
from bus.signals import LANES, NODES

Mode = Literal["lockstep", "realtime"]
MODES: Final = ("lockstep", "realtime")
DRIVER: Final = "plant"
_ALIVE: Final = "\0alive"  # inbox tag of liveliness changes (never a key)

CONTROL_KEYS_PRIORITY: Final = zenoh.Priority.DATA_HIGH
REALTIME_SWITCH_INTERVAL_S: Final = 5e-4
"""GIL switch interval of a realtime process: zenoh's threads run the callbacks (and stamp
arrivals) in Python, and must not wait the default 5 ms while another thread holds the GIL."""


@dataclass(frozen=True, slots=True)
class RunnerConfig:
    """Timing of the node loop. Defaults suit one machine at 100 Hz."""

    lockstep_timeout_s: float = 2.0
    """Longest wait for one frame's inputs in lockstep; then the node steps with what it has."""
    startup_timeout_s: float = 30.0
    """How long the plant waits for the other nodes' tokens (and they for the plant's)."""
    gather_frac: float = 0.5
    """Realtime: longest wait after the trigger, as a fraction of a frame, for the other inputs
    of the same frame (never for an earlier frame's: the newest of those is used)."""
    catch_up_frames: int = 10
    """Realtime: a follower behind by fewer frames than this steps each of them in order (its
    logic advances one frame per step: an estimator or controller that passed frames over
    would lose that time); further behind it skips to the newest (``NodeReport.skipped``)."""
    queue_size: int = 20_000
    """Inbox bound; arrivals beyond it are dropped and counted (``overflow``)."""
    linger_s: float = 0.2
    """After the last publication, time left for it to leave before undeclaring."""
    history_frames: int = 32
    """Frames kept per key for lockstep matching."""
    max_requests: int = 64
    """Pending inject requests kept between two steps; more are counted ``overflow``."""
    check_outputs: bool = True
    """Decode publications as a receiver would and count what it would reject
    (``NodeReport.output_rejects``): a node/contract mismatch shows at its source. Every
    frame in lockstep; in realtime (where it would cost CPU the other nodes need) the first
    ``check_frames`` frames stepped, then one in ``check_frames``."""
    check_frames: int = 100
    """Realtime output checks: all of the first ``check_frames`` frames, then every one in it."""

    def __post_init__(self) -> None:
        for name in ("lockstep_timeout_s", "startup_timeout_s", "linger_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if not 0.0 <= self.gather_frac <= 1.0:
            raise ValueError(f"gather_frac must be in [0, 1], got {self.gather_frac}")
        if self.check_frames < 1:
            raise ValueError(f"check_frames must be >= 1, got {self.check_frames}")
        if not 1 <= self.catch_up_frames <= self.history_frames:
            raise ValueError("catch_up_frames must be in [1, history_frames]")
        if self.queue_size < 1 or self.history_frames < 2 or self.max_requests < 1:
            raise ValueError("queue_size, history_frames and max_requests must be positive")


@dataclass
class NodeReport:
    """What one node did; the launcher writes it into ``summary.json``."""

    node: str  # node id
    mode: str  # "lockstep" | "realtime"
    frames_total: int  # frames in the run (frame 0 included)
    frames_stepped: int = 0  # frames this node computed
    first_frame: int | None = None  # first frame computed
    last_frame: int | None = None  # last frame computed
    timeouts: int = 0  # lockstep frames stepped without all their inputs
    skipped: int = 0  # realtime frames passed over to catch up
    late_frames: int = 0  # plant, realtime: outputs published after the frame's period
    max_lateness_ms: float = 0.0  # plant, realtime: worst publish time after the deadline
    loop_latency_us: dict[str, float] = field(default_factory=dict)  # plant: sample -> command
    loop_misses: int = 0  # plant: frames applied without the assigned lane's previous command
    step_us: dict[str, float] = field(default_factory=dict)  # node.step: mean/p50/p99/p99_9/max
    publish_us: dict[str, float] = field(default_factory=dict)  # one frame's encodes + puts
    decode_us: dict[str, float] = field(default_factory=dict)  # one received message: mean/p50/...
    react_us: dict[str, float] = field(default_factory=dict)  # trigger arrived -> first put
    cpu_s: float = 0.0  # CPU time of the whole process (all threads) during the run [s]
    rejects: dict[str, Any] = field(default_factory=dict)  # received: total/by_reason/by_key
    output_rejects: dict[str, Any] = field(default_factory=dict)  # own messages (a bug)
    step_errors: int = 0  # steps that raised (nothing more of that frame is published)
    first_error: str = ""  # the first of them, one line
    requests_answered: int = 0  # replies sent to requests made by get (bus/requests.py)
    requests_repeated: int = 0  # requests whose id was known: answered, not applied again
    reply_errors: int = 0  # replies zenoh refused to send (the session closing)
    missing_peers: list[str] = field(default_factory=list)  # plant: tokens not seen at start
    stopped_by: str = ""  # "end", "stop" (signal), "plant_gone", "no_plant"
    wall_s: float = 0.0  # wall time in the runner [s]
    priority: str = "normal"  # scheduling the process ran under (deploy/priority.py)
    resumed_epoch: int | None = None  # supervisor: epoch of the retained assignment it resumed
    published: dict[str, int] = field(default_factory=dict)  # puts per key (after the prefix)
    node_stats: dict[str, Any] = field(default_factory=dict)  # node.stats(): plant, FMU step cost

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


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


def scenario_timing(path: str | Path) -> tuple[int, float]:
    """``(frames, frame_rate_hz)`` of a scenario file: frame 0 plus ``duration_s * rate``."""
    table = read_toml(path)
    rate = table.get("frame_rate_hz", 100.0)
    dur = table.get("duration_s")
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not rate > 0:
        raise ConfigError(str(path), "frame_rate_hz", "a number > 0", rate)
    if isinstance(dur, bool) or not isinstance(dur, int | float) or not dur > 0:
        raise ConfigError(str(path), "duration_s", "a duration > 0 s", dur)
    if not (math.isfinite(rate) and math.isfinite(dur)):
        raise ConfigError(str(path), "duration_s", "finite numbers", dur)
    return round(dur * rate) + 1, float(rate)


class StepTimes:
    """Step durations: exact mean and max, percentiles over the latest ``keep`` samples
    (a day at 100 Hz would otherwise hold millions of floats)."""

    def __init__(self, keep: int = 100_000) -> None:
        self._recent: deque[float] = deque(maxlen=keep)
        self._n, self._sum, self._max = 0, 0.0, 0.0

    def add(self, seconds: float) -> None:
        self._recent.append(seconds)
        self._n += 1
        self._sum += seconds
        self._max = max(self._max, seconds)

    def summary_us(self) -> dict[str, float]:
        """``{"mean", "p50", "p99", "p99_9", "max"}`` in microseconds (empty before the first
        step)."""
        if not self._n:
            return {}
        s = sorted(self._recent)

        def q(p: float) -> float:
            return round(s[min(len(s) - 1, int(p * len(s)))] * 1e6, 1)

        return {
            "mean": round(self._sum / self._n * 1e6, 1),
            "p50": q(0.5),
            "p99": q(0.99),
            "p99_9": q(0.999),
            "max": round(self._max * 1e6, 1),
        }


class LoopLatency:
    """The plant's view of the control loop: for each frame k+1, how long after sensors(k)
    were sampled the frame-k command of the lane it applied arrived (zenoh's callback, the
    plant's process). The plant applies that command at its tick k+1; this is the part of
    the frame period the loop used. A frame whose applied lane had no frame-k command in is
    a miss (the plant held, shed, or used the other lane)."""

    def __init__(self, keys: Keys, keep: int = 64) -> None:
        self.lane_of = {keys.lane_command(x): x for x in LANES}
        self._arrival: dict[tuple[str, int], float] = {}
        self._keep = keep
        self.latency = StepTimes()
        self.measured = 0
        self.misses = 0

    def arrived(self, key: str, msg: Any, t_arrival: float) -> None:
        if msg.t_wall > 0.0:  # frame-bound: t_wall is sensors(k)'s sample time
            self._arrival[(self.lane_of[key], msg.k)] = t_arrival - msg.t_wall
            if len(self._arrival) > 2 * self._keep:
                oldest = msg.k - self._keep
                for item in [i for i in self._arrival if i[1] < oldest]:
                    del self._arrival[item]

    def applied(self, actuator: Any) -> None:
        if actuator.k < 2:  # frame 1 applies the lanes' first command: their start-up, not the loop
            return
        latency = self._arrival.get((actuator.lane, actuator.k - 1))
        if actuator.source != "assigned" or latency is None:
            self.misses += 1
        else:
            self.latency.add(latency)
            self.measured += 1


class _Runner:
    def __init__(
        self,
        name: str,
        mode: Mode,
        session: zenoh.Session,
        keys: Keys,
        stop: threading.Event,
        binding: NodeBinding,
        nodes: Iterable[str],
        frames: int,
        rate_hz: float,
        config: RunnerConfig,
        wait_for: Sequence[str],
        clock: Callable[[], float],
        default_assignment: Assignment | None = None,
    ) -> None:
        self.name, self.mode, self.session, self.keys = name, mode, session, keys
        self.stop, self.binding, self.config, self.clock = stop, binding, config, clock
        self.lockstep = mode == "lockstep"
        self.frames, self.dt = frames, 1.0 / rate_hz
        self.nodes = tuple(dict.fromkeys(nodes))
        self.wait_for = tuple(wait_for)
        # plant: progress(frames done, late frames), about once a second of frames
        self.on_progress: Callable[[int, int], None] | None = None
        # Without a supervisor in the run the nodes act on the rig's fixed assignment, as
        # the in-process rig does; with one, on what it publishes.
        self.defaults = ({} if "supervisor" in self.nodes or default_assignment is None
                         else {keys.assignment: default_assignment})
        self.spec: NodeSpec = rig_graph(keys).node(name)
        self.verdict_keys = self.spec.verdict_keys
        self.specs: dict[str, KeySpec] = {s.key: s for s in keys.catalog()}
        self.store = Store(config.history_frames)
        self.fresh = Freshness()
        self.rejects = RejectCounter()
        self.out_rejects = RejectCounter()
        self.inbox: queue.Queue[tuple[str, Any]] = queue.Queue(config.queue_size)
        self.desk = RequestDesk(name, self.rejects, config.max_requests)
        self.alive: set[str] = set()
        self.late: set[str] = set()
        fields = (getattr(binding.make_inputs, "__struct_fields__", ())
                  or getattr(binding.make_inputs, "__dataclass_fields__", {}))
        self._wants_alive = "alive" in fields
        self._wants_now = "now_wall" in fields
        self.plant_seen = False
        self.plant_gone = False
        self.report = NodeReport(node=name, mode=mode, frames_total=frames)
        self.step_times = StepTimes()
        self.put_times = StepTimes()
        self.decode_times = StepTimes()
        self.loop = LoopLatency(keys) if name == DRIVER else None
        # followers: when each frame's trigger arrived (wall), for react_us
        self._triggered: dict[int, float] = {}
        self.react_times = StepTimes()
        self._entities: list[Any] = []
        self._pubs: dict[str, Any] = {}
        self._token: Any = None
        self.retained: bytes | None = None  # plant: the newest admitted assignment, as received

    # -- zenoh side (callbacks only enqueue) ----------------------------------------------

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

    def open(self) -> None:
        w = self.spec
        for key in dict.fromkeys((*w.subscriptions, *w.request_keys)):
            self._entities.append(self.session.declare_subscriber(key, self._data_cb(key)))
        for key in w.request_keys:  # the reliable path: a get, answered by a reply
            self._entities.append(self.session.declare_queryable(key, self._query_cb(key)))
        self._entities.append(
            self.session.liveliness().declare_subscriber(
                self.keys.alive("*"), self._alive_cb, history=True
            )
        )
        control = {
            self.keys.sensors(1),
            self.keys.sensors(2),
            self.keys.actuator,
            self.keys.assignment,
            *(self.keys.lane_command(x) for x in "AB"),
        }
        # Lockstep blocks: every message must arrive. Realtime never blocks: a put waits
        # for room on every peer's link, and a cut link fills the kernel's buffer and
        # zenoh's queue within about 2 s, after which a blocking put stalls the loop, and
        # with it the rig, until zenoh closes that link (5 s). Dropping only drops for the
        # full link: a peer that reads nothing gets nothing; the others get every message.
        for key in dict.fromkeys([*(p.key for p in w.outputs), self.keys.event]):
            block = self.lockstep
            self._pubs[key] = self.session.declare_publisher(
                key,
                encoding=zenoh.Encoding(ENCODING),
                congestion_control=zenoh.CongestionControl.BLOCK
                if block
                else zenoh.CongestionControl.DROP,
                # Not ``express``: an express put writes to every peer link from the calling
                # thread, several times the cost of a batched put, and the round trip is no
                # faster.
                priority=CONTROL_KEYS_PRIORITY if key in control else zenoh.Priority.DATA,
            )
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))

    def close(self) -> None:
        self.answer_pending()
        for obj in (self._token, *self._pubs.values(), *self._entities):
            if obj is None:
                continue
            with contextlib.suppress(Exception):  # already gone with a closed session
                obj.undeclare()
        self._token, self._pubs, self._entities = None, {}, []

    # -- the retained assignment (a supervisor restarted into a running rig) -------------

    def serve_retained(self) -> None:
        """Plant: answer queries on ``supervisor/assignment`` with the newest assignment it
        admitted (none before the first), so a restarted supervisor resumes from it."""
        def cb(query: zenoh.Query) -> None:
            payload = self.retained
            with contextlib.suppress(Exception):  # a callback must never raise into zenoh
                if payload is not None:
                    query.reply(self.keys.assignment, payload, encoding=zenoh.Encoding(ENCODING))

        self._entities.append(self.session.declare_queryable(self.keys.assignment, cb))

    def fetch_retained(self, timeout_s: float = 1.0) -> Assignment | None:
        """Supervisor: the rig's retained assignment (highest epoch of the valid replies), or
        None on a fresh rig; a bad reply is counted like any bad input."""
        spec = self.specs[self.keys.assignment]
        best: Assignment | None = None
        try:
            replies = self.session.get(self.keys.assignment, timeout=timeout_s)
            for reply in replies:
                if reply.ok is None:
                    continue
                try:
                    msg = decode(reply.ok.payload.to_bytes(), Assignment, spec.origin)
                except Rejected as r:
                    self.rejects.count(r.reason, self.keys.assignment)
                    continue
                if best is None or msg.epoch > best.epoch:
                    best = msg
        except zenoh.ZError:
            return None
        return best

    # -- inbox processing ----------------------------------------------------------------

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

    # -- one step ------------------------------------------------------------------------

    def step(self, k: int) -> None:
        batch = self.desk.take()
        kwargs = self.spec.assemble(self.store, k, self.lockstep, [p.msg for p in batch],
                                      self.defaults)
        if self._wants_alive and not self.lockstep:
            # Realtime only: when a node's token goes is a matter of wall-clock timing, which
            # lockstep must not depend on (its waits and timeouts find a dead node anyway).
            kwargs["alive"] = {n: n in self.alive for n in self.nodes if n != self.name}
        if self._wants_now and not self.lockstep:
            kwargs["now_wall"] = time.time()  # realtime: when the host let it step the frame
        t_start = time.perf_counter()
        try:
            outputs = self.binding.node.step(self.binding.make_inputs(**kwargs))
            t_step = time.perf_counter()
            pubs, t_first = self._publish(outputs)
            t_end = time.perf_counter()
        except Exception as exc:  # a node bug must not take the rig's transport down
            self.report.step_errors += 1
            if not self.report.first_error:
                self.report.first_error = (
                    f"frame {k}: "
                    + "".join(traceback.format_exception_only(type(exc), exc)).strip()
                )
            self.desk.answer(batch, None, k, k * self.dt, missing=f"the node failed at frame {k}")
            return
        self.step_times.add(t_step - t_start)
        self.put_times.add(t_end - t_step)
        if pubs and k in self._triggered:
            self.react_times.add(t_first - self._triggered.pop(k))
        if self.loop is not None:
            for key, msg, _ in pubs:
                if key == self.keys.actuator:
                    self.loop.applied(msg)
        if batch:  # after the frame's publications: the control loop does not wait for them
            self.desk.answer(batch, getattr(outputs, "answers", None), k, k * self.dt)
        if self._checks_outputs():
            self._check_outputs(pubs)
        r = self.report
        for key, _, _ in pubs:
            rel = key.removeprefix(self.keys.prefix + "/")
            r.published[rel] = r.published.get(rel, 0) + 1
        r.frames_stepped += 1
        r.first_frame = k if r.first_frame is None else r.first_frame
        r.last_frame = k

    def _publish(self, outputs: Any) -> tuple[list[tuple[str, Any, bytes]], float]:
        """Encode and put ``outputs`` one message at a time in put order (critical path
        first: the lanes get the sensors without waiting for the truth to be encoded).
        Returns ``(key, message, payload)`` per put and the wall time right after the first
        put (what ``react_us`` ends at; 0.0 when nothing was put)."""
        pubs = self.spec.publications(outputs, self.spec.put_order)
        head = next(pubs, None)
        if head is None:
            return [], 0.0
        sent = [self._put(*head)]
        t_first = time.time()
        sent += [self._put(key, msg) for key, msg in pubs]
        return sent, t_first

    def _put(self, key: str, msg: Any) -> tuple[str, Any, bytes]:
        payload = encode(msg)
        self._pubs[key].put(payload)
        return key, msg, payload

    def _checks_outputs(self) -> bool:
        cfg = self.config
        if not cfg.check_outputs:
            return False
        n = self.report.frames_stepped  # before this frame is counted
        return self.lockstep or n < cfg.check_frames or n % cfg.check_frames == 0

    def _check_outputs(self, pubs: list[tuple[str, Any, bytes]]) -> None:
        for key, _, payload in pubs:
            spec = self.specs[key]
            try:
                decode(payload, spec.msg_type, spec.origin)
            except Rejected as r:
                self.out_rejects.count(r.reason, key)

    # -- loops ---------------------------------------------------------------------------

    def run_plant(self) -> None:
        cfg = self.config
        wanted = [n for n in self.nodes if n != self.name] + list(self.wait_for)
        self.wait_until(
            lambda: all(n in self.alive for n in wanted), self.clock() + cfg.startup_timeout_s
        )
        self.report.missing_peers = [n for n in wanted if n not in self.alive]
        every = max(1, round(1.0 / self.dt))
        t0 = self.clock()
        for k in range(self.frames):
            if self.stop.is_set():
                self.report.stopped_by = "stop"
                return
            if self.lockstep:
                self._wait_inputs(k, cfg.lockstep_timeout_s, count=True)
            else:
                deadline = t0 + k * self.dt
                while (now := self.clock()) < deadline and not self.stop.is_set():
                    self.pump(deadline - now)
            self.pump(0.0)
            self.step(k)
            if not self.lockstep:
                lateness = self.clock() - (t0 + k * self.dt)
                if lateness > self.dt:
                    self.report.late_frames += 1
                self.report.max_lateness_ms = max(
                    self.report.max_lateness_ms, round(lateness * 1e3, 3)
                )
            if self.on_progress is not None and ((k + 1) % every == 0 or k + 1 == self.frames):
                self.on_progress(k + 1, self.report.late_frames)
        if self.lockstep:  # let the last frame's replies arrive before leaving
            self._wait_inputs(self.frames, cfg.lockstep_timeout_s, count=False)
        self.report.stopped_by = "end"

    def _needs(self, k: int) -> list[tuple[str, int]]:
        needs = self.spec.needs(k, self.present())
        if self.lockstep:
            return needs
        # Realtime never waits for an earlier frame's input (the newest one is used): only
        # for what frame k itself produces upstream (the rest of the plant's burst, and for
        # the supervisor the estimate and lane outputs computed from it).
        return [(key, f) for key, f in needs if f >= k]

    def _wait_inputs(self, k: int, timeout_s: float, count: bool) -> None:
        def complete() -> bool:
            return not missing(self.store, self._needs(k))

        if self.wait_until(complete, self.clock() + timeout_s):
            return
        if count:
            self.report.timeouts += 1
        # A node that let a wait time out (hung, or far behind) is not waited for again
        # until something from it arrives: a hung lane costs one timeout, not one per frame.
        gone = set(missing(self.store, self._needs(k)))
        for need in self.spec.need_list:
            if (need.key, k + need.offset) in gone:
                self.late.add(need.node)

    def run_follower(self) -> None:
        cfg = self.config
        if not self.wait_until(lambda: self.plant_seen, self.clock() + cfg.startup_timeout_s):
            self.report.stopped_by = "stop" if self.stop.is_set() else "no_plant"
            return
        trigger = self.spec.trigger
        assert trigger is not None
        last = -1
        while True:
            if self.stop.is_set():
                self.report.stopped_by = "stop"
                return
            if not self.lockstep:
                self.pump(0.0)  # the newest arrivals decide between catching up and skipping
            pending = [f for f in self.store.frames(trigger) if f > last]
            if not pending:
                if self.plant_gone:
                    self.pump(0.0)
                    if not [f for f in self.store.frames(trigger) if f > last]:
                        self.report.stopped_by = "plant_gone"
                        return
                    continue
                self.pump(0.05)
                continue
            first, newest = min(pending), max(pending)
            k = first if self.lockstep or newest - first < cfg.catch_up_frames else newest
            if not self.lockstep and last >= 0:
                self.report.skipped += max(0, k - last - 1)
            wait = cfg.lockstep_timeout_s if self.lockstep else cfg.gather_frac * self.dt
            self._wait_inputs(k, wait, count=self.lockstep)
            self.step(k)
            last = k
            if k >= self.frames - 1:
                self.report.stopped_by = "end"
                return

    def publish_report(self) -> None:
        r = self.report
        k = r.last_frame if r.last_frame is not None else 0
        detail = {key: value for key, value in r.as_dict().items() if key != "node"}
        ev = Event(
            k=k, t=k * self.dt, src=self.name, t_wall=time.time(), kind="node_report", detail=detail
        )
        with contextlib.suppress(Exception):  # reporting must not fail the shutdown
            self._pubs[self.keys.event].put(encode(ev))


def _policy() -> str:
    """The calling thread's scheduling, as the report gives it (deploy/priority.py sets it)."""
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) == os.SCHED_FIFO:
        return f"SCHED_FIFO {os.sched_getparam(0).sched_priority}"
    return "normal"


def run_node(
    name: str,
    *,
    scenario_path: str | Path | None,
    mode: Mode | str,
    session: zenoh.Session,
    keys: Keys,
    stop: threading.Event,
    binding: NodeBinding,
    nodes: Iterable[str] = NODES,
    frames: int | None = None,
    frame_rate_hz: float | None = None,
    config: RunnerConfig | None = None,
    wait_for: Sequence[str] = (),
    clock: Callable[[], float] = time.monotonic,
    default_assignment: Assignment | None = None,
    on_progress: Callable[[int, int], None] | None = None,
) -> NodeReport:
    """Run node ``name`` until the run ends, ``stop`` is set or the plant goes away.

    ``nodes``: the node ids in this run (lockstep waits only for them; the plant waits for
    their tokens before frame 0). ``wait_for``: more liveliness names the plant waits for
    (e.g. a recorder's ``alive/recorder``). ``default_assignment``: what the nodes act on
    when no supervisor is in the run (the in-process rig's fixed assignment).
    ``on_progress(frames_done, late_frames)``: the plant calls it about once per second of
    frames and after the last (``duallane node --progress``). Returns the
    :class:`NodeReport`; never raises for bad bus input.
    """
    if name not in NODES:
        raise ValueError(f"unknown node {name!r}; expected one of {', '.join(NODES)}")
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; expected one of {', '.join(MODES)}")
    if frames is None or frame_rate_hz is None:
        if scenario_path is None:
            raise ValueError("give scenario_path, or both frames and frame_rate_hz")
        f, r = scenario_timing(scenario_path)
        frames = f if frames is None else frames
        frame_rate_hz = r if frame_rate_hz is None else frame_rate_hz
    runner = _Runner(
        name,
        mode,  # type: ignore[arg-type]
        session,
        keys,
        stop,
        binding,
        nodes,
        frames,
        frame_rate_hz,
        config or RunnerConfig(),
        wait_for,
        clock,
        default_assignment,
    )
    runner.on_progress = on_progress
    t0, cpu0 = time.monotonic(), time.process_time()
    switch = sys.getswitchinterval()
    runner.report.priority = _policy()
    runner.open()
    if name == DRIVER:
        runner.serve_retained()
    elif name == "supervisor" and hasattr(binding.node, "resume"):
        retained = runner.fetch_retained()
        if retained is not None:
            binding.node.resume(retained)
            runner.report.resumed_epoch = retained.epoch
    if mode == "realtime":
        # What the node built so far lives for the whole run: out of the collector's scans,
        # so a full collection does not stall a frame for milliseconds.
        gc.collect()
        gc.freeze()
        sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
    try:
        if name == DRIVER:
            runner.run_plant()
        else:
            runner.run_follower()
        time.sleep(runner.config.linger_s)
    finally:
        rep = runner.report
        rep.step_us = runner.step_times.summary_us()
        rep.publish_us = runner.put_times.summary_us()
        rep.decode_us = runner.decode_times.summary_us()
        rep.react_us = runner.react_times.summary_us()
        if runner.loop is not None:
            loop = runner.loop.latency.summary_us()
            rep.loop_latency_us = {**loop, "n": runner.loop.measured} if loop else {}
            rep.loop_misses = runner.loop.misses
        runner.answer_pending()
        rep.requests_answered = runner.desk.replies
        rep.requests_repeated = runner.desk.repeated
        rep.reply_errors = runner.desk.reply_errors
        rep.rejects = runner.rejects.as_dict()
        rep.output_rejects = runner.out_rejects.as_dict()
        rep.wall_s = round(time.monotonic() - t0, 3)
        rep.cpu_s = round(time.process_time() - cpu0, 3)
        stats = getattr(binding.node, "stats", None)
        if callable(stats):
            with contextlib.suppress(Exception):  # reporting must not fail the shutdown
                rep.node_stats = dict(stats())
        runner.publish_report()
        time.sleep(min(runner.config.linger_s, 0.05))
        runner.close()
        sys.setswitchinterval(switch)
        gc.unfreeze()
    return rep
