"""``duallane bench bus`` runs and reports every per-frame key (not the numbers)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from deploy.cli import main
from instruments.benchmarks.bus import READERS


def test_bench_bus_quick_reports_every_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bus.json"
    assert main(["bench", "bus", "--quick", "--iterations", "20", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert {r["key"] for r in res["messages"]} == set(READERS)
    assert all(r["encode_us"] > 0 and r["decode_us"] > 0 for r in res["messages"])
    assert "one frame of the five-node rig" in capsys.readouterr().out


def test_bench_bus_rejects_too_few_iterations(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "bus", "--iterations", "3"]) == 2
    assert "--iterations" in capsys.readouterr().err
