"""Hook a tool onto a running rig with plain zenoh-python and msgpack (no duallane import).

Prints channel 1's gas-generator speed, then injects a -10 % bias on channel 1's CDP and
waits for the plant's answer on supervisor/event.
    python docs/examples/hook.py [ENDPOINT] [PREFIX]
"""

import sys
import time

import msgpack
import zenoh

endpoint = sys.argv[1] if len(sys.argv) > 1 else "tcp/127.0.0.1:7447"
prefix = sys.argv[2] if len(sys.argv) > 2 else "duallane/rig0"
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
frames, answers = [], []
with zenoh.open(conf) as session:

    def on_sensors(sample):
        frame = msgpack.unpackb(sample.payload.to_bytes())
        frames.append(frame["k"])
        print(f"frame {frame['k']}: ngg = {frame['values']['ngg']:.1f} rpm")

    def on_event(sample):
        event = msgpack.unpackb(sample.payload.to_bytes())
        if event["kind"] in ("fault_injected", "request_rejected"):
            answers.append(event)

    sensors = session.declare_subscriber(f"{prefix}/plant/sensors/1", on_sensors)
    events = session.declare_subscriber(f"{prefix}/supervisor/event", on_event)
    deadline = time.monotonic() + 30.0
    while not frames and time.monotonic() < deadline:  # wait for the rig
        time.sleep(0.05)
    fault = {"signal": "p3", "channel": 1, "kind": "bias", "value_pct": -10.0}
    request = {"v": 1, "k": 0, "t": 0.0, "src": "hook", "t_wall": time.time(), "fault": fault}
    session.put(
        f"{prefix}/inject/fault",
        msgpack.packb(request),
        encoding=zenoh.Encoding("application/msgpack"),
    )
    deadline = time.monotonic() + 10.0
    while not answers and time.monotonic() < deadline:
        time.sleep(0.05)
    sensors.undeclare()
    events.undeclare()
print("answer:", answers[0]["kind"] if answers else "none")
sys.exit(0 if answers and answers[0]["kind"] == "fault_injected" else 1)
