"""Raw zenoh-python ping-pong between two processes: the floor under the rig's latency.

The echo side runs as ``python -m instruments.benchmarks.pingpong ENDPOINT PING PONG``: it
connects to ``ENDPOINT`` (or opens the zenoh config file it names, ``*.json5``) and
republishes every sample from ``PING`` on ``PONG``. The pinger
(:func:`ping_pong`) listens on the endpoint, spawns the echo process first (no fork with a
session open), and times round trips with the publisher settings of the rig's control keys
(high priority, blocking congestion control, not express).
"""

from __future__ import annotations

import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from bus.session import free_port, open_session
from deploy.priority import use_fifo, use_normal


def _publisher(session: zenoh.Session, key: str) -> Any:
    # the settings of the rig's control keys (bus/runner.py): blocking, high priority, not
    # express (batched), so the floor is the transport as the rig uses it
    from bus.runner import CONTROL_KEYS_PRIORITY

    return session.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.BLOCK,
        priority=CONTROL_KEYS_PRIORITY, express=False)


def echo(endpoint: str, ping: str, pong: str, rt_priority: str = "") -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    if rt_priority:
        use_fifo(int(rt_priority))  # before the session: zenoh's threads inherit it
    session = (open_session(config_file=endpoint) if endpoint.endswith(".json5")
               else open_session(endpoint=endpoint))
    try:
        pub = _publisher(session, pong)
        sub = session.declare_subscriber(ping, lambda s: pub.put(s.payload.to_bytes()))
        while not stop.wait(0.1):
            pass
        sub.undeclare()
        pub.undeclare()
    finally:
        session.close()
    return 0


def ping_pong(count: int, payload_bytes: int, timeout_s: float = 1.0,
              rate_hz: float | None = None, rt_priority: int | None = None,
              secure: Path | None = None) -> dict[str, Any]:
    """``count`` round trips of a ``payload_bytes`` payload; RTTs in ms and lost pings.

    Back to back (``rate_hz`` None: the next ping as soon as the pong is in), or paced, one
    ping per ``1 / rate_hz`` seconds like the rig's frames: both processes then sleep between
    pings, and wake-up costs (scheduler, caches) are part of the round trip, as in the rig.
    With ``secure`` (a folder for a test PKI) both ends run under the secure profile, as the
    plant (ping) and lane A (pong).
    """
    base = f"bench/pingpong{free_port()}"
    ping, pong = f"{base}/plant/ping", f"{base}/lane/A/pong"
    if secure is None:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        own, echo_at = {"endpoint": endpoint, "listen": True}, endpoint
    else:
        from bus.secure import generate

        configs = generate(secure, ("plant", "lane_A"), endpoint=f"tls/127.0.0.1:{free_port()}",
                           prefix=base, reuse=True)
        own, echo_at = {"config_file": configs["plant"]}, str(configs["lane_A"])
    child = subprocess.Popen([sys.executable, "-m", "instruments.benchmarks.pingpong", echo_at,
                              ping, pong, str(rt_priority or "")], stdin=subprocess.DEVNULL)
    rtts: list[float] = []
    lost = 0
    try:
        if rt_priority:
            use_fifo(rt_priority)
        session = open_session(**own)
        try:
            got = threading.Event()
            arrival = [0]

            def on_pong(sample: zenoh.Sample) -> None:
                arrival[0] = time.perf_counter_ns()
                got.set()

            sub = session.declare_subscriber(pong, on_pong)
            pub = _publisher(session, ping)
            pad = bytes(max(0, payload_bytes - 8))
            # warm up until the echo answers (it connects with zenoh's retry period)
            end = time.monotonic() + 30.0
            while True:
                got.clear()
                pub.put(struct.pack("<q", -1) + pad)
                if got.wait(0.2):
                    break
                if time.monotonic() > end or child.poll() is not None:
                    raise RuntimeError("the ping-pong echo process never answered")
            period_ns = round(1e9 / rate_hz) if rate_hz else 0
            next_ns = time.perf_counter_ns()
            for i in range(count + 20):
                if period_ns:  # on the frame grid, not drifting with the round trips
                    next_ns += period_ns
                    wait_ns = next_ns - time.perf_counter_ns()
                    if wait_ns > 0:
                        time.sleep(wait_ns * 1e-9)
                got.clear()
                t0 = time.perf_counter_ns()
                pub.put(struct.pack("<q", i) + pad)
                if not got.wait(timeout_s):
                    lost += 1
                    continue
                if i >= 20:  # the first ones still warm the links
                    rtts.append((arrival[0] - t0) * 1e-6)
            sub.undeclare()
            pub.undeclare()
        finally:
            session.close()
            if rt_priority:
                use_normal()
    finally:
        child.terminate()
        try:
            child.wait(timeout=5)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
    return {"count": len(rtts), "lost": lost, "payload_bytes": max(8, payload_bytes),
            "rate_hz": rate_hz, "rtt_ms": rtts}


if __name__ == "__main__":
    sys.exit(echo(*sys.argv[1:5]))
