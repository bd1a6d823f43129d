"""``duallane campaign SPEC --out OUT [--workers N] [--scheduler ADDR] [--cases N]``.

Generates the spec's cases into ``OUT/cases/``, runs those not finished yet (results in
``OUT/results.jsonl``), then writes ``OUT/report.md``, ``OUT/report.json`` and PNGs from all
finished rows. Rerunning the same command continues an interrupted campaign. See
docs/campaigns.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from bus.errors import UserError
from deploy.exitcodes import ExitCode
from instruments.campaign.execute import SESSIONS, case_job, execute, finished, read_results
from instruments.campaign.generate import generate, write_cases
from instruments.campaign.report import summarise
from instruments.campaign.report_files import frac, write_report
from instruments.campaign.score import score_row
from instruments.campaign.spec import load_spec


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", help="campaign spec TOML (e.g. campaigns/smoke.toml)")
    parser.add_argument("--out", required=True, help="output directory (resumable)")
    parser.add_argument("--workers", type=int, default=None,
                        help="local worker processes (default: the core count)")
    parser.add_argument("--scheduler", default=None, metavar="ADDR",
                        help="a running Dask scheduler, e.g. tcp://HOST:8786, instead of "
                             "local workers")
    parser.add_argument("--cases", type=int, default=None, metavar="N",
                        help="run the first N cases of the spec (default its n_cases)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _sessions(out: Path) -> list[dict[str, Any]]:
    p = out / SESSIONS
    if not p.exists():
        return []
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]


def main(args: argparse.Namespace) -> int:
    spec = load_spec(args.spec)
    if args.cases is not None and args.cases < 1:
        raise UserError(f"--cases: expected an integer >= 1, got {args.cases}")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers: expected an integer >= 1, got {args.workers}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cases = generate(spec, args.cases)
    write_cases(cases, out)
    jobs = [case_job(c) for c in cases]
    done = read_results(out)
    todo = sum(1 for j in jobs if not finished(done, j))
    if todo:
        print(f"duallane campaign: {todo} of {len(jobs)} cases to run "
              f"({len(jobs) - todo} already done) -> {out}", file=sys.stderr)
    session = _run(jobs, out, args, todo)
    rows_by_name = read_results(out)
    rows = [rows_by_name[j["name"]] for j in jobs if finished(rows_by_name, j)]
    meta = {"name": spec.name, "spec": str(args.spec), "out": str(out),
            "planned_cases": len(jobs)}
    scored = [score_row(r) for r in rows]
    summary = summarise(scored, _sessions(out), meta)
    write_report(out, summary, scored)
    h = summary["headline"]
    print(f"duallane campaign: {len(rows)}/{len(jobs)} cases, "
          f"{summary['campaign']['engine_hours']:.3f} engine-h; detected "
          f"{frac(h['detected_faults'], h['sensor_faults'])}, isolated "
          f"{frac(h['isolated_faults'], h['sensor_faults'])}, wrong isolations "
          f"{h['wrong_isolations']}, kappa {h['kappa']}; "
          f"report {out / 'report.md'}", file=sys.stderr)
    if session.get("interrupted"):
        print("duallane campaign: interrupted; rerun the same command to continue",
              file=sys.stderr)
        return ExitCode.INTERRUPTED
    return ExitCode.RUN_FAILED if summary["campaign"]["errors"] else ExitCode.OK


def _run(jobs: list[dict[str, Any]], out: Path, args: argparse.Namespace,
         todo: int) -> dict[str, Any]:
    if args.quiet or not todo:
        return execute(jobs, out, workers=args.workers, scheduler=args.scheduler)
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(TextColumn("campaign"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                  transient=False) as bar:
        task = bar.add_task("cases", total=todo)
        return execute(jobs, out, workers=args.workers, scheduler=args.scheduler,
                       on_done=lambda row: bar.advance(task))
