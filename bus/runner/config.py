"""The runner's configuration (:class:`RunnerConfig`) and a run's length from its scenario
file (:func:`scenario_timing`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from bus.config import read_toml
from bus.errors import ConfigError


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
