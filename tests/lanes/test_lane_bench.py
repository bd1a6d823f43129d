"""``duallane bench lane`` runs and writes its JSON (the numbers themselves are not asserted)."""

from __future__ import annotations

import json
from pathlib import Path

from deploy.cli import main


def test_bench_lane_writes_json(tmp_path: Path, capsys) -> None:
    out = tmp_path / "lane.json"
    rc = main(["bench", "lane", "--frames", "200", "--out", str(out)])
    r = json.loads(out.read_text())
    # 6 (TARGET_MISSED) exactly when the CPU per step it wrote is over the target
    assert rc == (6 if r["cpu_us_per_step"] > r["target_us"] else 0)
    assert r["targets"]["step <= 30 us"]["value"] == round(r["cpu_us_per_step"], 2)
    assert r["frames_per_lane"] == 200
    assert r["us_per_step_p50"] > 0.0
    assert "lane step" in capsys.readouterr().out


def test_bench_lane_rejects_bad_frames(capsys) -> None:
    assert main(["bench", "lane", "--frames", "0"]) == 2
    assert "--frames" in capsys.readouterr().err
