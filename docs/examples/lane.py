"""A lane of your own, with plain zenoh-python and msgpack (no duallane import).

Takes lane B's place in a rig started with `duallane run SCENARIO --mode realtime --external
lane_B` (docs/running.md, "Bring your own lane"), following docs/interfaces.md: it declares
`alive/lane_B`, reads its channel's sensors, the assignment and the actuator, and answers every
frame k with `lane/B/command` and `lane/B/status` (its heartbeat), both of frame k.
Active, a PI law governs the power-turbine speed; standby, it tracks the fuel demand the plant
applies, so that a switch to it is bumpless. It stops when the frames stop for 3 s. A sketch:
it trusts what it reads, where a real lane validates its input (docs/interfaces.md).
    python docs/examples/lane.py [ENDPOINT] [PREFIX] [LANE] [--zenoh-config FILE]

With ``--zenoh-config`` (``DIR/lane_B.json5`` of a rig run with ``--secure DIR``) the session
is the file's, its certificate the lane's identity (docs/security.md).
"""

import argparse
import queue

import msgpack
import zenoh

cli = argparse.ArgumentParser(description="a lane of your own")
cli.add_argument("endpoint", nargs="?", default="tcp/127.0.0.1:7447")
cli.add_argument("prefix", nargs="?", default="duallane/rig0")
cli.add_argument("lane", nargs="?", default="B", choices=("A", "B"))
cli.add_argument("--zenoh-config", default=None, metavar="FILE", help="a zenoh JSON5 config")
args = cli.parse_args()
endpoint, prefix, lane = args.endpoint, args.prefix, args.lane
src, channel = f"lane_{lane}", {"A": 1, "B": 2}[lane]
NPT_REF, WF_FULL = 7500.0, 0.875  # rated power-turbine speed [rpm], full-load fuel [kg/s]
KP, KI = 10.0, 5.0  # PI gains: per-unit fuel per per-unit speed error (and per second)
WF_MIN, WF_MAX = 0.04, 1.25  # fuel demand clamps [kg/s]

if args.zenoh_config:
    conf = zenoh.Config.from_file(args.zenoh_config)
else:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')  # the rig's rendezvous peer routes for a client
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
conf.insert_json5("connect/timeout_ms", "30000")
latest = {}  # newest assignment and actuator, as msgpack maps
frames = queue.SimpleQueue()  # callbacks only store or enqueue; the loop below does the work


def keep(name):
    def store(sample):  # the newest only: a higher epoch, then a later frame
        msg, old = msgpack.unpackb(sample.payload.to_bytes()), latest.get(name)
        if old is None or (msg["epoch"], msg["k"]) >= (old["epoch"], old["k"]):
            latest[name] = msg
    return store


with zenoh.open(conf) as session:
    subs = [session.declare_subscriber(f"{prefix}/supervisor/assignment", keep("assignment")),
            session.declare_subscriber(f"{prefix}/plant/actuator", keep("actuator")),
            session.declare_subscriber(f"{prefix}/plant/sensors/{channel}",
                                       lambda sample: frames.put(sample.payload.to_bytes()))]
    put = {what: session.declare_publisher(f"{prefix}/lane/{lane}/{what}",
                                           encoding=zenoh.Encoding("application/msgpack"))
           for what in ("command", "status")}
    token = session.liveliness().declare_token(f"{prefix}/alive/{src}")
    u, e_prev, t_prev, heartbeat = None, 0.0, None, 0
    while True:
        try:
            # the rig may wait for other nodes before its first frame; then frames every dt
            frame = msgpack.unpackb(frames.get(timeout=120.0 if t_prev is None else 3.0))
        except queue.Empty:
            break  # the plant has stopped
        a, act = latest.get("assignment", {}), latest.get("actuator")
        role = "active" if a.get("active_lane", "A") == lane else "standby"
        e = (NPT_REF - frame["values"]["npt"]) / NPT_REF
        dt = 0.0 if t_prev is None else max(0.0, min(frame["t"] - t_prev, 0.1))
        if role == "standby" or u is None:  # track what the plant applies
            u = act["wf_demand"] if act else frame["values"]["wf"]
        else:  # PI in velocity form, in per unit of full-load fuel
            u += WF_FULL * (KP * (e - e_prev) + KI * dt * e)
        u = min(max(u, WF_MIN), WF_MAX)
        e_prev, t_prev, heartbeat = e, frame["t"], heartbeat + 1
        head = {"v": 1, "k": frame["k"], "t": frame["t"], "src": src, "t_wall": frame["t_wall"],
                "lane": lane, "mode": a.get("mode", "normal"), "role": role,
                "epoch": a.get("epoch", 0), "limiter": "speed"}
        put["command"].put(msgpack.packb({**head, "wf_demand": u}))
        put["status"].put(msgpack.packb({**head, "sources": {"npt": "own"},
                                         "heartbeat": heartbeat}))
    token.undeclare()
    for sub in subs:
        sub.undeclare()
