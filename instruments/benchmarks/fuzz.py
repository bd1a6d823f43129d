"""``duallane bench fuzz --payloads N``: hypothesis-made bad payloads on every subscribed key of
a live lockstep rig; the run must not change.

1. A clean lockstep run of the full rig (every installed node) on a short scenario; its
   recording gives one real message per key, the base of the mutations.
2. ``N`` payloads from hypothesis strategies (:func:`payloads`): sets of one to three
   mutations, each set applied to the base message of every key that some node of the run
   subscribes to (a field
   replaced by any msgpack value -- NaN, huge integers, strings, bytes, nested lists and
   maps --, a field dropped, a field added, the map replaced by another value, random
   bytes, a truncated encoding). Only payloads the codec rejects are kept (a mutation that
   happens to be valid could rightly change the run), each with the reason the codec gives.
3. The same lockstep run again while a rogue session publishes the payloads, the same
   share each frame, from frame 20 until 100 frames before the end.

The result: the exit code and step errors of every node (0 crashes), whether the rig's own
messages -- assignments, actuator frames, lane commands, events -- are identical to the clean
run's (decisions identical), and every node's rejects by reason against the expected count
(each payload counted once by every node subscribed to its key).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import multiprocessing
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any, Final

import msgpack

from bus.codec import Rejected, decode
from bus.errors import UserError
from bus.keys import REL, Keys
from bus.session import free_port
from instruments.benchmarks import full_rig, machine, rig_scenario, workdir, write_json

START_FRAME: Final = 20
END_MARGIN: Final = 100  # frames before the end at which the rogue stops (in-flight margin)
BATCH: Final = 20  # payloads per hypothesis example
COMPARED: Final = (REL.actuator, REL.assignment, REL.lane_command("A"),
                   REL.lane_command("B"), REL.virtual, REL.event)


def subscribers(keys: Keys, nodes: tuple[str, ...]) -> dict[str, list[str]]:
    """Full key -> the nodes of the run that decode it (subscriptions and request keys)."""
    from bus.graph import rig_graph

    out: dict[str, list[str]] = {}
    graph = rig_graph(keys)
    for n in nodes:
        w = graph.node(n)
        for key in dict.fromkeys((*w.subscriptions, *w.request_keys)):
            out.setdefault(key, []).append(n)
    return out


def bases(recording: Path, keys: Keys, subscribed: dict[str, list[str]]) -> dict[str, dict]:
    """One message map per subscribed key: from the clean run (frame 10 or the first after),
    or made up for the request keys nobody published on."""
    from deploy.stream.mcap import read_recording

    found: dict[str, dict] = {}
    for rec in read_recording(recording):
        if rec.key in subscribed and rec.key not in found:
            with contextlib.suppress(Exception):
                m = msgpack.unpackb(rec.payload, raw=False)
                if isinstance(m, dict) and m.get("k", 0) >= 10:
                    found[rec.key] = m
    env = {"v": 1, "k": 30, "t": 0.3, "src": "tool", "t_wall": 0.0}
    made = {keys.inject_fault: {**env, "fault": {"signal": "p3", "channel": "1", "kind": "bias",
                                                 "value_pct": 5.0}},
            keys.inject_load: {**env, "load_frac": 0.5, "ramp_s": 0.0},
            keys.inject_reset: {**env, "what": "all", "channel": 0}}
    for key in subscribed:
        if key not in found and key in made:
            found[key] = made[key]
    return found


def payloads(n: int, base: dict[str, dict]) -> list[tuple[str, bytes, str]]:
    """``n`` rejected payloads ``(key, bytes, reason)`` from hypothesis (module docstring)."""
    from deploy.extras import require

    require("hypothesis", "bench fuzz")
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import strategies as st

    from bus.keys import Keys as _Keys

    specs = {s.key: s for s in _Keys(_prefix_of(base)).catalog()}
    leaf = st.one_of(st.none(), st.booleans(), st.integers(-(2**64), 2**64 - 1),
                     st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
                     st.binary(max_size=12))
    value = st.recursive(leaf, lambda c: st.lists(c, max_size=3)
                         | st.dictionaries(st.text(max_size=6), c, max_size=3), max_leaves=4)
    # near-valid values: what slips past a type check and must be caught by a range check
    number = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                       st.sampled_from([-1, -1e300, 1e300, 2**62, 0.5, 1e9]))
    word = st.sampled_from(["A", "B", "C", "", "own", "other", "virtual", "hold", "turbo",
                            "conservative", "plant", "lane_A", "lane_B", "supervisor", "ngg",
                            "warp", "tuning"])
    keys = sorted(base)
    # A mutation names a field by index (modulo the message's field count), so one set of
    # mutations applies to every key: each example is a batch of sets, each set is applied
    # to every key in turn (generation is the slow part, not publishing).
    field = st.integers(0, 63)
    mutation = st.one_of(
        st.tuples(st.just("replace"), field, value),
        st.tuples(st.just("drop"), field),
        st.tuples(st.just("add"), st.text(min_size=1, max_size=8), value),
        st.tuples(st.just("nested"), field, st.text(max_size=6), value),
        st.tuples(st.just("replace"), field, number | word),
        st.tuples(st.just("deep"), field, field, number | word),
        st.tuples(st.just("top"), value),
        st.tuples(st.just("bytes"), st.binary(max_size=48)),
        st.tuples(st.just("truncate"), st.integers(1, 64)),
    )
    out: list[tuple[str, bytes, str]] = []

    @settings(max_examples=max(10, 2 * n), database=None,
              deadline=None, phases=[Phase.generate], suppress_health_check=list(HealthCheck),
              derandomize=True)
    @given(st.lists(st.lists(mutation, min_size=1, max_size=3), min_size=1, max_size=BATCH))
    def collect(batch: list[list[tuple]]) -> None:
        for muts in batch:
            for key in keys:
                if len(out) >= n:
                    raise _Enough
                payload = _apply(base[key], muts)
                try:
                    decode(payload, specs[key].msg_type, specs[key].origin)
                except Rejected as r:
                    out.append((key, payload, r.reason))

    # derandomized: the same payloads every run
    with contextlib.suppress(_Enough):
        collect()
    return out[:n]


class _Enough(Exception):
    """Stops hypothesis once enough payloads are made (it would run all its examples)."""


def _prefix_of(base: dict[str, dict]) -> str:
    key = next(iter(base))
    for tail in ("/plant/", "/lane/", "/virtual/", "/supervisor/", "/inject/"):
        if tail in key:
            return key.split(tail)[0]
    raise ValueError(f"not a rig key: {key}")


def _apply(msg: dict[str, Any], muts: list[tuple]) -> bytes:
    obj: Any = dict(msg)
    names = sorted(msg)
    raw: bytes | None = None
    for m in muts:
        kind = m[0]
        if kind in ("replace", "drop", "nested", "deep"):
            m = (kind, names[m[1] % len(names)], *m[2:])
        if kind == "bytes":
            return m[1]
        if not isinstance(obj, dict):
            break
        if kind == "replace":
            obj[m[1]] = m[2]
        elif kind == "drop":
            obj.pop(m[1], None)
        elif kind == "add":
            obj[m[1]] = m[2]
        elif kind == "nested":
            inner = obj.get(m[1])
            obj[m[1]] = {**inner, m[2]: m[3]} if isinstance(inner, dict) else {m[2]: m[3]}
        elif kind == "deep":  # a value inside a nested map or list
            inner = obj.get(m[1])
            if isinstance(inner, dict) and inner:
                ks = sorted(inner, key=str)
                obj[m[1]] = {**inner, ks[m[2] % len(ks)]: m[3]}
            elif isinstance(inner, list | tuple) and inner:
                obj[m[1]] = [m[3] if i == m[2] % len(inner) else x for i, x in enumerate(inner)]
            else:
                obj[m[1]] = m[3]
        elif kind == "top":
            obj = m[1]
        elif kind == "truncate":
            raw = _pack(obj)
            raw = raw[: max(0, len(raw) - m[1])]
    return raw if raw is not None else _pack(obj)


def _pack(obj: Any) -> bytes:
    try:
        return msgpack.packb(obj, use_bin_type=True)
    except (OverflowError, ValueError, TypeError):
        return msgpack.packb(repr(obj)[:200], use_bin_type=True)  # a non-map


class Fuzzer:
    """Publishes the payloads from its own session, paced, between two frames of the run.

    Runs in a process of its own (:func:`_rogue_main`): in the launcher's process it would
    take the interpreter from the recorder, whose recording the verdict is read from."""

    def __init__(self, endpoint: str, keys: Keys, items: list[tuple[str, bytes, str]],
                 last_frame: int) -> None:
        self.endpoint, self.keys, self.items = endpoint, keys, items
        self.last_frame = last_frame
        self.k = -1
        self.sent: list[tuple[str, str]] = []
        self.stop = threading.Event()

    def run(self) -> None:
        from bus.messages import SensorFrame
        from bus.session import open_session

        session = open_session(endpoint=self.endpoint)
        origin = self.keys.spec(self.keys.sensors(1)).origin  # type: ignore[union-attr]

        def on_sensors(sample: Any) -> None:
            # the session also hears its own garbage on this key: only a valid frame counts
            with contextlib.suppress(Rejected):
                msg = decode(sample.payload.to_bytes(), SensorFrame, origin)
                self.k = max(self.k, msg.k)

        sub = session.declare_subscriber(self.keys.sensors(1), on_sensors)
        pubs: dict[str, Any] = {}
        try:
            # Paced by the rig's frames: the same share of the payloads every frame, so the
            # nodes' inboxes never fill up (an overflow would drop the rig's own messages too).
            window = max(1, self.last_frame - END_MARGIN - START_FRAME)
            per_frame = -(-len(self.items) // window)
            for i, (key, payload, reason) in enumerate(self.items):
                due = START_FRAME + i // per_frame
                while self.k < due and not self.stop.wait(0.001):
                    pass
                if self.stop.is_set() or self.k >= self.last_frame - END_MARGIN:
                    break
                if key not in pubs:
                    pubs[key] = session.declare_publisher(key)
                pubs[key].put(payload)
                self.sent.append((key, reason))
        finally:
            for p in (sub, *pubs.values()):
                p.undeclare()
            session.close()


def _rogue_main(endpoint: str, prefix: str, items: list[tuple[str, bytes, str]],
                last_frame: int, result: str) -> None:
    """The rogue process: publish, then write what was sent (``[[key, reason], ...]``) to
    ``result``; SIGTERM ends the publishing early (the run ended)."""
    import signal

    fz = Fuzzer(endpoint, Keys(prefix), items, last_frame)
    signal.signal(signal.SIGTERM, lambda *_: fz.stop.set())
    fz.run()
    Path(result).write_text(json.dumps(fz.sent))


def _own_stream(recording: Path, prefix: str) -> dict[str, list[Any]]:
    """The rig's own messages on the compared keys (what a node admits: the rogue's are all
    rejected), wall-clock stamps left out."""
    from bus.codec import to_map
    from deploy.stream.mcap import decoded_stream, read_recording

    out: dict[str, list[Any]] = {k: [] for k in COMPARED}
    for key, msg, _ in decoded_stream(read_recording(recording), prefix):
        if key not in out or getattr(msg, "kind", "") == "node_report":
            continue
        m = to_map(msg)
        m.pop("t_wall", None)
        out[key].append(m)
    for key in out:  # arrival order between producers of one key is not the rig's decision
        out[key].sort(key=lambda m: json.dumps(m, sort_keys=True, default=repr))
    return out


def _run_rig(scenario: Path, out: Path, nodes: tuple[str, ...],
             tails: list[tuple[str, bytes, str]], frames: int) -> dict[str, Any]:
    """One lockstep run on a prefix of its own; ``tails``: payloads keyed after the prefix
    (``/plant/actuator``), none for the clean run."""
    from deploy.rig.options import RunOptions
    from deploy.rig.run import run

    prefix, endpoint = f"bench/fuzz{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    opts = RunOptions(mode="lockstep", out=out, nodes=nodes, prefix=prefix, endpoint=endpoint,
                      collect=False)
    items = [(prefix + tail, p, r) for tail, p, r in tails]
    result = out.parent / f"{out.name}.sent.json"
    rogue = None
    if items:  # spawned before any session of this process opens
        rogue = multiprocessing.get_context("spawn").Process(
            target=_rogue_main, args=(endpoint, prefix, items, frames, str(result)))
        rogue.start()
    try:
        rc = run(scenario, opts).exit_code
    finally:
        if rogue is not None:
            rogue.terminate()  # SIGTERM: it stops publishing and writes what it sent
            rogue.join(timeout=60)
            if rogue.is_alive():
                rogue.kill()
                rogue.join()
    sent = [tuple(x) for x in json.loads(result.read_text())] if result.exists() else []
    dist = json.loads((out / "summary.json").read_text())["distributed"]
    return {"rc": rc, "prefix": prefix, "dist": dist, "sent": sent,
            "stream": _own_stream(out / "recording.mcap", prefix)}


def run(n: int, keep: str | None) -> dict[str, Any]:
    nodes = full_rig()
    with workdir(keep) as folder:
        # long enough for the rogue to get its payloads out while the rig runs
        duration = max(4.0, round(n / 2000.0, 1))
        scenario = rig_scenario(folder, "bench_fuzz", duration_s=duration, rate_hz=100.0)
        frames = round(duration * 100.0) + 1
        t0 = time.monotonic()
        clean = _run_rig(scenario, folder / "clean", nodes, [], frames)
        keys = Keys(clean["prefix"])
        subs = subscribers(keys, nodes)
        base = bases(folder / "clean" / "recording.mcap", keys, subs)
        t1 = time.monotonic()
        items = payloads(n, base)
        t_gen = time.monotonic() - t1
        # the fuzzed run has its own prefix: the payloads go by key after the prefix
        tails = [(k[len(clean["prefix"]):], p, r) for k, p, r in items]
        fuzzed = _run_rig(scenario, folder / "fuzzed", nodes, tails, frames)
        wall = time.monotonic() - t0
    return _verdict(n, nodes, clean, fuzzed, subs, clean["prefix"], t_gen, wall)


def _verdict(n: int, nodes: tuple[str, ...], clean: dict[str, Any], fuzzed: dict[str, Any],
             subs: dict[str, list[str]], clean_prefix: str, t_gen: float,
             wall: float) -> dict[str, Any]:
    p = fuzzed["prefix"]
    sent = fuzzed["sent"]
    by_reason = Counter(r for _, r in sent)
    expected: Counter[str] = Counter()
    for key, reason in sent:
        expected[reason] += len(subs.get(clean_prefix + key[len(p):], []))
    reports = fuzzed["dist"].get("node_reports", {})
    counted: Counter[str] = Counter()
    for name in nodes:
        counted.update(reports.get(name, {}).get("rejects", {}).get("by_reason", {}))
    clean_rejects = {n_: r.get("rejects", {}).get("total")
                     for n_, r in clean["dist"].get("node_reports", {}).items()}
    crashes = {name: {"returncode": fuzzed["dist"]["nodes"][name]["returncode"],
                      "step_errors": reports.get(name, {}).get("step_errors")}
               for name in nodes}
    same = {key: clean["stream"][key] == fuzzed["stream"][key] for key in COMPARED}
    return {
        "benchmark": "fuzz", "payloads_asked": n, "payloads_made": sum(by_reason.values()),
        "generation_s": round(t_gen, 1), "wall_s": round(wall, 1), "machine": machine(),
        "nodes": list(nodes), "sent": len(sent), "sent_by_reason": dict(sorted(by_reason.items())),
        "keys": len({k for k, _ in sent}),
        "expected_rejects": dict(sorted(expected.items())),
        "counted_rejects": dict(sorted(counted.items())),
        "all_counted": counted == expected,
        "clean_run_rejects": clean_rejects,
        "crashes": sum(1 for c in crashes.values() if c["returncode"] != 0 or c["step_errors"]),
        "nodes_exit": crashes, "identical": same, "decisions_identical": all(same.values()),
        "frames": {"clean": clean["dist"].get("frames"), "fuzzed": fuzzed["dist"].get("frames")},
        "lockstep_timeouts": {"clean": clean["dist"].get("lockstep_timeouts"),
                              "fuzzed": fuzzed["dist"].get("lockstep_timeouts")},
        "exit_codes": {"clean": clean["rc"], "fuzzed": fuzzed["rc"]},
    }


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--payloads", type=int, default=None,
                        help="bad payloads to send (default 100000; --quick 2000)")
    parser.add_argument("--keep", default=None, help="keep both runs in this folder")


def main(args: argparse.Namespace) -> int:
    n = args.payloads if args.payloads is not None else (2000 if args.quick else 100_000)
    if not 1 <= n <= 10_000_000 or not math.isfinite(n):
        raise UserError(f"--payloads: expected 1..10000000, got {n}")
    res = run(n, args.keep)
    print(f"bench fuzz: {res['sent']} bad payloads on {res['keys']} keys to a lockstep rig of "
          f"{len(res['nodes'])} nodes ({res['generation_s']} s to generate, {res['wall_s']} s "
          f"in all); machine {res['machine']}")
    print(f"  crashes {res['crashes']}; decisions identical to the clean run: "
          f"{res['decisions_identical']} {res['identical']}")
    print(f"  rejects counted = expected: {res['all_counted']}")
    for reason in sorted(set(res["expected_rejects"]) | set(res["counted_rejects"])):
        print(f"    {reason:<14} sent {res['sent_by_reason'].get(reason, 0):>7}  expected "
              f"{res['expected_rejects'].get(reason, 0):>7}  counted "
              f"{res['counted_rejects'].get(reason, 0):>7}")
    write_json(res, args.out)
    ok = res["crashes"] == 0 and res["decisions_identical"] and res["all_counted"]
    return 0 if ok else 1
