"""``duallane monitor``: a live terminal view of a running rig (plain ANSI redraw).

Shows the nodes alive, the active lane, control mode and epoch, per-signal readings, states,
residuals and sources, the frame rate, fallback frames (the assigned lane's command was not
there in time and the plant fell back), messages the monitor rejected, and the last events.
``--once`` prints one view and exits; ``--duration S`` redraws for S seconds. Without a
terminal it prints plain text (the last view only).
"""

from __future__ import annotations

import argparse
import math
import queue
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from bus.codec import Rejected
from bus.errors import UserError
from bus.keys import Keys
from bus.signals import SIGNALS
from deploy.recording import decode_bus
from deploy.tools.common import add_bus_options, open_tool_session, wait_for_rig

CLEAR = "\x1b[H\x1b[2J"
BOLD, RED, YELLOW, GREEN, RESET = "\x1b[1m", "\x1b[31m", "\x1b[33m", "\x1b[32m", "\x1b[0m"
STATE_COLOUR = {"ok": GREEN, "soft": YELLOW, "hard": RED}


def configure(parser: argparse.ArgumentParser) -> None:
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--once", action="store_true", help="print one view and exit")
    mode.add_argument("--duration", type=float, default=None, metavar="S",
                      help="run for S seconds, then exit")
    parser.add_argument("--rate", type=float, default=4.0, help="redraws per second (default 4)")
    parser.add_argument("--wait-s", type=float, default=5.0,
                        help="how long to wait for a rig to answer (default 5)")
    add_bus_options(parser)


@dataclass
class RigView:
    """What the monitor knows about the rig, fed message by message (no I/O)."""

    prefix: str
    latest: dict[str, Any] = field(default_factory=dict)  # key after prefix -> message
    alive: set[str] = field(default_factory=set)
    rejects: dict[str, int] = field(default_factory=dict)
    fallback_frames: int = 0
    frames: int = 0
    events: deque[Any] = field(default_factory=lambda: deque(maxlen=6))
    _frame_times: deque[float] = field(default_factory=lambda: deque(maxlen=400))

    def update(self, key: str, msg: Any, now: float) -> None:
        self.latest[key] = msg
        if key == "plant/sensors/1":
            self.frames += 1
            self._frame_times.append(now)
        elif key == "plant/actuator" and getattr(msg, "k", 0) > 0 and msg.source != "assigned":
            self.fallback_frames += 1
        elif key == "supervisor/event":
            self.events.append(msg)

    def reject(self, key: str) -> None:
        self.rejects[key] = self.rejects.get(key, 0) + 1

    def frame_rate(self, now: float, window_s: float = 2.0) -> float:
        recent = [t for t in self._frame_times if now - t <= window_s]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-9)

    def render(self, now: float, colour: bool = False) -> str:
        def c(code: str, text: str) -> str:
            return f"{code}{text}{RESET}" if colour else text

        s1, s2 = self.latest.get("plant/sensors/1"), self.latest.get("plant/sensors/2")
        virt = self.latest.get("virtual/estimate")
        diag = self.latest.get("supervisor/diagnosis")
        asg = self.latest.get("supervisor/assignment")
        act = self.latest.get("plant/actuator")
        lines = [c(BOLD, f"duallane rig {self.prefix}") +
                 f"   alive: {', '.join(sorted(self.alive)) or '-'}"]
        if s1 is not None:
            lines.append(f"frame {s1.k}  t = {s1.t:.2f} s  rate {self.frame_rate(now):.1f} Hz  "
                         f"fallback frames {self.fallback_frames}")
        else:
            lines.append("no sensor frame yet")
        if asg is not None:
            lines.append("active lane " + c(BOLD, asg.active_lane) +
                         f"  mode {asg.mode}  epoch {asg.epoch}")
        if act is not None:
            lines.append(f"fuel applied {act.wf_applied:.4f} kg/s from lane {act.lane or '-'} "
                         f"({act.source})")
        header = (f"{'signal':<6} {'ch1':>11} {'ch2':>11} {'virtual':>11} {'r_cc':>6} "
                  f"{'r_a1':>6} {'r_a2':>6}  {'state':<11} sources A/B")
        lines += ["", header]
        for sig in SIGNALS:
            state = diag.state.get(sig, ("-", "-")) if diag else ("-", "-")
            states = "/".join(c(STATE_COLOUR.get(st, ""), st) if colour else st for st in state)
            r_a = diag.r_a.get(sig, (math.nan, math.nan)) if diag else (math.nan, math.nan)
            src = asg.sources if asg else {}
            sources = "/".join(src.get(lane, {}).get(sig, "-") for lane in ("A", "B"))
            lines.append(
                f"{sig:<6} {_num(s1, sig):>11} {_num(s2, sig):>11} {_num(virt, sig):>11} "
                f"{_fmt(diag.r_cc.get(sig) if diag else None):>6} {_fmt(r_a[0]):>6} "
                f"{_fmt(r_a[1]):>6}  {states:<11} {sources}"
            )
        lines.append("")
        total = sum(self.rejects.values())
        lines.append(f"rejected messages: {total}" + (
            "  (" + ", ".join(f"{k} {n}" for k, n in sorted(self.rejects.items())) + ")"
            if total else ""))
        lines.append("events:")
        lines += [f"  k={e.k:<6} {e.kind} {_short(e.detail)}" for e in self.events] or ["  -"]
        return "\n".join(lines)


def _fmt(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.2f}"


def _num(msg: Any, sig: str) -> str:
    v = None if msg is None else msg.values.get(sig)
    if v is None or not math.isfinite(v):
        return "-"
    return f"{v:.5g}"


def _short(detail: dict[str, Any], width: int = 70) -> str:
    text = " ".join(f"{k}={v}" for k, v in detail.items())
    return text if len(text) <= width else text[: width - 1] + "…"


def main(args: argparse.Namespace) -> int:
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration: expected a positive number of seconds, got {args.duration}")
    if not 0 < args.rate <= 50:
        raise UserError(f"--rate: expected 0 < rate <= 50, got {args.rate}")
    keys = Keys(args.prefix)
    head = args.prefix + "/"
    view = RigView(args.prefix)
    inbox: queue.SimpleQueue[tuple[str, bytes, float]] = queue.SimpleQueue()
    tty = sys.stdout.isatty()
    session = open_tool_session(args)
    try:
        view.alive.update(wait_for_rig(session, keys, args.wait_s))
        sub = session.declare_subscriber(
            keys.everything,
            lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes(), time.monotonic())),
        )
        alive_head = keys.alive("")

        def on_alive(sample: Any) -> None:
            node = str(sample.key_expr)[len(alive_head):]
            if str(sample.kind).endswith("PUT"):
                view.alive.add(node)
            else:
                view.alive.discard(node)

        live = session.liveliness().declare_subscriber(keys.alive("*"), on_alive, history=True)
        start = time.monotonic()
        # --once: a short look, long enough to see a few frames
        end = start + (1.0 if args.once else args.duration if args.duration else math.inf)
        next_draw = start
        try:
            while (now := time.monotonic()) < end:
                while True:
                    try:
                        key, payload, t_rx = inbox.get_nowait()
                    except queue.Empty:
                        break
                    if not key.startswith(head) or key[len(head):].startswith("alive/"):
                        continue
                    rel = key[len(head):]
                    try:
                        view.update(rel, decode_bus(rel, payload), t_rx)
                    except Rejected:
                        view.reject(rel)
                if tty and now >= next_draw:
                    sys.stdout.write(CLEAR + view.render(now, colour=True) + "\n")
                    sys.stdout.flush()
                    next_draw = now + 1.0 / args.rate
                time.sleep(0.02)
        except KeyboardInterrupt:
            pass
        finally:
            sub.undeclare()
            live.undeclare()
        if not tty:
            print(view.render(time.monotonic(), colour=False))
    finally:
        session.close()
    return 0
