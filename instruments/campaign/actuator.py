"""The ``actuator`` fault class of a campaign: its faults, its scores, its report section.

One actuator fault per case (plant/actuator.py), drawn from ``actuator_kinds``:

- ``driver_open`` on lane A (the active lane at the start: a switch is due within the
  critical time) or lane B (the standby: found, no switch);
- ``lvdt_bias`` (``lvdt_bias_pct``, either sign) or ``lvdt_drift`` (``lvdt_drift_pct_s``) on
  channel 1 or 2;
- ``stuck``, ``sluggish`` (``sluggish_factor``), ``flow_loss`` (``flow_factor``); a stuck or
  sluggish valve is followed by a load move (``load_move_frac`` after ``load_delay_s``), as
  a stuck sensor is: it shows when the demand moves.

The expected class of the first ``actuator_fault`` event: ``driver_A``/``driver_B``,
``lvdt_1``/``lvdt_2``, ``valve`` (stuck, sluggish), ``flow`` (flow loss). Only a driver open
on the active lane is cured by switching lanes; any switch for another fault is counted.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from plant.actuator import ACTUATOR_FAULT_KINDS as ACTUATOR_KINDS


def _u(rng: np.random.Generator, r: Sequence[float]) -> float:
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def actuator_fault(fc: Any, t_f: float, rng: np.random.Generator
                   ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The scenario entry of one actuator fault and its truth record."""
    kinds = fc.actuator_kinds
    kind = kinds[int(rng.integers(len(kinds)))]
    f: dict[str, Any] = {"kind": kind, "start_s": t_f}
    if kind == "driver_open":
        f["lane"] = "A" if rng.random() < 0.5 else "B"
        expected = f"driver_{f['lane']}"
    elif kind in ("lvdt_bias", "lvdt_drift"):
        f["channel"] = int(rng.integers(1, 3))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        size = _u(rng, fc.lvdt_bias_pct if kind == "lvdt_bias" else fc.lvdt_drift_pct_s)
        f["value_pct"] = round(sign * size, 4)
        expected = f"lvdt_{f['channel']}"
    elif kind == "sluggish":
        f["factor"] = round(_u(rng, fc.sluggish_factor), 3)
        expected = "valve"
    elif kind == "flow_loss":
        f["factor"] = round(_u(rng, fc.flow_factor), 4)
        expected = "flow"
    else:
        expected = "valve"
    truth = {"kind": kind, "expected": expected, "start_s": t_f,
             "switch_cures": kind == "driver_open" and f.get("lane") == "A"}
    return f, truth


def label(detail: dict[str, Any]) -> str:
    """The class label of an ``actuator_fault`` event's detail."""
    cls = str(detail.get("class", ""))
    if cls == "driver":
        return f"driver_{detail.get('lane')}"
    if cls == "lvdt":
        return f"lvdt_{detail.get('channel')}"
    return cls


def actuator_score(sup: Sequence[dict[str, Any]], info: dict[str, Any]) -> dict[str, Any]:
    """A case's actuator scores: the first ``actuator_fault`` at or after the fault, its
    class against the truth, its latency, the switches after the fault (needed ones in
    time); every case: the actuator alarms before any fault (false alarms)."""
    act = info.get("actuator")
    t_first = min([float(f["start_s"]) for f in info.get("faults", ())]
                  + [float(info.get("t_component_fault", math.inf)),
                     float(act["start_s"]) if act else math.inf])
    alarms = [e for e in sup if e["kind"] == "actuator_fault"]
    out: dict[str, Any] = {"actuator_false_alarms": sum(e["t"] < t_first for e in alarms)}
    if not act:
        return out
    t0 = float(act["start_s"])
    found = [e for e in alarms if e["t"] >= t0]
    first = found[0] if found else None
    critical = next((float(e["detail"].get("critical_time_s", 0.1)) for e in sup
                     if e["kind"] == "supervisor_started"), 0.1)
    switches = [e for e in sup if e["kind"] == "lane_switched" and e["t"] >= t0]
    lat = None if first is None else round(first["t"] - t0, 4)
    sw_lat = round(switches[0]["t"] - t0, 4) if switches else None
    cures = bool(act.get("switch_cures"))
    return {**out,
            "actuator_kind": act["kind"], "actuator_expected": act["expected"],
            "actuator_call": None if first is None else label(first["detail"]),
            "actuator_detected": first is not None,
            "actuator_ok": first is not None and label(first["detail"]) == act["expected"],
            "actuator_latency_s": lat,
            "actuator_switches": len(switches),
            "actuator_switch_needed": cures,
            "actuator_switch_in_time": (None if not cures else sw_lat is not None
                                        and sw_lat <= critical + 1e-9),
            "actuator_switch_latency_s": sw_lat if cures else None}


def _pct(values: Sequence[float | None]) -> dict[str, float | None]:
    v = [x for x in values if x is not None]
    if not v:
        return {"p50": None, "max": None}
    return {"p50": float(np.median(v)), "max": float(max(v))}


def actuator_summary(rows: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The campaign's actuator figures; None when no case scored actuator faults."""
    scored = [r for r in rows if "actuator_false_alarms" in r]
    cases = [r for r in scored if r.get("actuator_kind")]
    if not cases:
        return None
    free = [r for r in scored if r.get("fault_class") == "fault_free"]
    needed = [r for r in cases if r["actuator_switch_needed"]]
    not_cured = [r for r in cases if not r["actuator_switch_needed"]]
    labels = sorted({r["actuator_expected"] for r in cases}
                    | {r["actuator_call"] or "none" for r in cases})
    confusion = {e: {c: sum(1 for r in cases if r["actuator_expected"] == e
                            and (r["actuator_call"] or "none") == c) for c in labels}
                 for e in sorted({r["actuator_expected"] for r in cases})}
    by_kind = {}
    for kind in ACTUATOR_KINDS:
        rs = [r for r in cases if r["actuator_kind"] == kind]
        if rs:
            by_kind[kind] = {"cases": len(rs), "detected": sum(r["actuator_detected"] for r in rs),
                             "class_ok": sum(r["actuator_ok"] for r in rs),
                             "switches": sum(r["actuator_switches"] for r in rs),
                             "latency_s": _pct([r["actuator_latency_s"] for r in rs])}
    return {
        "cases": len(cases), "detected": sum(r["actuator_detected"] for r in cases),
        "class_ok": sum(r["actuator_ok"] for r in cases),
        "switch_needed": len(needed),
        "switch_in_time": sum(bool(r["actuator_switch_in_time"]) for r in needed),
        "switch_latency_s": _pct([r["actuator_switch_latency_s"] for r in needed]),
        "not_curable": len(not_cured),
        "switches_not_curable": sum(r["actuator_switches"] for r in not_cured),
        "cases_switched_not_curable": [r["name"] for r in not_cured if r["actuator_switches"]],
        "fault_free_cases": len(free),
        "fault_free_alarms": sum(r.get("false_alarms", 0) for r in free),
        "fault_free_actuator_alarms": sum(r["actuator_false_alarms"] for r in free),
        "false_actuator_alarms": sum(r["actuator_false_alarms"] for r in scored),
        "missed": [r["name"] for r in cases if not r["actuator_detected"]],
        "wrong_class": [r["name"] for r in cases
                        if r["actuator_detected"] and not r["actuator_ok"]],
        "by_kind": by_kind, "confusion": confusion, "labels": labels,
    }


def actuator_lines(a: dict[str, Any] | None) -> list[str]:
    """The report's section on actuator faults (none without actuator cases)."""
    if not a:
        return []

    def frac(n: int, of: int) -> str:
        return f"{n} / {of}" + (f" ({100.0 * n / of:.1f} %)" if of else "")

    def f(x: float | None) -> str:
        return "-" if x is None else f"{x:.3g}"

    lines = [
        "", "## Actuator faults", "",
        "| what | value |", "| --- | --- |",
        f"| actuator faults detected (`actuator_fault`) | {frac(a['detected'], a['cases'])} |",
        f"| right class (driver of lane X, LVDT channel, valve, flow) | "
        f"{frac(a['class_ok'], a['cases'])} |",
        f"| driver open on the active lane: switched in the critical time | "
        f"{frac(a['switch_in_time'], a['switch_needed'])} |",
        f"| switch latency p50 / max [s] | {f(a['switch_latency_s']['p50'])} / "
        f"{f(a['switch_latency_s']['max'])} |",
        f"| switches for faults switching cannot cure | {a['switches_not_curable']} "
        f"(in {a['not_curable']} cases) |",
        f"| fault-free cases: alarms (all kinds), actuator alarms | "
        f"{a['fault_free_alarms']}, {a['fault_free_actuator_alarms']} "
        f"(of {a['fault_free_cases']} cases) |",
        f"| actuator alarms before any fault, all cases | {a['false_actuator_alarms']} |",
        "", "| kind | cases | detected | right class | switches | latency p50 / max [s] |",
        "| --- | --- | --- | --- | --- | --- |"]
    lines += [f"| {k} | {v['cases']} | {v['detected']} | {v['class_ok']} | {v['switches']} | "
              f"{f(v['latency_s']['p50'])} / {f(v['latency_s']['max'])} |"
              for k, v in a["by_kind"].items()]
    labels = a["labels"]
    lines += ["", "Confusion (rows: truth, columns: first `actuator_fault` class):", "",
              "| truth | " + " | ".join(labels) + " |",
              "| --- |" + " --- |" * len(labels)]
    lines += [f"| {e} | " + " | ".join(str(row.get(c, 0)) for c in labels) + " |"
              for e, row in a["confusion"].items()]
    for what in ("missed", "wrong_class", "cases_switched_not_curable"):
        if a[what]:
            lines += ["", f"{what.replace('_', ' ')}: " + ", ".join(a[what][:20])]
    return lines
