"""``duallane bench virtual``: cost of one RTM-plus-tuner frame of the virtual sensor.

Synthetic input: a deteriorated engine (the shared model with other duct losses) under a
plain PI speed governor, with load steps that make the tuner refresh H, and Gaussian sensor
noise on both channels. The frames are generated first; only ``VirtualSensor.step`` is
timed. Goal: at most 2 ms per frame at 100 Hz on one core (mean and p99 reported).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from bus.errors import UserError
from bus.messages import Actuator, SensorFrame
from bus.signals import SIGNALS
from plant.engine import Ambient, EngineModel, EngineParams, Health
from virtual_sensor.config import VirtualConfig
from virtual_sensor.node import VirtualInputs, VirtualSensor

BUDGET_MS = 2.0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=None,
                        help="simulated seconds (default 120, 20 with --quick)")
    parser.add_argument("--cpu", type=int, default=None,
                        help="pin the process to this CPU core (Linux)")
    parser.add_argument("--seed", type=int, default=1)


def _frames(seconds: float, rate_hz: float, seed: int) -> list[VirtualInputs]:
    dt = 1.0 / rate_hz
    plant = EngineModel(EngineParams(inlet_loss_frac=0.0115, exhaust_loss_frac=0.0285))
    health = Health(comp_eff=0.98, comp_flow=0.98, ct_eff=0.985, pt_eff=0.99)
    amb = Ambient()
    rated = plant.params.rated_power_w
    npt_ref = plant.params.npt_rated_rpm
    op = plant.trim(rated, amb, health)
    x, wf, integ = op.x, op.wf_kgps, op.wf_kgps
    rng = np.random.default_rng(seed)
    sigma = VirtualConfig().sigma
    noise = np.array([sigma[s] for s in SIGNALS])
    out: list[VirtualInputs] = []
    n = round(seconds * rate_hz) + 1
    for k in range(n):
        t = k * dt
        load = rated * (0.5 if (t // 20.0) % 2 == 1 else 1.0)
        if k:
            x, o = plant.step(x, wf, load, amb, health, dt)
        else:
            o = op.outputs
        clean = np.array([o[s] for s in SIGNALS])
        clean[SIGNALS.index("wf")] = wf
        frames = []
        for c in (1, 2):
            v = clean + noise * rng.standard_normal(len(SIGNALS))
            values = dict(zip(SIGNALS, v.tolist(), strict=True))
            values.update(t0=amb.t0_k, p0=amb.p0_pa, pe=o["pe"])
            frames.append(SensorFrame(k=k, t=t, src="plant", channel=c, values=values))
        act = Actuator(k=k, t=t, src="plant", wf_demand=wf, wf_applied=wf, lane="A", epoch=0,
                       source="assigned")
        out.append(VirtualInputs(sensors=(frames[0], frames[1]), actuator=act))
        e = npt_ref - o["npt"]
        integ = min(max(integ + 4e-4 * e * dt, 0.2), 1.2)
        wf = min(max(integ + 4e-4 * e, 0.2), 1.2)
    return out


def measure(seconds: float, rate_hz: float = 100.0, seed: int = 1) -> dict[str, Any]:
    """Time ``VirtualSensor.step`` over ``seconds`` of synthetic frames; stats in ms."""
    inputs = _frames(seconds, rate_hz, seed)
    vs = VirtualSensor(VirtualConfig(frame_rate_hz=rate_hz))
    vs.step(inputs[0])  # initial trim and H, not a steady-state frame
    cpu = np.empty(len(inputs) - 1)
    wall = np.empty(len(inputs) - 1)
    cpu_clock, wall_clock = time.thread_time_ns, time.perf_counter_ns
    for i, inp in enumerate(inputs[1:]):
        c0, w0 = cpu_clock(), wall_clock()
        vs.step(inp)
        wall[i] = wall_clock() - w0
        cpu[i] = cpu_clock() - c0
    ms, wall_ms = cpu / 1e6, wall / 1e6
    return {
        "benchmark": "virtual",
        "frames": len(ms),
        "rate_hz": rate_hz,
        "clock": "thread CPU time (wall-clock figures include preemption by other processes)",
        "mean_ms": float(ms.mean()),
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "wall_mean_ms": float(wall_ms.mean()),
        "wall_p99_ms": float(np.percentile(wall_ms, 99)),
        "wall_max_ms": float(wall_ms.max()),
        "budget_ms": BUDGET_MS,
        "within_budget": bool(ms.mean() <= BUDGET_MS and np.percentile(ms, 99) <= BUDGET_MS),
        "tuner_updates": vs.tuner.updates,
        "h_refreshes_failed": vs.sens_failures,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }


def main(args: argparse.Namespace) -> int:
    seconds = args.seconds if args.seconds is not None else (20.0 if args.quick else 120.0)
    if not seconds > 0.0:
        raise UserError(f"--seconds: expected a duration > 0 s, got {seconds}")
    if args.cpu is not None:
        try:
            os.sched_setaffinity(0, {args.cpu})
        except (AttributeError, OSError, ValueError) as exc:
            raise UserError(f"--cpu {args.cpu}: cannot pin to that core ({exc})") from None
    r = measure(seconds, seed=args.seed)
    print(f"virtual sensor, one RTM-plus-tuner frame at {r['rate_hz']:g} Hz "
          f"({r['frames']} frames):")
    print(f"  CPU   mean {r['mean_ms']:.3f} ms   p50 {r['p50_ms']:.3f} ms   "
          f"p99 {r['p99_ms']:.3f} ms   max {r['max_ms']:.3f} ms   budget {r['budget_ms']:g} ms "
          f"(mean and p99): {'OK' if r['within_budget'] else 'OVER'}")
    print(f"  wall  mean {r['wall_mean_ms']:.3f} ms   p99 {r['wall_p99_ms']:.3f} ms   "
          f"max {r['wall_max_ms']:.3f} ms   (includes preemption by other processes)")
    if args.out:
        Path(args.out).write_text(json.dumps(r, indent=2) + "\n")
    return 0
