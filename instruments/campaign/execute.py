"""Running a campaign's cases: in process, in parallel, on a Dask ``distributed`` client.

One code path: :func:`open_client` gives a client either on a ``LocalCluster`` of worker
processes (the default, ``--workers N``) or on a running cluster (``--scheduler ADDR``, from
``dask scheduler`` / ``dask worker``). A task is :func:`run_case` on a plain dict (the case's
scenario TOML text and its case record), so a worker needs the project installed, not the
output directory, and opens no zenoh session. Results are appended to ``OUT/results.jsonl``
as they finish, one JSON line per case (its events and the truth windows the scorer
reads; scoring happens when the report is built); a rerun skips the cases whose row matches the case
file (same TOML), so an interrupted campaign continues where it stopped.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import signal
import threading
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bus.errors import UserError
from bus.keys import Keys
from deploy.stopping import on_stop_signals
from instruments.campaign.generate import Case
from instruments.campaign.score import COMPONENT_LOSS, first_fault_s, truth_from_series
from plant.engine import EngineParams
from plant.scenario import scenario_from_table

RESULTS = "results.jsonl"
SESSIONS = "sessions.jsonl"
ROW_VERSION = 3
"""Rows of another version (or of another case file) are run again."""


def case_job(case: Case) -> dict[str, Any]:
    """The task payload of one case: plain data, nothing that needs the output directory."""
    text = case.toml()
    return {"name": case.name, "toml": text, "sha": _sha(text), "info": case.info()}


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class _CaseSink:
    """The sink of one in-process run: events, and the truth series the scorer cuts from."""

    def __init__(self, keys: Keys) -> None:
        self.event_key, self.truth_key, self.act_key = keys.event, keys.truth, keys.actuator
        self.events: list[dict[str, Any]] = []
        self.npt: list[float] = []
        self.wf: list[float] = []
        self.t_component: float | None = None
        self.sm_min: float | None = None

    def __call__(self, key: str, msg: Any) -> None:
        if key == self.truth_key:
            self.npt.append(float(msg.values["npt"]))
            sm = msg.surge_margin_pct
            if sm is not None and (self.sm_min is None or sm < self.sm_min):
                self.sm_min = float(sm)
            if self.t_component is None and min(msg.health.values()) <= 1.0 - COMPONENT_LOSS:
                self.t_component = float(msg.t)
        elif key == self.act_key:
            self.wf.append(float(msg.wf_demand))
        elif key == self.event_key:
            detail = {k: v for k, v in msg.detail.items() if k != "thresholds"}
            self.events.append({"k": msg.k, "t": msg.t, "src": msg.src, "kind": msg.kind,
                                "detail": detail})


def simulate(scenario: Any, sink: Callable[[str, Any], None]) -> None:
    """The one call into the rig: the full in-process rig (plant, lanes, virtual sensor,
    supervisor) of ``duallane run --full``."""
    from deploy.rig.options import RunOptions
    from deploy.rig.run import run

    run(scenario, RunOptions(observer=sink, collect=False))


def run_case(job: dict[str, Any]) -> dict[str, Any]:
    """Run one case (a Dask task): its events and truth windows, or ``error`` if it failed.

    The row is scored when the report is built (:func:`instruments.campaign.score.score_row`), so
    a change of the scoring needs no rerun.
    """
    info = job["info"]
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    row: dict[str, Any] = {"name": job["name"], "index": info.get("index", -1),
                           "fault_class": info.get("fault_class", ""), "sha": job["sha"],
                           "row_v": ROW_VERSION}
    try:
        sc = scenario_from_table(tomllib.loads(job["toml"]), f"{job['name']}.toml")
        t_first = first_fault_s(info)
        rec = _CaseSink(Keys())
        simulate(sc, rec)
        shed_rpm = (sc.load.shed_speed_frac * EngineParams().npt_rated_rpm
                    if sc.load.kind == "island_generator" else 0.0)
        truth = truth_from_series(sc.duration_s, sc.dt_s, rec.t_component, rec.npt, rec.wf,
                                  info.get("wf_full_kgps", 1.0), rec.events, t_first,
                                  surge_margin_min_pct=rec.sm_min, shed_rpm=shed_rpm,
                                  shed_delay_s=sc.load.shed_delay_s)
        row.update(info=info, events=rec.events, truth=dataclasses.asdict(truth),
                   sim_s=sc.duration_s)
    except Exception as exc:  # a broken case is a result, not the end of the campaign
        row.update(error=f"{type(exc).__name__}: {exc}", sim_s=0.0)
    row["wall_s"] = round(time.perf_counter() - t_wall, 3)
    row["cpu_s"] = round(time.process_time() - t_cpu, 3)
    row["worker_pid"] = os.getpid()
    return row


def read_results(out: Path) -> dict[str, dict[str, Any]]:
    """The rows of ``OUT/results.jsonl`` by case name (a torn last line is skipped)."""
    rows: dict[str, dict[str, Any]] = {}
    p = out / RESULTS
    if not p.exists():
        return rows
    for line in p.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a hard kill; that case runs again
        rows[row["name"]] = row
    return rows


def finished(rows: dict[str, dict[str, Any]], job: dict[str, Any],
             row_version: int = ROW_VERSION) -> bool:
    """Whether ``rows`` hold this job's result (same case file, current row version)."""
    row = rows.get(job["name"], {})
    return row.get("sha") == job["sha"] and row.get("row_v") == row_version


def open_client(workers: int | None, scheduler: str | None) -> tuple[Any, Any]:
    """A Dask client and the LocalCluster it owns (None with ``scheduler``)."""
    from deploy.extras import require

    dask = require("dask", "duallane campaign")
    dist = require("distributed", "duallane campaign")
    Client, LocalCluster = dist.Client, dist.LocalCluster
    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except OSError as exc:
            raise UserError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    n = workers or os.cpu_count() or 1
    logging.getLogger("distributed").setLevel(logging.ERROR)  # cancelled-task chatter on Ctrl-C
    # Worker processes inherit an ignored SIGINT: Ctrl-C reaches the whole process group,
    # and only this process should act on it (cancel, close the cluster, keep the rows).
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        # Without the workers' statistical profiler: it samples the running case's stack
        # every 10 ms and takes the GIL from the case each time.
        with dask.config.set({"distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", scheduler_port=0, host="127.0.0.1")
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)
    return Client(cluster), cluster


def execute(jobs: list[dict[str, Any]], out: Path, *, workers: int | None = None,
            scheduler: str | None = None,
            on_done: Callable[[dict[str, Any]], None] | None = None,
            task: Callable[[dict[str, Any]], dict[str, Any]] = run_case,
            store: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
            row_version: int = ROW_VERSION) -> dict[str, Any]:
    """Run the jobs not finished yet, appending rows; returns this session's record.

    ``task`` runs one job on a worker (default :func:`run_case`, ``row_version`` its rows'
    version); ``store`` turns its row into the JSON line (e.g. after saving arrays beside
    it). Ctrl-C (or SIGTERM) cancels what is queued and keeps what finished (``interrupted``
    in the record).
    """
    done = read_results(out)
    pending = [j for j in jobs if not finished(done, j, row_version)]
    session: dict[str, Any] = {"started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                            time.gmtime()),
                               "cases_run": 0, "sim_s": 0.0, "interrupted": False,
                               "scheduler": scheduler or "local"}
    if not pending:
        session.update(workers=0, wall_s=0.0)
        return session
    t0, cpu0 = time.perf_counter(), time.process_time()
    client, cluster = open_client(workers, scheduler)
    futures: dict[str, Any] = {}  # by key, until the row is written
    stop = threading.Event()
    # Ctrl-C and SIGTERM (a batch system, ``kill``) set ``stop``; the loop checks it between
    # waits, so the interrupt is never lost inside the cluster client's own calls.
    with on_stop_signals(lambda *_: stop.set()):
        try:
            from distributed import as_completed

            session["workers"] = len(client.scheduler_info()["workers"])
            session["startup_s"] = round(time.perf_counter() - t0, 3)
            order = {}
            for i, j in enumerate(pending):
                fut = client.submit(task, j, key=f"case-{j['name']}-{j['sha']}", pure=False)
                futures[fut.key], order[fut.key] = fut, i
            done_q = as_completed(list(futures.values()))
            with (out / RESULTS).open("a") as fh:
                while futures and not stop.is_set():
                    batch = done_q.next_batch(block=False)
                    if not batch:
                        stop.wait(0.2)  # a poll, not a block: Ctrl-C is seen within 0.2 s
                        continue
                    for fut in sorted(batch, key=lambda f: order[f.key]):
                        row = fut.result()
                        # Released once written: neither the worker nor this process keeps
                        # a finished case's row for the rest of the campaign.
                        del futures[fut.key]
                        fut.release()
                        if store is not None:
                            row = store(row)
                        fh.write(json.dumps(row) + "\n")
                        fh.flush()
                        session["cases_run"] += 1
                        session["sim_s"] += row["sim_s"]
                        if on_done is not None:
                            on_done(row)
        except KeyboardInterrupt:
            stop.set()
        finally:
            if stop.is_set():
                session["interrupted"] = True
                for f in futures.values():
                    f.cancel()
            session["wall_s"] = round(time.perf_counter() - t0, 3)
            # This process's CPU: the collector, and with local workers the Dask scheduler too.
            session["collector_cpu_s"] = round(time.process_time() - cpu0, 3)
            client.close()
            if cluster is not None:
                cluster.close()
    with (out / SESSIONS).open("a") as fh:
        fh.write(json.dumps(session) + "\n")
    return session

