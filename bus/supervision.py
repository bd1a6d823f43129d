"""Is the supervisor still there? The plant's and the lanes' watch on it.

:class:`SupervisorWatch` is plain logic (no I/O, no clock): once per frame it is handed the
latest assignment the node holds and, over zenoh in realtime, the supervisor's liveliness. The
supervisor publishes an assignment every frame, so the assignment is its heartbeat:

- *lost* when its liveliness token, once seen, is gone (the process ended), or when the newest
  assignment is more than ``deadline_frames`` older than the node's frame (a hung process keeps
  its token; a cut link or a stalled loop look the same);
- *back* when an assignment within the deadline arrives again (and its token, where known, is
  present).

Each change is one event, ``supervisor_lost`` or ``supervisor_back`` (docs/interfaces.md
"Rig faults"). The watch arms only on an assignment from the supervisor (``src``), so a run
without one (the rig's fixed assignment) never raises the alarm. While it is lost the node holds
the last assignment; the lanes run their conservative settings (docs/reliability.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final

from bus.messages import Event

SUPERVISOR: Final = "supervisor"
LOST: Final = "supervisor_lost"
BACK: Final = "supervisor_back"


@dataclass
class SupervisorWatch:
    """Liveliness plus a deadline on ``supervisor/assignment``; see the module docstring."""

    src: str  # the watching node's id, the events' ``src``
    frame_rate_hz: float
    deadline_frames: int = 10
    lost: bool = False
    armed: bool = False
    token_seen: bool = False
    lost_at: int = -1  # frame of the node at which the loss was detected
    last_frame: int = -1  # newest assignment frame seen

    def step(self, k: int, assignment: Any, alive: Mapping[str, bool] | None,
             t_wall: float) -> list[Event]:
        """Frame ``k`` of the watching node: ``[]``, or the one event of a change."""
        a_k = getattr(assignment, "k", None)
        if getattr(assignment, "src", None) == SUPERVISOR and isinstance(a_k, int):
            self.armed = True
            self.last_frame = max(self.last_frame, a_k)
        up = None if alive is None else alive.get(SUPERVISOR)
        self.token_seen |= bool(up)
        if not self.armed:
            return []
        gone = up is False and self.token_seen
        stale = k - self.last_frame > self.deadline_frames
        if not self.lost and (gone or stale):
            self.lost, self.lost_at = True, k
            reason = ("liveliness token gone (process ended)" if gone else
                      f"no assignment for {k - self.last_frame} frames "
                      f"(deadline {self.deadline_frames})")
            return [self._event(LOST, k, t_wall, reason=reason, last_frame=self.last_frame,
                                epoch=getattr(assignment, "epoch", -1),
                                active_lane=getattr(assignment, "active_lane", ""),
                                hold="last assignment, conservative mode")]
        if self.lost and not gone and not stale and up is not False:
            self.lost = False
            return [self._event(BACK, k, t_wall, lost_frames=k - self.lost_at,
                                epoch=getattr(assignment, "epoch", -1),
                                active_lane=getattr(assignment, "active_lane", ""))]
        return []

    def _event(self, kind: str, k: int, t_wall: float, **detail: Any) -> Event:
        return Event(k=k, t=k / self.frame_rate_hz, src=self.src, t_wall=t_wall, kind=kind,
                     detail=detail)
