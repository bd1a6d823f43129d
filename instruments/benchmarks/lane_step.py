"""The cost of one ``Lane.step`` (target: at most 30 us), measured for ``duallane bench lane``
(its command line and target: ``instruments/benchmarks/lane.py``).

The inputs are synthetic bus messages, built before timing: two noisy channels moving through
a transient that brings every loop into play (governor, the limiter bands, the schedules), a
virtual estimate, the actuator, and assignments that switch the active lane, the mode and one
signal's source during the run. Both lanes are timed, so active and standby frames are in the
numbers. Timing covers ``step`` only (the inputs dataclass included), one call at a time;
the CPU time of the timing thread is reported too (wall-clock samples on a shared machine
include waiting for a core).
"""

from __future__ import annotations

import gc
import math
import platform
import time
from typing import Any

import numpy as np

from bus.messages import Actuator, Assignment, SensorFrame, VirtualEstimate
from bus.signals import LANES, SIGNALS
from lanes.config import LaneConfig
from lanes.lane import Lane, LaneInputs


def _inputs(cfg: LaneConfig, frames: int, seed: int = 1) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    rate = cfg.frame_rate_hz
    noise = {"ngg": 5.0, "npt": 3.0, "p3": 1500.0, "t3": 0.7, "texh": 0.6, "wf": 0.001}
    own_src = {s: "own" for s in SIGNALS}
    assignments = []
    for i, (active, mode, p3_src) in enumerate((("A", "normal", "own"),
                                                ("B", "normal", "own"),
                                                ("B", "conservative", "other"),
                                                ("A", "normal", "virtual"))):
        src = dict(own_src, p3=p3_src)
        assignments.append(Assignment(k=0, t=0.0, src="rig", epoch=i + 1,
                                      active_lane=active, mode=mode,
                                      sources={n: src for n in LANES}, kappa={}, channels={}))
    out = []
    wf = 0.8 * cfg.wf_full_load_kgps
    for k in range(frames):
        t = k / rate
        # A slow swing through the operating range: up to the limits and back.
        x = 0.5 - 0.5 * math.cos(2.0 * math.pi * t / 20.0)
        clean = {"ngg": 9_500.0 + 2_200.0 * x, "npt": cfg.npt_ref_rpm * (1.0 + 0.03 *
                 math.sin(2.0 * math.pi * t / 7.0)), "p3": 1.1e6 + 0.8e6 * x,
                 "t3": 620.0 + 80.0 * x, "texh": 700.0 + 150.0 * x, "wf": wf}
        ch = [{s: v + noise[s] * float(rng.standard_normal()) for s, v in clean.items()}
              | {"t0": 288.15, "p0": 101_325.0, "pe": 1.2e7} for _ in range(2)]
        frames_k = [SensorFrame(k=k, t=t, src="plant", channel=c + 1, values=ch[c])
                    for c in range(2)]
        virt = VirtualEstimate(k=max(k - 1, 0), t=t, src="virtual_sensor", values=dict(clean),
                               health={}, indices={}, kappa={}, status="tuning")
        a = assignments[min(k * len(assignments) // frames, len(assignments) - 1)]
        act = Actuator(k=k, t=t, src="plant", wf_demand=wf, wf_applied=wf,
                       lane=a.active_lane, epoch=a.epoch, source="assigned")
        out.append({"frames": frames_k, "virtual": virt, "assignment": a, "actuator": act})
    return out


def run_bench(frames: int) -> dict[str, Any]:
    cfg = LaneConfig()
    data = _inputs(cfg, frames)
    lanes = {n: Lane(n, cfg) for n in LANES}
    clock = time.perf_counter_ns
    per_step = {n: np.empty(frames) for n in LANES}
    gc.collect()
    gc.disable()  # the inputs are many small objects; a collection is not the lane's cost
    try:
        cpu0 = time.thread_time_ns()
        _timed(data, lanes, per_step, clock)
        cpu_ns = time.thread_time_ns() - cpu0
    finally:
        gc.enable()
    both = np.concatenate(list(per_step.values())) / 1000.0
    return {
        "benchmark": "lane",
        "frames_per_lane": frames,
        # CPU time of this thread per step (the timer calls included): what the step costs
        # when the machine is shared and wall-clock samples include waiting for a core.
        "cpu_us_per_step": cpu_ns / 1000.0 / (len(LANES) * frames),
        "us_per_step_mean": float(both.mean()),
        "us_per_step_p50": float(np.percentile(both, 50)),
        "us_per_step_p90": float(np.percentile(both, 90)),
        "us_per_step_p99": float(np.percentile(both, 99)),
        "us_per_step_max": float(both.max()),
        "target_us": 30.0,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }


def _timed(data: list[dict[str, Any]], lanes: dict[str, Lane],
           per_step: dict[str, np.ndarray], clock: Any) -> None:
    for k, d in enumerate(data):
        f1, f2 = d["frames"]
        for n, own, other in (("A", f1, f2), ("B", f2, f1)):
            lane = lanes[n]
            t0 = clock()
            lane.step(LaneInputs(own=own, other=other, virtual=d["virtual"],
                                 assignment=d["assignment"], actuator=d["actuator"]))
            per_step[n][k] = clock() - t0
