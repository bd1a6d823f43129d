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

:func:`run` is the keyword form of :func:`deploy.rig.run.run` (each keyword one field of
:class:`deploy.rig.options.RunOptions`) that raises where a run did not complete.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from bus.keys import DEFAULT_PREFIX
from bus.signals import NODES
from deploy.exitcodes import ExitCode, RunFailed
from deploy.rig import run as _run  # the module: this one's run() is its keyword form
from deploy.rig.options import RunOptions
from deploy.rig.run import RunResult
from plant.scenario import Scenario

__all__ = ["RunOptions", "RunResult", "run"]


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
    opts = RunOptions(
        mode=mode, nodes=NODES if nodes is None else tuple(nodes), duration_s=duration,
        seed=seed, out=None if out is None else Path(out), plots=plots,
        plot_format=plot_format, csv=csv, record=record, prefix=prefix, priority=priority,
        quiet=not progress, plant_fmu=None if plant_fmu is None else Path(plant_fmu),
        fmu_map=None if fmu_map is None else Path(fmu_map))
    result = _run.run(scenario, opts)
    rc = result.exit_code
    if rc == ExitCode.INTERRUPTED:
        raise KeyboardInterrupt
    if rc not in (ExitCode.OK, ExitCode.NODE_DIED):  # a node death: in the summary
        logs = "in a temporary folder, removed: give out=DIR to keep them" if out is None \
            else f"in {Path(out) / 'logs'}"
        name = scenario.name if isinstance(scenario, Scenario) else Path(scenario).stem
        raise RunFailed(f"the {mode} run of {name} failed "
                        f"(exit code {rc}); node logs {logs}")
    return result
