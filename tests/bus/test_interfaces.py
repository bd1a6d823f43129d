"""docs/interfaces.md follows the code, and the documented hook script works on a rig."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from bus import codec
from bus import messages as m
from bus.contract import json_schema, markdown, schema_document, stale_files
from bus.keys import Keys
from bus.session import free_port
from instruments.benchmarks.bus import sample_messages

ROOT = Path(__file__).resolve().parent.parent.parent
DOC = ROOT / "docs" / "interfaces.md"


def test_generated_docs_and_schema_are_current() -> None:
    assert stale_files() == [], "stale: run python -m bus.contract --write-docs"


def test_a_changed_table_or_schema_is_stale(tmp_path: Path) -> None:
    doc, schema = tmp_path / "interfaces.md", tmp_path / "interfaces.schema.json"
    doc.write_text(DOC.read_text().replace("| `k` | `Count` |", "| `k` | `int` |", 1))
    schema.write_text((ROOT / "docs" / "interfaces.schema.json").read_text())
    assert stale_files(doc, schema) == [doc]
    doc.write_text(DOC.read_text())
    schema.write_text(schema.read_text().replace('"maximum": 1.0', '"maximum": 2.0', 1))
    assert stale_files(doc, schema) == [schema]


def test_doc_names_every_key_and_field() -> None:
    text = markdown()
    keys = Keys()
    for spec in keys.catalog():
        assert f"`{spec.key[len(keys.prefix) + 1 :]}`" in text
    for cls in m.MESSAGE_TYPES:
        section = text.split(f"### {cls.__name__}\n", 1)[1].split("\n### ", 1)[0]
        for name in cls.__struct_fields__:
            assert f"| `{name}` |" in section, (cls.__name__, name)


def test_schema_of_a_key_pins_its_origin_and_describes_real_messages() -> None:
    schema = json_schema("lane/B/command")
    assert schema["properties"]["src"]["const"] == "lane_B"
    assert schema["properties"]["lane"]["const"] == "B"
    assert json_schema(m.LaneCommand)["properties"]["lane"]["enum"] == ["A", "B"]
    assert json_schema("duallane/rig0/plant/sensors/2")["properties"]["channel"]["const"] == 2
    doc = schema_document()
    for rel, msg in sample_messages().items():
        body = doc["keys"][rel]
        wire = set(codec.to_map(msg))
        assert set(body["required"]) <= wire <= set(body["properties"]), rel
    values = doc["$defs"]["Measurements"]["properties"]
    lo, hi = m.MEASUREMENT_BOUNDS["p3"]
    assert (values["p3"]["minimum"], values["p3"]["maximum"]) == (lo, hi)
    try:
        json_schema("plant/nothing")
    except KeyError:
        pass
    else:
        raise AssertionError("a key outside the contract has no schema")


def test_hook_example_reads_sensors_and_injects_a_fault() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"hook/rig{free_port()}"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    plant = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "deploy.cli",
            "node",
            "plant",
            "--scenario",
            "no_fault",
            "--mode",
            "realtime",
            "--duration",
            "120",
            "--nodes",
            "plant",
            "--listen",
            "--endpoint",
            endpoint,
            "--prefix",
            prefix,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
    )
    try:
        hook = subprocess.run(
            [sys.executable, str(ROOT / "docs" / "examples" / "hook.py"), endpoint, prefix],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=ROOT,
        )
    finally:
        plant.send_signal(signal.SIGINT)
        try:
            plant.communicate(timeout=30)
        finally:
            if plant.poll() is None:
                plant.kill()
    assert hook.returncode == 0, hook.stdout[-1000:] + hook.stderr[-1000:]
    assert "ngg = " in hook.stdout
    assert "answer: fault_injected" in hook.stdout
    assert plant.returncode == 0
