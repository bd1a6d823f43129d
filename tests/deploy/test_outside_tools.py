"""Outside tools on a live rig: the Foxglove bridge (a protocol client subscribes and checks
every message against its channel's schema), the rich monitor (its state and text, and one
look at a live rig), and a lane of one's own (docs/examples/lane.py) in lane B's place."""

from __future__ import annotations

import json
import os
import re
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from test_distributed import REALTIME, _duallane, _start_realtime, _wait_for_frame
from test_launcher_process import _reap

from bus.errors import UserError
from bus.messages import Actuator, Assignment, Event, LaneCommand, SensorFrame
from bus.session import free_port
from bus.signals import NODES, SIGNALS
from deploy.exitcodes import ExitCode
from deploy.rig.external import parse_external
from deploy.tools.monitor import RigView

ROOT = Path(__file__).resolve().parents[2]
LANE_EXAMPLE = ROOT / "docs" / "examples" / "lane.py"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]  # the SDK's, the older name


# --- the monitor's state and text (no rig) -------------------------------------------------

def _frame(k: int, rate: float = 100.0) -> SensorFrame:
    return SensorFrame(k=k, t=k / rate, src="plant", channel=1, t_wall=1000.0 + k / rate,
                       values=dict.fromkeys(SIGNALS, 1.0))


def _act(k: int, lane: str, epoch: int) -> Actuator:
    return Actuator(k=k, t=k / 100, src="plant", t_wall=1000.0 + k / 100, wf_demand=0.7,
                    wf_applied=0.7, lane=lane, epoch=epoch, source="assigned")


def _asg(k: int, epoch: int, lane: str) -> Assignment:
    return Assignment(k=k, t=k / 100, src="supervisor", epoch=epoch, active_lane=lane,
                      mode="normal", sources={}, kappa={}, channels={})


def _ev(k: int, src: str, kind: str, **detail: Any) -> Event:
    return Event(k=k, t=k / 100, src=src, kind=kind, t_wall=1000.0 + k / 100, detail=detail)


def test_monitor_latency_window_and_per_key_rates() -> None:
    view = RigView("duallane/rig0")
    for k in range(1, 101):
        wall = 1000.0 + k / 100
        view.update("plant/sensors/1", _frame(k), now=wall)
        view.update("plant/actuator", _act(k, "A", 1), now=wall)
        # lane A's command 2 ms after the sampling, 40 ms once every 50 frames; lane B's
        # (the standby) never counts
        late = 0.040 if k % 50 == 0 else 0.002
        for lane, delay in (("A", late), ("B", 0.5)):
            view.update(f"lane/{lane}/command", LaneCommand(
                k=k, t=k / 100, src=f"lane_{lane}", t_wall=wall, lane=lane, wf_demand=0.7,
                mode="normal", role="active", epoch=1, limiter="speed"), now=wall + delay)
    lat = view.latency()
    assert lat is not None and lat["n"] == 100
    assert lat["p50"] == pytest.approx(2.0, abs=0.01)
    assert lat["p99"] == pytest.approx(40.0, abs=0.01)
    assert view.rate("plant/sensors/1", now=1001.0) == pytest.approx(100.0)
    assert view.rate("plant/sensors/1", now=1010.0) == 0.0  # nothing for 9 s
    text = view.render(now=1001.0)
    assert "p50 2.0 ms  p99 40.0 ms  (lane A, last 100 frames)" in text
    row = next(line for line in text.splitlines() if line.startswith("plant/sensors/1"))
    assert row.split()[1:] == ["100.0", "100", "0"]
    assert "last switch: -" in text


def test_monitor_shows_the_last_switch_with_its_timing_chain() -> None:
    view = RigView("duallane/rig0")
    fault = {"type": "sensor", "signal": "p3", "channel": "1", "kind": "bias", "start_s": 1.0}
    for k in range(95, 121):
        wall = 1000.0 + k / 100
        view.update("plant/sensors/1", _frame(k), now=wall)
        view.update("plant/actuator", _act(k, "A" if k < 107 else "B", 1 if k < 107 else 2),
                    now=wall)
        view.update("supervisor/assignment", _asg(k, 1 if k < 105 else 2,
                                                  "A" if k < 105 else "B"), now=wall)
        for ev in {100: [_ev(100, "plant", "fault_injected", fault=fault)],
                   103: [_ev(103, "supervisor", "fault_confirmed", signal="p3")],
                   104: [_ev(104, "supervisor", "fault_isolated", signal="p3", channel=1,
                             state="hard")],
                   105: [_ev(105, "supervisor", "lane_switched", frm="A", to="B")]
                   }.get(k, []):
            view.update("supervisor/event", ev, now=wall)
    chain = view.last_switch()
    assert chain is not None and chain["switched_to"] == "B"
    assert (chain["onset_k"], chain["confirmed_k"], chain["isolated_k"], chain["decision_k"],
            chain["applied_k"]) == (100, 103, 104, 105, 107)
    text = view.render(now=1001.2)
    assert ("last switch: to lane B on p3/1 bias (onset k=100)\n  confirmed +30 ms, "
            "isolated +40 ms, decision +50 ms, applied +70 ms, within 100 ms: yes") in text
    assert "lane_switched" in text.split("events:")[1]


def test_external_nodes_must_be_nodes_of_the_run_other_than_the_plant() -> None:
    assert parse_external(["lane_B"], NODES) == ("lane_B",)
    assert parse_external(["lane_A,lane_B", "lane_B"], NODES) == ("lane_A", "lane_B")
    for bad, match in ((["plant"], "runs the plant"), (["lane_C"], "node id"),
                       (["virtual_sensor"], "not a node of this run")):
        with pytest.raises(UserError, match=match):
            parse_external(bad, ("plant", "lane_A", "lane_B"))


def test_external_is_refused_in_process() -> None:
    res = _duallane("run", "no_fault", "--external", "lane_B", "--duration", "0.1", timeout=60)
    assert res.returncode == 2 and "--external: only for --mode lockstep or realtime" in res.stderr


# --- the Foxglove bridge without a rig ---------------------------------------------------

def test_bridge_forwards_what_the_contract_admits_and_counts_the_rest() -> None:
    import socket

    import foxglove

    from bus.codec import encode
    from deploy.tools.foxglove import FoxgloveBridge, start_server

    context = foxglove.Context()
    bridge = FoxgloveBridge("duallane/rig0", context)
    assert bridge.channels["duallane/rig0/lane/B/status"].schema_name() == "duallane.LaneStatus"
    frame = encode(_frame(3))
    assert bridge.publish("duallane/rig0/plant/sensors/1", frame, 1)
    assert not bridge.publish("duallane/rig0/plant/sensors/2", frame, 1)  # channel 1's frame
    assert not bridge.publish("duallane/rig0/plant/sensors/1", b"\xc1", 1)  # not msgpack
    assert not bridge.publish("duallane/rig0/lane/C/command", frame, 1)  # not a key
    assert bridge.forwarded == 1
    assert bridge.rejected == {"plant/sensors/2": 1, "plant/sensors/1": 1, "lane/C/command": 1}
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        with pytest.raises(UserError, match=r"cannot serve on 127\.0\.0\.1"):
            start_server(context, "127.0.0.1", taken.getsockname()[1])
    bridge.close()


def test_bridge_without_a_rig_exits_3() -> None:
    res = _duallane("foxglove", "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--wait-s", "1",
                    timeout=60)
    assert res.returncode == 3 and "no rig" in res.stderr


# --- bring your own lane ---------------------------------------------------------------------

def _start_external(tmp: Path, *extra: str) -> tuple[subprocess.Popen[str], str, str, Path]:
    prefix, endpoint = f"test/x{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    scenario = tmp / "external.toml"
    scenario.write_text(REALTIME.format(duration=8.0)
                        + "\n[load]\ninitial_frac = 0.8\nchanges = [{ t_s = 5.0, frac = 0.7 }]\n")
    out = tmp / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "run", str(scenario), "--mode", "realtime",
         "--out", str(out), "--no-plots", "--quiet", "--endpoint", endpoint, "--prefix", prefix,
         "--external", "lane_B", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    return proc, endpoint, prefix, out


def test_an_outside_lane_takes_lane_b_and_is_supervised_like_any_lane(tmp_path: Path) -> None:
    """docs/examples/lane.py as lane B: the run waits for it, lane A is killed, control moves
    to it and its PI law holds the speed; killed in turn, it is a lane fault like any lane's."""
    proc, endpoint, prefix, out = _start_external(tmp_path)
    lane = subprocess.Popen([sys.executable, str(LANE_EXAMPLE), endpoint, prefix, "B"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        _wait_for_frame(endpoint, prefix, 100)
        pids = json.loads((out / "pids.json").read_text())
        assert "lane_B" not in pids  # not started by the launcher
        os.kill(pids["lane_A"], signal.SIGKILL)
        _wait_for_frame(endpoint, prefix, 330)
        lane.kill()
        _, err = proc.communicate(timeout=120)
    finally:
        lane_out = lane.communicate(timeout=10)[0] if lane.poll() is not None else ""
        _reap(lane)
        killed = _reap(proc)
    # lane A, killed, is a death of the run (5), and with lane B killed too the rig lost its
    # lanes, which ranks first (7; docs/running.md "Exit codes"); the run itself completed
    assert proc.returncode == ExitCode.LANES_LOST and killed == [], err + lane_out
    assert "node lane_A died" in err and "the rig lost its lanes" in err
    assert "lane_B joined from outside" in err
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    switch = next(e for e in events if e["kind"] == "lane_switched")
    assert switch["detail"]["to"] == "B" and switch["k"] >= 100
    faults = [e for e in events if e["kind"] == "lane_fault"]
    assert not any(f["detail"]["lane"] == "B" and f["k"] < 300 for f in faults), faults
    b_fault = next(f for f in faults if f["detail"]["lane"] == "B")
    assert b_fault["detail"]["fault"] == "stopped" and b_fault["detail"]["active"]
    import numpy as np

    ts = np.load(out / "timeseries.npz")
    k, lanes = ts["plant/actuator:k"], ts["plant/actuator:lane"]
    npt = dict(zip(ts["plant/truth:k"].tolist(), ts["plant/truth:values.npt"].tolist(),
                   strict=True))
    under_b = [int(x) for x, ln in zip(k, lanes, strict=True)
               if ln == "B" and switch["k"] < x < b_fault["k"]]
    assert len(under_b) > 100  # the plant applied lane B's commands
    # its governor held the power turbine through the load step at 5 s
    assert max(abs(npt[x] - 7500.0) for x in under_b if x in npt) < 0.03 * 7500.0
    summary = json.loads((out / "summary.json").read_text())["distributed"]
    assert summary["external"] == ["lane_B"]
    assert summary["node_rejects"]["plant"] == 0  # its messages follow the contract


def test_no_outside_lane_stops_the_rig_with_exit_3(tmp_path: Path) -> None:
    proc, endpoint, _, _ = _start_external(tmp_path, "--external-timeout", "3")
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        killed = _reap(proc)
    assert proc.returncode == 3, err
    assert "no process took the place of lane_B within 3 s" in err and endpoint in err
    assert killed == []  # the launcher stopped every node it had started


# --- last, a live rig (it runs until the module ends): the Foxglove bridge and the monitor

@pytest.fixture(scope="module")
def live_rig(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The full rig in realtime at 50 Hz for the tools to look at."""
    tmp = tmp_path_factory.mktemp("live")
    prefix, endpoint = f"test/o{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    proc, _pids, _out = _start_realtime(tmp, 60.0, prefix, endpoint)
    try:
        _wait_for_frame(endpoint, prefix, 20)
        yield ["--endpoint", endpoint, "--prefix", prefix], prefix
    finally:
        _reap(proc)  # the run's outputs are not needed: the whole rig is killed


def _foxglove_messages(url: str, topics: list[str], n: int, timeout_s: float = 60.0
                       ) -> tuple[str, dict[str, Any], dict[str, list[Any]]]:
    """Connect to ``url`` as a Foxglove WebSocket client, subscribe to ``topics`` and collect
    ``n`` decoded messages of each: (subprotocol, advertised channels by topic, messages)."""
    from websockets.sync.client import connect

    end = time.monotonic() + timeout_s
    while True:
        try:
            ws = connect(url, subprotocols=SUBPROTOCOLS, open_timeout=5)  # type: ignore[arg-type]
            break
        except OSError:
            assert time.monotonic() < end, f"no Foxglove server at {url}"
            time.sleep(0.3)
    with ws:
        ops: list[str] = []
        channels: dict[str, Any] = {}
        while not channels:
            msg = json.loads(ws.recv(timeout=30))
            ops.append(msg["op"])
            if msg["op"] == "advertise":
                channels = {c["topic"]: c for c in msg["channels"]}
        assert ops[0] == "serverInfo"
        subs = {i: channels[t] for i, t in enumerate(topics)}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": c["id"]} for i, c in subs.items()]}))
        got: dict[str, list[Any]] = {t: [] for t in topics}
        while min(len(v) for v in got.values()) < n:
            assert time.monotonic() < end, {t: len(v) for t, v in got.items()}
            frame = ws.recv(timeout=30)
            if isinstance(frame, bytes) and frame[0] == 0x01:  # message data
                _, sub_id, _log_time = struct.unpack_from("<BIQ", frame)
                got[subs[sub_id]["topic"]].append(json.loads(frame[13:]))
        return str(ws.subprotocol), channels, got


def test_foxglove_bridge_serves_the_live_rig(live_rig: Any) -> None:
    import jsonschema

    bus, prefix = live_rig
    port = free_port()
    bridge = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "foxglove", *bus, "--port", str(port),
         "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    try:
        topics = [f"{prefix}/plant/sensors/1", f"{prefix}/lane/A/command",
                  f"{prefix}/supervisor/assignment"]
        proto, channels, got = _foxglove_messages(f"ws://127.0.0.1:{port}", topics, 5)
    finally:
        bridge.send_signal(signal.SIGINT)
        out, err = bridge.communicate(timeout=30)
        _reap(bridge)
    assert proto in SUBPROTOCOLS
    assert f"ws://127.0.0.1:{port}" in out and bridge.returncode == 0, err
    assert f"{prefix}/plant/truth" in channels and f"{prefix}/inject/fault" in channels
    for topic, msgs in got.items():
        ch = channels[topic]
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        validator = jsonschema.Draft202012Validator(json.loads(ch["schema"]))
        for msg in msgs:
            validator.validate(msg)
    assert channels[topics[0]]["schemaName"] == "duallane.SensorFrame"
    assert {m["channel"] for m in got[topics[0]]} == {1}
    assert all(m["lane"] == "A" and m["src"] == "lane_A" for m in got[topics[1]])
    assert all(m["active_lane"] in ("A", "B") for m in got[topics[2]])
    ks = [m["k"] for m in got[topics[0]]]
    assert ks == sorted(ks) and ks[-1] > ks[0]  # live frames, in order


def test_monitor_looks_at_the_live_rig(live_rig: Any) -> None:
    bus, _ = live_rig
    mon = _duallane("monitor", "--once", *bus, timeout=60)
    assert mon.returncode == 0, mon.stderr
    text = mon.stdout
    assert re.search(r"active lane [AB]  mode (normal|conservative)  epoch \d+", text), text
    lat = re.search(r"loop latency sensor -> command: p50 ([\d.]+) ms  p99 ([\d.]+) ms", text)
    assert lat and 0.0 < float(lat[1]) <= float(lat[2]), text
    row = next(line for line in text.splitlines() if line.startswith("plant/sensors/1"))
    assert 20.0 < float(row.split()[1]) < 80.0, row  # a 50 Hz rig
