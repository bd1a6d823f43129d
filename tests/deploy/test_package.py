"""The wheel is a real package: built from the tree, installed into a fresh venv, it runs a
scenario by name and the demo from an empty directory (its data is package data)."""

from __future__ import annotations

import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from plant.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
SKIP = shutil.ignore_patterns(".git", ".venv", "runs", "build", "dist", "*.egg-info",
                              "__pycache__", ".*_cache", ".hypothesis")


def _check(cmd: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    # Without this tree on PYTHONPATH (tests/conftest.py puts it there): pip would find its
    # egg-info, take the wheel as installed already and leave the fresh venv empty.
    kw.setdefault("env", {k: v for k, v in os.environ.items()
                          if k not in ("PYTHONPATH", "VIRTUAL_ENV")})
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)  # type: ignore[call-overload]
    assert res.returncode == 0, f"{cmd}\n{res.stdout}\n{res.stderr}"
    return res


@pytest.mark.slow
def test_the_wheel_runs_from_an_empty_directory(tmp_path: Path) -> None:
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=SKIP)
    _check([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q",
            "-w", str(tmp_path / "dist")])
    (wheel,) = (tmp_path / "dist").glob("duallane-*.whl")
    venv = tmp_path / "venv"
    _check([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    py = venv / "bin" / "python"
    _check([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
            "--no-index", str(wheel)])
    # The dependencies come from this environment's site-packages, after the venv's own (a
    # .pth line adds a path but runs none of its .pth files, so this tree's editable install
    # stays out).
    site = Path(_check([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"])
                .stdout.strip())
    (site / "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    duallane = str(venv / "bin" / "duallane")
    where = _check([str(py), "-c", "import plant, scenarios; print(plant.__file__)"], cwd=empty)
    assert where.stdout.startswith(str(site)), where.stdout
    _check([duallane, "run", "no_fault", "--duration", "2", "--quiet"], cwd=empty)
    summary = json.loads((empty / "runs" / "no_fault" / "summary.json").read_text())
    assert summary["frames"] == load_scenario("no_fault").with_duration(2.0).frames
    assert summary["scenario_path"].startswith(str(site))
    # a scenario file of the user's, by relative path
    (empty / "mine.toml").write_text('name = "mine"\ndescription = "a user file"\n'
                                     'duration_s = 0.5\nseed = 1\n')
    _check([duallane, "run", "mine.toml", "--quiet", "--no-plots"], cwd=empty)
    mine = json.loads((empty / "runs" / "mine" / "summary.json").read_text())
    assert mine["scenario_path"] == "mine.toml" and mine["frames"] == 51
    # the full rig: the supervisor reads the shipped thresholds and calibration
    demo = _check([duallane, "demo", "--duration", "2"], cwd=empty)
    assert "duallane demo: demo" in demo.stdout
    assert (empty / "runs" / "demo" / "summary.json").exists()
    version = _check([duallane, "--version"], cwd=empty)
    assert version.stdout.strip() == f"duallane {importlib.metadata.version('duallane')}"
