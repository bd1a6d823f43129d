"""The instruments stay out of the runtime: no runtime module imports ``instruments``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent.parent
RUNTIME = ("bus", "plant", "lanes", "virtual_sensor", "supervisor", "deploy")

PROBE = """
import importlib, pkgutil, sys
for top in {runtime!r}:
    pkg = importlib.import_module(top)
    for info in pkgutil.walk_packages(pkg.__path__, top + "."):
        importlib.import_module(info.name)
loaded = sorted(n for n in sys.modules if n == "instruments" or n.startswith("instruments."))
print(len([n for n in sys.modules if n.split(".")[0] in {runtime!r}]), loaded)
"""


def test_no_runtime_module_imports_instruments() -> None:
    out = subprocess.run([sys.executable, "-c", PROBE.format(runtime=RUNTIME)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    count, loaded = out.stdout.split(" ", 1)
    assert int(count) > 50  # the walk imported the runtime
    assert loaded.strip() == "[]", loaded


def test_the_coefficients_command_reaches_the_study_lazily() -> None:
    from instruments import coefficients

    assert "studies" not in coefficients.__dict__
    out = subprocess.run([sys.executable, "-m", "deploy.cli", "coefficients", "--table"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "isolated" in out.stdout
