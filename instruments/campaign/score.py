"""Scoring of one campaign case: pure functions on its events, its truth and its case record.

:func:`score_case` takes

- ``events``: the run's ``supervisor/event`` messages as dicts (``k``, ``t``, ``src``,
  ``kind``, ``detail``), in order;
- ``truth``: what the run's ``plant/truth`` and ``plant/actuator`` streams say that the events
  do not (:class:`Truth`, cut from the run's series by :func:`truth_from_series`);
- ``info``: the case record of :meth:`instruments.campaign.generate.Case.info` (fault class,
  each sensor fault with signal, channel, kind, start and size in tau_min*sigma_a and in
  the channel's noise sigma);

and returns one JSON-ready result row. Definitions (docs/campaigns.md "Scoring"):

- a sensor fault is *detected* by the first ``fault_confirmed`` of its signal or
  ``fault_isolated`` of its signal and channel at or after its start; *isolated* by a
  ``fault_isolated`` of its signal and channel; its *class* is right when the first such
  isolation's state is the expected one (bias and scale: hard when the size is at least
  tau_max/tau_min multiples of tau_min*sigma_a, soft from 1 multiple, none below; out of
  range: hard; drift, stuck and noise: not scored);
- a *wrong isolation* is a ``fault_isolated`` after the first fault's start whose signal and
  channel carry no active sensor fault;
- a *false alarm* is an episode (alarm events less than 1 s apart form one) of
  ``fault_confirmed``, ``fault_isolated``, ``crosscheck_unresolved``, ``lane_switched`` or
  ``mode_changed`` before any fault is active; the exposure is that fault-free time;
- the coefficient monitor's truth is ``sensor_bias:<signal>`` while an offset fault (bias,
  drift, scale) acts on both channels of a signal it models, ``both`` when besides a
  component fault (a health change during the run) has started, else ``component`` once any
  health parameter is at least 1 % below new, else ``healthy``: the wear an engine brings to
  the run is its state, not a second fault on top of a bias; the call of a case is the last
  one; ``undetermined`` (fewer steady points than the monitor needs for a call) is neither
  right nor wrong and counted apart; a call other than ``healthy`` or ``undetermined``
  while the truth is healthy is a coefficient false alarm, and a ``sensor_bias`` or ``both``
  call naming a signal that has no such fault at the time is a wrong bias call;
- a *needed switch*: a fault expected hard on the channel of the lane active at its start;
  it is *in time* when ``lane_switched`` follows within the critical time (the supervisor's
  ``critical_time_s``, from its ``supervisor_started`` event);
- the *fuel step at a switch*: the largest frame-to-frame change of the fuel demand in the
  5 frames from the switch, % of full-load fuel flow; the *Npt excursion*: the largest
  deviation of the true power-turbine speed within 5 s of the first fault's start, % of its
  value at the start;
- the *engine limits* of a case: the lowest true surge margin, the longest time the true
  power-turbine speed spent under the load's shed speed, its ``load_shed`` events, and a
  *run-down not shed* when that time reached the shed delay with no ``load_shed``;
- a fault is *masked* when its signal and channel were isolated before it started (states
  latch, so the supervisor cannot report it again).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from bus.signals import LANE_CHANNEL
from instruments.campaign.actuator import actuator_score
from supervisor.coefficients.online import UNDETERMINED

ALARM_KINDS = ("fault_confirmed", "fault_isolated", "crosscheck_unresolved", "lane_switched",
               "mode_changed", "actuator_fault")
EPISODE_GAP_S = 1.0
COMPONENT_LOSS = 0.01
"""Health loss (fraction of new) from which the coefficient monitor's truth is ``component``."""
COEF_SIGNALS = ("p3", "texh", "wf", "ngg")
"""The signals the coefficient monitor models (supervisor/coefficients/online.py)."""
OFFSET_KINDS = ("bias", "drift", "scale")
WINDOW_NPT_S = 5.0
SWITCH_FRAMES = 5
DEFAULT_CRITICAL_S = 0.1


@dataclass(frozen=True, slots=True)
class Truth:
    """What the plant's truth and actuator streams tell the scorer about one run: only the
    windows the scoring reads (:func:`truth_from_series` cuts them from the whole run)."""

    duration_s: float
    dt_s: float
    t_component: float | None = None  # first time a health parameter is >= 1 % below new
    npt: Sequence[float] = ()  # true power-turbine speed [rpm] from frame npt_k0 on
    npt_k0: int = 0
    wf_windows: dict[int, Sequence[float]] = field(default_factory=dict)
    """Per lane-switch frame k, the fuel demand [kg/s] of frames k-1 .. k+SWITCH_FRAMES."""
    wf_full_kgps: float = 1.0
    surge_margin_min_pct: float | None = None
    """Lowest true compressor surge margin of the run [%] (plant/truth), None without one."""
    npt_below_shed_s: float = 0.0
    """Longest stretch the true power-turbine speed spent under the load's shed speed [s]."""
    shed_delay_s: float = 2.0
    """The load's under-frequency delay [s]: a stretch this long under the shed speed is a
    run-down the protection must answer (``load_shed``)."""


def longest_below(values: Sequence[float], level: float, dt_s: float) -> float:
    """Longest run of consecutive samples strictly below ``level``, in seconds."""
    best = run = 0
    for v in values:
        run = run + 1 if v < level else 0
        best = max(best, run)
    return round(best * dt_s, 6)


def truth_from_series(duration_s: float, dt_s: float, t_component: float | None,
                      npt: Sequence[float], wf_demand: Sequence[float], wf_full_kgps: float,
                      events: Sequence[dict[str, Any]], t_first: float, *,
                      surge_margin_min_pct: float | None = None, shed_rpm: float = 0.0,
                      shed_delay_s: float = 2.0) -> Truth:
    """The :class:`Truth` of a run from its whole Npt and fuel-demand series (one per frame);
    ``shed_rpm``: the load's shed speed (0: none), for :attr:`Truth.npt_below_shed_s`."""
    windows = {}
    for e in events:
        if e["kind"] == "lane_switched":
            k = int(e["k"])
            windows[k] = list(wf_demand[max(k - 1, 0):k + 1 + SWITCH_FRAMES])
    k0 = round(t_first / dt_s) if math.isfinite(t_first) else len(npt)
    return Truth(duration_s=duration_s, dt_s=dt_s, t_component=t_component,
                 npt=list(npt[k0:k0 + round(WINDOW_NPT_S / dt_s) + 1]), npt_k0=k0,
                 wf_windows=windows, wf_full_kgps=wf_full_kgps,
                 surge_margin_min_pct=surge_margin_min_pct,
                 npt_below_shed_s=longest_below(npt, shed_rpm, dt_s),
                 shed_delay_s=shed_delay_s)


def truth_from_json(d: dict[str, Any]) -> Truth:
    """A :class:`Truth` read back from a results row (JSON turns frame keys into strings)."""
    return Truth(**{**d, "wf_windows": {int(k): v for k, v in d["wf_windows"].items()}})


def first_fault_s(info: dict[str, Any]) -> float:
    """Start of the case's first fault (sensor or component), inf without any."""
    act = info.get("actuator")
    return min([float(f["start_s"]) for f in info.get("faults", ())]
               + [float(info.get("t_component_fault", math.inf)),
                  float(act["start_s"]) if act else math.inf])


def expected_class(fault: dict[str, Any], tau_ratio: dict[str, float]) -> str | None:
    """``hard``/``soft`` for faults whose class is defined by their size, else None."""
    kind = fault["kind"]
    if kind == "out_of_range":
        return "hard"
    size = fault.get("size_tau")
    if kind in ("bias", "scale") and size is not None and size >= 1.0:
        return "hard" if size >= tau_ratio[fault["signal"]] else "soft"
    return None  # below tau_min (not expected to be seen) or not defined by size


def size_band(size_tau: float | None, edges: Sequence[float]) -> str:
    """The size band label of a fault size in multiples of tau_min*sigma_a (or, with the
    sigma edges, of the channel's sigma)."""
    if size_tau is None:
        return "n/a"
    lo = 0.0
    for e in edges:
        if size_tau < e:
            return f"{lo:g}-{e:g}"
        lo = e
    return f">={lo:g}"


def _of(events: Sequence[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [e for e in events if e["kind"] == kind]


def _episodes(times: Sequence[float]) -> int:
    n, last = 0, -math.inf
    for t in sorted(times):
        if t - last >= EPISODE_GAP_S:
            n += 1
        last = t
    return n


def active_lane_at(events: Sequence[dict[str, Any]], t: float, initial: str = "A") -> str:
    """The active lane just before ``t``, from the ``lane_switched`` events."""
    lane = initial
    for e in _of(events, "lane_switched"):
        if e["t"] < t:
            lane = e["detail"]["to"]
    return lane


def common_biases(t: float, faults: Sequence[dict[str, Any]]) -> list[str]:
    """Modelled signals with an offset fault on both channels at ``t``."""
    both: dict[str, set[int]] = {}
    for f in faults:
        if f["kind"] in OFFSET_KINDS and f["signal"] in COEF_SIGNALS and f["start_s"] <= t:
            both.setdefault(f["signal"], set()).add(int(f["channel"]))
    return sorted(s for s, ch in both.items() if ch == {1, 2})


def coefficient_truth(t: float, faults: Sequence[dict[str, Any]],
                      t_component: float | None,
                      t_component_fault: float | None = None) -> str:
    """The coefficient monitor's expected call at ``t`` (see the module docstring)."""
    biased = common_biases(t, faults)
    if biased:
        new_fault = t_component_fault is not None and t >= t_component_fault
        return "both" if new_fault else f"sensor_bias:{biased[0]}"
    if t_component is not None and t >= t_component:
        return "component"
    return "healthy"


def _wrong_bias_call(e: dict[str, Any], faults: Sequence[dict[str, Any]]) -> bool:
    """A ``sensor_bias``/``both`` call whose signal has no offset fault on both channels."""
    call = str(e["detail"].get("call", ""))
    if not (call.startswith("sensor_bias") or call == "both"):
        return False
    return e["detail"].get("signal") not in common_biases(e["t"], faults)


def score_case(events: Sequence[dict[str, Any]], truth: Truth,
               info: dict[str, Any]) -> dict[str, Any]:
    """One result row for a case (see the module docstring for the definitions)."""
    faults = list(info.get("faults", ()))
    tau_ratio = info.get("tau_ratio", {})
    edges = info.get("band_edges_tau", (1.0, 2.0, 5.0, 20.0))
    edges_sigma = info.get("band_edges_sigma", (1.5, 2.0, 3.0, 5.0, 10.0))
    sup = [e for e in events if e.get("src", "supervisor") == "supervisor"]
    started = _of(sup, "supervisor_started")
    critical = float(started[0]["detail"].get("critical_time_s", DEFAULT_CRITICAL_S)
                     if started else DEFAULT_CRITICAL_S)
    decisions = _of(sup, "decision")
    initial_lane = decisions[0]["detail"].get("active_lane", "A") if decisions else "A"
    t_first = first_fault_s(info)
    t_free = min(t_first, truth.duration_s)

    isolations = _of(sup, "fault_isolated")
    confirmations = _of(sup, "fault_confirmed")
    rows = []
    for f in faults:
        s, ch, t0 = f["signal"], int(f["channel"]), float(f["start_s"])
        iso = [e for e in isolations if e["t"] >= t0 and e["detail"]["signal"] == s
               and int(e["detail"]["channel"]) == ch]
        conf = [e for e in confirmations if e["t"] >= t0 and e["detail"]["signal"] == s]
        det_t = min([e["t"] for e in iso[:1] + conf[:1]], default=None)
        exp = expected_class(f, tau_ratio)
        got = iso[0]["detail"]["state"] if iso else None
        # Isolations latch: a channel declared faulty before the fault cannot report it again.
        masked = any(e["t"] < t0 and e["detail"]["signal"] == s
                     and int(e["detail"]["channel"]) == ch for e in isolations)
        row: dict[str, Any] = {
            "signal": s, "channel": ch, "kind": f["kind"], "start_s": t0, "masked": masked,
            "size_tau": f.get("size_tau"), "band": size_band(f.get("size_tau"), edges),
            "size_sigma": f.get("size_sigma"),
            "drift_ramp_s": info.get("drift_ramp_s") if f["kind"] == "drift" else None,
            "band_sigma": size_band(f.get("size_sigma"), edges_sigma),
            "expected_class": exp, "detected": det_t is not None,
            "isolated": bool(iso), "isolated_class": got,
            "class_ok": None if exp is None or got is None else got == exp,
            "detection_latency_s": None if det_t is None else round(det_t - t0, 4),
            "isolation_latency_s": round(iso[0]["t"] - t0, 4) if iso else None,
        }
        lane = active_lane_at(sup, t0, initial_lane)
        # A switch is needed only to a lane whose own channel has no hard fault declared
        # yet (with both lanes' channels faulty, each takes the signal from the other).
        other = 3 - LANE_CHANNEL[lane]
        other_ok = not any(e["t"] < t0 and e["detail"].get("state") == "hard"
                           and int(e["detail"]["channel"]) == other for e in isolations)
        if exp == "hard" and LANE_CHANNEL[lane] == ch and other_ok:
            sw = [e for e in _of(sup, "lane_switched") if e["t"] >= t0
                  and e["detail"].get("frm") == lane]
            lat = round(sw[0]["t"] - t0, 4) if sw else None
            row.update(switch_needed=True, switch_latency_s=lat,
                       switch_in_time=lat is not None and lat <= critical + 1e-9)
        else:
            row.update(switch_needed=False, switch_latency_s=None, switch_in_time=None)
        rows.append(row)

    faulty = {(f["signal"], int(f["channel"])): float(f["start_s"]) for f in faults}
    wrong = [e for e in isolations if e["t"] >= t_first
             and not (faulty.get((e["detail"]["signal"], int(e["detail"]["channel"])),
                                 math.inf) <= e["t"])]
    alarms = [e["t"] for e in sup if e["kind"] in ALARM_KINDS and e["t"] < t_free]

    calls = _of(sup, "coefficient_call")
    t_cf = info.get("t_component_fault")
    coef_fa = [e for e in calls if e["detail"].get("call") not in ("healthy", UNDETERMINED)
               and coefficient_truth(e["t"], faults, truth.t_component, t_cf) == "healthy"]
    coef_exposure = _healthy_time(faults, truth)
    coef_call = calls[-1]["detail"].get("call", UNDETERMINED) if calls else UNDETERMINED
    coef_expected = coefficient_truth(truth.duration_s, faults, truth.t_component, t_cf)

    component = _component_score(sup, info, faults)
    fuel_steps = [_fuel_step(truth, e["k"]) for e in _of(sup, "lane_switched")]
    fuel_steps = [x for x in fuel_steps if x is not None]
    return {
        "name": info.get("name", ""),
        "index": info.get("index", -1),
        "fault_class": info.get("fault_class", ""),
        "duration_s": truth.duration_s,
        "faults": rows,
        "detected": all(r["detected"] for r in rows) if rows else None,
        "isolated": all(r["isolated"] for r in rows) if rows else None,
        "wrong_isolations": len(wrong),
        "wrong": sorted({f"{e['detail']['signal']}/{e['detail']['channel']}" for e in wrong}),
        "false_alarms": _episodes(alarms),
        "fault_free_s": round(t_free, 6),
        "first_isolation": _label(isolations[0]) if isolations else "none",
        "first_isolation_after_fault": next(
            (_label(e) for e in isolations if e["t"] >= t_first), "none"),
        "coef_call": coef_call,
        "coef_expected": coef_expected,
        "coef_ok": coef_call == coef_expected,
        "coef_false_alarms": len(coef_fa),
        "coef_wrong_bias_calls": sum(_wrong_bias_call(e, faults) for e in calls),
        "coef_healthy_s": round(coef_exposure, 6),
        "lane_switches": len(_of(sup, "lane_switched")),
        "surge_events": len(_of(events, "surge")),  # the plant's, docs/engine.md "Surge line"
        "surge_margin_min_pct": truth.surge_margin_min_pct,
        "npt_below_shed_s": truth.npt_below_shed_s,
        "load_sheds": len(_of(events, "load_shed")),
        # Under the shed speed for the protection's delay and nothing shed: a run-down.
        "rundown_unshed": (truth.npt_below_shed_s >= truth.shed_delay_s - 1e-9
                           and not _of(events, "load_shed")),
        "fuel_step_pct": max(fuel_steps) if fuel_steps else None,
        "npt_excursion_pct": _npt_excursion(truth, t_first),
        "critical_time_s": critical,
        **component,
        **actuator_score(sup, info),
    }


STEP_KINDS = ("step", "pair", "fod")
"""Abrupt component faults: the call is due within :data:`COMPONENT_STEP_S` of the step
(when its largest loss is at least :data:`COMPONENT_TIMED_PCT`); a ramp's within
:data:`COMPONENT_RAMP_S` of its end."""
COMPONENT_STEP_S = 5.0
COMPONENT_RAMP_S = 15.0
COMPONENT_TIMED_PCT = 1.5


def _component_score(sup: Sequence[dict[str, Any]], info: dict[str, Any],
                     faults: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A component fault's scores (docs/campaigns.md "Component faults"): the sensor
    declarations, lane switches and conservative-mode entries it caused (from its onset to
    the first sensor fault, if any), the first ``component_fault`` call, its module against
    the truth, and its latency."""
    comp = info.get("component")
    if not comp:
        return {}
    t_cf = float(info["t_component_fault"])
    t_sensor = min((float(f["start_s"]) for f in faults), default=math.inf)

    def during(kinds: Sequence[str]) -> list[dict[str, Any]]:
        return [e for e in sup if e["kind"] in kinds and t_cf <= e["t"] < t_sensor]

    decl = during(("fault_confirmed", "fault_isolated"))
    modes = [e for e in during(("mode_changed",)) if e["detail"].get("to") == "conservative"]
    calls = [e for e in _of(sup, "component_fault") if e["t"] >= t_cf
             and not e["detail"].get("revised")]
    first = calls[0] if calls else None
    kind = comp.get("kind", "step")
    due_from = float(comp.get("t_end", t_cf))
    limit = COMPONENT_STEP_S if kind in STEP_KINDS else COMPONENT_RAMP_S
    losses = comp.get("losses_pct") or {"": 0.0}
    timed = kind not in STEP_KINDS or max(losses.values()) >= COMPONENT_TIMED_PCT
    latency = None if first is None else round(first["t"] - due_from, 4)
    module = None if first is None else first["detail"].get("module")
    return {
        "component_kind": kind,
        "component_expected": comp.get("module"),
        "component_call": module,
        "component_ok": module is not None and module == comp.get("module"),
        "component_latency_s": latency,
        "component_timed": timed,
        "component_in_time": (None if not timed else
                              latency is not None and latency <= limit + 1e-9),
        "component_sensor_declarations": len(decl),
        "component_declared": sorted({str(e["detail"]["signal"]) for e in decl}),
        "component_switches": len(during(("lane_switched",))),
        "component_conservative": len(modes),
    }


def _label(e: dict[str, Any]) -> str:
    return f"{e['detail']['signal']}/{e['detail']['channel']}"


def _healthy_time(faults: Sequence[dict[str, Any]], truth: Truth) -> float:
    """Time from the start during which the coefficient monitor's truth is ``healthy``."""
    ends = [truth.duration_s]
    if truth.t_component is not None:
        ends.append(truth.t_component)
    for s in COEF_SIGNALS:
        starts = [min((float(f["start_s"]) for f in faults if f["signal"] == s
                       and int(f["channel"]) == ch and f["kind"] in OFFSET_KINDS),
                      default=math.inf) for ch in (1, 2)]
        ends.append(max(starts))  # a bias on both channels from the later of the two
    return max(0.0, min(ends))


def _fuel_step(truth: Truth, k: int) -> float | None:
    w = truth.wf_windows.get(k, ())
    if len(w) < 2:
        return None
    step = max(abs(w[j] - w[j - 1]) for j in range(1, len(w)))
    return round(100.0 * step / truth.wf_full_kgps, 4)


def _npt_excursion(truth: Truth, t0: float) -> float | None:
    if not truth.npt or not math.isfinite(t0) or round(t0 / truth.dt_s) != truth.npt_k0:
        return None
    ref = truth.npt[0]
    return round(100.0 * max(abs(x - ref) for x in truth.npt) / ref, 4)


TIMING = ("sim_s", "wall_s", "cpu_s", "worker_pid")


def score_row(row: dict[str, Any]) -> dict[str, Any]:
    """The scored row of a results line (:mod:`instruments.campaign.execute`); errors pass
    through."""
    timing = {k: row[k] for k in TIMING if k in row}
    if "error" in row:
        return {k: row[k] for k in ("name", "index", "fault_class", "error")} | timing
    return score_case(row["events"], truth_from_json(row["truth"]), row["info"]) | timing
