"""Reset requests, a part of :class:`supervisor.node.Supervisor`: what an operator's reset
clears (a channel back in band, a lane fresh again) and what it refuses, one answer each."""

from __future__ import annotations

from typing import Any

from bus.messages import Event, ResetRequest
from bus.requests import Answer
from bus.signals import SIGNALS


class ResetDesk:
    """The supervisor's answers to reset requests (a mixin of
    :class:`supervisor.node.Supervisor`)."""

    def _handle_requests(self, requests: list[Any], events: list[Event],
                         t_wall: float) -> list[Answer]:
        """Reset requests: one answer each (accepted when something could be cleared or
        nothing needed it; refused when every latched fault it names stays)."""
        answers = []
        for req in requests:
            if not isinstance(req, ResetRequest):
                answers.append(Answer(False, why=f"not a reset request ({type(req).__name__})"))
                continue
            what, ch = req.what, req.channel
            if what not in ("all", "sensors", "lanes", *SIGNALS) or ch not in (0, 1, 2):
                events.append(self._event("reset_rejected", t_wall, what=what, channel=ch,
                                          reason="unknown target"))
                answers.append(Answer(False, events[-1], f"unknown target {what!r}/{ch!r}"))
                continue
            accepted: list[str] = []
            rejected: dict[str, str] = {}
            if what != "lanes":
                signals = SIGNALS if what in ("all", "sensors") else (what,)
                for s in signals:
                    d = self.diag[s]
                    for c in (1, 2) if ch == 0 else (ch,):
                        if d.state[c - 1] == "ok":
                            continue
                        ok, why = d.in_band(c)
                        if ok:
                            d.reset(c)
                            accepted.append(f"{s}/{c}")
                        else:
                            rejected[f"{s}/{c}"] = why
                    if d.unresolved and d.state == ["ok", "ok"]:
                        d.unresolved = False
                        accepted.append(f"{s}/cross_check")
            if what in ("all", "lanes"):
                for lane, w in self.lanes.items():
                    if not w.fault:
                        continue
                    fresh = (self.k - w.last_cmd_frame_seen <= self.config.lane.
                             command_deadline_frames and w.invalid_run == 0 and
                             self.k - w.last_hb_rise <= self.config.lane.heartbeat_deadline_frames)
                    if fresh:
                        w.fault = ""
                        accepted.append(f"lane_{lane}")
                    else:
                        rejected[f"lane_{lane}"] = f"lane still {w.fault}"
            kind = "reset_rejected" if rejected and not accepted else "reset_accepted"
            events.append(self._event(kind, t_wall, what=what, channel=ch,
                                      cleared=accepted, refused=rejected))
            refused = "; ".join(f"{n}: {why}" for n, why in rejected.items())
            answers.append(Answer(kind == "reset_accepted", events[-1],
                                  "" if kind == "reset_accepted" else refused))
        return answers
