"""A run's ``summary.json``: the functions of :data:`SUMMARY_PARTS`, each taking the
:class:`deploy.outputs.files.RunData` and returning some fields (append a function to add
fields), and the writing of a run's outputs from its column sink."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from bus.keys import REL
from deploy.outputs.files import (
    ColumnSink,
    RunData,
    _finite,
    _json_default,
    save_events,
    save_timeseries,
)

RECOVERY_BAND_FRAC = 0.005
"""Speed recovery: Npt back within this fraction of its pre-step value, and staying there."""


def summary_run(d: RunData) -> dict[str, Any]:
    t = d.col(REL.truth, "t")
    return {**dict(d.meta), "frames": 0 if t is None else len(t),
            "simulated_s": 0.0 if t is None or len(t) == 0 else float(t[-1])}


def summary_speed(d: RunData) -> dict[str, Any]:
    t, npt = d.col(REL.truth, "t"), d.col(REL.truth, "values.npt")
    if t is None or npt is None or len(npt) == 0:
        return {}
    return {"npt_peak_rpm": float(np.max(npt)), "npt_min_rpm": float(np.min(npt)),
            "load_steps": load_step_recovery(t, npt, d.events)}


def load_step_recovery(t: np.ndarray, npt: np.ndarray, events: list[dict[str, Any]],
                       band_frac: float = RECOVERY_BAND_FRAC) -> list[dict[str, Any]]:
    """Per load change: the Npt excursion and the time until Npt is back within ``band_frac``
    of its value just before the change (and stays there until the next change or the end);
    ``recovery_s`` is None when it never settles."""
    steps = [e for e in events if e["kind"] == "load_change"]
    out = []
    for i, e in enumerate(steps):
        t0 = float(e["t"])
        t1 = float(steps[i + 1]["t"]) if i + 1 < len(steps) else float(t[-1]) + 1.0
        before = (t < t0) & (t >= t0 - 1.0)
        i0 = int(np.searchsorted(t, t0))
        ref = float(np.mean(npt[before])) if np.any(before) else float(npt[max(i0 - 1, 0)])
        window = (t >= t0) & (t < t1)
        tw, nw = t[window], npt[window]
        if len(nw) == 0:
            continue
        dev = nw - ref
        outside = np.abs(dev) > band_frac * abs(ref)
        if not np.any(outside):
            rec: float | None = 0.0
        elif outside[-1]:
            rec = None
        else:
            last = int(np.nonzero(outside)[0][-1])
            rec = float(tw[last + 1] - t0)
        j = int(np.argmax(np.abs(dev)))
        out.append({"t_s": t0, "frac": e["detail"].get("frac"), "npt_ref_rpm": ref,
                    "peak_deviation_rpm": float(dev[j]),
                    "peak_deviation_pct": float(100.0 * dev[j] / ref) if ref else None,
                    "recovery_s": rec})
    return out


def summary_fuel(d: RunData) -> dict[str, Any]:
    src = d.col(REL.actuator, "source")
    out: dict[str, Any] = {}
    if src is not None:
        names, counts = np.unique(src, return_counts=True)
        out["fuel_source_frames"] = {str(n): int(c) for n, c in zip(names, counts, strict=True)}
    for lane in ("A", "B"):
        lim = d.col(REL.lane_command(lane), "limiter")
        if lim is not None:
            names, counts = np.unique(lim, return_counts=True)
            out.setdefault("limiter_frames", {})[lane] = {
                str(n): int(c) for n, c in zip(names, counts, strict=True)}
    return out


def summary_decel_margin(d: RunData) -> dict[str, Any]:
    """Smallest margin of the applied fuel demand over the lanes' deceleration schedule
    (normal settings, the flame-out side), ``(wf - wf_decel) / wf_decel`` in %, with the
    schedule evaluated on the true Ngg, T0 and P3 of each frame."""
    truth, act = d.ts.get(REL.truth, {}), d.ts.get(REL.actuator, {})
    need = ("values.ngg", "values.t0", "values.p3")
    if not all(c in truth for c in need) or "wf_demand" not in act or len(act["t"]) < 2:
        return {}
    from bus.config import load_dataclass
    from lanes.config import LaneConfig
    from lanes.law import decel_floor

    cfg = load_dataclass(LaneConfig, dict(d.meta.get("lanes", {})), "lanes", prefix="lanes")
    floor = decel_floor(cfg, "normal")
    wf, t_act = act["wf_demand"], act["t"]
    cols = [truth[c] for c in ("values.ngg", "values.p3", "values.t0")]  # decel_floor's order
    if "k" in truth and "k" in act and not np.array_equal(truth["k"], act["k"]):
        # a recording with a gap (a loaded host): compare the frames both keys have
        _, it, ia = np.intersect1d(truth["k"], act["k"], return_indices=True)
        wf, t_act, cols = wf[ia], t_act[ia], [c[it] for c in cols]
        if len(wf) < 2:
            return {}
    wf_dec = np.array([floor(float(n), float(p), float(t)) for n, p, t in zip(
        *cols, strict=True)])
    margin = 100.0 * (wf - wf_dec) / wf_dec
    i = int(np.argmin(margin[1:])) + 1  # frame 0 is the trim, not a lane's command
    return {"decel_margin_min_pct": float(margin[i]), "decel_margin_min_t_s": float(t_act[i])}


def summary_surge(d: RunData) -> dict[str, Any]:
    """The compressor's smallest surge margin (truth) and the run's outcome: ``surged`` when
    the plant reported a ``surge`` event, ``flameout`` after a flame-out, else ``ok``."""
    kinds = {e["kind"] for e in d.events}
    out: dict[str, Any] = {"outcome": "surged" if "surge" in kinds else
                           "flameout" if "flameout" in kinds else "ok"}
    t, sm = d.col(REL.truth, "t"), d.col(REL.truth, "surge_margin_pct")
    if t is not None and sm is not None and len(sm) and sm.dtype != object:
        i = int(np.argmin(sm))
        out["surge_margin_min_pct"] = float(sm[i])
        out["surge_margin_min_t_s"] = float(t[i])
    return out


def summary_faults(d: RunData) -> dict[str, Any]:
    return {"faults": [{"t_s": e["t"], **e["detail"].get("fault", {})}
                       for e in d.events if e["kind"] == "fault_injected"]}


def summary_events(d: RunData) -> dict[str, Any]:
    counts: dict[str, int] = {}
    for e in d.events:
        counts[e["kind"]] = counts.get(e["kind"], 0) + 1
    return {"event_counts": counts}


def summary_fault_timing(d: RunData) -> dict[str, Any]:
    """Per injected fault: onset, crossing, confirmation, isolation, decision, applied
    (``supervisor.timing``); only for runs with a supervisor."""
    if REL.diagnosis not in d.ts:
        return {}
    from supervisor.timing import fault_timing_from_run

    return {"fault_timing": fault_timing_from_run(d.ts, d.events)}


SUMMARY_PARTS: list[Callable[[RunData], dict[str, Any]]] = [
    summary_run, summary_speed, summary_fuel, summary_decel_margin, summary_surge,
    summary_faults,
    summary_events,
    summary_fault_timing]
"""The summary is the union of these functions' dicts, in order."""


def build_summary(d: RunData) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for part in SUMMARY_PARTS:
        out.update(part(d))
    return _finite(out)


def write_outputs(rec: ColumnSink, out_dir: Path, meta: Mapping[str, Any]) -> dict[str, Path]:
    """Write ``timeseries.npz``, ``events.jsonl`` and ``summary.json`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    ts = rec.timeseries()
    paths = {"timeseries": out_dir / "timeseries.npz", "events": out_dir / "events.jsonl",
             "summary": out_dir / "summary.json"}
    save_timeseries(ts, paths["timeseries"])
    save_events(rec.events, paths["events"])
    summary = build_summary(RunData(ts=ts, events=rec.events, meta=meta))
    paths["summary"].write_text(json.dumps(summary, indent=2, default=_json_default) + "\n",
                                encoding="utf-8")
    return paths
