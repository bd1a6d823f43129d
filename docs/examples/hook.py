"""Hook a tool onto a running rig with plain zenoh-python and msgpack (no duallane import).

Prints channel 1's gas-generator speed, then injects a -10 % bias on channel 1's CDP the
reliable way: the request is the payload of a get on inject/fault, the plant's reply is the
answer (docs/interfaces.md, "Requests").
    python docs/examples/hook.py [ENDPOINT] [PREFIX] [--zenoh-config FILE]

With ``--zenoh-config`` (e.g. ``DIR/tool.json5`` of ``duallane run --secure DIR``) the
session is the file's: its certificate is the tool's identity, and its endpoints are used
unless ENDPOINT is given.
"""

import argparse
import sys
import time

import msgpack
import zenoh

cli = argparse.ArgumentParser(description="read a running rig's sensors, inject a fault")
cli.add_argument("endpoint", nargs="?", default=None, help="default tcp/127.0.0.1:7447")
cli.add_argument("prefix", nargs="?", default="duallane/rig0")
cli.add_argument("--zenoh-config", default=None, metavar="FILE", help="a zenoh JSON5 config")
args = cli.parse_args()
prefix = args.prefix
if args.zenoh_config:
    conf = zenoh.Config.from_file(args.zenoh_config)
else:
    conf = zenoh.Config()
    # A client: the peer it connects to (the rig's rendezvous peer) routes for it at once.
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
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
    for reply in session.get(f"{prefix}/inject/fault", payload=msgpack.packb(request),
                             timeout=10.0):
        if reply.ok is not None:
            answer = msgpack.unpackb(reply.ok.payload.to_bytes())
if answer is None:
    print("answer: none")
elif answer["accepted"]:
    print("answer:", answer["event"].get("kind", "accepted"))
else:
    print(f"answer: rejected ({answer['reason']}): {answer['why']}")
sys.exit(0 if answer and answer["accepted"] else 1)
