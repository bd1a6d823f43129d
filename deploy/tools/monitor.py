"""``duallane monitor``: a live terminal view of a running rig (drawn with ``rich``).

Shows the nodes alive, the active lane, control mode and epoch, the sensor-to-command loop
latency (p50/p99 over a window), fallback frames (the plant did not apply the assigned
lane's command), per-signal readings, states, residuals and sources, per-key message rates,
messages the monitor rejected, the last switch with its timing chain (onset, confirmation,
isolation, decision, applied; :func:`supervisor.timing.fault_timing`) and the last events.
``--once`` prints one view and exits; ``--duration S`` redraws for S seconds. Without a
terminal it prints plain text (the last view only).

:class:`RigView` is the state, fed message by message with no I/O; :meth:`RigView.render`
is a pure function of it. Drawn with ``rich`` (a core dependency).
"""

from __future__ import annotations

import argparse
import io
import math
import queue
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from bus.codec import Rejected
from bus.errors import UserError
from bus.keys import REL, Keys
from bus.signals import SIGNALS
from deploy.stream.mcap import decode_bus
from deploy.tools.common import add_bus_options, open_tool_session, wait_for_rig

STATE_STYLE = {"ok": "green", "soft": "yellow", "hard": "bold red"}
LATENCY_WINDOW = 500  # frames of sensor -> command latency kept for p50/p99
RATE_WINDOW_S = 2.0  # per-key rates: messages over the last this many seconds
TIMING_KEYS = (REL.diagnosis, REL.assignment, REL.actuator)
TIMING_HISTORY = 3000  # messages of each TIMING_KEYS kept for the last switch's chain
SWITCH_EVENTS = ("lane_switched",)


def configure(parser: argparse.ArgumentParser) -> None:
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--once", action="store_true", help="print one view and exit")
    mode.add_argument("--duration", type=float, default=None, metavar="S",
                      help="run for S seconds, then exit")
    parser.add_argument("--rate", type=float, default=4.0, help="redraws per second (default 4)")
    parser.add_argument("--wait-s", type=float, default=5.0,
                        help="how long to wait for a rig to answer (default 5)")
    add_bus_options(parser)


def _rich() -> Any:
    import rich.console  # a core dependency (the progress display uses it too)

    return rich


@dataclass
class RigView:
    """What the monitor knows about the rig, fed message by message (no I/O).

    ``now`` is the wall clock [s since the Unix epoch] at which a message arrived: the loop
    latency of frame k is the arrival of the applied lane's frame-k command minus the time
    its sensors were sampled (``t_wall``, carried by every message of the frame), so the
    monitor must run on the rig's host (or a host whose clock is synchronised with it).
    """

    prefix: str
    latest: dict[str, Any] = field(default_factory=dict)  # key after prefix -> message
    alive: set[str] = field(default_factory=set)
    rejects: dict[str, int] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    fallback_frames: int = 0
    frames: int = 0
    rig_episodes: int = 0  # rig_overloaded events (supervisor/rig_timing.py)
    rig_marked_frames: int = 0  # frames of the episodes that ended (rig_timing_ok)
    rig_overloaded_k: int | None = None  # frame the open episode started at
    events: deque[Any] = field(default_factory=lambda: deque(maxlen=6))
    latency_ms: deque[float] = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))
    _arrivals: dict[str, deque[float]] = field(default_factory=dict)
    _history: dict[str, deque[Any]] = field(default_factory=dict)  # for the timing chain
    _all_events: deque[Any] = field(default_factory=lambda: deque(maxlen=TIMING_HISTORY))
    _started: Any = None  # the supervisor's supervisor_started event (thresholds, rates)
    _switches: int = 0
    power_limited: Any = None  # the plant's latest power_limited event
    _chain: tuple[int, dict[str, Any] | None] = (0, None)  # (switches seen, cached chain)
    component_fault: Any = None  # the latest component_fault event

    def update(self, key: str, msg: Any, now: float) -> None:
        self.latest[key] = msg
        self.counts[key] = self.counts.get(key, 0) + 1
        self._arrivals.setdefault(key, deque(maxlen=2000)).append(now)
        if key in TIMING_KEYS:
            self._history.setdefault(key, deque(maxlen=TIMING_HISTORY)).append(msg)
        if key == REL.sensors(1):
            self.frames += 1
        elif key == REL.actuator and msg.k > 0 and msg.source != "assigned":
            self.fallback_frames += 1
        elif key.endswith("/command") and msg.lane == self.applied_lane and msg.t_wall > 0:
            self.latency_ms.append((now - msg.t_wall) * 1e3)
        elif key == REL.event:
            self.events.append(msg)
            if msg.kind == "supervisor_started":
                self._started = msg
            else:
                self._all_events.append(msg)
            if msg.kind in SWITCH_EVENTS:
                self._switches += 1
            if msg.kind == "power_limited":
                self.power_limited = msg
            if msg.kind == "component_fault":
                self.component_fault = msg
            if msg.kind == "rig_overloaded":
                self.rig_episodes += 1
                self.rig_overloaded_k = msg.k
            elif msg.kind == "rig_timing_ok":
                self.rig_marked_frames += int(msg.detail.get("marked_frames", 0))
                self.rig_overloaded_k = None

    def reject(self, key: str) -> None:
        self.rejects[key] = self.rejects.get(key, 0) + 1

    @property
    def applied_lane(self) -> str:
        """The lane whose commands the plant applies: the actuator's, else the assignment's."""
        act, asg = self.latest.get(REL.actuator), self.latest.get(REL.assignment)
        if act is not None and act.lane:
            return str(act.lane)
        return str(asg.active_lane) if asg is not None else "A"

    def limits_text(self) -> str:
        """The applied lane's loop in charge, the surge margin (truth and the model's) and
        whether a limit caps the power (the plant's ``power_limited`` event, while the lane
        still rests on that limit)."""
        cmd = self.latest.get(REL.lane_command(self.applied_lane))
        limiter = str(cmd.limiter) if cmd is not None else "-"
        truth, virt = self.latest.get(REL.truth), self.latest.get(REL.virtual)
        sm_t = getattr(truth, "surge_margin_pct", None)
        sm_v = getattr(virt, "surge_margin_pct", None)
        text = (f"in charge: {limiter}   surge margin {_fmt(sm_t)} % (model {_fmt(sm_v)} %)"
                + ("  SURGED" if getattr(truth, "surged", False) else ""))
        pl = self.power_limited
        if pl is not None and pl.detail.get("limit") == limiter:
            text += f"   power limited by {limiter} (since k={pl.k})"
        return text

    def rate(self, key: str, now: float, window_s: float = RATE_WINDOW_S) -> float:
        """Messages per second on ``key`` over the last ``window_s``."""
        recent = [t for t in self._arrivals.get(key, ()) if now - t <= window_s]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-9)

    def frame_rate(self, now: float, window_s: float = RATE_WINDOW_S) -> float:
        return self.rate(REL.sensors(1), now, window_s)

    def latency(self) -> dict[str, float] | None:
        """``n``, ``p50``, ``p99`` [ms] of the sensor -> command latency window."""
        if not self.latency_ms:
            return None
        xs = sorted(self.latency_ms)

        def q(p: float) -> float:
            return xs[min(len(xs) - 1, max(0, math.ceil(p * len(xs)) - 1))]

        return {"n": len(xs), "p50": q(0.50), "p99": q(0.99)}

    def last_switch(self) -> dict[str, Any] | None:
        """The timing chain of the last lane switch (a fault's, or a lane fault's), from the
        messages kept; ``None`` before any switch. Recomputed only while it may still grow
        (a new switch, or its command not applied yet)."""
        seen, chain = self._chain
        if self._switches == 0:
            return None
        if seen == self._switches and chain is not None and chain.get("applied_k") is not None:
            return chain
        from supervisor.timing import fault_timing

        s1 = self.latest.get(REL.sensors(1))
        rate = s1.k / s1.t if s1 is not None and s1.t > 0 else None
        events = ([self._started] if self._started is not None else []) + list(self._all_events)
        stream = [(REL.event, e) for e in events]
        for key in TIMING_KEYS:
            stream += [(key, m) for m in self._history.get(key, ())]
        timing = fault_timing(stream, frame_rate_hz=rate)
        switches = [f for f in timing["faults"] + timing["lane_faults"] if f.get("switched_to")]
        chain = max(switches, key=lambda f: f.get("decision_k") or -1) if switches else None
        self._chain = (self._switches, chain)
        return chain

    def renderable(self, now: float) -> Any:
        """The view as a ``rich`` renderable (a pure function of the state)."""
        _rich()
        from rich.console import Group
        from rich.table import Table
        from rich.text import Text

        s1, s2 = self.latest.get(REL.sensors(1)), self.latest.get(REL.sensors(2))
        virt = self.latest.get(REL.virtual)
        diag = self.latest.get(REL.diagnosis)
        asg = self.latest.get(REL.assignment)
        act = self.latest.get(REL.actuator)
        head = Text.assemble((f"duallane rig {self.prefix}", "bold"),
                             f"   alive: {', '.join(sorted(self.alive)) or '-'}")
        lines: list[Any] = [head]
        if s1 is not None:
            lines.append(Text(f"frame {s1.k}  t = {s1.t:.2f} s  rate "
                              f"{self.frame_rate(now):.1f} Hz  fallback frames "
                              f"{self.fallback_frames}"))
        else:
            lines.append(Text("no sensor frame yet"))
        if self.rig_episodes:
            now_k = s1.k if s1 is not None else 0
            open_ = ("" if self.rig_overloaded_k is None else
                     f", overloaded now: {now_k - self.rig_overloaded_k + 1} frames marked")
            lines.append(Text(f"rig timing: {self.rig_episodes} overload episode(s), "
                              f"{self.rig_marked_frames} frames marked{open_}",
                              style="bold red" if self.rig_overloaded_k is not None else ""))
        if asg is not None:
            lines.append(Text.assemble("active lane ", (asg.active_lane, "bold"),
                                       f"  mode {asg.mode}  epoch {asg.epoch}"))
        if act is not None:
            lines.append(Text(f"fuel applied {act.wf_applied:.4f} kg/s from lane "
                              f"{act.lane or '-'} ({act.source})"))
        lines.append(Text(self.limits_text()))
        lat = self.latency()
        lines.append(Text("loop latency sensor -> command: " + (
            "-" if lat is None else f"p50 {lat['p50']:.1f} ms  p99 {lat['p99']:.1f} ms  "
                                    f"(lane {self.applied_lane}, last {lat['n']} frames)")))
        sig = Table(box=None, pad_edge=False, header_style="bold")
        for name, justify in (("signal", "left"), ("ch1", "right"), ("ch2", "right"),
                              ("virtual", "right"), ("r_cc", "right"), ("r_a1", "right"),
                              ("r_a2", "right"), ("state", "left"), ("sources A/B", "left")):
            sig.add_column(name, justify=justify)  # type: ignore[arg-type]
        for s in SIGNALS:
            state = diag.state.get(s, ("-", "-")) if diag else ("-", "-")
            states = Text("/").join(Text(st, STATE_STYLE.get(st, "")) for st in state)
            r_a = diag.r_a.get(s, (math.nan, math.nan)) if diag else (math.nan, math.nan)
            src = asg.sources if asg else {}
            sources = "/".join(src.get(lane, {}).get(s, "-") for lane in ("A", "B"))
            sig.add_row(s, _num(s1, s), _num(s2, s), _num(virt, s),
                        _fmt(diag.r_cc.get(s) if diag else None), _fmt(r_a[0]), _fmt(r_a[1]),
                        states, sources)
        rates = Table(box=None, pad_edge=False, header_style="bold")
        for name, justify in (("key", "left"), ("Hz", "right"), ("messages", "right"),
                              ("rejected", "right")):
            rates.add_column(name, justify=justify)  # type: ignore[arg-type]
        for key in sorted(set(self.counts) | set(self.rejects)):
            rates.add_row(key, f"{self.rate(key, now):.1f}", str(self.counts.get(key, 0)),
                          str(self.rejects.get(key, 0)))
        total = sum(self.rejects.values())
        tail = [Text(f"rejected messages: {total}" + (
            "  (" + ", ".join(f"{k} {n}" for k, n in sorted(self.rejects.items())) + ")"
            if total else "")), Text("last switch: " + _switch_text(self.last_switch())),
            Text("component fault: " + _component_text(self.component_fault)),
            Text("events:")]
        tail += [Text(f"  k={e.k:<6} {e.kind} {_short(e.detail)}") for e in self.events] or [
            Text("  -")]
        return Group(*lines, Text(""), sig, Text(""), rates, Text(""), *tail)

    def render(self, now: float, colour: bool = False, width: int = 110) -> str:
        """The view as text (ANSI colours with ``colour``)."""
        rich = _rich()
        out = io.StringIO()
        console = rich.console.Console(file=out, width=width, force_terminal=colour,
                                       color_system="standard" if colour else None,
                                       highlight=False)
        console.print(self.renderable(now))
        return out.getvalue().rstrip("\n")


def _switch_text(chain: dict[str, Any] | None) -> str:
    if chain is None:
        return "-"

    def ms(name: str) -> str:
        x = chain.get(f"{name}_s")
        return "-" if x is None else f"+{1000 * x:.0f} ms"

    if "lane" in chain:  # a lane fault's chain starts at its detection
        return (f"to lane {chain['switched_to']} on lane {chain['lane']} {chain['fault']} "
                f"(detected k={chain['detected_k']})\n  decision k={chain['decision_k']}, "
                f"applied {ms('applied')}")
    fits = chain.get("fits_critical_time")
    return (f"to lane {chain['switched_to']} on {chain['signal']}/{chain['channel']} "
            f"{chain['kind']} (onset k={chain['onset_k']})\n  confirmed {ms('confirmed')}, "
            f"isolated {ms('isolated')}, decision {ms('decision')}, applied {ms('applied')}"
            + ("" if fits is None else
               f", within {1000 * chain['critical_time_s']:.0f} ms: {'yes' if fits else 'NO'}"))


def _fmt(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.2f}"


def _num(msg: Any, sig: str) -> str:
    v = None if msg is None else msg.values.get(sig)
    if v is None or not math.isfinite(v):
        return "-"
    return f"{v:.5g}"


def _component_text(e: Any) -> str:
    """The latest ``component_fault`` event in one line: module, losses, when."""
    if e is None:
        return "-"
    d = e.detail if isinstance(e.detail, dict) else {}
    losses = d.get("losses_pct") or {}
    loss = ", ".join(f"{p} -{v:.1f} %" for p, v in losses.items()
                     if isinstance(v, int | float)) or "-"
    revised = " (revised)" if d.get("revised") else ""
    return f"{d.get('module', '?')}{revised}: {loss} at t={e.t:.2f} s"


def _short(detail: dict[str, Any], width: int = 70) -> str:
    text = " ".join(f"{k}={v}" for k, v in detail.items())
    return text if len(text) <= width else text[: width - 1] + "…"


def main(args: argparse.Namespace) -> int:
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration: expected a positive number of seconds, got {args.duration}")
    if not 0 < args.rate <= 50:
        raise UserError(f"--rate: expected 0 < rate <= 50, got {args.rate}")
    rich = _rich()
    from rich.live import Live

    keys = Keys(args.prefix)
    head = args.prefix + "/"
    alive_head = keys.alive("")
    view = RigView(args.prefix)
    # zenoh callbacks only enqueue: (key, payload, wall time) or (node, None, +1/-1)
    inbox: queue.SimpleQueue[tuple[str, bytes | None, float]] = queue.SimpleQueue()
    tty = sys.stdout.isatty()
    session = open_tool_session(args)
    try:
        view.alive.update(wait_for_rig(session, keys, args.wait_s))
        sub = session.declare_subscriber(
            keys.everything,
            lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes(), time.time())))
        live = session.liveliness().declare_subscriber(
            keys.alive("*"),
            lambda s: inbox.put((str(s.key_expr)[len(alive_head):], None,
                                 1.0 if str(s.kind).endswith("PUT") else -1.0)),
            history=True)
        start = time.monotonic()
        # --once: a short look, long enough to see a few frames
        end = start + (1.0 if args.once else args.duration if args.duration else math.inf)
        screen = Live(console=rich.console.Console(), auto_refresh=False,
                      redirect_stdout=False) if tty else None
        next_draw = start
        try:
            if screen is not None:
                screen.start()
            while (now := time.monotonic()) < end:
                while True:
                    try:
                        key, payload, stamp = inbox.get_nowait()
                    except queue.Empty:
                        break
                    if payload is None:
                        (view.alive.add if stamp > 0 else view.alive.discard)(key)
                        continue
                    rel = key[len(head):] if key.startswith(head) else key
                    try:
                        view.update(rel, decode_bus(rel, payload), stamp)
                    except Rejected:
                        view.reject(rel)
                if screen is not None and now >= next_draw:
                    screen.update(view.renderable(time.time()), refresh=True)
                    next_draw = now + 1.0 / args.rate
                time.sleep(0.02)
        except KeyboardInterrupt:
            pass
        finally:
            if screen is not None:
                screen.stop()
            sub.undeclare()
            live.undeclare()
        if screen is None:
            print(view.render(time.time(), colour=False))
    finally:
        session.close()
    return 0
