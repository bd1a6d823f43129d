"""``duallane bench campaign``: campaign engine-hours per wall-hour with 1 and 2 local workers
and on a Dask cluster of 2 workers on loopback, the ratios, and a projection to a larger
cluster.

The same cases (the first ``--cases`` of ``--spec``) run three times through the campaign's
one code path (:func:`instruments.campaign.execute.execute`), each time into a fresh output
directory: a ``LocalCluster`` of 1 worker, one of 2, and a real cluster that this benchmark
starts on 127.0.0.1 (``dask scheduler`` and two ``dask worker`` processes of one thread each)
and stops. The rate is over the session's wall time without the cluster's start-up (reported
apart: it is paid once per campaign, not per case).
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from bus.errors import UserError
from bus.session import free_port
from instruments.benchmarks import machine, workdir, write_json

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "campaigns" / "envelope.toml"
QUICK_SPEC = ROOT / "campaigns" / "smoke.toml"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--spec", default=None,
                        help="campaign spec (default campaigns/envelope.toml; --quick "
                        "campaigns/smoke.toml)")
    parser.add_argument("--cases", type=int, default=None, metavar="N",
                        help="the spec's first N cases per configuration (default 16, --quick 2)")
    parser.add_argument("--project", type=int, default=64, metavar="CORES",
                        help="cores of the cluster to project to (64)")
    parser.add_argument("--keep", default=None, metavar="DIR",
                        help="keep each configuration's campaign output in DIR")


def _dask() -> str:
    """The ``dask`` command of this environment (the ``cluster`` extra)."""
    here = Path(sys.executable).parent / "dask"
    found = str(here) if here.exists() else shutil.which("dask")
    if found is None:
        raise UserError("bench campaign needs the 'cluster' extra (the dask command): "
                        "pip install 'duallane[cluster]'")
    return found


def _wait_port(port: int, timeout_s: float = 60.0) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise UserError(f"bench campaign: no dask scheduler on 127.0.0.1:{port} after {timeout_s:g} s")


@contextmanager
def loopback_cluster(n_workers: int) -> Iterator[str]:
    """A Dask scheduler and ``n_workers`` one-thread worker processes on 127.0.0.1, started
    with the ``dask`` command and stopped on exit; yields the scheduler's address once every
    worker has joined."""
    dask = _dask()
    from deploy.extras import require

    Client = require("distributed", "bench campaign").Client
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], **quiet)]
    try:
        _wait_port(port)
        # as the campaign's local workers: no statistical profiler (docs/campaigns.md)
        env = {**os.environ, "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False"}
        procs += [subprocess.Popen([dask, "worker", addr, "--nworkers", "1", "--nthreads", "1",
                                    "--no-dashboard", "--host", "127.0.0.1"], env=env, **quiet)
                  for _ in range(n_workers)]
        with Client(addr, timeout="30s") as c:
            c.wait_for_workers(n_workers, timeout=120)
        yield addr
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def measure(jobs: list[dict[str, Any]], out: Path, *, workers: int | None = None,
            scheduler: str | None = None) -> dict[str, Any]:
    """One campaign session of ``jobs`` into ``out`` (fresh): its rates and timings. A
    worker's first case pays its imports, as in any campaign."""
    from instruments.campaign.execute import execute, read_results

    out.mkdir(parents=True)
    ses = execute(jobs, out, workers=workers, scheduler=scheduler)
    rows = list(read_results(out).values())
    failed = [r["name"] for r in rows if r.get("error")]
    if failed or len(rows) != len(jobs):
        raise UserError(f"bench campaign: {len(rows)} of {len(jobs)} cases ran, failed: "
                        f"{', '.join(failed) or 'none'} (see {out})")
    sim_h = sum(r["sim_s"] for r in rows) / 3600.0
    startup = ses.get("startup_s", 0.0)
    run_s = ses["wall_s"] - startup
    case_wall = sum(r["wall_s"] for r in rows)
    return {"workers": ses["workers"], "scheduler": ses["scheduler"], "cases": len(rows),
            "engine_hours": sim_h, "wall_s": ses["wall_s"], "startup_s": startup,
            "run_s": run_s, "case_wall_s": case_wall,
            "case_cpu_s": sum(r["cpu_s"] for r in rows),
            "processes": len({r["worker_pid"] for r in rows}),
            # the collecting process (with local workers the Dask scheduler too), in cores
            "collector_cores": ses.get("collector_cpu_s", 0.0) / ses["wall_s"],
            "engine_hours_per_wall_hour": sim_h / (run_s / 3600.0),
            "engine_hours_per_wall_hour_with_startup": sim_h / (ses["wall_s"] / 3600.0),
            # one worker's own rate while busy (its cases' wall time), and how much of the
            # session's wall time the workers were busy
            "per_worker": sim_h / (case_wall / 3600.0),
            "busy": case_wall / (ses["workers"] * run_s)}


def projection(dask2: dict[str, Any], cores: int, cases: int) -> dict[str, Any]:
    """Engine-hours per wall-hour of ``cores`` one-thread workers: the 2-worker cluster's
    per-worker rate times its busy share, and the last wave of a campaign of ``cases``."""
    waves = math.ceil(cases / cores)
    tail = cases / (cores * waves)
    rate = cores * dask2["per_worker"] * dask2["busy"] * tail
    return {"cores": cores, "cases": cases, "tail_share": tail,
            "engine_hours_per_wall_hour": rate,
            "assumptions": (
                f"{cores} one-thread Dask workers on {cores} physical cores (no SMT sharing), "
                "each as fast as a worker of the loopback cluster here, as busy as they were "
                f"there (scheduler and result transfer per case measured there); {cases} "
                f"cases of this length ({waves} waves, the last {tail:.0%} full); the "
                "scheduler takes ms per case against seconds of work, so it is not the limit "
                "at this size")}


def main(args: argparse.Namespace) -> int:
    from instruments.campaign.execute import case_job
    from instruments.campaign.generate import generate
    from instruments.campaign.spec import load_spec

    spec_path = Path(args.spec) if args.spec else (QUICK_SPEC if args.quick else SPEC)
    n = args.cases if args.cases is not None else (2 if args.quick else 16)
    if not 1 <= n <= 10_000:
        raise UserError(f"--cases: expected 1..10000, got {n}")
    if not 2 <= args.project <= 100_000:
        raise UserError(f"--project: expected 2..100000 cores, got {args.project}")
    spec = load_spec(spec_path)
    jobs = [case_job(c) for c in generate(spec, n)]
    runs: dict[str, dict[str, Any]] = {}
    with workdir(args.keep) as folder:
        runs["local_1"] = measure(jobs, folder / "local_1", workers=1)
        runs["local_2"] = measure(jobs, folder / "local_2", workers=2)
        t0 = time.perf_counter()
        with loopback_cluster(2) as addr:
            started = time.perf_counter() - t0
            runs["dask_2"] = measure(jobs, folder / "dask_2", scheduler=addr)
        runs["dask_2"]["startup_s"] += started  # the cluster's start, before the session's
    base = runs["local_1"]["engine_hours_per_wall_hour"]
    ratios = {name: r["engine_hours_per_wall_hour"] / base for name, r in runs.items()}
    proj = projection(runs["dask_2"], args.project, max(n, 10 * args.project))
    res = {"benchmark": "campaign", "spec": str(spec_path), "cases": n,
           "case_duration_s": spec.duration_s, "machine": machine(), "runs": runs,
           "ratio_to_local_1": ratios, "projection": proj}
    labels = {"local_1": "local, 1 worker", "local_2": "local, 2 workers",
              "dask_2": "dask loopback, 2 workers"}
    print(f"bench campaign: {spec.name}, {n} cases of {spec.duration_s:g} s "
          f"({runs['local_1']['engine_hours']:.3f} engine-h per configuration); "
          f"machine {res['machine']}")
    print(f"  {'configuration':<26}{'wall s':>8}{'start s':>9}{'eng-h/wall-h':>14}"
          f"{'per worker':>12}{'busy':>7}{'collector':>11}{'vs 1 local':>12}")
    for name, r in runs.items():
        print(f"  {labels[name]:<26}{r['run_s']:>8.1f}{r['startup_s']:>9.1f}"
              f"{r['engine_hours_per_wall_hour']:>14.1f}{r['per_worker']:>12.1f}"
              f"{r['busy']:>7.0%}{r['collector_cores']:>11.2f}{ratios[name]:>11.2f}x")
    print(f"  projection, {proj['cores']} cores: {proj['engine_hours_per_wall_hour']:.0f} "
          f"engine-h per wall-h\n    assuming {proj['assumptions']}")
    write_json(res, args.out)
    return 0
