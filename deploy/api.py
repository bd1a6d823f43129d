"""Run a scenario from Python (a notebook, a script) and get its results in memory.

::

    from deploy.api import run

    r = run("single_channel_hard", duration=40.0)            # the full rig, in process
    r.summary["fault_timing"]                                 # what summary.json holds
    t, npt = r.series("plant/truth", "t"), r.series("plant/truth", "values.npt")
    [e["kind"] for e in r.events]                             # what events.jsonl holds
    r.problems                    # [] or e.g. [{"kind": "lanes_lost", "exit_code": 7, ...}]

Nothing is written to disk unless asked: ``out=DIR`` writes the outputs ``duallane run`` writes
(time series, events, summary, and plots, CSV or a recording when asked for). A lockstep or
realtime run needs its node processes to write their recording and reports somewhere: without
``out`` that is a temporary folder, removed before :func:`run` returns.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bus.errors import UserError
from bus.keys import DEFAULT_PREFIX
from bus.rig import RUN_MODES
from bus.signals import NODES
from deploy.exitcodes import ExitCode, RunFailed
from deploy.rig.build import fmu_from_args, parse_nodes
from plant.scenario import Scenario, load_scenario


@dataclass(frozen=True)
class RunResult:
    """A run's time series (``{key: {column: array}}``, as in ``timeseries.npz``), events
    (as in ``events.jsonl``), summary (as in ``summary.json``), and the folder its outputs
    were written to (None: in memory only); ``problems``: how the run was degraded, each
    ``{"kind", "exit_code", "message"}`` (:func:`deploy.runreport.problems_of`: lanes lost,
    a node died, critical time missed, the host overloading a realtime rig), most severe
    first; the exit code ``duallane run`` would end with, instead of an exception."""

    timeseries: Mapping[str, Mapping[str, np.ndarray]]
    events: list[dict[str, Any]]
    summary: dict[str, Any]
    out: Path | None = None
    problems: list[dict[str, Any]] = dataclasses.field(default_factory=list)

    def series(self, key: str, column: str) -> np.ndarray:
        """One column of one key (``"plant/truth"``, ``"values.npt"``)."""
        if key not in self.timeseries:
            raise KeyError(f"no key {key!r}; the run has {', '.join(sorted(self.timeseries))}")
        cols = self.timeseries[key]
        if column not in cols:
            raise KeyError(f"{key} has no column {column!r}; it has {', '.join(sorted(cols))}")
        return cols[column]

    def events_of(self, *kinds: str) -> list[dict[str, Any]]:
        """The events of these kinds, in frame order."""
        return [e for e in self.events if e["kind"] in kinds]


def _nodes(nodes: Sequence[str] | None) -> tuple[str, ...]:
    try:
        return NODES if nodes is None else parse_nodes(nodes)
    except UserError as exc:
        raise UserError(f"nodes: {exc}") from None


def run(
    scenario: str | Path | Scenario,
    *,
    nodes: Sequence[str] | None = None,
    duration: float | None = None,
    mode: str = "inprocess",
    seed: int | None = None,
    out: str | Path | None = None,
    plots: bool = False,
    plot_format: str = "png",
    csv: bool = False,
    record: bool = False,
    prefix: str = DEFAULT_PREFIX,
    priority: str = "normal",
    progress: bool = False,
    plant_fmu: str | Path | None = None,
    fmu_map: str | Path | None = None,
) -> RunResult:
    """Run ``scenario`` (a name, a TOML path or a loaded :class:`plant.scenario.Scenario`).

    - ``nodes``: the node ids to run (default: the full rig, ``bus.signals.NODES``); an
      inprocess rig always has the plant and both lanes;
    - ``duration`` [s] and ``seed`` override the scenario's (``seed``: inprocess only, the
      node processes read it from the scenario file);
    - ``mode``: ``inprocess`` (one process, as fast as it computes), ``lockstep`` or
      ``realtime`` (one process per node over zenoh on a free loopback port);
    - ``out``: write the run's outputs there, with ``plots`` (``plot_format`` png or svg),
      ``csv`` and, inprocess, ``record`` (``recording.mcap``; distributed runs always record);
    - ``priority``: realtime scheduling of the node processes (``fifo`` or ``normal``);
    - ``plant_fmu`` and ``fmu_map``: an FMI 2.0 co-simulation FMU as the plant's engine and
      its map (docs/running.md "Your own engine"), checked before anything starts.

    A run that completed degraded returns normally, with ``problems`` saying how (see
    :class:`RunResult`). A run that does not complete raises
    :class:`deploy.exitcodes.RunFailed`; Ctrl-C raises
    ``KeyboardInterrupt`` (with ``out``, the outputs of the frames so far are written first).
    """
    if mode not in RUN_MODES:
        raise UserError(f"mode: expected one of {', '.join(RUN_MODES)}, got {mode!r}")
    wanted = _nodes(nodes)
    from deploy.cli.run import with_overrides

    sc = with_overrides(scenario if isinstance(scenario, Scenario) else load_scenario(scenario),
                        duration, seed)
    out_dir = None if out is None else Path(out)
    if out_dir is None and (plots or csv or record):
        raise UserError("plots, csv and record write files: give out=DIR")
    fmu = fmu_from_args(argparse.Namespace(plant_fmu=plant_fmu, fmu_map=fmu_map))
    if fmu is not None:
        fmu.check_scenario(sc)
    if mode == "inprocess":
        return _run_inprocess(sc, wanted, out_dir, plots=plots, plot_format=plot_format,
                              csv=csv, record=record, prefix=prefix, progress=progress,
                              plant_fmu=fmu)
    if seed is not None:
        raise UserError("seed: the node processes read the seed from the scenario file; set "
                        "`seed` there for a lockstep or realtime run")
    if not sc.path or not Path(sc.path).is_file():
        raise UserError(f"scenario {sc.name!r}: a {mode} run needs it as a file (the node "
                        "processes load it)")
    if out_dir is not None:
        return _run_distributed(sc, wanted, mode, out_dir, plots=plots,
                                plot_format=plot_format, csv=csv, prefix=prefix,
                                priority=priority, quiet=not progress, plant_fmu=fmu)
    with tempfile.TemporaryDirectory(prefix="duallane-run-") as tmp:
        result = _run_distributed(sc, wanted, mode, Path(tmp), plots=False,
                                  plot_format=plot_format, csv=False, prefix=prefix,
                                  priority=priority, quiet=not progress, plant_fmu=fmu)
        return dataclasses.replace(result, out=None)


def _run_inprocess(sc: Scenario, nodes: tuple[str, ...], out: Path | None, *, plots: bool,
                   plot_format: str, csv: bool, record: bool, prefix: str,
                   progress: bool, plant_fmu: Any = None) -> RunResult:
    from deploy.cli.run import make_out_dir, run_inprocess, simulate_inprocess
    from deploy.outputs.files import RunData, load_run
    from deploy.outputs.summary import build_summary

    if out is not None:
        make_out_dir(out)
        run_inprocess(sc, out, nodes=nodes, plots=plots, progress=progress, prefix=prefix,
                      csv=csv, record=record,
                      plot_format=plot_format, plant_fmu=plant_fmu)
        return _result(load_run(out), out)
    rec, meta = simulate_inprocess(sc, nodes=nodes, progress=progress, prefix=prefix,
                                   plant_fmu=plant_fmu)
    if meta["interrupted"]:
        raise KeyboardInterrupt
    ts = rec.timeseries()
    summary = build_summary(RunData(ts=ts, events=rec.events, meta=meta))
    return RunResult(timeseries=ts, events=rec.events, summary=summary,
                     problems=_problems(summary, rec.events))


def _run_distributed(sc: Scenario, nodes: tuple[str, ...], mode: str, out: Path, *,
                     plots: bool, plot_format: str, csv: bool, prefix: str, priority: str,
                     quiet: bool, plant_fmu: Any = None) -> RunResult:
    from bus.session import free_port
    from deploy.outputs.files import load_run
    from deploy.rig.launcher import run_distributed
    from deploy.rig.options import DistributedOptions

    opts = DistributedOptions(scenario=Path(sc.path), mode=mode, out=out,
                              endpoint=f"tcp/127.0.0.1:{free_port()}", prefix=prefix,
                              nodes=nodes, duration_s=sc.duration_s, quiet=quiet, plots=plots,
                              csv=csv, plot_format=plot_format, priority=priority,
                              plant_fmu=None if plant_fmu is None else Path(plant_fmu.fmu_path),
                              fmu_map=None if plant_fmu is None else Path(plant_fmu.map_path))
    rc = run_distributed(sc, opts)
    if rc == ExitCode.INTERRUPTED:
        raise KeyboardInterrupt
    if rc not in (ExitCode.OK, ExitCode.NODE_DIED):  # a node death: in the summary
        raise RunFailed(f"the {mode} run of {sc.name} failed (exit code {rc}); node logs in "
                        f"{out / 'logs'}" + (" (a temporary folder: give out=DIR to keep "
                                              "them)" if out.name.startswith("duallane-run-")
                                              else ""))
    return _result(load_run(out), out)


def _problems(summary: dict[str, Any], events: list[dict[str, Any]]) -> list[dict[str, Any]]:
    from deploy.runreport import problems_of

    return [p.as_dict() for p in problems_of(summary, events)]


def _result(data: Any, out: Path) -> RunResult:
    events = list(data.events)
    summary = dict(data.meta)
    return RunResult(timeseries=data.ts, events=events, summary=summary, out=out,
                     problems=_problems(summary, events))
