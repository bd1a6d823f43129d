"""``duallane bench latency --rate HZ --duration S``: the rig's loop latency, five processes.

A realtime run of the full rig (the nodes that are installed) on loopback; per frame, from
the wall time at which the plant sampled sensors(k) to the arrival of the frame-k command of
the lane the plant applied next (measured at the launcher's session, on the same host; the
plant applies it at its next tick): p50, p99, p99.9, max. Also the plant's late frames
(outputs published after their period), fallback frames (no fresh assigned command in time),
and lost or out-of-order messages on the plant's per-frame keys. Then, in the same
invocation, a raw zenoh-python ping-pong between two processes with the sensor frame's
payload size: the rig's path (plant -> lane -> launcher) is two hops, like one round trip,
so ``ratio = rig p50 / ping-pong RTT p50`` is what the node logic and runner add.
"""

from __future__ import annotations

import argparse
import json
import statistics
from typing import Any

from bus.errors import UserError
from bus.session import free_port
from deploy.benchmarks import (
    fmt_ms,
    full_rig,
    machine,
    print_table,
    rig_scenario,
    workdir,
    write_json,
)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float, default=100.0, help="frame rate [Hz] (default 100)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="seconds of realtime run (default 30, --quick 2)")
    parser.add_argument("--pings", type=int, default=None,
                        help="ping-pong round trips (default 2000, --quick 100)")
    parser.add_argument("--keep", default=None, metavar="DIR",
                        help="keep the run's outputs in DIR (default: a temporary folder)")


def run(rate_hz: float, duration_s: float, pings: int, keep: str | None = None
        ) -> dict[str, Any]:
    from deploy.benchmarks.pingpong import ping_pong
    from deploy.launcher import DistributedOptions, percentiles_ms, run_distributed
    from deploy.recording import read_recording

    with workdir(keep) as folder:
        scenario = rig_scenario(folder, "bench_latency", duration_s=duration_s, rate_hz=rate_hz)
        out = folder / "run"
        opts = DistributedOptions(
            scenario=scenario, mode="realtime", out=out, nodes=full_rig(),
            endpoint=f"tcp/127.0.0.1:{free_port()}", prefix=f"bench/latency{free_port()}",
            quiet=True, plots=False)
        rc = run_distributed(None, opts)
        if not (out / "summary.json").exists():
            raise UserError(f"the benchmark run wrote no summary (exit code {rc}); "
                            f"see {out / 'logs'}")
        dist = json.loads((out / "summary.json").read_text())["distributed"]
        sizes = [len(r.payload) for r in read_recording(out / "recording.mcap")
                 if r.key.endswith("/plant/sensors/1")]
    payload = round(statistics.mean(sizes)) if sizes else 256
    pp = ping_pong(pings, payload)
    rtt = percentiles_ms(pp["rtt_ms"])
    lat = dist["latency_ms"]
    ratio = (lat["p50"] / rtt["p50"]) if lat.get("p50") and rtt["p50"] else None
    return {
        "benchmark": "latency", "rate_hz": rate_hz, "duration_s": duration_s,
        "nodes": list(opts.nodes or ()), "exit_code": rc, "machine": machine(),
        "rig": {
            "latency_ms": lat, "frames": dist["frames"], "late_frames": dist["late_frames"],
            "max_lateness_ms": dist["max_lateness_ms"],
            "fallback_frames": dist["fallback_frames"],
            "lost_messages": dist["lost_messages"], "out_of_order": dist["out_of_order"],
            "skipped_frames": dist["skipped_frames"], "node_deaths": dist["node_deaths"],
        },
        "ping_pong": {"round_trips": pp["count"], "lost": pp["lost"],
                      "payload_bytes": pp["payload_bytes"], "rtt_ms": rtt},
        "ratio_rig_p50_to_rtt_p50": ratio,
    }


def main(args: argparse.Namespace) -> int:
    duration = args.duration if args.duration is not None else (2.0 if args.quick else 30.0)
    pings = args.pings if args.pings is not None else (100 if args.quick else 2000)
    if not 1.0 <= args.rate <= 1000.0:
        raise UserError(f"--rate: expected 1..1000 Hz, got {args.rate}")
    if not duration > 0 or pings < 10:
        raise UserError("--duration must be > 0 s and --pings at least 10")
    res = run(args.rate, duration, pings, args.keep)
    rig, pp = res["rig"], res["ping_pong"]
    lat, rtt = rig["latency_ms"], pp["rtt_ms"]
    print_table(
        f"bench latency: realtime, {args.rate:g} Hz, {duration:g} s, {len(res['nodes'])} "
        f"processes ({', '.join(res['nodes'])}); machine {res['machine']}",
        [
            ("sensor -> command  p50", fmt_ms(lat["p50"])),
            ("                   p99", fmt_ms(lat["p99"])),
            ("                   p99.9", fmt_ms(lat["p99_9"])),
            ("                   max", fmt_ms(lat["max"])),
            ("frames / measured", f"{rig['frames']} / {lat['n']}"),
            ("late frames (plant)", f"{rig['late_frames']} (max lateness "
                                    f"{rig['max_lateness_ms']} ms)"),
            ("fallback frames", rig["fallback_frames"]),
            ("lost / out of order", f"{sum(rig['lost_messages'].values())} / "
                                    f"{sum(rig['out_of_order'].values())}"),
            ("frames skipped by nodes", rig["skipped_frames"]),
            (f"zenoh ping-pong RTT ({pp['payload_bytes']} B)  p50", fmt_ms(rtt["p50"])),
            ("                   p99", fmt_ms(rtt["p99"])),
            ("                   max", fmt_ms(rtt["max"])),
            ("ping-pong lost", pp["lost"]),
            ("ratio rig p50 / RTT p50", "-" if res["ratio_rig_p50_to_rtt_p50"] is None
             else f"{res['ratio_rig_p50_to_rtt_p50']:.1f}"),
        ])
    write_json(res, args.out)
    return 0
