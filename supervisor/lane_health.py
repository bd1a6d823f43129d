"""Lane health, a part of :class:`supervisor.node.Supervisor`: liveliness, heartbeat, command
deadline and validity per lane, lateness, and rejoining (docs/architecture.md "Lane health")."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from bus.codec import Invalid
from bus.messages import Event, LaneCommand
from bus.signals import LANE_CHANNEL, LANES
from supervisor.frame import SupervisorInputs


@dataclass
class LaneWatch:
    """Liveliness, heartbeat and command validity of one lane."""

    last_cmd_k: int = -1
    last_cmd_frame_seen: int = -1  # supervisor frame at which a fresh command last arrived
    last_hb: int = -1
    last_hb_rise: int = -1
    invalid_run: int = 0
    last_invalid: str = ""
    fault: str = ""  # "" | "stopped" | "hung" | "invalid"
    token_seen: bool = False  # its liveliness token was seen (zenoh runs only)
    fresh_since: int = -1  # faulted lane: frame since which it is fresh again (-1: it is not)
    checked_k: int = -1  # the frame of the previous check
    misses: deque[int] = field(default_factory=deque)  # frames its command was late at
    late_flagged: bool = False  # lane_late raised for the misses in the window


class LaneHealth:
    """The supervisor's lane watch (a mixin of :class:`supervisor.node.Supervisor`: the
    watches, frame index, epochs and diagnosers are the supervisor's)."""

    def _check_lanes(self, inputs: SupervisorInputs, events: list[Event],
                     t_wall: float) -> None:
        cfg = self.config.lane
        for lane in LANES:
            w = self.lanes[lane]
            cmd = inputs.lane_commands.get(lane)
            status = inputs.lane_status.get(lane)
            if cmd is not None and cmd.k != w.last_cmd_k:
                why = self._invalid_command(cmd, w)
                w.last_cmd_k = max(w.last_cmd_k, cmd.k)
                w.last_cmd_frame_seen = self.k
                if why:
                    w.invalid_run += 1
                    w.last_invalid = why
                else:
                    w.invalid_run = 0
            if status is not None and status.heartbeat != w.last_hb:
                w.last_hb = status.heartbeat
                w.last_hb_rise = self.k
            up = None if inputs.alive is None else inputs.alive.get(f"lane_{lane}")
            if up:
                w.token_seen = True
            if w.fault:
                self._maybe_rejoin(lane, w, up, events, t_wall)
                continue
            self._count_misses(lane, w, cmd, events, t_wall)
            if self.k < self.first_k + cfg.startup_grace_frames:
                continue
            fault, detail = "", ""
            # A token gone is a process that ended; it stopped before this frame only if
            # this frame's command is not in (a lane that ran to its last frame and exited
            # while the supervisor, late, still steps that frame has not stopped).
            if up is False and w.token_seen and w.last_cmd_k < self.k:
                fault, detail = "stopped", "liveliness token gone (process ended)"
            elif w.invalid_run >= cfg.invalid_persistence:
                fault, detail = "invalid", w.last_invalid
            elif self.k - w.last_cmd_frame_seen > cfg.command_deadline_frames:
                fault = "stopped"
                detail = f"no command since frame {w.last_cmd_k}"
            elif self.k - w.last_hb_rise > cfg.heartbeat_deadline_frames:
                fault = "hung"
                detail = f"heartbeat {w.last_hb} unchanged since frame {w.last_hb_rise}"
            if fault:
                w.fault = fault
                events.append(self._event("lane_fault", t_wall, lane=lane, fault=fault,
                                          detail=detail, active=(lane == self.active_lane)))

    def _count_misses(self, lane: str, w: LaneWatch, cmd: LaneCommand | Invalid | None,
                      events: list[Event], t_wall: float) -> None:
        """A healthy lane whose frame-k command is not in the supervisor's frame k (which
        gathers it, as the plant does for frame k+1) missed its deadline;
        ``late_alarm_frames`` misses within ``rejoin_holdoff_frames`` raise
        ``lane_late`` (an alarm: control moves only at the command deadline). Only frames
        that follow the supervisor's previous one count: after its own skip every lane
        looks late."""
        cfg = self.config.lane
        contiguous, w.checked_k = self.k == w.checked_k + 1, self.k
        if (contiguous and self.k >= self.first_k + cfg.startup_grace_frames
                and (cmd is None or cmd.k < self.k)):
            w.misses.append(self.k)
        while w.misses and w.misses[0] <= self.k - cfg.rejoin_holdoff_frames:
            w.misses.popleft()
        if len(w.misses) >= cfg.late_alarm_frames and not w.late_flagged:
            w.late_flagged = True
            events.append(self._event("lane_late", t_wall, lane=lane, missed=len(w.misses),
                                      window_frames=cfg.rejoin_holdoff_frames,
                                      active=(lane == self.active_lane)))
        elif not w.misses:
            w.late_flagged = False

    def _maybe_rejoin(self, lane: str, w: LaneWatch, up: bool | None, events: list[Event],
                      t_wall: float) -> None:
        """A faulted lane that is fresh again for the hold-off rejoins as standby: stopped,
        hung, or invalid for a reason that has passed (a stale epoch after a stall); one
        invalid command restarts the hold-off, so a lane whose fault persists stays out."""
        cfg = self.config.lane
        # Fresh: a new command and a heartbeat rise within the last 2 frames (realtime lets
        # a frame's command miss the supervisor's gather now and then), every command valid.
        fresh = (w.fault in ("stopped", "hung", "invalid") and up is not False
                 and w.invalid_run == 0
                 and self.k - w.last_cmd_frame_seen <= 2
                 and self.k - w.last_hb_rise <= 2)
        if not fresh:
            w.fresh_since = -1
            return
        if w.fresh_since < 0:
            w.fresh_since = self.k
        if self.k - w.fresh_since >= cfg.rejoin_holdoff_frames:
            events.append(self._event("lane_rejoined", t_wall, lane=lane, fault=w.fault,
                                      fresh_frames=self.k - w.fresh_since,
                                      role="active" if lane == self.active_lane else "standby"))
            w.fault, w.fresh_since = "", -1
            self.no_healthy_lane_reported = False

    def _invalid_command(self, cmd: LaneCommand | Invalid, w: LaneWatch) -> str:
        """Why a fresh command is invalid, or '' when it is fine: the edge's verdict on its
        shape and range, else the order and epochs it must agree with (this node's state)."""
        if type(cmd) is Invalid:
            return f"rejected at the edge ({cmd.reason}): {cmd.detail}"
        if cmd.k > self.k:
            return f"frame {cmd.k} from the future (now {self.k})"
        if cmd.k < w.last_cmd_k:
            return f"frame {cmd.k} older than the previous command ({w.last_cmd_k})"
        # The lane acts on the assignment of an earlier frame: accept any epoch in force
        # within the grace window, never one not issued yet.
        newest = self.epoch
        oldest = self._epoch_at(self.steps - 2 - self.config.lane.epoch_grace_frames)
        if cmd.epoch > newest:
            return f"epoch {cmd.epoch} not issued (current {newest})"
        if self.epoch_history and cmd.epoch < oldest:
            return f"epoch {cmd.epoch} outdated (oldest accepted {oldest})"
        return ""

    def _lane_usable(self, lane: str) -> bool:
        return not self.lanes[lane].fault

    def _channel_clean(self, lane: str) -> bool:
        i = LANE_CHANNEL[lane] - 1
        return all(d.state[i] != "hard" for d in self.diag.values())
