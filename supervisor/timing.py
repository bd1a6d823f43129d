"""The fault timing chain of a run, from its message stream (for summary.json).

``fault_timing(stream)`` is a pure function over the ``(key, message)`` pairs of a run (any
mode: docs/architecture.md "A run's output"). For every injected sensor fault it reports, as
frames and as seconds after onset:

1. ``onset``: the plant's ``fault_injected`` event (or the fault's first appearance in
   ``plant/truth``);
2. ``first_crossing``: first frame whose published residuals cross a threshold for that
   signal (cross-check over its threshold, or the faulty channel's analytical residual over
   tau_min; thresholds from the supervisor's ``supervisor_started`` event);
3. ``confirmed``: the supervisor's ``fault_confirmed`` event for the signal;
4. ``isolated``: the first ``fault_isolated`` event on one of the fault's channels (all
   isolations of the signal are listed);
5. ``decision``: the first assignment with a higher epoch at or after the isolation;
6. ``applied``: the first ``plant/actuator`` frame applying the new lane's command (if the
   decision switched lanes), else a command issued under the new epoch;

and whether onset-to-applied fits the critical time (hard faults; default 100 ms). Lane faults
get the same chain from the ``lane_fault`` event on.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from bus.keys import REL
from bus.messages import Actuator, Assignment, Diagnosis, Event, Truth

DEFAULT_CRITICAL_TIME_S = 0.1
DEFAULT_FRAME_RATE_HZ = 100.0


def _fault_of(detail: dict[str, Any]) -> dict[str, Any]:
    inner = detail.get("fault")
    return inner if isinstance(inner, dict) else detail


def _channels(fault: dict[str, Any]) -> tuple[int, ...]:
    ch = str(fault.get("channel", "both"))
    return (1, 2) if ch not in ("1", "2") else (int(ch),)


def _same_fault(a: dict[str, Any], b: dict[str, Any]) -> bool:
    keys = ("signal", "kind", "channel", "start_s")
    return all(str(a.get(k)) == str(b.get(k)) for k in keys)


@dataclass(frozen=True, slots=True)
class _Diag:
    k: int
    r_cc: dict[str, float]
    r_a: dict[str, tuple[float, float]]


@dataclass(frozen=True, slots=True)
class _Assign:
    k: int
    epoch: int
    active_lane: str
    mode: str


@dataclass(frozen=True, slots=True)
class _Act:
    k: int
    epoch: int
    lane: str
    t_wall: float


@dataclass(frozen=True, slots=True)
class _Ev:
    k: int
    t_wall: float
    src: str
    kind: str
    detail: dict[str, Any]


def fault_timing(stream: Iterable[tuple[str, Any]], critical_time_s: float | None = None,
                 frame_rate_hz: float | None = None) -> dict[str, Any]:
    """Timing chain of every injected sensor fault and lane fault; see the module docstring.

    Returns ``{"frame_rate_hz", "critical_time_s", "faults": [...], "lane_faults": [...]}``.
    """
    diags: list[_Diag] = []
    assigns: list[_Assign] = []
    acts: list[_Act] = []
    events: list[_Ev] = []
    truth_faults: list[tuple[int, float, dict[str, Any]]] = []
    for _key, msg in stream:
        if isinstance(msg, Diagnosis):
            diags.append(_Diag(msg.k, msg.r_cc, msg.r_a))
        elif isinstance(msg, Assignment):
            assigns.append(_Assign(msg.k, msg.epoch, msg.active_lane, msg.mode))
        elif isinstance(msg, Actuator):
            acts.append(_Act(msg.k, msg.epoch, msg.lane, msg.t_wall))
        elif isinstance(msg, Event):
            events.append(_Ev(msg.k, msg.t_wall, msg.src, msg.kind, dict(msg.detail)))
        elif isinstance(msg, Truth):
            truth_faults += [(msg.k, msg.t_wall, f) for f in msg.faults if isinstance(f, dict)]
    return _timing(diags, assigns, acts, events, truth_faults, critical_time_s, frame_rate_hz)


def fault_timing_from_run(ts: Mapping[str, Mapping[str, Any]], events: Iterable[Mapping[str, Any]],
                          critical_time_s: float | None = None,
                          frame_rate_hz: float | None = None) -> dict[str, Any]:
    """The same chain from a run's flattened time series (key -> column -> array, keys
    relative to the prefix, as in ``timeseries.npz``) and its event dicts."""
    from bus.signals import SIGNALS

    diags: list[_Diag] = []
    d = ts.get(REL.diagnosis, {})
    if "k" in d:
        cols = {s: (d.get(f"r_cc.{s}"), d.get(f"r_a.{s}.0"), d.get(f"r_a.{s}.1"))
                for s in SIGNALS}
        for i, k in enumerate(d["k"]):
            r_cc = {s: float(c[0][i]) for s, c in cols.items() if c[0] is not None}
            r_a = {s: (float(c[1][i]), float(c[2][i])) for s, c in cols.items()
                   if c[1] is not None and c[2] is not None}
            diags.append(_Diag(int(k), r_cc, r_a))
    a = ts.get(REL.assignment, {})
    assigns = [_Assign(int(k), int(e), str(lane), str(mode)) for k, e, lane, mode in zip(
        a.get("k", ()), a.get("epoch", ()), a.get("active_lane", ()), a.get("mode", ()),
        strict=False)]
    x = ts.get(REL.actuator, {})
    acts = [_Act(int(k), int(e), str(lane), float(tw)) for k, e, lane, tw in zip(
        x.get("k", ()), x.get("epoch", ()), x.get("lane", ()), x.get("t_wall", ()),
        strict=False)]
    evs = [_Ev(int(e["k"]), float(e.get("t_wall") or 0.0), str(e.get("src", "")),
               str(e.get("kind", "")), dict(e.get("detail") or {})) for e in events]
    return _timing(diags, assigns, acts, evs, [], critical_time_s, frame_rate_hz)


def _timing(diags: list[_Diag], assigns: list[_Assign], acts: list[_Act], events: list[_Ev],
            truth_faults: list[tuple[int, float, dict[str, Any]]],
            critical_time_s: float | None, frame_rate_hz: float | None) -> dict[str, Any]:
    injected: list[tuple[int, float, dict[str, Any]]] = []  # (k, t_wall, fault)
    sup_events: list[_Ev] = []
    thresholds: dict[str, dict[str, float]] = {}
    rate, crit = frame_rate_hz, critical_time_s
    for ev in events:
        if ev.kind == "fault_injected":
            f = _fault_of(ev.detail)
            if "signal" in f:
                injected.append((ev.k, ev.t_wall, f))
        elif ev.src == "supervisor":
            sup_events.append(ev)
            if ev.kind == "supervisor_started":
                thresholds = dict(ev.detail.get("thresholds", {}))
                rate = rate or ev.detail.get("frame_rate_hz")
                crit = crit or ev.detail.get("critical_time_s")
    for k, tw, f in truth_faults:  # faults seen only in plant/truth
        if "signal" in f and not any(_same_fault(f, g) for *_, g in injected):
            injected.append((k, tw, f))
    rate = float(rate or DEFAULT_FRAME_RATE_HZ)
    crit = float(crit or DEFAULT_CRITICAL_TIME_S)
    injected.sort(key=lambda x: x[0])
    faults = [_chain(k, tw, f, diags, assigns, acts, sup_events, thresholds, rate, crit)
              for k, tw, f in injected]
    lane_faults = [_lane_chain(e, assigns, acts, rate) for e in sup_events
                   if e.kind == "lane_fault"]
    return {"frame_rate_hz": rate, "critical_time_s": crit, "faults": faults,
            "lane_faults": lane_faults}


def _first(items: Iterable[Any]) -> Any:
    return next(iter(items), None)


def _decision_and_applied(k_from: int, assignments: list[_Assign], actuators: list[_Act]
                          ) -> tuple[_Assign | None, _Act | None, str]:
    before = _first(a for a in reversed(assignments) if a.k < k_from)
    e0 = before.epoch if before is not None else 0
    lane0 = before.active_lane if before is not None else ""
    dec = _first(a for a in assignments if a.k >= k_from and a.epoch > e0)
    if dec is None:
        return None, None, ""
    switched = dec.active_lane if dec.active_lane != lane0 and lane0 else ""
    # A switch is applied with the new lane's first command (computed as standby, under the
    # previous epoch); any other decision once a command issued under the new epoch is in.
    app = _first(x for x in actuators if x.k > dec.k and (
        x.lane == switched if switched else x.epoch >= dec.epoch))
    return dec, app, switched


def _chain(k0: int, tw0: float, fault: dict[str, Any], diagnoses: list[_Diag],
           assignments: list[_Assign], actuators: list[_Act], sup_events: list[_Ev],
           thresholds: dict[str, dict[str, float]], rate: float, crit: float) -> dict[str, Any]:
    sig = str(fault.get("signal"))
    chans = _channels(fault)
    th = thresholds.get(sig)
    cross = None
    if th is not None:
        cross = _first(d for d in diagnoses if d.k >= k0 and (
            d.r_cc.get(sig, 0.0) > th["cc_threshold"] or any(
                d.r_a.get(sig, (0.0, 0.0))[c - 1] > th["tau_min"] for c in chans)))
    conf = _first(e for e in sup_events if e.kind == "fault_confirmed" and e.k >= k0
                  and e.detail.get("signal") == sig)
    isolations = [e for e in sup_events if e.kind == "fault_isolated" and e.k >= k0
                  and e.detail.get("signal") == sig]
    iso = _first(e for e in isolations if e.detail.get("channel") in chans)
    out: dict[str, Any] = {
        "signal": sig, "channel": fault.get("channel", "both"), "kind": fault.get("kind"),
        "fault": fault, "onset_k": k0,
        "first_crossing_k": cross.k if cross else None,
        "confirmed_k": conf.k if conf else None,
        "isolated_k": iso.k if iso else None,
        "isolated_channel": iso.detail.get("channel") if iso else None,
        "isolated_state": iso.detail.get("state") if iso else None,
        "isolations": [{"k": e.k, "channel": e.detail.get("channel"),
                        "state": e.detail.get("state"), "reason": e.detail.get("reason")}
                       for e in isolations],
        "decision_k": None, "decision_epoch": None, "switched_to": "", "applied_k": None,
    }
    if iso is not None:
        dec, app, switched = _decision_and_applied(iso.k, assignments, actuators)
        if dec is not None:
            out.update(decision_k=dec.k, decision_epoch=dec.epoch, switched_to=switched,
                       decision_mode=dec.mode)
        if app is not None:
            out["applied_k"] = app.k
            out["applied_wall_s"] = app.t_wall - tw0 if tw0 and app.t_wall else None
    for name in ("first_crossing", "confirmed", "isolated", "decision", "applied"):
        k = out[f"{name}_k"]
        out[f"{name}_s"] = None if k is None else (k - k0) / rate
    hard = out["isolated_state"] == "hard"
    out["critical_time_s"] = crit
    out["fits_critical_time"] = (out["applied_s"] is not None and
                                 out["applied_s"] <= crit + 1e-9) if hard else None
    return out


def _lane_chain(e: _Ev, assignments: list[_Assign], actuators: list[_Act],
                rate: float) -> dict[str, Any]:
    dec, app, switched = _decision_and_applied(e.k, assignments, actuators)
    out: dict[str, Any] = {"lane": e.detail.get("lane"), "fault": e.detail.get("fault"),
                           "detail": e.detail.get("detail"), "detected_k": e.k,
                           "switched_to": switched,
                           "decision_k": dec.k if dec else None,
                           "applied_k": app.k if app else None}
    out["applied_s"] = None if app is None else (app.k - e.k) / rate
    return out


def summary_lines(timing: dict[str, Any]) -> list[str]:
    """A few human-readable lines for the run summary printout."""
    lines = []
    for f in timing["faults"]:
        def ms(x: float | None) -> str:
            return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else \
                f"{1000 * x:.0f} ms"
        lines.append(
            f"{f['signal']}/{f['channel']} {f['kind']} @k={f['onset_k']}: crossing "
            f"{ms(f['first_crossing_s'])}, confirmed {ms(f['confirmed_s'])}, isolated "
            f"{ms(f['isolated_s'])} ({f['isolated_state'] or '-'}), decision "
            f"{ms(f['decision_s'])}, applied {ms(f['applied_s'])}"
            + ("" if f["fits_critical_time"] is None else
               f", within {1000 * f['critical_time_s']:.0f} ms: "
               f"{'yes' if f['fits_critical_time'] else 'NO'}"))
    for lf in timing["lane_faults"]:
        lines.append(f"lane {lf['lane']} {lf['fault']} @k={lf['detected_k']}: switched to "
                     f"{lf['switched_to'] or '-'}, applied k={lf['applied_k']}")
    return lines
