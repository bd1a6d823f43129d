"""``duallane bench tls --rate HZ --duration S``: what the secure profile costs the loop.

The realtime run of ``duallane bench latency`` (the full rig on loopback, five processes),
over plain TCP and under the secure profile (TLS with mutual authentication and access
control by certificate; ``duallane run --secure``), back to back in one invocation, ``--repeat``
pairs (alternating which goes first, so a drift in the machine's load hits both alike).
Per run: sensor -> command latency at the plant (p50, p99, max), the loop's deadline misses,
fallback and late frames, and the CPU of the five node processes (sum, in cores, from their
reports; the launcher's recorder is not in it). Then per pair the differences TLS - TCP, and
their median over the pairs. Last, the transport alone: the raw zenoh ping-pong of ``bench
latency`` (two processes, the sensor frame's size), back to back and paced at the rate,
over TCP and over TLS with mTLS and access control: RTT p50 / p99.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path
from typing import Any

from bus.errors import UserError
from deploy.priority import add_priority_argument
from instruments.benchmarks import fmt_ms, machine, print_table, write_json

PROFILES = ("tcp", "tls")
PAYLOAD_BYTES = 175  # a sensor frame's msgpack payload (bench latency measures it)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float, default=100.0, help="frame rate [Hz] (default 100)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="seconds of each realtime run (default 20, --quick 2)")
    parser.add_argument("--repeat", type=int, default=None,
                        help="pairs of runs, TCP and TLS (default 2, --quick 1)")
    parser.add_argument("--pings", type=int, default=None,
                        help="round trips per ping-pong (default 2000, --quick 100)")
    parser.add_argument("--keep", default=None, metavar="DIR",
                        help="keep the runs' outputs in DIR/<pair>-<profile> (default: none)")
    add_priority_argument(parser)


def summarise(res: dict[str, Any]) -> dict[str, Any]:
    """The figures compared, from one ``instruments.benchmarks.latency.run`` result."""
    rig = res["rig"]
    plant = rig["at_plant_ms"]
    cpu = [c["cpu_core_share"] for c in rig["node_costs"].values()
           if c["cpu_core_share"] is not None]
    return {"p50_ms": plant["p50"], "p99_ms": plant["p99"], "max_ms": plant["max"],
            "frames": rig["frames"], "deadline_misses": rig["loop_deadline"]["missed"],
            "fallback_frames": rig["fallback_frames"], "late_frames": rig["plant_late_frames"],
            "node_cpu_cores": sum(cpu) if cpu else None,
            "node_cpu": {n: c["cpu_core_share"] for n, c in rig["node_costs"].items()},
            "node_deaths": rig["node_deaths"], "exit_code": res["exit_code"]}


def ping_pongs(rate_hz: float, pings: int, priority: str) -> dict[str, Any]:
    """RTT percentiles [ms] of the raw ping-pong, back to back and paced, TCP and TLS."""
    import tempfile

    from deploy.priority import NODE_PRIORITY
    from deploy.stream.stats import percentiles_ms
    from instruments.benchmarks.pingpong import ping_pong

    rt = NODE_PRIORITY["lane_A"] if priority == "fifo" else None
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="duallane-tls-") as tmp:
        for pace_name, pace in (("back_to_back", None), ("paced", rate_hz)):
            for profile in PROFILES:
                pp = ping_pong(pings, PAYLOAD_BYTES, rate_hz=pace, rt_priority=rt,
                               secure=Path(tmp) if profile == "tls" else None)
                out[f"{pace_name}_{profile}"] = {"lost": pp["lost"],
                                                 **percentiles_ms(pp["rtt_ms"])}
    return out


def run(rate_hz: float, duration_s: float, repeat: int, keep: str | None = None,
        priority: str = "fifo", pings: int = 0) -> dict[str, Any]:
    from instruments.benchmarks.latency import run as latency_run

    pairs = []
    for i in range(repeat):
        order = PROFILES if i % 2 == 0 else PROFILES[::-1]
        pair = {}
        for profile in order:
            where = str(Path(keep) / f"{i}-{profile}") if keep else None
            pair[profile] = summarise(latency_run(rate_hz, duration_s, 0, where, priority,
                                                  secure=profile == "tls"))
        pairs.append(pair)
    deltas = {q: [p["tls"][q] - p["tcp"][q] for p in pairs
                  if p["tls"][q] is not None and p["tcp"][q] is not None]
              for q in ("p50_ms", "p99_ms", "node_cpu_cores")}
    return {"benchmark": "tls", "rate_hz": rate_hz, "duration_s": duration_s,
            "repeat": repeat, "priority": priority, "machine": machine(), "pairs": pairs,
            "median_delta_tls_minus_tcp": {q: statistics.median(v) if v else None
                                           for q, v in deltas.items()},
            "ping_pong_ms": ping_pongs(rate_hz, pings, priority) if pings else {}}


def main(args: argparse.Namespace) -> int:
    duration = args.duration if args.duration is not None else (2.0 if args.quick else 20.0)
    repeat = args.repeat if args.repeat is not None else (1 if args.quick else 2)
    pings = args.pings if args.pings is not None else (100 if args.quick else 2000)
    if not 1.0 <= args.rate <= 1000.0:
        raise UserError(f"--rate: expected 1..1000 Hz, got {args.rate}")
    if not duration > 0 or repeat < 1 or pings < 0:
        raise UserError("--duration must be > 0 s, --repeat at least 1, --pings >= 0")
    res = run(args.rate, duration, repeat, args.keep, args.priority, pings)

    def cores(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f}"

    rows: list[tuple[str, Any]] = []
    for i, pair in enumerate(res["pairs"]):
        for profile in PROFILES:
            r = pair[profile]
            rows.append((f"pair {i + 1} {profile.upper()}: sensor -> command at the plant "
                         "p50 / p99 / max",
                         f"{fmt_ms(r['p50_ms'])} / {fmt_ms(r['p99_ms'])} / {fmt_ms(r['max_ms'])}"))
            rows.append(("    deadline misses, fallback, late frames; node CPU (cores)",
                         f"{r['deadline_misses']}, {r['fallback_frames']}, {r['late_frames']} "
                         f"of {r['frames']}; {cores(r['node_cpu_cores'])}"))
    d = res["median_delta_tls_minus_tcp"]
    rows += [("median TLS - TCP: p50", fmt_ms(d["p50_ms"])),
             ("                  p99", fmt_ms(d["p99_ms"])),
             ("                  node CPU (cores)", cores(d["node_cpu_cores"]))]
    for name, pp in res["ping_pong_ms"].items():
        rows.append((f"ping-pong {name.replace('_', ' ')} ({PAYLOAD_BYTES} B) RTT p50 / p99",
                     f"{fmt_ms(pp['p50'])} / {fmt_ms(pp['p99'])} ({pp['n']} round trips, "
                     f"{pp['lost']} lost)"))
    print_table(f"bench tls: realtime, {args.rate:g} Hz, {duration:g} s per run, {repeat} "
                f"pair(s), priority {args.priority}; machine {res['machine']}", rows)
    write_json(res, args.out)
    return 0
