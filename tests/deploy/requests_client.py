"""A one-shot outside tool for tests/deploy/test_requests_rig.py: plain zenoh and msgpack.

    python requests_client.py get ENDPOINT KEY JSON     # open, get with JSON as msgpack, close
    python requests_client.py watch ENDPOINT KEY OUT    # JSON lines of KEY's samples, to SIGINT

``get`` prints the reply as one JSON line (``null`` when none came).
"""

from __future__ import annotations

import json
import sys
import time

import msgpack
import zenoh


def _config(endpoint: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("connect/timeout_ms", "30000")
    return conf


def get(endpoint: str, key: str, request: str) -> None:
    answer = None
    with zenoh.open(_config(endpoint)) as session:
        payload = msgpack.packb(json.loads(request))
        for reply in session.get(key, payload=payload, timeout=10.0):
            if reply.ok is not None:
                answer = msgpack.unpackb(reply.ok.payload.to_bytes())
    print(json.dumps(answer))


def watch(endpoint: str, key: str, out: str) -> None:
    with open(out, "w") as fh, zenoh.open(_config(endpoint)) as session:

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


if __name__ == "__main__":
    {"get": get, "watch": watch}[sys.argv[1]](*sys.argv[2:])
