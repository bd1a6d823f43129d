"""One-shot requests from outside processes: how many a realtime rig applies, per way of sending.

``duallane bench requests`` starts a realtime rig (``duallane run --nodes
plant,lane_A,lane_B``: launcher, plant, two lanes, at ``--rate`` Hz) and a watcher of
``supervisor/event``, then for each way of sending runs ``--n`` separate processes, one
after the other, that each open a zenoh session, send one load
request and close:

- ``put``, as a peer or as a client: the bare put of ``inject/load``;
- ``get``, as a peer or as a client: the request as the payload of one get (no repeat);
- ``duallane inject``: the command (a peer whose querier waits for the plant's queryable to
  match, then gets, repeating with the same id until answered).

A request counts as applied when the plant's ``load_change`` event with its tag (a unique
``ramp_s``) is seen, as answered when the process got a reply. The same module is the
one-shot client (plain zenoh and msgpack, so a process costs what any small tool costs)::

    python -m instruments.benchmarks.requests get  peer|client ENDPOINT KEY JSON  # prints the reply
    python -m instruments.benchmarks.requests put  peer|client ENDPOINT KEY JSON
    python -m instruments.benchmarks.requests watch ENDPOINT KEY OUT     # JSON lines, to SIGINT
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

import msgpack
import zenoh

WAYS = ("put peer", "put client", "get peer", "get client", "duallane inject")


def tool_config(mode: str, endpoint: str) -> zenoh.Config:
    """A one-shot tool's session: ``peer`` as the rig's local profile opens one, or
    ``client``; it waits up to 30 s for the endpoint to accept it."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("connect/timeout_ms", "30000")
    if mode == "peer":
        conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    return conf


def send(way: str, mode: str, endpoint: str, key: str, request: str) -> None:
    """Open a session, put or get ``request`` (JSON, sent as msgpack) once, close."""
    answer = None
    with zenoh.open(tool_config(mode, endpoint)) as session:
        payload = msgpack.packb(json.loads(request))
        if way == "put":
            session.put(key, payload, encoding="application/msgpack")
        else:
            for reply in session.get(key, payload=payload, timeout=10.0):
                if reply.ok is not None:
                    answer = msgpack.unpackb(reply.ok.payload.to_bytes())
    print(json.dumps(answer))


def watch(endpoint: str, key: str, out: str) -> None:
    """Write every sample of ``key`` as a JSON line to ``out`` until SIGINT."""
    with open(out, "w") as fh, zenoh.open(tool_config("client", endpoint)) as session:

        def on_sample(sample: zenoh.Sample) -> None:
            fh.write(json.dumps(msgpack.unpackb(sample.payload.to_bytes()), default=str) + "\n")
            fh.flush()

        sub = session.declare_subscriber(key, on_sample)
        print("watching", flush=True)
        try:
            while True:
                time.sleep(0.05)
        except KeyboardInterrupt:
            pass
        sub.undeclare()


# --- the benchmark ---------------------------------------------------------------------------


def configure(parser: Any) -> None:
    parser.add_argument("--n", type=int, default=20, help="processes per way (default 20)")
    parser.add_argument("--rate", type=float, default=100.0,
                        help="the rig's frame rate [Hz] (default 100; --quick: 20)")


def _run(cmd: list[str], timeout_s: float = 120.0) -> tuple[int, str]:
    import subprocess

    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    return out.returncode, out.stdout


def main(args: Any) -> int:
    import signal
    import subprocess
    import tempfile
    from pathlib import Path

    from bus.errors import UserError
    from bus.session import free_port
    from instruments.benchmarks import machine, rig_scenario, write_json

    n = 3 if args.quick else args.n
    rate = 20.0 if args.quick else args.rate
    if n < 1:
        raise UserError(f"--n: expected at least 1, got {n}")
    if not 1.0 <= rate <= 1000.0:
        raise UserError(f"--rate: expected 1 to 1000 Hz, got {rate:g}")
    endpoint, prefix = f"tcp/127.0.0.1:{free_port()}", f"bench/requests{free_port()}"
    me = [sys.executable, "-m", "instruments.benchmarks.requests"]
    cli = [sys.executable, "-m", "deploy.cli"]
    key = f"{prefix}/inject/load"
    with tempfile.TemporaryDirectory(prefix="bench-requests-") as tmp:
        events = Path(tmp) / "events.jsonl"
        scenario = rig_scenario(Path(tmp), "requests", duration_s=3600.0, rate_hz=rate,
                                load_step=False)
        rig = subprocess.Popen(
            [*cli, "run", str(scenario), "--mode", "realtime", "--endpoint", endpoint,
             "--prefix", prefix, "--out", str(Path(tmp) / "run"), "--no-plots", "--quiet",
             "--priority", "normal", "--nodes", "plant,lane_A,lane_B"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        watcher = subprocess.Popen([*me, "watch", endpoint, f"{prefix}/supervisor/event",
                                    str(events)], stdout=subprocess.PIPE, text=True)
        rows = []
        try:
            assert watcher.stdout is not None
            watcher.stdout.readline()  # "watching"
            code, out = _run([*cli, "inject", "load", "--frac", "0.5", "--timeout-s", "90",
                              "--endpoint", endpoint, "--prefix", prefix])
            if code != 0:
                raise UserError(f"the rig did not answer: {out.strip()}")
            for w, way in enumerate(WAYS):
                tags = [1000.0 + 100 * w + i for i in range(n)]
                answered = 0
                t0 = time.monotonic()
                for i, tag in enumerate(tags):
                    req = {"v": 1, "k": 0, "t": 0.0, "src": "bench", "id": f"b{w}-{i}",
                           "load_frac": 0.5, "ramp_s": tag}
                    if way == "duallane inject":
                        code, out = _run([*cli, "inject", "load", "--frac", "0.5", "--ramp-s",
                                          str(tag), "--timeout-s", "10", "--endpoint",
                                          endpoint, "--prefix", prefix])
                        answered += code == 0
                    else:
                        verb, mode = way.split()
                        code, out = _run([*me, verb, mode, endpoint, key, json.dumps(req)])
                        reply = json.loads(out.strip() or "null") if code == 0 else None
                        answered += bool(reply and reply.get("accepted"))
                wall = time.monotonic() - t0
                time.sleep(0.5)  # the last events on their way
                seen = {e["detail"].get("ramp_s") for e in map(json.loads, events.read_text()
                        .splitlines()) if e.get("kind") == "load_change"}
                applied = sum(tag in seen for tag in tags)
                rows.append({"way": way, "n": n, "applied": applied,
                             "answered": answered if not way.startswith("put") else None,
                             "s_per_process": round(wall / n, 2)})
        finally:
            for proc in (watcher, rig):
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)
            for proc in (watcher, rig):
                try:
                    proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    print("| way | applied | answered | s per process |")
    print("| --- | --- | --- | --- |")
    for r in rows:
        ans = "—" if r["answered"] is None else f"{r['answered']} of {r['n']}"
        print(f"| {r['way']} | {r['applied']} of {r['n']} | {ans} | {r['s_per_process']} |")
    write_json({"benchmark": "requests", "rate_hz": rate, "machine": machine(), "rows": rows},
               args.out)
    return 0


if __name__ == "__main__":
    verb, *rest = sys.argv[1:]
    if verb == "watch":
        watch(*rest)
    else:
        send(verb, *rest)
