"""``duallane bench latency --rate HZ --duration S``: the rig's loop latency, five processes.

A realtime run of the full rig on loopback. Per frame k, from
the wall time at which the plant sampled sensors(k) (when the readings were formed) to the
arrival of the frame-k command of the lane the plant applied next, seen two ways: **at the
plant** (its runner stamps each command in zenoh's callback, ``bus.runner.LoopLatency``;
this is the loop as the plant applies it at its next tick, and what the targets are judged
on) and **at the recorder** (the launcher's session, same host, with the split plant side /
lane side). p50, p99, p99.9, max. Lateness, counted apart:

- **loop deadline misses**: the applied lane's frame-k command was not in before the plant
  sampled frame k+1 (deadline = one frame), or never came; and the plant's own view of it,
  **fallback frames** (it had no fresh assigned command and used the other lane's, held or
  shed);
- **plant late frames**: the plant published its frame's outputs after the frame's period.

Also lost or out-of-order messages on the plant's per-frame keys. Then, in the same
invocation, a raw zenoh-python ping-pong between two processes with the sensor frame's
payload size, twice: back to back (the transport's floor) and paced at the frame rate (the
floor with the wake-ups a paced loop pays), at the lanes' priority when the rig ran under
real-time priorities (``--priority``, deploy/priority.py). The rig's path (plant -> lane ->
plant) is two hops, like one round trip: ``ratio = rig / ping-pong`` is what the node
logic, the codec and the runner add to zenoh. ``--out FILE`` writes JSON and a histogram
PNG next to it.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path
from typing import Any

from bus.errors import UserError
from bus.keys import REL
from bus.session import free_port
from deploy.priority import NODE_PRIORITY, add_priority_argument
from instruments.benchmarks import (
    Target,
    fmt_ms,
    full_rig,
    machine,
    png_path,
    print_table,
    rig_scenario,
    targets_exit_code,
    workdir,
    write_json,
)

P99_TARGET_MS = 1.0  # the targets at 100 Hz
RATIO_TARGET = 3.0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float, default=100.0, help="frame rate [Hz] (default 100)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="seconds of realtime run (default 30, --quick 2)")
    parser.add_argument("--pings", type=int, default=None,
                        help="round trips per ping-pong (default 2000, --quick 100)")
    parser.add_argument("--png", default=None, help="histogram file (default: --out's .png)")
    parser.add_argument("--keep", default=None, metavar="DIR",
                        help="keep the run's outputs in DIR (default: a temporary folder)")
    add_priority_argument(parser)


def loop_deadlines(sample_wall: dict[int, float], cmd_arrival: dict[tuple[str, int], float],
                   applied: dict[int, tuple[str, str]]) -> dict[str, Any]:
    """Frames whose applied lane's command missed the one-frame deadline.

    For frame k >= 1 the lane in charge is ``applied[k + 1]``'s (or the last lane applied
    while the plant held); its frame-k command must arrive (``cmd_arrival``, wall seconds)
    before the plant samples frame k+1 (``sample_wall[k + 1]``). Frames without a k+1 sample
    (the last) are not judged. Returns the count, those never answered, and the worst
    overrun past the deadline [ms].
    """
    missed = never = 0
    worst = 0.0
    lane = ""
    judged = 0
    for k1, (applied_lane, _) in sorted(applied.items()):
        lane = applied_lane or lane
        k = k1 - 1
        if k < 1 or k1 not in sample_wall or not lane:
            continue
        judged += 1
        arrival = cmd_arrival.get((lane, k))
        if arrival is None:
            missed += 1
            never += 1
        elif arrival > sample_wall[k1]:
            missed += 1
            worst = max(worst, (arrival - sample_wall[k1]) * 1e3)
    return {"judged": judged, "missed": missed, "never_arrived": never,
            "max_overrun_ms": worst}


def node_costs(reports: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per node, from its report: CPU used (share of one core over the run), the step's
    p50/p99, one frame's encodes and puts and one message's decode (p50) [us], frames
    skipped: what the rate asks of the machine, node by node."""
    out: dict[str, dict[str, Any]] = {}
    for name, r in sorted(reports.items()):
        if not isinstance(r, dict):
            continue
        wall, cpu = r.get("wall_s") or 0.0, r.get("cpu_s")
        step = r.get("step_us") or {}
        out[name] = {"cpu_core_share": (cpu / wall) if cpu is not None and wall > 0 else None,
                     "step_p50_us": step.get("p50"), "step_p99_us": step.get("p99"),
                     "publish_p50_us": (r.get("publish_us") or {}).get("p50"),
                     "decode_p50_us": (r.get("decode_us") or {}).get("p50"),
                     "skipped": r.get("skipped"), "priority": r.get("priority", "normal"),
                     "react_p50_us": (r.get("react_us") or {}).get("p50"),
                     "react_p99_us": (r.get("react_us") or {}).get("p99")}
    return out


def split_latency(stats: Any, sensors_in: dict[int, float]) -> dict[str, Any]:
    """The loop's latency in two parts, both seen at the recorder: sample -> sensors arrive
    (the plant's step, publish and one hop) and sensors arrive -> the applied lane's command
    arrives (the lane's receive, wait for its inputs, step, publish and one hop)."""
    from deploy.stream.stats import percentiles_ms

    plant_part, lane_part = [], []
    lane = ""
    for k1, (applied_lane, _) in sorted(stats.applied.items()):
        lane = applied_lane or lane
        k = k1 - 1
        arrival, sampled = stats.cmd_arrival.get((lane, k)), stats.sample_wall.get(k, 0.0)
        if k in sensors_in and sampled > 0.0 and arrival is not None:  # the frames timed
            plant_part.append((sensors_in[k] - sampled) * 1e3)
            lane_part.append((arrival - sensors_in[k]) * 1e3)
    return {"sample_to_sensors_ms": percentiles_ms(plant_part),
            "sensors_to_command_ms": percentiles_ms(lane_part)}


def run(rate_hz: float, duration_s: float, pings: int, keep: str | None = None,
        priority: str = "fifo", secure: bool = False) -> dict[str, Any]:
    """One realtime run of the full rig and (``pings`` > 0) the ping-pong floors; with
    ``secure`` the rig runs under the secure profile (mTLS and access control, a test PKI
    made in the run's folder)."""
    from deploy.rig.options import RunOptions
    from deploy.rig.run import run
    from deploy.stream.mcap import decoded_stream, read_recording
    from deploy.stream.stats import StreamStats, percentiles_ms
    from instruments.benchmarks.pingpong import ping_pong

    with workdir(keep) as folder:
        scenario = rig_scenario(folder, "bench_latency", duration_s=duration_s, rate_hz=rate_hz)
        out = folder / "run"
        prefix = f"bench/latency{free_port()}"
        opts = RunOptions(
            mode="realtime", out=out, nodes=full_rig(),
            endpoint=f"{'tls' if secure else 'tcp'}/127.0.0.1:{free_port()}", prefix=prefix,
            priority=priority, secure=folder / "pki" if secure else None, collect=False)
        rc = run(scenario, opts).exit_code
        if not (out / "summary.json").exists():
            raise UserError(f"the benchmark run wrote no summary (exit code {rc}); "
                            f"see {out / 'logs'}")
        dist = json.loads((out / "summary.json").read_text())["distributed"]
        stats = StreamStats()
        sizes = []
        sensors_in: dict[int, float] = {}  # frame -> arrival of sensors/1 at the recorder [s]
        for key, msg, rec in decoded_stream(read_recording(out / "recording.mcap"), prefix):
            stats.add(key, msg, rec)
            if key == REL.sensors(1):
                sizes.append(len(rec.payload))
                sensors_in.setdefault(msg.k, rec.log_time_ns * 1e-9)
    latencies = stats.latencies_ms()
    split = split_latency(stats, sensors_in)
    deadlines = loop_deadlines(stats.sample_wall, stats.cmd_arrival, stats.applied)
    payload = round(statistics.mean(sizes)) if sizes else 256
    floors = {}
    for name, pace in (("back_to_back", None), ("paced", rate_hz)) if pings else ():
        # both ends at the lanes' priority when the rig ran under it: the same footing
        pp = ping_pong(pings, payload, rate_hz=pace,
                       rt_priority=NODE_PRIORITY["lane_A"] if opts.fifo else None)
        floors[name] = {"round_trips": pp["count"], "lost": pp["lost"], "rate_hz": pace,
                        "payload_bytes": pp["payload_bytes"],
                        "rtt_ms": percentiles_ms(pp["rtt_ms"]), "samples_ms": pp["rtt_ms"]}
    lat = percentiles_ms(latencies)
    at_plant = plant_view(dist)
    ratios = {}
    for name, f in floors.items():
        for q in ("p50", "p99"):
            a, b = (at_plant if at_plant.get("n") else lat).get(q), f["rtt_ms"][q]
            ratios[f"{q}_to_{name}"] = (a / b) if a and b else None
    return {
        "benchmark": "latency", "rate_hz": rate_hz, "duration_s": duration_s,
        "priority": dist.get("priority", {}),
        "nodes": list(opts.nodes or ()), "exit_code": rc, "machine": machine(),
        "rig": {
            "latency_ms": lat, "latency_split": split, "frames": dist["frames"],
            "at_plant_ms": at_plant,
            "loop_deadline": deadlines,
            "fallback_frames": dist["fallback_frames"],
            "plant_late_frames": dist["late_frames"],
            "plant_max_lateness_ms": dist["max_lateness_ms"],
            "lost_messages": dist["lost_messages"], "out_of_order": dist["out_of_order"],
            "skipped_frames": dist["skipped_frames"], "node_deaths": dist["node_deaths"],
            "samples_ms": latencies,
            "node_costs": node_costs(dist.get("node_reports", {})),
        },
        "ping_pong": floors,
        "ratios": ratios,
        "targets": {t.name: t.as_dict() for t in targets(
            rate_hz, at_plant, lat, deadlines, dist["late_frames"], ratios)},
    }


def plant_view(dist: dict[str, Any]) -> dict[str, Any]:
    """The loop as the plant saw it (``bus.runner.LoopLatency``; the run summary's
    ``loop_latency_ms`` and ``loop_misses``): sensors(k) sampled -> the applied lane's frame-k
    command in the plant's process [ms], and the frames that had none."""
    ms = dist.get("loop_latency_ms") or {}
    out: dict[str, Any] = {q: ms.get(q) for q in ("p50", "p99", "p99_9", "max")}
    out["misses"] = dist.get("loop_misses")
    out["n"] = int(ms.get("n", 0))
    return out


def targets(rate_hz: float, at_plant: dict[str, Any], at_recorder: dict[str, Any],
            deadlines: dict[str, Any], plant_late: int | None,
            ratios: dict[str, float | None]) -> list[Target]:
    """The rig's latency targets (stated for 100 Hz; judged at any rate), each on the one
    measure the table prints under the name it gives: the plant's late frames, the loop
    deadline misses, p99 of the loop at the plant (at the recorder when the plant's view is
    empty) and the ratio of the loop's p50 to the paced ping-pong's."""
    where, lat = ("at the plant", at_plant) if at_plant.get("n") else (
        "at the recorder", at_recorder)
    p99, r = lat.get("p99"), ratios.get("p50_to_paced")
    return [
        Target("no plant late frame", "plant late frames", plant_late,
               None if plant_late is None else plant_late == 0),
        Target("no loop deadline miss", "loop deadline misses", deadlines["missed"],
               deadlines["missed"] == 0),
        Target(f"p99 <= {P99_TARGET_MS:g} ms", f"sensor -> command {where} p99",
               None if p99 is None else round(p99, 3),
               None if p99 is None else p99 <= P99_TARGET_MS),
        Target(f"ratio p50 / paced RTT p50 <= {RATIO_TARGET:g}", "ratio rig / paced p50",
               None if r is None else round(r, 2), None if r is None else r <= RATIO_TARGET),
    ]


def plot(res: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(8, 4))
    series = [("rig: sensor -> command (at the recorder)", res["rig"]["samples_ms"]),
              ("ping-pong, paced", res["ping_pong"]["paced"]["samples_ms"]),
              ("ping-pong, back to back", res["ping_pong"]["back_to_back"]["samples_ms"])]
    values = [v for _, s in series for v in s if v > 0]
    if values:
        bins = np.logspace(np.log10(min(values)), np.log10(max(values)) + 1e-9, 60)
        for label, s in series:
            if s:
                ax.hist(s, bins=bins, histtype="step", label=f"{label} (n={len(s)})")
    ax.axvline(1e3 / res["rate_hz"], color="k", ls="--", lw=1, label="one frame")
    ax.axvline(P99_TARGET_MS, color="r", ls=":", lw=1, label="p99 target")
    p99 = res["rig"]["at_plant_ms"]["p99"]
    if p99 is not None:
        ax.axvline(p99, color="g", ls="-.", lw=1, label=f"p99 at the plant ({p99:.2f} ms)")
    ax.set(xscale="log", yscale="log", xlabel="ms", ylabel="frames / round trips",
           title=f"latency, realtime {res['rate_hz']:g} Hz, {res['duration_s']:g} s")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(args: argparse.Namespace) -> int:
    duration = args.duration if args.duration is not None else (2.0 if args.quick else 30.0)
    pings = args.pings if args.pings is not None else (100 if args.quick else 2000)
    if not 1.0 <= args.rate <= 1000.0:
        raise UserError(f"--rate: expected 1..1000 Hz, got {args.rate}")
    if not duration > 0 or pings < 10:
        raise UserError("--duration must be > 0 s and --pings at least 10")
    png = png_path(args)
    res = run(args.rate, duration, pings, args.keep, args.priority)
    rig, pp, ratios = res["rig"], res["ping_pong"], res["ratios"]
    lat, dl = rig["latency_ms"], rig["loop_deadline"]

    def ratio(name: str) -> str:
        r = ratios[name]
        return "-" if r is None else f"{r:.1f}"

    plant = rig["at_plant_ms"]
    rows: list[tuple[str, Any]] = [
        ("sensor -> command at the plant  p50", fmt_ms(plant["p50"])),
        ("                                p99", fmt_ms(plant["p99"])),
        ("                                p99.9", fmt_ms(plant["p99_9"])),
        ("                                max", fmt_ms(plant["max"])),
        ("  frames without the applied lane's command", plant["misses"]),
        ("  of which in lane A: own sensors in -> command out  p50, p99",
         _react(rig["node_costs"].get("lane_A", {}))),
        ("sensor -> command at the recorder  p50", fmt_ms(lat["p50"])),
        ("                                   p99", fmt_ms(lat["p99"])),
        ("                                   p99.9", fmt_ms(lat["p99_9"])),
        ("                                   max", fmt_ms(lat["max"])),
        ("  of which sample -> sensors at recorder  p50, p99",
         _p50_p99(rig["latency_split"]["sample_to_sensors_ms"])),
        ("  and sensors -> command at recorder  p50, p99",
         _p50_p99(rig["latency_split"]["sensors_to_command_ms"])),
        ("frames / measured", f"{rig['frames']} / {lat['n']}"),
        ("loop deadline misses (cmd k after sample k+1)",
         f"{dl['missed']} of {dl['judged']} ({dl['never_arrived']} never came; worst "
         f"overrun {dl['max_overrun_ms']:.2f} ms)"),
        ("fallback frames (plant had no fresh command)", rig["fallback_frames"]),
        ("plant late frames (outputs after the period)",
         f"{rig['plant_late_frames']} (max lateness {rig['plant_max_lateness_ms']} ms)"),
        ("lost / out of order", f"{sum(rig['lost_messages'].values())} / "
                                f"{sum(rig['out_of_order'].values())}"),
        ("frames skipped by nodes", rig["skipped_frames"]),
    ]
    for name, label in (("back_to_back", "back to back"), ("paced", f"paced {args.rate:g} Hz")):
        f = pp[name]
        rtt = f["rtt_ms"]
        rows += [(f"ping-pong {label} ({f['payload_bytes']} B) RTT p50 / p99 / max",
                  f"{fmt_ms(rtt['p50'])} / {fmt_ms(rtt['p99'])} / {fmt_ms(rtt['max'])} "
                  f"({f['round_trips']} round trips, {f['lost']} lost)"),
                 (f"ratio rig / {label}  p50, p99", f"{ratio('p50_to_' + name)}, "
                                                   f"{ratio('p99_to_' + name)}")]
    costs = rig["node_costs"]
    if costs:
        cpu = [c["cpu_core_share"] for c in costs.values() if c["cpu_core_share"] is not None]
        rows.append(("CPU of the node processes (cores)",
                     f"{sum(cpu):.2f} of {res['machine']['cpus']}" if cpu else "-"))
        for name, c in costs.items():
            share = c["cpu_core_share"]
            rows.append((f"  {name}", f"cpu {'-' if share is None else f'{share:.2f}'} core, "
                                      f"step p50 {_us(c['step_p50_us'])} p99 "
                                      f"{_us(c['step_p99_us'])}, publish p50 "
                                      f"{_us(c['publish_p50_us'])}, decode p50 "
                                      f"{_us(c['decode_p50_us'])}, skipped {c['skipped']}, "
                                      f"{c.get('priority', 'normal')}"))
    judged = [Target(name, t["measure"], t["value"], t["met"])
              for name, t in res["targets"].items()]
    rows += [t.row() for t in judged]
    print_table(
        f"bench latency: realtime, {args.rate:g} Hz, {duration:g} s, {len(res['nodes'])} "
        f"processes ({', '.join(res['nodes'])}); machine {res['machine']}", rows)
    write_json(res, args.out)
    if png is not None:
        plot(res, png)
        print(f"histogram: {png}")
    return targets_exit_code(judged)


def _react(cost: dict[str, Any]) -> str:
    if cost.get("react_p50_us") is None:
        return "-"
    return _p50_p99({q: cost[f"react_{q}_us"] * 1e-3 for q in ("p50", "p99")})


def _us(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f} us"


def _p50_p99(p: dict[str, Any]) -> str:
    return f"{fmt_ms(p['p50'])}, {fmt_ms(p['p99'])}"
