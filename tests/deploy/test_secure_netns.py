"""The whole rig under the secure profile across hosts (network namespaces), attacked from a
host of its own: no certificate, another CA's certificate, a valid ``observer`` and a valid
``tool`` certificate. The rig's decisions must be those of the same scenario run in process,
and every refusal must show in the nodes' zenoh logs."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from test_distributed import _scenario

from bus.keys import Keys
from bus.secure import generate, render_config
from bus.signals import NODES
from deploy.stream.mcap import decoded_stream, read_recording
from instruments.netns import NetnsRig

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")

PEER = Path(__file__).with_name("secure_peer.py")
PREFIX = "sec/netns"
# zenoh logs refused TLS handshakes at WARN and access-control verdicts at TRACE
ZENOH_LOG = "warn,zenoh::net::routing::interceptor::access_control=trace"


def _without_certificate(config: Path, out: Path) -> Path:
    """``config`` with no certificate of its own (it still trusts the rig's CA)."""
    text = "\n".join(line for line in config.read_text().splitlines()
                     if not re.search(r"(connect|listen)_(certificate|private_key)", line))
    text = text.replace("enable_mtls: true", "enable_mtls: false")
    text = re.sub(r"listen: \{ endpoints: \[[^\]]*\] \}", "listen: { endpoints: [] }", text)
    out.write_text(text)
    return out


def _pki(rig: NetnsRig, tmp: Path, endpoint: str) -> dict[str, Path]:
    hosts = ("localhost", "127.0.0.1", *(rig.layout.address(h) for h in rig.layout.host_names))
    listen = {who: [f"tls/{rig.address(who)}:0"] for who in NODES}
    listen |= {who: [f"tls/{rig.address('tool')}:0"] for who in ("observer", "tool")}
    configs = generate(tmp / "pki", (*NODES, "observer", "tool"), endpoint=endpoint,
                       hosts=hosts, listen=listen, prefix=PREFIX)
    configs["recorder"] = render_config(tmp / "pki", "observer",
                                        listen=[f"tls/{rig.address('plant')}:0"],
                                        connect=[endpoint], prefix=PREFIX, name="recorder")
    # a lane A certificate of another CA, from a peer that trusts the rig's CA: only its own
    # certificate is wrong
    foreign = tmp / "foreign"
    generate(foreign, ["lane_A"], endpoint=endpoint, hosts=hosts, ca_name="intruder-ca",
             prefix=PREFIX)
    shutil.copy(configs["plant"].parent / "ca.pem", foreign / "ca.pem")
    configs["foreign"] = render_config(foreign, "lane_A", listen=[], connect=[endpoint],
                                       prefix=PREFIX)
    configs["nocert"] = _without_certificate(configs["tool"], tmp / "nocert.json5")
    return configs


def _decisions(stream: list[tuple[str, Any]]) -> dict[str, list[Any]]:
    """What the rig decided and applied, wall-clock stamps left out."""

    def fields(msg: Any, *names: str) -> tuple[Any, ...]:
        return tuple(getattr(msg, n) for n in names)

    out: dict[str, list[Any]] = {"assignment": [], "actuator": [], "lane/A": [], "lane/B": [],
                                 "events": []}
    for key, msg in stream:
        if key == "supervisor/assignment":
            out["assignment"].append(fields(msg, "k", "epoch", "active_lane", "mode",
                                            "sources", "kappa", "channels"))
        elif key == "plant/actuator":
            out["actuator"].append(fields(msg, "k", "lane", "source", "epoch", "wf_demand"))
        elif key.endswith("/command"):
            out[key.removesuffix("/command")].append(
                fields(msg, "k", "wf_demand", "mode", "role", "epoch"))
        elif key == "supervisor/event" and msg.kind != "node_report":
            out["events"].append((msg.k, msg.src, msg.kind,
                                  json.dumps(msg.detail, sort_keys=True)))
    out["events"].sort()
    return out


def _reference(scenario: Path) -> dict[str, list[Any]]:
    from deploy.rig.inprocess import run_scenario
    from plant.scenario import load_scenario

    keys = Keys(PREFIX)
    head = PREFIX + "/"
    stream: list[tuple[str, Any]] = []
    run_scenario(load_scenario(scenario), lambda k, m: stream.append((k.removeprefix(head), m)),
                 with_virtual=True, with_supervisor=True, keys=keys)
    return _decisions(stream)


def test_secure_rig_across_hosts_refuses_or_ignores_every_attacker(
    netns_rig: NetnsRig, tmp_path: Path
) -> None:
    rig = netns_rig
    endpoint = f"tls/{rig.address('plant')}:7447"
    configs = _pki(rig, tmp_path, endpoint)
    # a load step, then a hard p3 bias: the supervisor decides (conservative mode, a new
    # epoch) while the attackers send assignments naming the other lane
    scenario = _scenario(tmp_path, duration=2.0)
    env = dict(os.environ, RUST_LOG=ZENOH_LOG)
    logs = {name: tmp_path / f"{name}.log" for name in NODES}
    procs: dict[str, subprocess.Popen[Any]] = {}
    for name in NODES:
        argv = [sys.executable, "-m", "deploy.cli", "node", name, "--scenario", str(scenario),
                "--mode", "lockstep", "--zenoh-config", str(configs[name]), "--prefix", PREFIX,
                "--startup-timeout", "600", "--report", str(tmp_path / f"{name}.json")]
        if name == "plant":  # frame 0 once the recorder and the attacking tool are in
            argv += ["--wait-for", "recorder", "--wait-for", "tool"]
        with logs[name].open("wb") as log:
            procs[name] = rig.popen(name, argv, stdout=log, stderr=subprocess.STDOUT, env=env)
    recording = tmp_path / "recording.mcap"
    recorder = rig.popen("plant", [sys.executable, str(PEER), "record", str(configs["recorder"]),
                                   PREFIX, str(recording)], stdout=subprocess.PIPE, text=True)
    attacker = rig.popen("tool", [sys.executable, str(PEER), "attack", PREFIX,
                                  *(str(configs[w]) for w in ("nocert", "foreign", "observer",
                                                              "tool"))],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = attacker.communicate(timeout=900)
    assert attacker.returncode == 0, err[-2000:]
    attacked = json.loads(out)
    assert json.loads(recorder.communicate(timeout=120)[0])["messages"] > 0
    for name, proc in procs.items():
        assert proc.wait(timeout=120) == 0, f"{name}: {logs[name].read_text()[-2000:]}"

    # the first two never get in: no peer, nothing read, no answer
    for who in ("nocert", "foreign"):
        assert attacked[who] == {"peers": 0, "samples": 0, "answers": 0}, who
    # the observer reads, and nobody answers its injections
    assert attacked["observer"]["peers"] > 0 and attacked["observer"]["samples"] > 100
    assert attacked["observer"]["answers"] == []
    # the tool reads and may inject: its one request was accepted by the plant
    assert attacked["tool"]["samples"] > 100 and attacked["tool"]["sent"] > 100
    assert [(a["src"], a["accepted"]) for a in attacked["tool"]["answers"]] == [("plant", True)]

    # decisions: those of the same scenario in process (the rig unattacked), the fault's
    # included; no forged command, assignment or estimate reached any node
    got = _decisions([(k, m) for k, m, _ in decoded_stream(read_recording(recording), PREFIX)])
    want = _reference(scenario)
    assert any(e[2] == "decision" and e[0] > 0 for e in want["events"])  # a new epoch
    assert got == want
    reports = {n: json.loads((tmp_path / f"{n}.json").read_text()) for n in NODES}
    assert {n: r["rejects"]["total"] for n, r in reports.items()} == dict.fromkeys(NODES, 0)
    assert reports["plant"]["requests_answered"] == 1

    # every refusal is in a node's zenoh log: the TLS handshakes at the rendezvous (the
    # plant), the access-control denials at the nodes that would have received the message
    text = "\n".join(re.sub(r"\x1b\[[0-9;]*m", "", p.read_text()) for p in logs.values())
    assert "peer sent no certificates" in text
    assert "invalid peer certificate: UnknownIssuer" in text

    def denied(who: str, what: str, key: str) -> bool:
        return re.search(rf"CertCommonName\({who}\)\S* is unauthorized to {what} \(ingress\) "
                         rf"on {re.escape(PREFIX)}/{re.escape(key)}\b", text) is not None

    for who in ("observer", "tool"):
        for key in ("lane/A/command", "supervisor/assignment", "virtual/estimate"):
            assert denied(who, "Put", key), (who, key)
    assert denied("observer", "Put", "inject/fault")
    assert denied("observer", "Query", "inject/fault")
    assert re.search(r"CertCommonName\(tool\)\S* is authorized to Query \(ingress\) on "
                     rf"{re.escape(PREFIX)}/inject/fault", text)
