"""``duallane coefficients``: seed-2 coefficient diagnostics, reproduced and applied.

- ``--table``: Table 2 computed from the paper's Table 1 (printed).
- ``--reproduce OUT``: Table 2, then the simulated intake air path (probing PSDs, calibration,
  MAF bias and the two leaks; E, projections, δ over time): PNGs + summary.json/.md in OUT.
- ``--engine OUT``: the engine cases (sensor bias vs component fault), same outputs; with
  ``--reproduce`` both go to one summary.
- ``--calibration PATH``: the healthy engine models (H, τ) fitted on the steady map over the
  envelope, the component sensitivities and the envelope, as the JSON file the supervisor
  loads; with ``--campaign OUT`` also the spread of δ̄ per model, measured on the steady
  points of a fault-free new-engine campaign (``duallane campaign
  campaigns/coefficients_calibration.toml --out OUT``). The shipped
  ``supervisor/coefficients_engine.json`` is written by ``duallane coefficients
  --calibration supervisor/coefficients_engine.json --campaign runs/coefcal``.
- ``--replay OUT [OUT ...]``: the monitor's calls on campaigns' recorded steady points with
  the shipped calibration, scored as the campaign scores them (a changed calibration or
  rule needs no rerun of the rig: the monitor's calls feed nothing back into the run).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from bus.errors import UserError
from plant.engine import Ambient, EngineModel, EngineParams, Health, TrimError


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--table", action="store_true",
                        help="print Table 2 computed from the paper's Table 1")
    parser.add_argument("--reproduce", metavar="OUT", default=None,
                        help="reproduce the paper on the simulated intake air path into OUT")
    parser.add_argument("--engine", metavar="OUT", default=None,
                        help="run the engine cases (sensor bias vs component fault) into OUT")
    parser.add_argument("--calibration", metavar="PATH", default=None,
                        help="write the engine calibration file the supervisor loads")
    parser.add_argument("--campaign", metavar="OUT", default=None,
                        help="with --calibration: measure the spread of the models' mean "
                             "fault size on this fault-free campaign's steady points")
    parser.add_argument("--replay", metavar="OUT", nargs="+", default=None,
                        help="score the monitor's calls on these campaigns' recorded steady "
                             "points with the shipped calibration")
    parser.add_argument("--seed", type=int, default=0,
                        help="noise seed of the --calibration runs (default 0)")
    parser.add_argument("--points", type=int, default=None,
                        help="steady points per case (default 300 intake, 40 engine)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def _print_table() -> None:
    from instruments.studies.paper import (  # the study, lazily
        LEAK_AFTER,
        LEAK_BEFORE,
        MAF_BIAS,
        table2,
    )

    print("vector  |E|   Dir1(bias) Dir2(before) Dir3(after) isolated")
    for name, r in table2().items():
        p = r["projections"]
        print(f"{name:7s} {r['norm_E']:.2f}  {p[MAF_BIAS]:.2f}       {p[LEAK_BEFORE]:.2f}"
              f"         {p[LEAK_AFTER]:.2f}        {r['isolated']}")


def _engine_steady() -> Any:
    """The engine's steady map (the diagnostics in supervisor/ never import the plant; the
    command wires them to it)."""
    model = EngineModel(EngineParams())

    def steady(load_w: float, t0_k: float, p0_pa: float,
               health: Mapping[str, float]) -> Mapping[str, float] | None:
        try:
            return model.trim(load_w, Ambient(t0_k=t0_k, p0_pa=p0_pa), Health(**health)).outputs
        except TrimError:
            return None  # no steady state there: left out of the grid

    return steady


def main(args: argparse.Namespace) -> int:
    if not (args.table or args.reproduce or args.engine or args.calibration or args.replay):
        raise UserError("give --table, --reproduce OUT, --engine OUT, --calibration PATH "
                        "and/or --replay OUT")
    if args.points is not None and args.points < 10:
        raise UserError(f"--points must be >= 10, got {args.points}")

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"[coefficients] {msg}", file=sys.stderr, flush=True)

    if args.table:
        _print_table()
    if args.campaign and not args.calibration:
        raise UserError("--campaign needs --calibration PATH (the file to write)")
    if args.calibration:
        _write_calibration(Path(args.calibration), args.seed, args.campaign, say)
    if args.replay:
        print(replay_table([replay(Path(o)) for o in args.replay]))
    if not (args.reproduce or args.engine):
        return 0
    from instruments.studies.reproduce import IntakeStudy, intake_study
    from instruments.studies.reproduce_report import write_study_outputs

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
        files = write_study_outputs(Path(args.reproduce), intake,
                              engine if args.engine == args.reproduce else None)
        say(f"wrote {len(files)} files to {args.reproduce}")
        print(Path(args.reproduce, "summary.md").read_text())
    if args.engine and args.engine != args.reproduce:
        files = write_study_outputs(Path(args.engine), None, engine)
        say(f"wrote {len(files)} files to {args.engine}")
        print(Path(args.engine, "summary.md").read_text())
    return 0


def _write_calibration(path: Path, seed: int, campaign: str | None, say: Any) -> None:
    from datetime import UTC, datetime

    from supervisor.coefficients.engine import (
        engine_calibration,
        save_engine_calibration,
        spread_from_points,
        with_spread,
    )
    from supervisor.config import CoefficientConfig

    if path.is_dir():
        raise UserError(f"--calibration {str(path)!r} is a directory, give a file path")
    points = campaign_points(Path(campaign)) if campaign else None
    say("engine calibration: healthy runs on the steady map, component sensitivities")
    cal = engine_calibration(_engine_steady(), seed=seed)
    cmd = f"duallane coefficients --calibration {path} --seed {seed}"
    if points is not None:
        cc = CoefficientConfig()
        spread = spread_from_points(cal, points.values(), cc.delta_window, cc.min_points)
        say(f"spread of the mean fault size from {spread['runs']} runs, "
            f"{spread['points']} steady points of {campaign}")
        cal = with_spread(cal, spread["sigma"], {"spread": {**spread, "campaign": campaign}})
        cmd += f" --campaign {campaign}"
    cal.meta.update(generated_by=cmd,
                    generated_utc=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"))
    save_engine_calibration(path, cal)
    say(f"wrote {path}")
    for c in cal.calibrations:
        print(f"{c.output:5s} tau {c.tau:.4g}  fit error {c.fit_error:.2e}  "
              f"spread of the mean fault size {c.delta_sigma:.2e}")


def campaign_points(out: Path) -> dict[str, list[dict[str, float]]]:
    """Per fault-free case of campaign ``out``, its steady points on the map
    (``coefficient_point`` events not ``off_map``) in order; a case with faults, an error or a
    deteriorated engine is a UserError (the spread is that of a new engine)."""
    from instruments.campaign.execute import read_results

    rows = read_results(out)
    if not rows:
        raise UserError(f"--campaign {str(out)!r}: no results.jsonl rows (run duallane "
                        "campaign first)")
    cases: dict[str, list[dict[str, float]]] = {}
    for name, row in sorted(rows.items()):
        if "error" in row:
            raise UserError(f"--campaign {out}: case {name} failed ({row['error']})")
        info = row["info"]
        if info.get("faults") or info.get("t_component_fault") is not None:
            raise UserError(f"--campaign {out}: case {name} is not fault-free")
        if row["truth"].get("t_component") is not None:
            raise UserError(f"--campaign {out}: case {name} is not a new engine")
        cases[name] = [e["detail"] for e in row["events"]
                       if e["kind"] == "coefficient_point"
                       and e["detail"].get("status") in ("used", "outside_envelope")]
    return cases


def replay(out: Path) -> list[dict[str, Any]]:
    """The scored rows of campaign ``out`` with the monitor's calls recomputed from the
    recorded ``coefficient_point`` events (shipped calibration, default settings)."""
    from instruments.campaign.execute import read_results
    from instruments.campaign.score import score_case, truth_from_json
    from supervisor.coefficients.engine import DEFAULT_CALIBRATION_PATH, load_engine_calibration
    from supervisor.coefficients.online import OnlineCoefficients
    from supervisor.config import CoefficientConfig

    rows = read_results(out)
    if not rows:
        raise UserError(f"--replay {str(out)!r}: no results.jsonl rows (run duallane campaign "
                        "first)")
    cal = load_engine_calibration(DEFAULT_CALIBRATION_PATH)
    scored = []
    for _, row in sorted(rows.items(), key=lambda kv: kv[1].get("index", -1)):
        if "error" in row:
            continue
        mon = OnlineCoefficients(cal, CoefficientConfig(), 100.0)
        events = [e for e in row["events"] if e["kind"] != "coefficient_call"]
        for e in row["events"]:
            d = e["detail"]
            if e["kind"] != "coefficient_point" or d.get("status") == "off_map":
                continue
            point = {k: float(v) for k, v in d.items()
                     if isinstance(v, int | float) and not isinstance(v, bool)}
            before = mon.call
            if mon.offer(point) and mon.call != before:
                r = mon.summary
                events.append({"k": e["k"], "t": e["t"], "src": e["src"],
                               "kind": "coefficient_call",
                               "detail": {"call": r["call"], "previous": before,
                                          "signal": r["signal"], "delta": r["delta"],
                                          "component": r["component"],
                                          "points": r["points"]}})
        events.sort(key=lambda e: e["k"])
        scored.append(score_case(events, truth_from_json(row["truth"]), row["info"]))
    return scored


def replay_table(campaigns: list[list[dict[str, Any]]]) -> str:
    """Markdown: per fault class the coefficient calls right and the wrong bias calls, then
    the calls against truth."""
    from collections import Counter

    from instruments.campaign.score import UNDETERMINED

    rows = [r for c in campaigns for r in c]
    lines = ["| class | cases | undetermined | calls right (of the cases with a call) "
             "| cases with a wrong bias call | false alarms |",
             "| --- | --- | --- | --- | --- | --- |"]
    for cls in sorted({r["fault_class"] for r in rows}):
        rs = [r for r in rows if r["fault_class"] == cls]
        called = [r for r in rs if r["coef_call"] != UNDETERMINED]
        right = sum(r["coef_ok"] for r in called)
        share = f"{100.0 * right / len(called):.1f} %" if called else "-"
        lines.append(f"| {cls} | {len(rs)} | {len(rs) - len(called)} | {right} ({share}) | "
                     f"{sum(bool(r['coef_wrong_bias_calls']) for r in rs)} | "
                     f"{sum(r['coef_false_alarms'] for r in rs)} |")
    pairs = Counter((r["coef_expected"], r["coef_call"]) for r in rows)
    lines += ["", "| truth | call | cases |", "| --- | --- | --- |"]
    lines += [f"| {t} | {c} | {n} |" for (t, c), n in sorted(pairs.items())]
    return "\n".join(lines)
