"""docs/interfaces.md follows the code, and the documented hook script works on a rig."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
from pathlib import Path

from bus import messages as m
from bus.keys import Keys
from bus.schema import BEGIN, END, markdown
from bus.session import free_port

ROOT = Path(__file__).resolve().parent.parent.parent
DOC = ROOT / "docs" / "interfaces.md"


def test_generated_part_of_the_doc_is_current() -> None:
    text = DOC.read_text()
    start, end = text.index(BEGIN), text.index(END) + len(END)
    assert text[start:end] + "\n" == markdown(), (
        "docs/interfaces.md is stale: run python -m bus.schema --write docs/interfaces.md"
    )


def test_doc_names_every_key_and_field() -> None:
    text = markdown()
    keys = Keys()
    for spec in keys.catalog():
        assert f"`{spec.key[len(keys.prefix) + 1 :]}`" in text
    for cls in m.MESSAGE_TYPES:
        section = text.split(f"### {cls.__name__}\n", 1)[1].split("\n### ", 1)[0]
        for f in dataclasses.fields(cls):
            assert f"| `{f.name}` |" in section, (cls.__name__, f.name)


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
