"""Run the realtime, process and namespace tests N times; print the pass count per test.

    python tests/loop.py [-n N] [--out DIR] [PYTEST_PATH ...]     (``make test-loop N=20``)

Those tests time real processes on a shared host, so a race or a timing assumption shows
only now and then: one run proves little, N runs in a row give a count. Each run is one
``pytest`` process over the paths (default: :data:`LOOPED`) with its own JUnit XML and
log in ``--out`` (``runs/test-loop``). After each run one line (failures so far, the host's
load average); at the end, per test, ``passed/N`` (skips apart), the runs that failed it and
the load averages seen. Exit code 0 when every test passed (or skipped) in every run, 1
otherwise. The runs' own load is part of what is tested: run nothing else heavy beside it
unless that is the point.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

LOOPED = (
    # the bus over zenoh: realtime and lockstep rigs of toy nodes, sessions, node CLIs
    "tests/bus/test_runner.py",
    "tests/bus/test_session.py",
    "tests/bus/test_node_cli.py",
    "tests/bus/test_interfaces.py",
    "tests/bus/test_requests.py",
    "tests/bus/test_zenoh_cli.py",
    "tests/bus/test_secure.py",
    # the rig as processes: launcher, realtime runs, stalls, faults, secure and distributed
    "tests/deploy/test_launcher_process.py",
    "tests/deploy/test_distributed.py",
    "tests/deploy/test_rig_nodes.py",
    "tests/deploy/test_rig_stall.py",
    "tests/deploy/test_node_faults.py",
    "tests/deploy/test_progress.py",
    "tests/deploy/test_priority.py",
    "tests/deploy/test_run_port_zero.py",
    "tests/deploy/test_recording_gaps.py",
    "tests/deploy/test_requests_rig.py",
    "tests/deploy/test_secure_run.py",
    # network namespaces (root; skipped elsewhere, with the reason)
    "tests/deploy/test_netns.py",
    "tests/deploy/test_netns_rig.py",
    "tests/deploy/test_secure_netns.py",
)


def _results(xml: Path) -> dict[str, str]:
    """``{test id: "passed" | "failed" | "skipped"}`` of one JUnit XML file."""
    out: dict[str, str] = {}
    for case in ET.parse(xml).iter("testcase"):
        test_id = f"{case.get('classname', '')}::{case.get('name', '')}"
        tags = {child.tag for child in case}
        out[test_id] = ("failed" if tags & {"failure", "error"}
                        else "skipped" if "skipped" in tags else "passed")
    return out


def _load() -> float:
    return os.getloadavg()[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="tests/loop.py", description=__doc__.splitlines()[0])
    ap.add_argument("-n", "--runs", type=int, default=20, help="runs in a row (default 20)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "test-loop",
                    help="where each run's JUnit XML and log go")
    ap.add_argument("paths", nargs="*", help="pytest paths or ids (default: the looped set)")
    args = ap.parse_args(argv)
    if args.runs < 1:
        ap.error(f"--runs: expected a count >= 1, got {args.runs}")
    paths = args.paths or list(LOOPED)
    args.out.mkdir(parents=True, exist_ok=True)
    counts: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    failed_in: dict[str, list[int]] = defaultdict(list)
    loads: list[float] = []
    t_start = time.monotonic()
    for run in range(1, args.runs + 1):
        xml, log = args.out / f"run-{run}.xml", args.out / f"run-{run}.log"
        xml.unlink(missing_ok=True)
        loads.append(_load())
        t0 = time.monotonic()
        with log.open("w") as fh:
            rc = subprocess.call(
                [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                 f"--junitxml={xml}", *paths], cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT)
        loads.append(_load())
        results = _results(xml) if xml.exists() else {}
        if not results:
            print(f"run {run}: pytest exited {rc} without results, see {log}", flush=True)
            failed_in["(the run itself)"].append(run)
            continue
        for test_id, outcome in results.items():
            counts[test_id][outcome] += 1
            if outcome == "failed":
                failed_in[test_id].append(run)
        bad = sorted(t for t, o in results.items() if o == "failed")
        skipped = sum(1 for o in results.values() if o == "skipped")
        print(f"run {run}/{args.runs}: {len(results) - len(bad) - skipped} of {len(results)} "
              f"passed" + (f", {skipped} skipped" if skipped else "")
              + f" in {time.monotonic() - t0:.0f} s, load average {loads[-1]:.1f}"
              + (f"; failed: {', '.join(bad)}" if bad else ""), flush=True)
    print(f"\n{args.runs} runs in {time.monotonic() - t_start:.0f} s; 1-min load average "
          f"{min(loads):.1f}-{max(loads):.1f} (mean {sum(loads) / len(loads):.1f})")
    width = max((len(t) for t in counts), default=10)
    for test_id in sorted(counts):
        c = counts[test_id]
        runs = c["passed"] + c["failed"] + c["skipped"]
        line = f"{test_id:<{width}}  {c['passed']:>3}/{runs}"
        if c["skipped"]:
            line += f"  ({c['skipped']} skipped)"
        if failed_in.get(test_id):
            line += f"  failed in runs {', '.join(map(str, failed_in[test_id]))}"
        print(line)
    if failed_in:
        print(f"not green: {len(failed_in)} test(s); logs in {args.out}")
        return 1
    print("every test green in every run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
