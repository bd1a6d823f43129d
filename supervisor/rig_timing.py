"""Is the host failing the rig? Frames with late or stale inputs, marked (realtime only).

A realtime rig on a loaded or stalled machine gets frames whose inputs come late: the plant
sampled them late (it paces frame k at ``t0 + k / rate`` and bursts to catch up after a
stall), or the supervisor steps them long after their sample, or it never sees some frames
at all (it skips to the newest when far behind). A lane then misses its deadlines, an
estimate looks stale and residuals compare readings of different moments, none of which is
a fault of a sensor or a lane. :class:`RigTimingWatch` is plain logic (no I/O, no clock of
its own), fed once per frame with what the messages carry and the wall-clock time at which
the runner stepped the frame (``now_wall``: None in process and in lockstep, where no frame
is ever marked, so those runs are unchanged):

- *plant lateness*: sensors(k) carry their sample time ``t_wall``; on time,
  ``t_wall - k / rate`` is constant, so its rise above its minimum over the last
  ``window_frames`` is how late the plant sampled frame k;
- *supervisor lag*: ``now_wall - t_wall``, the sample's age when the supervisor steps it;
- *skipped frames*: the frames between the supervisor's previous frame and this one.

A frame is **late** when the plant's lateness or the supervisor's lag exceeds
``late_frames`` frame periods, or more than ``late_frames`` frames were passed over (not
in the supervisor's first ``startup_frames``: its own start-up is slow by itself). The
first late frame opens an episode, ``rig_overloaded`` (the late-frame counts so far); it
ends after ``clear_frames`` consecutive frames on time, ``rig_timing_ok`` (the episode's
counts). Every frame of an episode is **marked**: the supervisor confirms no sensor or lane
fault on it, and keeps nothing of it for later (the diagnosers' state of a marked frame is
dropped, the lanes' deadlines count from its end, its invalid or late commands are not
counted), so diagnosis resumes with no leftover (docs/reliability.md "The host's own timing").
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Final

from bus.messages import Event

OVERLOADED: Final = "rig_overloaded"
TIMING_OK: Final = "rig_timing_ok"


@dataclass(frozen=True, slots=True)
class RigTimingConfig:
    """Bounds of a late frame (in frame periods) and the end of an episode."""

    late_frames: float = 3.0
    """A frame is late beyond this many frame periods of plant lateness or supervisor lag,
    or this many frames passed over (3: 30 ms at 100 Hz, well above a loaded machine's
    scheduling jitter under SCHED_FIFO, well below the 7-frame command deadline)."""
    clear_frames: int = 20
    """Consecutive frames on time that end an episode (200 ms at 100 Hz: the nodes that
    were behind have caught up by then)."""
    startup_frames: int = 20
    """Frames from the supervisor's first during which nothing is late: its first steps are
    slow by themselves (set-up, first decodes), and the lanes' deadlines have the same
    start-up grace (``startup_grace_frames``)."""
    window_frames: int = 500
    """Frames over which the plant's on-time schedule (the minimum of ``t_wall - k/rate``)
    is kept; a wall-clock step is forgotten after it."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.late_frames) and self.late_frames > 0):
            raise ValueError(f"late_frames must be a finite number > 0, got {self.late_frames}")
        for name, least in (("clear_frames", 1), ("startup_frames", 0), ("window_frames", 2)):
            if getattr(self, name) < least:
                raise ValueError(f"{name} must be >= {least}, got {getattr(self, name)}")


@dataclass
class RigTimingWatch:
    """Marks frames whose inputs the host made late; see the module docstring."""

    frame_rate_hz: float
    config: RigTimingConfig = field(default_factory=RigTimingConfig)
    src: str = "supervisor"
    marked: bool = False  # the frame of the latest step is marked
    in_episode: bool = False
    marked_frames: int = 0  # every frame of every episode
    late_frames: int = 0  # the frames over a bound
    episodes: int = 0
    skipped_frames: int = 0  # frames passed over (in episodes)
    _prev_k: int = -1
    _first_k: int = -1
    _on_time: int = 0
    _episode: dict[str, Any] = field(default_factory=dict)
    _schedule: deque[tuple[int, float]] = field(default_factory=deque)  # sliding minimum

    def step(self, k: int, sample_wall: float, now_wall: float | None) -> list[Event]:
        """Frame ``k`` (sensors sampled at ``sample_wall``), stepped at ``now_wall``:
        ``[]`` or the event of an episode's start or end; :attr:`marked` says whether
        frame ``k`` is marked."""
        prev, self._prev_k = self._prev_k, k
        if self._first_k < 0:
            self._first_k = k
        if now_wall is None or sample_wall <= 0.0:
            self.marked = False
            return []
        dt = 1.0 / self.frame_rate_hz
        plant_late = self._plant_lateness(k, sample_wall - k * dt)
        lag = now_wall - sample_wall
        skipped = max(0, k - prev - 1) if prev >= 0 else 0
        bound = self.config.late_frames
        late = (k >= self._first_k + self.config.startup_frames
                and (plant_late > bound * dt or lag > bound * dt or skipped > bound))
        events: list[Event] = []
        if late:
            self.late_frames += 1
            self._on_time = 0
            if not self.in_episode:
                self.in_episode = True
                self.episodes += 1
                self._episode = {"from_k": k, "late_frames": 0, "marked_frames": 0,
                                 "skipped_frames": 0, "plant_late_ms_max": 0.0,
                                 "lag_ms_max": 0.0}
                events.append(self._event(
                    OVERLOADED, k, sample_wall, plant_late_ms=round(plant_late * 1e3, 1),
                    lag_ms=round(lag * 1e3, 1), skipped_frames=skipped,
                    late_frames=1, late_frames_total=self.late_frames,
                    bound_ms=round(bound * dt * 1e3, 1),
                    action="no sensor or lane fault confirmed until timing is back"))
            ep = self._episode
            ep["late_frames"] += 1
            ep["plant_late_ms_max"] = max(ep["plant_late_ms_max"], round(plant_late * 1e3, 1))
            ep["lag_ms_max"] = max(ep["lag_ms_max"], round(lag * 1e3, 1))
        elif self.in_episode:
            self._on_time += 1
        self.marked = self.in_episode
        if self.in_episode:
            self.marked_frames += 1
            self.skipped_frames += skipped
            self._episode["marked_frames"] += 1
            self._episode["skipped_frames"] += skipped
            if self._on_time >= self.config.clear_frames:
                self.in_episode = False
                ep = self._episode
                events.append(self._event(TIMING_OK, k, sample_wall, **ep,
                                          episode_frames=k - ep["from_k"] + 1,
                                          late_frames_total=self.late_frames,
                                          marked_frames_total=self.marked_frames))
        return events

    def _plant_lateness(self, k: int, offset: float) -> float:
        """How far ``offset`` (``t_wall - k/rate``) is above its minimum over the window."""
        sched = self._schedule
        while sched and sched[-1][1] >= offset:
            sched.pop()
        sched.append((k, offset))
        while sched[0][0] <= k - self.config.window_frames:
            sched.popleft()
        return offset - sched[0][1]

    def stats(self) -> dict[str, int]:
        """The counts for the node's report (``summary.json``)."""
        return {"rig_marked_frames": self.marked_frames, "rig_late_frames": self.late_frames,
                "rig_overloaded_episodes": self.episodes,
                "rig_skipped_frames": self.skipped_frames}

    def _event(self, kind: str, k: int, t_wall: float, **detail: Any) -> Event:
        return Event(k=k, t=k / self.frame_rate_hz, src=self.src, t_wall=t_wall, kind=kind,
                     detail=detail)


def hold_diagnosers(diag: dict[str, Any], keep: tuple[Any, ...]) -> dict[str, Any]:
    """A copy of the diagnosers to put back after a marked frame (its state is not kept);
    ``keep`` (configuration, thresholds) is shared, not copied."""
    return copy.deepcopy(diag, {id(x): x for x in keep})


def hold_lanes(lanes: dict[str, Any], k: int) -> dict[str, tuple[int, Any, bool]]:
    """Before the lane checks of a marked frame ``k``: every healthy lane's command and
    heartbeat deadlines count from ``k`` (its silence in the episode is not its own), and its
    counts (invalid run, late frames, the late flag) are set aside (returned, for
    :func:`release_lanes`), so the frame confirms no lane fault and raises no lane_late.
    A faulted lane is left as it is."""
    held = {}
    for name, w in lanes.items():
        if w.fault:
            continue
        _restart_deadlines(w, k)
        held[name] = (w.invalid_run, w.misses, w.late_flagged)
        w.invalid_run, w.misses = 0, deque()
    return held


def release_lanes(lanes: dict[str, Any], k: int,
                  held: dict[str, tuple[int, Any, bool]]) -> None:
    """After the lane checks of marked frame ``k``: the counts set aside are back, and
    nothing of the frame is added to them (its invalid or late command does not count)."""
    for name, (run, misses, flagged) in held.items():
        w = lanes[name]
        if w.fault:  # its token went on this frame: that is no timing matter
            continue
        _restart_deadlines(w, k)
        w.invalid_run, w.misses, w.late_flagged = run, misses, flagged


def _restart_deadlines(w: Any, k: int) -> None:
    if w.last_cmd_frame_seen >= 0:
        w.last_cmd_frame_seen = max(w.last_cmd_frame_seen, k)
    if w.last_hb_rise >= 0:
        w.last_hb_rise = max(w.last_hb_rise, k)
