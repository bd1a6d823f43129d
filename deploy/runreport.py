"""What a finished run tells its user: the summary table, and whether the run was degraded.

``duallane run`` and ``duallane demo`` print the same summary (:func:`summary_table`, plus
:func:`distributed_lines` for a lockstep or realtime rig) and judge the run the same way
(:func:`problems_of`): a run that completed can still have

- lost its lanes: the supervisor found no healthy lane (``no_healthy_lane``);
- missed its critical time: a hard fault whose decision was applied late or never
  (``fits_critical_time`` false in ``fault_timing``);
- been overloaded by its host (realtime only): ``rig_overloaded`` episodes, the frames the
  supervisor marked (``distributed.rig_timing``; supervisor/rig_timing.py).

Each problem is one warning line on stderr and an exit code (:func:`exit_code`, the most
severe wins: :data:`deploy.exitcodes.DEGRADED_PRECEDENCE`); :func:`deploy.api.run` returns
them as ``RunResult.problems`` instead.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from deploy.exitcodes import DEGRADED_PRECEDENCE, ExitCode

LANES_LOST = "lanes_lost"
CRITICAL_TIME_MISSED = "critical_time_missed"
RIG_OVERLOADED = "rig_overloaded"
NODE_DIED = "node_died"


@dataclass(frozen=True, slots=True)
class Problem:
    """One way a completed run was degraded: its kind, exit code and one-line message."""

    kind: str
    code: ExitCode
    message: str

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "exit_code": int(self.code), "message": self.message}


def summary_table(summary: dict[str, Any]) -> list[str]:
    """The lines of the summary table: scenario, speed, load steps, faults, event counts."""
    rows = [("scenario", summary.get("scenario", "")),
            ("frames", summary.get("frames", "")),
            ("Npt peak / min [rpm]", f"{summary.get('npt_peak_rpm', float('nan')):.0f} / "
                                     f"{summary.get('npt_min_rpm', float('nan')):.0f}")]
    for step in summary.get("load_steps", []):
        rec = step.get("recovery_s")
        rows.append((f"load step to {100 * (step.get('frac') or 0):.0f} % at {step['t_s']:g} s",
                     f"Npt {step['peak_deviation_pct']:+.1f} %, recovered in "
                     + (f"{rec:.1f} s" if rec is not None else "(not recovered)")))
    for f in summary.get("faults", []):
        what = f.get("signal") or f.get("param")
        rows.append((f"fault at {f['t_s']:g} s", f"{f.get('kind')} on {what}"
                     + (f" channel {f['channel']}" if f.get("channel") else "")))
    for kind, n in sorted(summary.get("event_counts", {}).items()):
        rows.append((f"events: {kind}", n))
    width = max(len(str(a)) for a, _ in rows)
    return [f"  {a!s:<{width}}  {b}" for a, b in rows]


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def distributed_lines(summary: dict[str, Any]) -> list[str]:
    """The lockstep/realtime facts of ``summary["distributed"]``: latency at the plant and at
    the recorder, late and fallback frames, rejected messages, the frames the host made late
    and the nodes that died."""
    d = summary.get("distributed") or {}
    lat = d.get("latency_ms") or {}
    at_plant = d.get("loop_latency_ms") or {}
    lines = []
    if at_plant:
        lines.append(f"  sensor -> command at the plant [ms]  p50 {_ms(at_plant.get('p50'))}, "
                     f"p99 {_ms(at_plant.get('p99'))}, max {_ms(at_plant.get('max'))} over "
                     f"{at_plant.get('n', 0)} frames ({d.get('loop_misses')} without the "
                     "lane's command)")
    lines.append(f"  sensor -> command at the recorder [ms]  p50 {_ms(lat.get('p50'))}, "
                 f"p99 {_ms(lat.get('p99'))}, max {_ms(lat.get('max'))} over "
                 f"{lat.get('n', 0)} frames")
    lines.append(f"  late frames (plant)  {d.get('late_frames')}; fallback frames "
                 f"{d.get('fallback_frames')}; rejected messages "
                 f"{sum(v or 0 for v in (d.get('node_rejects') or {}).values())}")
    rig = d.get("rig_timing") or {}
    if rig:
        lines.append(f"  rig overloaded  {rig.get('rig_overloaded_episodes', 0)} episode(s), "
                     f"{rig.get('rig_marked_frames', 0)} frames marked "
                     f"({rig.get('rig_late_frames', 0)} late): no sensor or lane fault "
                     "confirmed on them")
    for death in d.get("node_deaths") or []:
        lines.append(f"  node {death['node']} died: exit code {death['returncode']}")
    return lines


def _t(x: Any) -> str:
    return f"{x:g} s" if isinstance(x, (int, float)) else "?"


def problems_of(summary: dict[str, Any], events: Iterable[dict[str, Any]] = ()
                ) -> list[Problem]:
    """The problems of a completed run, from its ``summary`` (summary.json) and ``events``
    (events.jsonl rows; they give the time of the lanes' loss, the summary counts it), most
    severe first. Overload is judged for a realtime run only: an inprocess or lockstep
    rig has no wall clock to fall behind."""
    found = []
    counts = summary.get("event_counts") or {}
    lost = [e for e in events if e.get("kind") == "no_healthy_lane"]
    if lost or counts.get("no_healthy_lane"):
        timing = summary.get("fault_timing") or {}
        faulted = sorted({f"{lf.get('lane')} ({lf.get('fault')})"
                          for lf in timing.get("lane_faults") or []})
        when = f" from {_t(lost[0].get('t'))}" if lost else ""
        found.append(Problem(
            LANES_LOST, ExitCode.LANES_LOST,
            f"the rig lost its lanes: no healthy lane{when}"
            + (f"; lane faults: {', '.join(faulted)}" if faulted else "")))
    deaths = (summary.get("distributed") or {}).get("node_deaths") or []
    if deaths:
        found.append(Problem(NODE_DIED, ExitCode.NODE_DIED, "nodes died: "
                             + ", ".join(str(d.get("node")) for d in deaths)))
    missed = [f for f in (summary.get("fault_timing") or {}).get("faults") or []
              if f.get("fits_critical_time") is False]
    if missed:
        crit = missed[0].get("critical_time_s")
        said = [f"{f.get('signal')}/{f.get('channel')} {f.get('kind')} at k={f.get('onset_k')} "
                + ("never applied" if f.get("applied_s") is None
                   else f"applied after {1000 * f['applied_s']:.0f} ms")
                for f in missed]
        found.append(Problem(
            CRITICAL_TIME_MISSED, ExitCode.CRITICAL_TIME_MISSED,
            "critical time missed"
            + (f" ({1000 * crit:.0f} ms)" if isinstance(crit, (int, float)) else "")
            + f": {'; '.join(said)}"))
    rig = (summary.get("distributed") or {}).get("rig_timing") or {}
    episodes = rig.get("rig_overloaded_episodes") or counts.get("rig_overloaded") or 0
    if summary.get("mode") == "realtime" and episodes:
        found.append(Problem(
            RIG_OVERLOADED, ExitCode.RIG_OVERLOADED,
            f"the host overloaded the rig: {episodes} rig_overloaded episode(s), "
            f"{rig.get('rig_marked_frames', '?')} frames marked "
            f"({rig.get('rig_late_frames', '?')} late); its timing figures are the host's"))
    return found


def exit_code(rc: int, problems: Sequence[Problem]) -> int:
    """The exit code of a run that ended with ``rc`` (:func:`deploy.rig.launcher.run_distributed`'s,
    or OK in process) and had ``problems``: a run that did not complete keeps its own code
    (RUN_FAILED, INTERRUPTED, ...); otherwise the most severe of NODE_DIED and the problems'
    codes (:data:`deploy.exitcodes.DEGRADED_PRECEDENCE`), or OK."""
    if rc not in (ExitCode.OK, ExitCode.NODE_DIED):
        return rc
    codes = {p.code for p in problems} | ({ExitCode.NODE_DIED} if rc else set())
    return next((int(c) for c in DEGRADED_PRECEDENCE if c in codes), int(ExitCode.OK))


def warning_lines(command: str, problems: Sequence[Problem], *,
                  said: Iterable[str] = (NODE_DIED,)) -> list[str]:
    """One line per problem, for stderr; ``said``: kinds already told on their own line (the
    launcher says which nodes died as they die)."""
    skip = set(said)
    return [f"duallane {command}: warning: {p.message} (exit code {int(p.code)}, "
            f"{p.code.name})" for p in problems if p.kind not in skip]


def read_run(out: Path) -> tuple[dict[str, Any], list[dict[str, Any]]] | None:
    """The summary and events a run wrote to ``out``; None when it wrote no summary (a run
    stopped before its outputs)."""
    try:
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    try:
        text = (out / "events.jsonl").read_text(encoding="utf-8")
    except OSError:
        text = ""
    events = [json.loads(line) for line in text.splitlines() if line.strip()]
    return summary, events


def conclude(command: str, summary: dict[str, Any], events: Iterable[dict[str, Any]],
             rc: int) -> int:
    """Warn on stderr, one line per problem of the run, and return its exit code."""
    problems = problems_of(summary, events)
    for line in warning_lines(command, problems):
        print(line, file=sys.stderr, flush=True)
    return exit_code(rc, problems)
