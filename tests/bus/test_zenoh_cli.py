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
from importlib import metadata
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


def _zenoh_cli() -> str | None:
    """The ``zenoh`` executable of the zenoh-cli package installed next to this Python."""
    try:
        metadata.distribution("zenoh-cli")
    except metadata.PackageNotFoundError:
        return None
    exe = Path(sys.executable).parent / "zenoh"
    return str(exe) if exe.exists() else shutil.which("zenoh")


def _lines_of(proc: subprocess.Popen[str], into: list[str]) -> threading.Thread:
    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            into.append(line.rstrip("\n"))

    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    return thread


def _requested_load_changes(lines: list[str], prefix: str) -> list[dict]:
    """The plant's answers to a load request (not its scheduled changes) among the lines."""
    events = [json.loads(line.partition(" ")[2]) for line in lines
              if line.startswith(f"{prefix}/supervisor/event ")]
    return [e for e in events if e["kind"] == "load_change" and e["detail"].get("requested")]


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)  # both stop cleanly on Ctrl-C
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _documented_commands() -> dict[str, list[str]]:
    """The zenoh-cli commands of docs/interfaces.md ("Watching with zenoh-cli"), by
    sub-command, as argument lists."""
    doc = (ROOT / "docs" / "interfaces.md").read_text()
    section = doc.split("## Watching with zenoh-cli\n", 1)[1].split("\n## ", 1)[0]
    blocks = [b.split("```", 1)[0] for b in section.split("```sh\n")[1:]]
    commands = [shlex.split(b.replace("\\\n", " ")) for b in blocks]
    return {argv[argv.index("--cfg") + 2]: argv for argv in commands if argv[0] == "zenoh"}


def _for_rig(argv: list[str], exe: str, endpoint: str, prefix: str) -> list[str]:
    """A documented command pointed at a test rig (its endpoint and prefix)."""
    return [exe, *(arg.replace("tcp/127.0.0.1:7447", endpoint).replace("duallane/rig0", prefix)
                   for arg in argv[1:])]


def test_zenoh_cli_shows_key_and_payload_of_a_live_rig_and_puts_a_request() -> None:
    """The commands of docs/interfaces.md against a plant on loopback: ``subscribe`` prints
    each key with its payload as JSON, and ``put`` sends a load request that the plant
    answers."""
    docs = _documented_commands()
    assert set(docs) == {"subscribe", "put"}, docs
    exe = _zenoh_cli()
    if exe is None:
        pytest.skip("zenoh-cli is not installed (pip install zenoh-cli; in the test extra)")
    endpoint, prefix = f"tcp/127.0.0.1:{free_port()}", f"zc/rig{free_port()}"
    plant = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "node", "plant", "--scenario", "no_fault",
         "--mode", "realtime", "--duration", "120", "--nodes", "plant", "--listen",
         "--endpoint", endpoint, "--prefix", prefix],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True, cwd=ROOT,
        start_new_session=True)
    sub = subprocess.Popen(_for_rig(docs["subscribe"], exe, endpoint, prefix),
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                           start_new_session=True)
    lines: list[str] = []
    reader = _lines_of(sub, lines)
    try:
        end = time.monotonic() + 90.0
        while not any(line.startswith(f"{prefix}/") for line in list(lines)):
            assert time.monotonic() < end, "zenoh subscribe printed nothing of the rig"
            time.sleep(0.1)
        answered = False
        for _ in range(3):  # a put from a session that has only just joined may be dropped
            put = subprocess.run(_for_rig(docs["put"], exe, endpoint, prefix),
                                 capture_output=True, text=True, timeout=60)
            assert put.returncode == 0, put.stderr
            until = time.monotonic() + 5.0
            while not answered and time.monotonic() < until:
                answered = bool(_requested_load_changes(list(lines), prefix))
                time.sleep(0.1)
            if answered:
                break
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
    assert answered, seen.get(f"{prefix}/supervisor/event")
    assert {e["detail"]["frac"] for e in _requested_load_changes(lines, prefix)} == {0.5}
