"""Data files shipped inside the packages (scenarios, thresholds, calibration, zenoh profiles).

They are package data, found through :mod:`importlib.resources`, so a wheel installed anywhere
finds them as a checkout does. The files must be on disk (a wheel installs unpacked), because
their paths are handed to node processes and to zenoh.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

from bus.errors import UserError


def package_file(package: str, *parts: str) -> Path:
    """The path of ``parts`` inside ``package`` (a file or a folder of package data)."""
    res = importlib.resources.files(package).joinpath(*parts)
    if not isinstance(res, Path):
        raise UserError(f"package data {package}/{'/'.join(parts)} is not on disk "
                        "(installed as a zip?); install the wheel unpacked")
    return res
