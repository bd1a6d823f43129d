"""Hook a tool onto a running rig with plain zenoh-python and msgpack (no duallane import).

Prints channel 1's gas-generator speed, then injects a -10 % bias on channel 1's CDP the
reliable way: the request is the payload of a get on inject/fault, the plant's reply is the
answer (docs/interfaces.md, "Requests").
    python docs/examples/hook.py [ENDPOINT] [PREFIX] [--mode client|peer] [--zenoh-config FILE]

It works as a zenoh client (the default) and as a peer alike: the get goes through a querier
that waits until the plant's queryable matches (a new peer learns of it only once gossip has
linked it to the plant; a get sent before that is finalized at once, unanswered), and a get
left unanswered is repeated with the same id until a deadline. With ``--zenoh-config`` (e.g.
``DIR/tool.json5`` of ``duallane run --secure DIR``) the session is the file's: its
certificate is the tool's identity, and its endpoints are used unless ENDPOINT is given.
"""

import argparse
import sys
import threading
import time

import msgpack
import zenoh

cli = argparse.ArgumentParser(description="read a running rig's sensors, inject a fault")
cli.add_argument("endpoint", nargs="?", default=None, help="default tcp/127.0.0.1:7447")
cli.add_argument("prefix", nargs="?", default="duallane/rig0")
cli.add_argument("--mode", choices=("client", "peer"), default="client",
                 help="zenoh mode of the session (default client; not with --zenoh-config)")
cli.add_argument("--zenoh-config", default=None, metavar="FILE", help="a zenoh JSON5 config")
args = cli.parse_args()
prefix = args.prefix
if args.zenoh_config:
    conf = zenoh.Config.from_file(args.zenoh_config)
else:
    conf = zenoh.Config()
    # A client: the peer it connects to (the rig's rendezvous peer) routes for it at once.
    # A peer: it reaches the plant once gossip links the two directly (the querier waits).
    conf.insert_json5("mode", f'"{args.mode}"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    if args.mode == "peer":  # a loopback listener, so the plant can link to this peer
        conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    args.endpoint = args.endpoint or "tcp/127.0.0.1:7447"
if args.endpoint:
    conf.insert_json5("connect/endpoints", f'["{args.endpoint}"]')
conf.insert_json5("connect/timeout_ms", "30000")  # the rig may still be starting: keep trying
frames = []
with zenoh.open(conf) as session:

    def on_sensors(sample):
        frame = msgpack.unpackb(sample.payload.to_bytes())
        frames.append(frame["k"])
        print(f"frame {frame['k']}: ngg = {frame['values']['ngg']:.1f} rpm")

    sensors = session.declare_subscriber(f"{prefix}/plant/sensors/1", on_sensors)
    deadline = time.monotonic() + 30.0
    while len(frames) < 3 and time.monotonic() < deadline:  # wait for the rig
        time.sleep(0.05)
    sensors.undeclare()
    fault = {"signal": "p3", "channel": 1, "kind": "bias", "value_pct": -10.0}
    # The id makes a retry safe: the plant applies one id once and answers it every time.
    request = {"v": 1, "k": 0, "t": 0.0, "src": "hook", "id": f"hook-{time.time_ns()}",
               "fault": fault}
    answer = None
    querier = session.declare_querier(f"{prefix}/inject/fault", timeout=2.0)
    matched = threading.Event()  # set while the plant's queryable matches the key
    listener = querier.declare_matching_listener(
        lambda status: matched.set() if status.matching else matched.clear())
    deadline = time.monotonic() + 10.0
    while answer is None and time.monotonic() < deadline:
        if querier.matching_status.matching:
            matched.set()
        if not matched.wait(0.2):
            continue  # no queryable known yet: a get now would end at once, unanswered
        for reply in querier.get(payload=msgpack.packb(request),
                                 encoding="application/msgpack"):
            if reply.ok is not None:
                answer = msgpack.unpackb(reply.ok.payload.to_bytes())
        if answer is None:
            time.sleep(0.2)  # unanswered: the same request again (same id, applied once)
    listener.undeclare()
    querier.undeclare()
if answer is None:
    print("answer: none")
elif answer["accepted"]:
    print("answer:", answer["event"].get("kind", "accepted"))
else:
    print(f"answer: rejected ({answer['reason']}): {answer['why']}")
sys.exit(0 if answer and answer["accepted"] else 1)
