"""``duallane coefficients``: seed-2 coefficient diagnostics, reproduced and applied.

- ``--table``: Table 2 computed from the paper's Table 1 (printed).
- ``--reproduce OUT``: Table 2, then the simulated intake air path (probing PSDs, calibration,
  MAF bias and the two leaks; E, projections, δ over time): PNGs + summary.json/.md in OUT.
- ``--engine OUT``: the engine cases (sensor bias vs component fault), same outputs; with
  ``--reproduce`` both go to one summary.
- ``--calibration PATH``: the healthy engine models (H, τ), the component-fault signatures and
  the envelope, as the JSON file the supervisor loads
  (``supervisor/coefficients_engine.json`` is written by
  ``duallane coefficients --calibration supervisor/coefficients_engine.json``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from bus.errors import UserError
from plant.engine import Ambient, EngineModel, EngineParams, Health


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--table", action="store_true",
                        help="print Table 2 computed from the paper's Table 1")
    parser.add_argument("--reproduce", metavar="OUT", default=None,
                        help="reproduce the paper on the simulated intake air path into OUT")
    parser.add_argument("--engine", metavar="OUT", default=None,
                        help="run the engine cases (sensor bias vs component fault) into OUT")
    parser.add_argument("--calibration", metavar="PATH", default=None,
                        help="write the engine calibration file the supervisor loads")
    parser.add_argument("--seed", type=int, default=0,
                        help="noise seed of the --calibration runs (default 0)")
    parser.add_argument("--points", type=int, default=None,
                        help="steady points per case (default 300 intake, 40 engine)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def _print_table() -> None:
    from studies.paper import LEAK_AFTER, LEAK_BEFORE, MAF_BIAS, table2  # the study, lazily

    print("vector  |E|   Dir1(bias) Dir2(before) Dir3(after) isolated")
    for name, r in table2().items():
        p = r["projections"]
        print(f"{name:7s} {r['norm_E']:.2f}  {p[MAF_BIAS]:.2f}       {p[LEAK_BEFORE]:.2f}"
              f"         {p[LEAK_AFTER]:.2f}        {r['isolated']}")


def _engine_steady() -> Any:
    """The engine's steady map (the diagnostics in supervisor/ never import the plant; the
    command wires them to it)."""
    model = EngineModel(EngineParams())

    def steady(load_w: float, t0_k: float, health: Mapping[str, float]) -> Mapping[str, float]:
        return model.trim(load_w, Ambient(t0_k=t0_k), Health(**health)).outputs

    return steady


def main(args: argparse.Namespace) -> int:
    if not (args.table or args.reproduce or args.engine or args.calibration):
        raise UserError("give --table, --reproduce OUT, --engine OUT and/or --calibration PATH")
    if args.points is not None and args.points < 10:
        raise UserError(f"--points must be >= 10, got {args.points}")

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"[coefficients] {msg}", file=sys.stderr, flush=True)

    if args.table:
        _print_table()
    if args.calibration:
        _write_calibration(Path(args.calibration), args.seed, say)
        if not (args.reproduce or args.engine):
            return 0
    from studies.reproduce import IntakeStudy, intake_study, write_outputs

    for target in (args.reproduce, args.engine):
        if target is not None and Path(target).exists() and not Path(target).is_dir():
            raise UserError(f"output {target!r} exists and is not a directory")
    intake = engine = None
    if args.reproduce:
        st = IntakeStudy() if args.points is None else IntakeStudy(points_per_case=args.points)
        intake = intake_study(st, say)
    if args.engine:
        from supervisor.coefficients.engine import engine_cases

        engine = engine_cases(_engine_steady(), n_points=args.points or 40, progress=say)
    if args.reproduce:
        files = write_outputs(Path(args.reproduce), intake,
                              engine if args.engine == args.reproduce else None)
        say(f"wrote {len(files)} files to {args.reproduce}")
        print(Path(args.reproduce, "summary.md").read_text())
    if args.engine and args.engine != args.reproduce:
        files = write_outputs(Path(args.engine), None, engine)
        say(f"wrote {len(files)} files to {args.engine}")
        print(Path(args.engine, "summary.md").read_text())
    return 0


def _write_calibration(path: Path, seed: int, say: Any) -> None:
    from datetime import UTC, datetime

    from supervisor.coefficients.engine import engine_calibration, save_engine_calibration

    if path.is_dir():
        raise UserError(f"--calibration {str(path)!r} is a directory, give a file path")
    say("engine calibration: healthy runs on the steady map, component signatures")
    cal = engine_calibration(_engine_steady(), seed=seed)
    cal.meta.update(generated_by=f"duallane coefficients --calibration {path} --seed {seed}",
                    generated_utc=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"))
    save_engine_calibration(path, cal)
    say(f"wrote {path}")
    for c in cal.calibrations:
        print(f"{c.output:5s} tau {c.tau:.4g}  fit error {c.fit_error:.2e}")
