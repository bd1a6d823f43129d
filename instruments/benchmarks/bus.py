"""``duallane bench bus``: time per call of the codec per message type, and per frame of the rig.

Messages are representative of the rig's (every signal, both lanes, the plant's extra
stations); each is encoded and decoded with full validation (:func:`bus.codec.decode`
against the key's origin) many times, every call timed on its own, and the p50 and p99 of
those times are reported: the median is the cost of a call, hardly moved by other load on
the machine, the p99 shows the preemptions and cache misses a node sees. The timer's own
cost (one ``perf_counter_ns`` pair, printed) is included. The per-frame line adds, at p50,
one encode per publication and one decode per subscriber that reads it (docs/interfaces.md
frame order).

Back to back, every call finds the interpreter, msgpack and the codec in the CPU caches. A
node of the realtime rig does not: it sleeps most of a frame period while other processes
run, and its decode (``NodeReport.decode_us``) costs several times more. ``--cold`` writes
:data:`COLD_FLUSH_BYTES` (more than the L2 caches of the development machine) before every
timed call, which reproduces that figure.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bus import messages as m
from bus.codec import decode, encode
from bus.keys import REL, Keys
from bus.signals import HEALTH_PARAMS, LANES, SIGNALS

READERS: dict[str, int] = {
    REL.sensors(1): 4,  # both lanes, virtual sensor, supervisor
    REL.sensors(2): 4,
    REL.actuator: 4,
    REL.truth: 0,
    REL.lane_command("A"): 2,  # plant, supervisor
    REL.lane_command("B"): 2,
    REL.lane_status("A"): 1,
    REL.lane_status("B"): 1,
    REL.virtual: 3,  # both lanes, supervisor
    REL.diagnosis: 0,
    REL.assignment: 3,  # plant, both lanes (and the virtual sensor)
}
"""Subscribers of each key inside the rig (tools not counted)."""


def sample_messages() -> dict[str, m.Envelope]:
    """One message per per-frame key, filled like the rig's (key relative to the prefix)."""
    t, k, tw = 12.34, 1234, 1.7e9
    values = {
        "ngg": 11000.0,
        "npt": 6000.0,
        "p3": 1.6e6,
        "t3": 680.0,
        "texh": 780.0,
        "wf": 1.2,
        "t0": 288.15,
        "p0": 101325.0,
        "pe": 1.8e7,
    }
    own = {s: "own" for s in SIGNALS}
    out: dict[str, m.Envelope] = {
        REL.sensors(c): m.SensorFrame(
            k=k, t=t, src="plant", t_wall=tw, channel=c, values=values
        )
        for c in (1, 2)
    }
    out[REL.actuator] = m.Actuator(
        k=k,
        t=t,
        src="plant",
        t_wall=tw,
        wf_demand=1.2,
        wf_applied=1.19,
        lane="A",
        epoch=3,
        source="assigned",
    )
    out[REL.truth] = m.Truth(
        k=k,
        t=t,
        src="plant",
        t_wall=tw,
        values={**values, "t4": 1400.0, "t45": 1100.0, "p45": 4e5},
        health={h: 1.0 for h in HEALTH_PARAMS},
        faults=[{"signal": "p3", "channel": 1, "kind": "bias", "value": -1.6e5, "start_s": 30.0}],
    )
    for lane in LANES:
        src = f"lane_{lane}"
        out[REL.lane_command(lane)] = m.LaneCommand(
            k=k,
            t=t,
            src=src,
            t_wall=tw,
            lane=lane,
            wf_demand=1.2,
            mode="normal",
            role="active" if lane == "A" else "standby",
            epoch=3,
            limiter="speed",
        )
        out[REL.lane_status(lane)] = m.LaneStatus(
            k=k,
            t=t,
            src=src,
            t_wall=tw,
            lane=lane,
            role="active",
            mode="normal",
            epoch=3,
            sources=own,
            heartbeat=k,
            limiter="speed",
        )
    out[REL.virtual] = m.VirtualEstimate(
        k=k,
        t=t,
        src="virtual_sensor",
        t_wall=tw,
        values=values,
        health={h: 1.0 for h in HEALTH_PARAMS},
        indices={h: 0.0 for h in HEALTH_PARAMS},
        kappa={s: 1.0 for s in SIGNALS},
        status="tuning",
    )
    out[REL.diagnosis] = m.Diagnosis(
        k=k,
        t=t,
        src="supervisor",
        t_wall=tw,
        r_cc={s: 0.5 for s in SIGNALS},
        r_a={s: (0.4, 0.6) for s in SIGNALS},
        state={s: ("ok", "ok") for s in SIGNALS},
    )
    out[REL.assignment] = m.Assignment(
        k=k,
        t=t,
        src="supervisor",
        t_wall=tw,
        epoch=3,
        active_lane="A",
        mode="normal",
        sources={lane: dict(own) for lane in LANES},
        kappa={s: 1.0 for s in SIGNALS},
        channels={s: (1, 2) for s in SIGNALS},
    )
    return out


def _timer_overhead_us(n: int) -> float:
    """p50 of an empty ``perf_counter_ns`` pair: what every timed call below includes."""
    clock = time.perf_counter_ns
    samples = []
    for _ in range(n):
        t0 = clock()
        samples.append(clock() - t0)
    samples.sort()
    return samples[len(samples) // 2] / 1e3


COLD_FLUSH_BYTES = 8 << 20
"""Memory written between the calls of ``--cold`` (one byte per 64-byte cache line)."""


class _Flush:
    """Evicts the CPU caches: writes one byte of every cache line of a large buffer."""

    def __init__(self, size: int = COLD_FLUSH_BYTES) -> None:
        self._buf = bytearray(size - size % 64)  # every slice below has size // 64 bytes
        self._zeros = bytes(size // 64)
        self._turn = 0

    def __call__(self) -> None:
        # Another byte of each line every time, so that the writes are never no-ops.
        self._turn = (self._turn + 1) % 64
        self._buf[self._turn :: 64] = self._zeros


def _call_us(fn: Callable[[], Any], n: int, flush: _Flush | None = None) -> tuple[float, float]:
    """(p50, p99) of ``n`` timed calls of ``fn`` [us], after a short warm-up.

    With ``flush``, the caches are evicted before every call (not timed).
    """
    clock = time.perf_counter_ns
    for _ in range(min(1000, n)):
        fn()
    samples = [0] * n
    for i in range(n):
        if flush is not None:
            flush()
        t0 = clock()
        fn()
        samples[i] = clock() - t0
    samples.sort()
    return samples[n // 2] / 1e3, samples[min(n - 1, (99 * n) // 100)] / 1e3


def run_bench(n: int, cold: bool = False) -> dict[str, Any]:
    flush = _Flush() if cold else None
    keys = Keys()
    specs = {s.key: s for s in keys.catalog()}
    rows = []
    frame_us = 0.0
    for rel, msg in sample_messages().items():
        spec = specs[f"{keys.prefix}/{rel}"]
        payload = encode(msg)
        assert decode(payload, spec.msg_type, spec.origin) == msg
        enc50, enc99 = _call_us(lambda msg=msg: encode(msg), n, flush)
        dec50, dec99 = _call_us(lambda p=payload, s=spec: decode(p, s.msg_type, s.origin), n, flush)
        rows.append(
            {
                "key": rel,
                "type": type(msg).__name__,
                "bytes": len(payload),
                "encode_us": round(enc50, 2),  # p50
                "encode_p99_us": round(enc99, 2),
                "decode_us": round(dec50, 2),  # p50
                "decode_p99_us": round(dec99, 2),
            }
        )
        frame_us += enc50 + READERS[rel] * dec50
    return {
        "benchmark": "bus",
        "iterations": n,
        "cold": cold,
        "timer_overhead_us": round(_timer_overhead_us(n), 3),
        "messages": rows,
        "frame_codec_cpu_us": round(frame_us, 1),
        "python": platform.python_version(),
        "machine": platform.machine(),
    }


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--iterations",
        type=int,
        default=None,
        help="encode/decode calls per message (default 20000, 2000 with --quick; "
        "with --cold 1000 and 200)",
    )
    parser.add_argument(
        "--cold",
        action="store_true",
        help="evict the CPU caches before every timed call, as a node that slept through a "
        "frame period finds them (the realtime rig's decode_us)",
    )


def main(args: argparse.Namespace) -> int:
    from bus.errors import UserError

    n = args.iterations
    if n is None:
        n = (200 if args.quick else 1000) if args.cold else (2000 if args.quick else 20000)
    if n < 10:
        raise UserError(f"--iterations: expected at least 10, got {n}")
    res = run_bench(n, cold=args.cold)
    caches = ", caches evicted before each" if args.cold else ""
    print(
        f"bench bus: codec time per call, p50 / p99 of {n} timed calls{caches} "
        f"(timer overhead {res['timer_overhead_us']:.2f} us included)"
    )
    print(
        f"  {'key':24s} {'type':16s} {'bytes':>6s} {'encode p50':>11s} {'p99':>7s} "
        f"{'decode p50':>11s} {'p99':>7s}"
    )
    for r in res["messages"]:
        print(
            f"  {r['key']:24s} {r['type']:16s} {r['bytes']:6d} {r['encode_us']:11.2f} "
            f"{r['encode_p99_us']:7.2f} {r['decode_us']:11.2f} {r['decode_p99_us']:7.2f}"
        )
    print(
        f"  one frame of the five-node rig (each publication encoded once, decoded by each "
        f"reader, at p50): {res['frame_codec_cpu_us']:.0f} us in total"
    )
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=2) + "\n", encoding="utf-8")
    return 0
