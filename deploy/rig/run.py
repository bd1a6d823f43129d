"""The one way to run a scenario, in every mode: :func:`run` (``run(scenario, RunOptions) ->
RunResult``). ``duallane run`` and ``duallane demo``, the Python API (:func:`deploy.api.run`),
the benchmarks and the campaigns all come here::

    from deploy.rig.options import RunOptions
    from deploy.rig.run import run

    r = run("single_channel_hard", RunOptions(duration_s=40.0))     # in process, in memory
    r = run("demo", RunOptions(mode="lockstep", out=Path("runs/x")))  # one process per node
    run(sc, RunOptions(observer=lambda key, msg: ..., collect=False))   # the stream only

In process, the rig (:mod:`deploy.rig.inprocess`) hands each publication to the outputs'
column sink (:class:`deploy.outputs.files.ColumnSink`), the ``observer`` and, with ``record``,
``recording.mcap``; a lockstep or realtime run is the launcher's
(:func:`deploy.rig.launcher.run_distributed`), its outputs derived from its recording.
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bus.errors import UserError
from bus.keys import Keys
from bus.signals import LANES
from deploy.exitcodes import ExitCode
from deploy.progress import RunProgress
from deploy.rig.options import DistributedOptions, RunOptions
from plant.scenario import Scenario, load_scenario


@dataclass(frozen=True)
class RunResult:
    """A run's time series (``{key: {column: array}}``, as in ``timeseries.npz``), events
    (as in ``events.jsonl``), summary (as in ``summary.json``), and the folder its outputs
    were written to (None: in memory only); ``problems``: how the run was degraded, each
    ``{"kind", "exit_code", "message"}`` (:func:`deploy.runreport.problems_of`: lanes lost,
    a node died, critical time missed, the host overloading a realtime rig), most severe
    first; ``exit_code``: how the run itself ended (:class:`deploy.exitcodes.ExitCode`: a
    lockstep or realtime run that failed or was interrupted has no outputs to show);
    ``wall_s``: the run's wall-clock seconds; ``paths``: the files written."""

    timeseries: Mapping[str, Mapping[str, np.ndarray]]
    events: list[dict[str, Any]]
    summary: dict[str, Any]
    out: Path | None = None
    problems: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    exit_code: int = ExitCode.OK
    wall_s: float = 0.0
    paths: dict[str, Any] = dataclasses.field(default_factory=dict)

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


def with_overrides(sc: Scenario, duration: float | None, seed: int | None) -> Scenario:
    """``sc`` with its duration [s] and seed replaced where given (checked by
    :class:`RunOptions`)."""
    if duration is not None:
        sc = sc.with_duration(duration)
    if seed is not None:
        sc = dataclasses.replace(sc, seed=seed)
    return sc


def run(scenario: str | Path | Scenario, options: RunOptions | None = None) -> RunResult:
    """Run ``scenario`` (a name, a TOML path or a loaded :class:`plant.scenario.Scenario`) as
    ``options`` say (default :class:`RunOptions`: the full rig in process, in memory).

    A run that completed, degraded or not, has its outputs; ``exit_code`` says how a lockstep
    or realtime run ended. Ctrl-C in process raises ``KeyboardInterrupt`` (with ``out``, once
    the outputs of the frames so far are written); a bad option, scenario or FMU is a
    :class:`bus.errors.UserError` before anything starts.
    """
    opts = options or RunOptions()
    sc = with_overrides(scenario if isinstance(scenario, Scenario) else load_scenario(scenario),
                        opts.duration_s, opts.seed)
    fmu = None
    if opts.plant_fmu is not None:
        from plant.fmu import open_fmu_plant

        fmu = open_fmu_plant(opts.plant_fmu, opts.fmu_map)  # type: ignore[arg-type]
        fmu.check_scenario(sc)
    if opts.mode == "inprocess":
        return _inprocess(sc, opts, fmu)
    if not sc.path or not Path(sc.path).is_file():
        raise UserError(f"scenario {sc.name!r}: a {opts.mode} run needs it as a file (the node "
                        "processes load it)")
    if opts.out is not None:
        return _distributed(sc, opts, opts.out)
    with tempfile.TemporaryDirectory(prefix="duallane-run-") as tmp:
        return dataclasses.replace(_distributed(sc, opts, Path(tmp)), out=None)


def make_out_dir(out_dir: Path) -> None:
    """Create the output directory before the run, so a bad ``--out`` costs nothing."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out_dir}: cannot create the directory "
                        f"({exc.strerror or exc})") from None


def _inprocess(sc: Scenario, opts: RunOptions, fmu: Any) -> RunResult:
    from deploy.outputs.files import RunData, load_run
    from deploy.outputs.summary import build_summary, write_outputs

    out = opts.out
    made = out is not None and not out.exists()
    if out is not None:
        make_out_dir(out)
    try:
        rec, meta = _simulate(sc, opts, fmu)
        if out is None:
            if meta["interrupted"]:
                raise KeyboardInterrupt
            if rec is None:
                return RunResult(timeseries={}, events=[], summary=meta, wall_s=meta["wall_s"])
            ts = rec.timeseries()
            summary = build_summary(RunData(ts=ts, events=rec.events, meta=meta))
            return RunResult(timeseries=ts, events=rec.events, summary=summary,
                             problems=_problems(summary, rec.events), wall_s=meta["wall_s"])
        paths: dict[str, Any] = dict(write_outputs(rec, out, meta))
        if meta["interrupted"]:
            # the outputs of the frames so far are written; the interrupt goes on (exit 130)
            print(f"{sc.name}: interrupted; the frames so far are in {out}", file=sys.stderr)
            raise KeyboardInterrupt
        paths.update(_extra_outputs(paths["timeseries"], out, opts, rec.events))
    except UserError:
        if made:
            from deploy.rig.launcher import remove_if_empty

            remove_if_empty(out)  # type: ignore[arg-type]  # a refused run leaves no folder
        raise
    return _result(load_run(out), out, ExitCode.OK, meta["wall_s"], paths)


def _extra_outputs(timeseries: Path, out: Path, opts: RunOptions,
                   events: list[dict[str, Any]]) -> dict[str, Any]:
    """The CSV files and plots asked for, from the written time series."""
    paths: dict[str, Any] = {}
    if opts.csv:
        from deploy.outputs.files import load_timeseries, save_csv

        paths["csv"] = save_csv(load_timeseries(timeseries), out / "csv")
    if opts.plots:
        from deploy.outputs.plots import plot_run

        paths["plots"] = plot_run(timeseries, out, events=events, fmt=opts.plot_format)
    return paths


def _simulate(sc: Scenario, opts: RunOptions, fmu: Any) -> tuple[Any, dict[str, Any]]:
    """Run ``sc`` in process: the column sink that kept the stream (None without
    ``collect``), and the run's facts (the ``meta`` of its summary). Ctrl-C stops the run and
    keeps the frames so far (``meta["interrupted"]``)."""
    from deploy.outputs.files import ColumnSink
    from deploy.rig.inprocess import run_scenario

    keys = Keys(opts.prefix)
    rec = ColumnSink(keys) if opts.collect else None
    sink = _fan_out(rec, opts.observer)
    writer = None
    if opts.record:
        writer, sink = _recording_sink(opts.out / "recording.mcap", sink,  # type: ignore[operator]
                                       sc, opts)
    t0 = time.perf_counter()
    interrupted = False
    shown = None if opts.quiet else RunProgress(sc.name, sc.frames, sc.frame_rate_hz)
    try:
        run_scenario(sc, sink, with_virtual="virtual_sensor" in opts.nodes,
                     with_supervisor="supervisor" in opts.nodes,
                     lanes=[lane for lane in LANES if f"lane_{lane}" in opts.nodes],
                     progress=shown, keys=keys, plant_fmu=fmu)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if shown is not None:
            shown.close()
        if writer is not None:
            writer.close()
    meta = {"scenario": sc.name, "description": sc.description,
            "scenario_path": sc.path, "seed": sc.seed, "mode": "inprocess",
            "duration_s": sc.duration_s, "frame_rate_hz": sc.frame_rate_hz,
            "prefix": opts.prefix, "lanes": dict(sc.lanes),
            "nodes": list(opts.nodes),
            **({"plant_fmu": fmu.fmu_path, "fmu_map": fmu.map_path} if fmu is not None else {}),
            "wall_s": time.perf_counter() - t0, "interrupted": interrupted}
    return rec, meta


Sink = Callable[[str, Any], None]


def _fan_out(*sinks: Sink | None) -> Sink:
    """One sink handing each publication to every given sink, in order."""
    given = [s for s in sinks if s is not None]
    if len(given) == 1:
        return given[0]
    if not given:
        return lambda key, msg: None
    first, second = given

    def both(key: str, msg: Any) -> None:
        first(key, msg)
        second(key, msg)

    return both


def _recording_sink(path: Path, rec: Sink, sc: Scenario, opts: RunOptions) -> tuple[Any, Sink]:
    """An MCAP writer (message ``opts.encoding``) and a sink that feeds both it and ``rec``."""
    from bus.codec import encode
    from deploy.stream.mcap import McapWriter, RecordedMessage

    writer = McapWriter(path, metadata={"prefix": opts.prefix, "mode": "inprocess",
                                        "scenario": sc.path or sc.name},
                        encoding=opts.encoding)
    last = [0]

    def sink(key: str, msg: Any) -> None:
        rec(key, msg)
        # Strictly increasing log times keep the publication order on read-back.
        now = max(time.time_ns(), last[0] + 1)
        last[0] = now
        writer.write(RecordedMessage(key, encode(msg), now, now), msg)

    return writer, sink


def distributed_options(scenario: Path, opts: RunOptions, out: Path) -> DistributedOptions:
    """``opts`` completed for the launcher: the scenario file, the output folder, a free
    loopback port unless an endpoint is given, the FMU's paths resolved (the nodes may run
    elsewhere)."""
    from bus.session import free_port

    given = {f.name: getattr(opts, f.name) for f in dataclasses.fields(RunOptions)}
    fmu = {name: Path(given[name]).resolve() for name in ("plant_fmu", "fmu_map")
           if given[name] is not None}
    return DistributedOptions(**{
        **given, "scenario": scenario, "out": out,
        "endpoint": opts.endpoint or f"tcp/127.0.0.1:{free_port()}", **fmu})


def _distributed(sc: Scenario, opts: RunOptions, out: Path) -> RunResult:
    from deploy.outputs.files import load_run
    from deploy.rig.launcher import run_distributed

    dist = distributed_options(Path(sc.path), opts, out)  # type: ignore[arg-type]
    t0 = time.monotonic()
    rc = int(run_distributed(dist))
    wall = time.monotonic() - t0
    if not opts.collect or not (out / "summary.json").exists():
        return RunResult(timeseries={}, events=[], summary={}, out=out, exit_code=rc,
                         wall_s=wall)
    return _result(load_run(out), out, rc, wall)


def _problems(summary: dict[str, Any], events: list[dict[str, Any]]) -> list[dict[str, Any]]:
    from deploy.runreport import problems_of

    return [p.as_dict() for p in problems_of(summary, events)]


def _result(data: Any, out: Path, rc: int, wall_s: float,
            paths: dict[str, Any] | None = None) -> RunResult:
    events = list(data.events)
    summary = dict(data.meta)
    return RunResult(timeseries=data.ts, events=events, summary=summary, out=out,
                     problems=_problems(summary, events), exit_code=rc, wall_s=wall_s,
                     paths=paths or {})
