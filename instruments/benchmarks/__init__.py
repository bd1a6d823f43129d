"""Benchmarks of the multi-process rig (``duallane bench latency|switching|throughput|requests``).

Each module has ``configure(parser)`` and ``main(args)`` (registered in ``instruments/bench.py``),
prints a table and writes its result as JSON with ``--out``. Results carry the machine's CPU
count and load average: on a shared machine the numbers are pessimistic. A benchmark with
targets (:class:`Target`) prints each with the measure it reads and exits with
:attr:`deploy.exitcodes.ExitCode.TARGET_MISSED` when one is not met.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.errors import UserError
from bus.signals import NODES


def machine() -> dict[str, Any]:
    """What the numbers depend on: CPUs and how busy they were."""
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {"cpus": os.cpu_count(), "load_avg_1_5_15": [round(x, 2) for x in load]}


def full_rig() -> tuple[str, ...]:
    """The nodes a benchmark runs: the full rig."""
    return NODES


def wait_for_pids(out: Path, stop: Any) -> dict[str, int] | None:
    """The rig's ``pids.json`` (node -> pid) once the launcher has written it into ``out``,
    or None when ``stop`` (a ``threading.Event``) is set first."""
    pids_file = out / "pids.json"
    while not pids_file.exists():
        if stop.wait(0.05):
            return None
    return json.loads(pids_file.read_text())


def write_json(result: dict[str, Any], out: str | None) -> None:
    if not out:
        return
    try:
        Path(out).write_text(json.dumps(result, indent=2, default=str) + "\n", encoding="utf-8")
    except OSError as exc:
        raise UserError(f"--out {out}: {exc.strerror}") from None


def print_table(title: str, rows: Sequence[tuple[str, Any]]) -> None:
    print(title)
    width = max(len(name) for name, _ in rows)
    for name, value in rows:
        print(f"  {name:<{width}}  {value}")


@dataclass(frozen=True, slots=True)
class Target:
    """One target of a benchmark, judged on one measure the table prints.

    ``measure`` names that row ("plant late frames"), ``value`` is what it read, ``met`` the
    verdict (None: nothing to judge, e.g. no samples)."""

    name: str
    measure: str
    value: Any
    met: bool | None

    def row(self) -> tuple[str, str]:
        """The table row: the target, the measure it reads and its value, met or not."""
        verdict = "-" if self.met is None else ("met" if self.met else "NOT met")
        return (f"target: {self.name}", f"{verdict} ({self.measure}: {self.value})")

    def as_dict(self) -> dict[str, Any]:
        return {"measure": self.measure, "value": self.value, "met": self.met}


def targets_exit_code(targets: Sequence[Target]) -> int:
    """:attr:`ExitCode.TARGET_MISSED` when a target was judged and not met, else 0 (a
    target with nothing to judge does not fail the benchmark)."""
    from deploy.exitcodes import ExitCode

    return ExitCode.TARGET_MISSED if any(t.met is False for t in targets) else ExitCode.OK


def fmt_ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f} ms"


@contextmanager
def workdir(keep: str | None) -> Iterator[Path]:
    """Where a benchmark's runs go: ``keep`` if given, else a temporary folder."""
    if keep:
        path = Path(keep)
        path.mkdir(parents=True, exist_ok=True)
        yield path
        return
    with tempfile.TemporaryDirectory(prefix="duallane-bench-") as tmp:
        yield Path(tmp)


def rig_scenario(folder: Path, name: str, *, duration_s: float, rate_hz: float, seed: int = 1,
                 load_step: bool = True, extra: str = "") -> Path:
    """A scenario file for a benchmark run at ``rate_hz``: full load, with ``load_step`` a
    block load rejection to 50 % at a third of the run; ``extra`` is appended (TOML tables).

    Every node's frame rate follows ``rate_hz`` (each has its own ``frame_rate_hz``).
    """
    lines = [f'name = "{name}"', f'description = "benchmark run, {rate_hz:g} Hz"',
             f"duration_s = {duration_s!r}", f"frame_rate_hz = {rate_hz!r}", f"seed = {seed}",
             "", "[load]", "initial_frac = 1.0"]
    if load_step:
        lines.append(f"changes = [{{ t_s = {round(duration_s / 3, 2)!r}, frac = 0.5 }}]")
    for table in ("lanes", "virtual_sensor", "supervisor"):
        lines += ["", f"[{table}]", f"frame_rate_hz = {rate_hz!r}"]
    path = folder / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n" + extra, encoding="utf-8")
    return path


def png_path(args: Any) -> Path | None:
    """Where a benchmark's histogram goes: ``--png``, else ``--out`` with ``.png``, else none.
    Checked before the run: a folder that is not there fails now, not after minutes."""
    png = getattr(args, "png", None) or (
        str(Path(args.out).with_suffix(".png")) if getattr(args, "out", None) else None)
    if png is None:
        return None
    path = Path(png)
    if not path.parent.is_dir():
        raise UserError(f"--png {png}: folder {path.parent} does not exist")
    return path
