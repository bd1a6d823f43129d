"""Statistics of a recorded stream: the loop's latency, fallback frames, lost and
out-of-order messages (:class:`StreamStats`), duration percentiles, and the recording's gaps
against the nodes' own reports."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from bus.keys import REL
from deploy.stream.mcap import RecordedMessage


def _ms_of_us(summary: dict[str, Any]) -> dict[str, Any]:
    """A runner timing summary in µs (``bus.runner.StepTimes``) in ms, ``n`` kept."""
    return {q: (v if q == "n" else round(v * 1e-3, 4)) for q, v in summary.items()}



def percentiles_ms(values: list[float]) -> dict[str, float | int | None]:
    """``n``, ``p50``, ``p99``, ``p99_9`` and ``max`` of a list of durations [ms]."""
    if not values:
        return {"n": 0, "p50": None, "p99": None, "p99_9": None, "max": None}
    import numpy as np

    a = np.asarray(values)
    p50, p99, p999 = (float(x) for x in np.percentile(a, [50.0, 99.0, 99.9]))
    return {"n": len(values), "p50": p50, "p99": p99, "p99_9": p999, "max": float(a.max())}



SEQUENCED = (REL.sensors(1), REL.sensors(2), REL.actuator, REL.truth)
"""The plant publishes these once per frame: a missing frame is a lost message. (In
realtime the other nodes skip frames to catch up; their reports count those.)"""



class StreamStats:
    """Latency, late frames, lost and out-of-order messages of a recorded stream.

    Latency of frame k: from the wall time at which sensors(k) were sampled (``t_wall``) to
    the arrival, at the recorder (the launcher's session, same host), of the frame-k command
    of the lane whose command the plant applied next (``actuator(k+1).lane``, or the last
    lane it applied when it had to hold), however late it came. A fallback
    frame is one in which the plant did not apply the assigned lane's command
    (``source != "assigned"``): it used the other lane's, held or shed.
    """

    def __init__(self) -> None:
        self.sample_wall: dict[int, float] = {}
        self.cmd_arrival: dict[tuple[str, int], float] = {}
        self.applied: dict[int, tuple[str, str]] = {}  # k -> (lane, source)
        self._last_k: dict[str, int] = {}
        self._frames: dict[str, set[int]] = {}
        self.out_of_order: dict[str, int] = {}
        self.recorded: dict[str, int] = {}  # messages per key

    def add(self, key: str, msg: Any, rec: RecordedMessage) -> None:
        k = msg.k
        self.recorded[key] = self.recorded.get(key, 0) + 1
        if key == REL.sensors(1):
            self.sample_wall[k] = msg.t_wall
        elif key.endswith("/command"):
            self.cmd_arrival.setdefault((msg.lane, k), rec.log_time_ns * 1e-9)
        elif key == REL.actuator:
            self.applied[k] = (msg.lane, msg.source)
        if key in SEQUENCED:
            if k < self._last_k.get(key, -1):
                self.out_of_order[key] = self.out_of_order.get(key, 0) + 1
            self._last_k[key] = max(k, self._last_k.get(key, -1))
            self._frames.setdefault(key, set()).add(k)

    def latencies_ms(self) -> list[float]:
        out = []
        lane = ""
        for k, (applied_lane, _) in sorted(self.applied.items()):
            # when the plant held or shed, the lane in charge is still the last one it used
            lane = applied_lane or lane
            arrival = self.cmd_arrival.get((lane, k - 1))
            sampled = self.sample_wall.get(k - 1, 0.0)
            if arrival is not None and sampled > 0.0:
                out.append((arrival - sampled) * 1e3)
        return out

    def result(self) -> dict[str, Any]:
        # frame 0 is the trimmed initial state: nothing was commanded yet
        fallback = sum(1 for k, (_, src) in self.applied.items() if k > 0 and src != "assigned")
        lost = {key: (max(ks) - min(ks) + 1) - len(ks) for key, ks in self._frames.items()}
        return {
            "latency_ms": percentiles_ms(self.latencies_ms()),
            "fallback_frames": fallback,
            "frames": len(self.applied),
            "lost_messages": {k: n for k, n in sorted(lost.items()) if n},
            "out_of_order": dict(sorted(self.out_of_order.items())),
        }



CONTROL_KEYS = (REL.sensors(1), REL.sensors(2), REL.actuator, REL.lane_command("A"),
                REL.lane_command("B"), REL.assignment, REL.virtual)



def recording_gaps(reports: dict[str, Any], recorded: dict[str, int]) -> dict[str, int | None]:
    """Per control key: messages its node says it published (``published`` of its report)
    that the recording does not have; None when no report says (a node killed mid-run).
    More recorded than reported (a restarted node's, reported elsewhere) is no gap."""
    published: dict[str, int] = {}
    for report in reports.values():
        for key, n in (report.get("published") or {}).items():
            published[key] = published.get(key, 0) + n
    return {key: (max(0, published[key] - recorded.get(key, 0)) if key in published else None)
            for key in CONTROL_KEYS}



def read_node_reports(folder: Path) -> dict[str, Any]:
    """The JSON reports the nodes wrote on exit (``duallane node --report FILE``)."""
    found: dict[str, Any] = {}
    for path in sorted(folder.glob("*.json")):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            continue  # a node killed while writing: its event, if any, stands
        if isinstance(data, dict):
            found[path.stem] = data
    return found
