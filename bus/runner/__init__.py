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
import os
import queue
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, Final, Literal

import zenoh

from bus.codec import (
    ENCODING,
    Freshness,
    RejectCounter,
    Rejected,
    decode,
    encode,
)
from bus.graph import NodeBinding, NodeSpec, rig_graph
from bus.keys import Keys, KeySpec
from bus.messages import Assignment, Event
from bus.requests import RequestDesk
from bus.rig import DISTRIBUTED_MODES, DRIVER, RESUMER
from bus.runner.config import RunnerConfig, scenario_timing
from bus.runner.inbox import Inbox, Store, missing
from bus.runner.loops import Loops
from bus.runner.report import LoopLatency, NodeReport, StepTimes
from bus.signals import LANES, NODES

__all__ = [
    "CONTROL_KEYS_PRIORITY",
    "DRIVER",
    "REALTIME_SWITCH_INTERVAL_S",
    "LoopLatency",
    "NodeBinding",
    "NodeReport",
    "RunnerConfig",
    "StepTimes",
    "Store",
    "missing",
    "run_node",
    "scenario_timing",
]

Mode = Literal["lockstep", "realtime"]

CONTROL_KEYS_PRIORITY: Final = zenoh.Priority.DATA_HIGH
REALTIME_SWITCH_INTERVAL_S: Final = 5e-4
"""GIL switch interval of a realtime process: zenoh's threads run the callbacks (and stamp
arrivals) in Python, and must not wait the default 5 ms while another thread holds the GIL."""


class _Runner(Inbox, Loops):
    """One node's run over zenoh: its entities, inbox (:class:`Inbox`), step and loops
    (:class:`Loops`)."""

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
        self.defaults = ({} if RESUMER in self.nodes or default_assignment is None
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

    # -- zenoh side: the callbacks are the inbox's (bus/runner/inbox.py) ---------------------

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
            *(self.keys.lane_command(x) for x in LANES),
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
    if mode not in DISTRIBUTED_MODES:
        raise ValueError(f"unknown mode {mode!r}; expected one of {', '.join(DISTRIBUTED_MODES)}")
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
    elif name == RESUMER and hasattr(binding.node, "resume"):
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
