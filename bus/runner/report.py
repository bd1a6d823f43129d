"""What a node's runner reports: the :class:`NodeReport` (counters, timing summaries) and the
timers it is made of (:class:`StepTimes`, the plant's :class:`LoopLatency`)."""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any

from bus.keys import Keys
from bus.signals import LANES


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
