"""The msgpack codec registered for zenoh-cli shows real rig payloads as JSON and back."""

from __future__ import annotations

import json
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from importlib.metadata import entry_points
from pathlib import Path

import pytest

from bus.codec import decode, encode
from bus.messages import SensorFrame
from bus.session import free_port
from bus.zenoh_cli import decode_to_json, encode_from_json

ROOT = Path(__file__).resolve().parents[2]


def test_a_sensor_frame_reads_as_json_and_goes_back_to_the_same_payload() -> None:
    msg = SensorFrame(k=7, t=0.07, src="plant", t_wall=1.5, channel=2,
                      values={"ngg": 11200.0, "p3": 1.7e6})
    text = decode_to_json("duallane/rig0/plant/sensors/2", encode(msg))
    assert "\n" not in text
    data = json.loads(text)
    assert data["k"] == 7 and data["channel"] == 2 and data["values"]["p3"] == 1.7e6
    back = encode_from_json("duallane/rig0/plant/sensors/2", text)
    assert decode(back, SensorFrame) == msg


def test_the_codec_is_registered_for_zenoh_cli() -> None:
    dec = {e.name: e.value for e in entry_points(group="zenoh_cli.codecs.decoders")}
    enc = {e.name: e.value for e in entry_points(group="zenoh_cli.codecs.encoders")}
    assert dec.get("msgpack") == "bus.zenoh_cli:decode_to_json"
    assert enc.get("msgpack") == "bus.zenoh_cli:encode_from_json"


def _lines_of(proc: subprocess.Popen[str], into: list[str]) -> threading.Thread:
    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            into.append(line.rstrip("\n"))

    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    return thread


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)  # both stop cleanly on Ctrl-C
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _documented_subscription() -> list[str]:
    """The ``zenoh ... subscribe`` command of docs/interfaces.md ("Watching with zenoh-cli")
    as an argument list."""
    doc = (ROOT / "docs" / "interfaces.md").read_text()
    section = doc.split("## Watching with zenoh-cli\n", 1)[1].split("\n## ", 1)[0]
    blocks = [b.split("```", 1)[0] for b in section.split("```sh\n")[1:]]
    commands = [shlex.split(b.replace("\\\n", " ")) for b in blocks]
    found = [argv for argv in commands if argv[:1] == ["zenoh"] and "subscribe" in argv]
    assert len(found) == 1, commands
    return found[0]


def test_the_documented_zenoh_cli_subscription_shows_key_and_payload_of_a_live_rig() -> None:
    """The command of docs/interfaces.md against a plant on loopback prints each message as
    its key and its payload as one line of JSON."""
    argv = _documented_subscription()
    exe = shutil.which("zenoh", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip("zenoh-cli is not installed (pip install zenoh-cli, or the test extra)")
    endpoint, prefix = f"tcp/127.0.0.1:{free_port()}", f"zc/rig{free_port()}"
    plant = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "node", "plant", "--scenario", "no_fault",
         "--mode", "realtime", "--duration", "120", "--nodes", "plant", "--listen",
         "--endpoint", endpoint, "--prefix", prefix],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True, cwd=ROOT,
        start_new_session=True)
    sub = subprocess.Popen(
        [exe, *(a.replace("tcp/127.0.0.1:7447", endpoint).replace("duallane/rig0", prefix)
                for a in argv[1:])],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    lines: list[str] = []
    reader = _lines_of(sub, lines)
    sensors = f"{prefix}/plant/sensors/1 "
    try:
        end = time.monotonic() + 90.0
        while sum(line.startswith(sensors) for line in list(lines)) < 10:
            assert time.monotonic() < end, f"zenoh subscribe printed {lines[-5:]}"
            time.sleep(0.1)
    finally:
        _stop(sub)
        _stop(plant)
        reader.join(timeout=5)
    seen: dict[str, list[dict]] = {}
    for line in lines:
        if line.startswith(f"{prefix}/"):  # zenoh's own log lines go to stdout too
            key, _, payload = line.partition(" ")
            seen.setdefault(key, []).append(json.loads(payload))
    frames = [m["k"] for m in seen[f"{prefix}/plant/sensors/1"]]
    assert len(frames) >= 10 and frames == sorted(frames)
    assert all(m["channel"] == 1 and m["values"]["ngg"] > 0
               for m in seen[f"{prefix}/plant/sensors/1"])
    assert {f"{prefix}/plant/sensors/2", f"{prefix}/plant/actuator"} <= set(seen)
