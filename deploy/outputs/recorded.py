"""The outputs of a run over zenoh, derived from its recording as an in-process run derives
them from its sink (:func:`deploy.outputs.summary.write_outputs`), with the transport facts
(latency, lost messages, the nodes' reports) under ``distributed`` in ``summary.json``."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

from bus.rig import DRIVER, SUPERVISOR
from deploy.outputs.files import load_timeseries, recorded_run, save_csv
from deploy.outputs.summary import write_outputs
from deploy.stream.stats import StreamStats, _ms_of_us, read_node_reports, recording_gaps


class OutputOptions(Protocol):
    """What of a run's options its outputs depend on
    (:class:`deploy.rig.launcher.DistributedOptions`)."""

    prefix: str
    out: Path
    csv: bool
    plots: bool
    plot_format: str


def write_recorded_outputs(recording: Path, opts: OutputOptions, run_meta: dict[str, Any],
                           extra: dict[str, Any], left_out: dict[str, int] | None = None
                           ) -> dict[str, Any]:
    """Derive the run's outputs from its recording, as an inprocess run does from its sink.

    The nodes' reports (``DIR/nodes/<node>.json``, or their ``node_report`` events for a node
    that could not write one) are transport facts, not the run's events: they go to
    ``summary.json`` under ``distributed`` (with latency, late frames, rejects, exit codes)
    rather than into ``events.jsonl``, so that both modes give the same events. Returns the
    ``distributed`` part. ``left_out`` (per full key) is what a JSON recording did not write
    because the contract rejects it; it counts in ``recorder_rejects`` with what reading
    the recording rejects.
    """
    rejects: dict[str, int] = {}
    stats = StreamStats()
    sink, reports = recorded_run(recording, opts.prefix, rejects, on_message=stats.add)
    for key, n in (left_out or {}).items():
        rel = key.removeprefix(opts.prefix.rstrip("/") + "/")
        rejects[rel] = rejects.get(rel, 0) + n
    reports.update(read_node_reports(opts.out / "nodes"))
    plant = reports.get(DRIVER, {})
    distributed = {
        **extra,
        "messages": sink.messages,
        **stats.result(),
        "loop_latency_ms": _ms_of_us(plant.get("loop_latency_us") or {}),  # the plant's view
        "loop_misses": plant.get("loop_misses"),
        "late_frames": plant.get("late_frames"),  # realtime: plant outputs after their period
        "max_lateness_ms": plant.get("max_lateness_ms"),
        # realtime: frames the supervisor marked because the host made them late
        # (supervisor/rig_timing.py); None without a supervisor's report
        "rig_timing": (reports.get(SUPERVISOR) or {}).get("node_stats") or None,
        "lockstep_timeouts": {n: r.get("timeouts") for n, r in sorted(reports.items())},
        "skipped_frames": {n: r.get("skipped") for n, r in sorted(reports.items())},
        "node_rejects": {n: r.get("rejects", {}).get("total") for n, r in sorted(reports.items())},
        "recorder_rejects": rejects,
        "recording_gaps": recording_gaps(reports, stats.recorded),
        "node_reports": reports,
    }
    meta = {**run_meta, "distributed": distributed}
    paths = write_outputs(sink, opts.out, meta)
    if opts.csv:
        save_csv(load_timeseries(paths["timeseries"]), opts.out / "csv")
    if opts.plots:
        from deploy.outputs.plots import plot_run

        plot_run(paths["timeseries"], opts.out, events=sink.events, fmt=opts.plot_format)
    return distributed


def messages_said(received: int, facts: dict[str, Any]) -> str:
    """What became of the ``received`` messages the recorder got (``facts``: the
    ``distributed`` part of the summary): those in the outputs, the nodes' reports (which go
    to ``summary.json`` under ``node_reports``, not into the outputs' stream) and those
    rejected (``recorder_rejects``): the only three fates of a recorded message."""
    rejected = sum((facts.get("recorder_rejects") or {}).values())
    outputs = facts["messages"]
    if received < outputs + rejected:  # not known (the recorder never opened)
        return f"{outputs} messages in the outputs"
    reports = max(0, received - outputs - rejected)
    parts = [f"{outputs} in the outputs"]
    if reports:
        parts.append(f"{reports} node report{'s' if reports != 1 else ''}")
    if rejected:
        parts.append(f"{rejected} rejected")
    return f"{received} messages recorded: {', '.join(parts)}"
