"""The wheel is a real package: built from the tree, installed into a fresh venv, it runs a
scenario by name and the demo from an empty directory (its data is package data); with only
its core dependencies (no extras) the default commands work and a missing extra is one line."""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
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


def _build_wheel(tmp_path: Path) -> Path:
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=SKIP)
    _check([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q",
            "-w", str(tmp_path / "dist")])
    (wheel,) = (tmp_path / "dist").glob("duallane-*.whl")
    return wheel


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _core_closure(wheel: Path) -> set[str]:
    """The distributions a plain ``pip install duallane`` brings: the wheel's requirements
    without extras, and theirs, as installed here (normalised names)."""
    from packaging.requirements import Requirement

    with zipfile.ZipFile(wheel) as z:
        meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        lines = z.read(meta).decode().splitlines()
    todo = [Requirement(line.split(":", 1)[1].strip()) for line in lines
            if line.startswith("Requires-Dist:")]
    seen = {"duallane"}
    while todo:
        req = todo.pop()
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue
        name = _norm(req.name)
        if name in seen:
            continue
        seen.add(name)
        todo += [Requirement(r) for r in importlib.metadata.requires(req.name) or ()]
    return seen


BLOCKER = """\
import importlib.abc, sys

BLOCKED = {blocked!r}


class _NotInstalled(importlib.abc.MetaPathFinder):
    # what this environment has but a plain install of the wheel would not
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None


sys.meta_path.insert(0, _NotInstalled())
"""


@pytest.mark.slow
def test_the_bare_wheel_records_and_plots_and_names_a_missing_extra(tmp_path: Path) -> None:
    """Only the core dependencies: ``run --record`` with its plots works from an empty
    directory; a Parquet export says in one line which extra it needs."""
    wheel = _build_wheel(tmp_path)
    py, duallane, site = _venv(tmp_path, wheel)
    core = _core_closure(wheel)
    assert {"mcap", "matplotlib", "rich"} <= core
    blocked = sorted(mod for mod, dists in importlib.metadata.packages_distributions().items()
                     if not any(_norm(d) in core for d in dists))
    assert "pyarrow" in blocked and "distributed" in blocked and "matplotlib" not in blocked
    (site / "_core_only.py").write_text(BLOCKER.format(blocked=blocked))
    (site / "_core_only.pth").write_text("import _core_only\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    gone = subprocess.run([str(py), "-c", "import pyarrow"], capture_output=True, text=True,
                          cwd=empty)
    assert gone.returncode != 0 and "ModuleNotFoundError" in gone.stderr
    res = _check([duallane, "run", "no_fault", "--record", "--out", "r", "--duration", "3"],
                 cwd=empty)
    assert "Traceback" not in res.stderr + res.stdout
    assert (empty / "r" / "recording.mcap").stat().st_size > 0
    assert (empty / "r" / "npt.png").exists() and (empty / "r" / "summary.json").exists()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    for argv, extra in ((["export", "r", "--to", "parquet", "pq"], "parquet"),
                        (["foxglove", "--duration", "1"], "foxglove")):
        bad = subprocess.run([duallane, *argv], capture_output=True, text=True, cwd=empty,
                             env=env, timeout=300)
        assert bad.returncode == 2, (argv, bad.stdout, bad.stderr)
        assert "Traceback" not in bad.stderr
        assert len(bad.stderr.strip().splitlines()) == 1, bad.stderr
        assert f"install duallane[{extra}]" in bad.stderr


def _venv(tmp_path: Path, wheel: Path) -> tuple[Path, str, Path]:
    """A fresh venv with the wheel and, through a path line, this environment's packages."""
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
    return py, str(venv / "bin" / "duallane"), site


@pytest.mark.slow
def test_the_wheel_runs_from_an_empty_directory(tmp_path: Path) -> None:
    py, duallane, site = _venv(tmp_path, _build_wheel(tmp_path))
    empty = tmp_path / "empty"
    empty.mkdir()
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
