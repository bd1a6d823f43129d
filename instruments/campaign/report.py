"""The campaign report's numbers from the result rows (its files, ``OUT/report.json``,
``OUT/report.md`` and the PNGs, are :mod:`instruments.campaign.report_files`'s).

:func:`summarise` is pure (rows and session records in, a JSON-ready dict out); everything but
its ``throughput`` part depends only on the rows, sorted by case index, so an interrupted and
resumed campaign reports the same as one run in one go. Definitions: docs/campaigns.md.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Sequence
from typing import Any

from instruments.campaign.actuator import actuator_summary
from instruments.campaign.limits import limits_summary
from instruments.campaign.spec import FAULT_CLASSES, ONE_CHANNEL
from instruments.campaign.tally import (
    _band_key,
    _determined,
    _label_key,
    _pct,
    _rate,
    _ratio,
    cohen_kappa,
    throughput,
    worst_cases,
)


def _coef_accuracy(rows: Sequence[dict[str, Any]]) -> float | None:
    """Coefficient calls right among the cases with a call."""
    called = [r for r in rows if _determined(r)]
    return _ratio(sum(r["coef_ok"] for r in called), len(called))


COMPONENT_FAULT_CLASSES = ("component", "component_sensor")


def coef_cause(r: dict[str, Any]) -> str:
    """Why the coefficient monitor's truth of a case is what it is (the report's column).

    ``component`` comes from a component fault injected in the case, or else from the wear
    the engine brings to it (a health parameter >= 1 % below new, ``[deterioration]``).
    """
    truth = str(r.get("coef_expected", ""))
    if truth == "component":
        return ("component fault" if r.get("fault_class") in COMPONENT_FAULT_CLASSES
                else "engine wear (health >= 1 % below new)")
    if truth == "both":
        return "bias on both channels + component fault"
    if truth.startswith("sensor_bias"):
        return "offset fault on both channels"
    return "-"


def summarise(rows: Sequence[dict[str, Any]], sessions: Sequence[dict[str, Any]] = (),
              meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """The report as a dict (see the module docstring)."""
    rows = sorted(rows, key=lambda r: r["index"])
    ok = [r for r in rows if "error" not in r]
    faults = [(r["fault_class"], f) for r in ok for f in r["faults"]]
    hours = sum(r["duration_s"] for r in ok) / 3600.0

    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for cls, f in faults:
        groups[(cls, f["band"])].append(f)
    order = {c: i for i, c in enumerate(FAULT_CLASSES)}
    by_band = []
    for (cls, band), fs in sorted(groups.items(), key=lambda kv: (order.get(kv[0][0], 99),
                                                                  _band_key(kv[0][1]))):
        scored = [f for f in fs if f["class_ok"] is not None]
        n_det, n_iso = sum(f["detected"] for f in fs), sum(f["isolated"] for f in fs)
        n_right = sum(bool(f["class_ok"]) for f in scored)
        by_band.append({
            "class": cls, "band": band, "faults": len(fs),
            "detected": n_det, "isolated": n_iso, "class_scored": len(scored),
            "class_right": n_right,
            "detection_rate": _ratio(n_det, len(fs)),
            "isolation_accuracy": _ratio(n_iso, len(fs)),
            "class_accuracy": _ratio(n_right, len(scored)),
            "detection_p50_s": _pct([f["detection_latency_s"] for f in fs])["p50"],
        })
    by_sigma = sigma_bands(faults, order)
    by_class = []
    for cls in FAULT_CLASSES:
        rs = [r for r in ok if r["fault_class"] == cls]
        if not rs:
            continue
        with_faults = [r for r in rs if r["faults"]]
        called = [r for r in rs if _determined(r)]
        n_det = sum(bool(r["detected"]) for r in with_faults)
        n_iso = sum(bool(r["isolated"]) for r in with_faults)
        by_class.append({
            "class": cls, "cases": len(rs), "cases_with_sensor_faults": len(with_faults),
            "cases_all_detected": n_det, "cases_all_isolated": n_iso,
            "detected": _ratio(n_det, len(with_faults)),
            "isolated": _ratio(n_iso, len(with_faults)),
            "wrong_isolations": sum(r["wrong_isolations"] for r in rs),
            "false_alarms": sum(r["false_alarms"] for r in rs),
            "coef_called": len(called), "coef_right": sum(bool(r["coef_ok"]) for r in called),
            "coef_ok": _coef_accuracy(rs),
        })

    # Confusion: one-channel cases (truth signal/channel) and fault-free cases (truth none).
    pairs = [(f"{r['faults'][0]['signal']}/{r['faults'][0]['channel']}",
              r["first_isolation_after_fault"]) for r in ok if r["fault_class"] in ONE_CHANNEL]
    pairs += [("none", r["first_isolation"]) for r in ok if r["fault_class"] == "fault_free"]
    labels = sorted({a for a, _ in pairs} | {b for _, b in pairs}, key=_label_key)
    idx = {lab: i for i, lab in enumerate(labels)}
    matrix = [[0] * len(labels) for _ in labels]
    for a, b in pairs:
        matrix[idx[a]][idx[b]] += 1

    coef = Counter((r["coef_expected"], coef_cause(r), r["coef_call"]) for r in ok)
    sensor = [f for _, f in faults]
    hard = [f for f in sensor if f["expected_class"] == "hard"]
    soft = [f for f in sensor if f["expected_class"] == "soft"]
    needed = [f for f in sensor if f["switch_needed"]]
    masked = [f for f in sensor if f.get("masked")]
    unmasked = [f for f in sensor if not f.get("masked")]
    n_iso = sum(f["isolated"] for f in sensor)
    # Signal/channel pairs wrongly isolated, per case (a pair can be isolated soft, then hard).
    wrong_pairs = sum(len(r.get("wrong", ())) for r in ok)
    called = [r for r in ok if _determined(r)]
    summary: dict[str, Any] = {
        "campaign": {**(meta or {}), "cases": len(rows), "errors": len(rows) - len(ok),
                     "engine_hours": round(hours, 5),
                     "error_cases": [r["name"] for r in rows if "error" in r]},
        "headline": {
            "sensor_faults": len(sensor),
            "detected_faults": sum(f["detected"] for f in sensor),
            "detection_rate": _ratio(sum(f["detected"] for f in sensor), len(sensor)),
            # Of the sensor faults, those whose signal and channel were isolated (a recall).
            "isolated_faults": n_iso,
            "isolation_accuracy": _ratio(n_iso, len(sensor)),
            "masked_faults": len(masked),
            "unmasked_faults": len(unmasked),
            "unmasked_detected": sum(f["detected"] for f in unmasked),
            "unmasked_detection_rate": _ratio(sum(f["detected"] for f in unmasked),
                                              len(unmasked)),
            "hard_faults": len(hard),
            "hard_detected": sum(f["detected"] for f in hard),
            "hard_detection_rate": _ratio(sum(f["detected"] for f in hard), len(hard)),
            "soft_faults": len(soft),
            "soft_detected": sum(f["detected"] for f in soft),
            "soft_detection_rate": _ratio(sum(f["detected"] for f in soft), len(soft)),
            # fault_isolated events on a signal/channel without a fault, after the first fault
            "wrong_isolations": sum(r["wrong_isolations"] for r in ok),
            "wrong_isolation_pairs": wrong_pairs,
            "cases_with_wrong_isolations": sum(bool(r["wrong_isolations"]) for r in ok),
            # Of the signal/channel pairs isolated after a fault, those that carry one.
            "isolation_precision": _ratio(n_iso, n_iso + wrong_pairs),
            "kappa": None if (k := cohen_kappa(matrix)) is None else round(k, 4),
            "switches_needed": len(needed),
            "switches_in_time": sum(bool(f["switch_in_time"]) for f in needed),
            "coef_called": len(called),
            "coef_right": sum(bool(r["coef_ok"]) for r in called),
            "coef_accuracy": _coef_accuracy(ok),
            "coef_undetermined": sum(not _determined(r) for r in ok),
            "coef_wrong_bias_calls": sum(r.get("coef_wrong_bias_calls", 0) for r in ok),
            "surge_events": sum(r.get("surge_events", 0) for r in ok),
            "cases_with_surge": sum(bool(r.get("surge_events")) for r in ok),
            "coef_cases_with_wrong_bias_calls": sum(bool(r.get("coef_wrong_bias_calls"))
                                                    for r in ok),
        },
        "by_class": by_class,
        "by_class_band": by_band,
        "by_class_band_sigma": by_sigma,
        "confusion": {"labels": labels, "matrix": matrix},
        "latency_s": {
            "detection_all": _pct([f["detection_latency_s"] for f in sensor]),
            "detection_hard": _pct([f["detection_latency_s"] for f in hard]),
            "detection_soft": _pct([f["detection_latency_s"] for f in soft]),
            "isolation_all": _pct([f["isolation_latency_s"] for f in sensor]),
            "switch": _pct([f["switch_latency_s"] for f in needed]),
        },
        "false_alarms": {
            "residual_logic": _rate(sum(r["false_alarms"] for r in ok),
                                    sum(r["fault_free_s"] for r in ok) / 3600.0),
            "coefficient_monitor": _rate(sum(r["coef_false_alarms"] for r in ok),
                                         sum(r["coef_healthy_s"] for r in ok) / 3600.0),
        },
        "coefficient_calls": [{"truth": t, "cause": why, "call": c, "cases": n}
                              for (t, why, c), n in sorted(coef.items())],
        "control": {
            "fuel_step_at_switch_pct": _pct([r["fuel_step_pct"] for r in ok]),
            "npt_excursion_pct": _pct([r["npt_excursion_pct"] for r in ok]),
        },
        "component": component_summary(ok),
        "actuator": actuator_summary(ok),
        "engine_limits": limits_summary(ok),
        "worst": worst_cases(rows, (meta or {}).get("out", "OUT")),
        "throughput": throughput(rows, sessions),
    }
    return summary


SIGMA_DEADLINES_S = (5.0, 10.0)
"""The sigma-band table counts the faults isolated within these times of their onset."""


def sigma_bands(faults: Sequence[tuple[str, dict[str, Any]]],
                order: dict[str, int]) -> list[dict[str, Any]]:
    """Per fault class and size band in multiples of the channel's noise sigma
    (``band_sigma``, docs/campaigns.md): detection, isolation, isolation latency and the
    faults isolated within each of :data:`SIGMA_DEADLINES_S`; for drifts also those isolated
    before the drift reached 5 sigma (from its rate: ``size_sigma`` after the ramp time)."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for cls, f in faults:
        if f.get("band_sigma", "n/a") != "n/a":
            groups[(cls, f["band_sigma"])].append(f)
    out = []
    for (cls, band), fs in sorted(groups.items(), key=lambda kv: (order.get(kv[0][0], 99),
                                                                  _band_key(kv[0][1]))):
        lat = [f["isolation_latency_s"] for f in fs if f["isolated"]]
        row: dict[str, Any] = {
            "class": cls, "band": band, "faults": len(fs),
            "detected": sum(f["detected"] for f in fs),
            "isolated": sum(f["isolated"] for f in fs),
            "isolation_latency_s": _pct(lat),
        }
        for d in SIGMA_DEADLINES_S:
            row[f"within_{d:g}s"] = sum(x <= d for x in lat)
        if cls == "drift":
            row["before_5_sigma"] = sum(
                f["isolated"] and f.get("drift_ramp_s") is not None
                and f["isolation_latency_s"] <= 5.0 / f["size_sigma"] * f["drift_ramp_s"]
                for f in fs)
        out.append(row)
    return out


def component_summary(rows: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """Component faults (docs/campaigns.md "Component faults"): for the component-only
    cases the sensor declarations, switches and conservative entries it caused (all must be
    0), the call's module and latency; for the component-then-sensor cases the sensor
    fault's isolation. None without component cases."""
    comp = [r for r in rows if r.get("component_kind")]
    if not comp:
        return None
    only = [r for r in comp if not r["faults"]]
    both = [r for r in comp if r["faults"]]
    timed = [r for r in comp if r.get("component_timed")]
    sensor = [f for r in both for f in r["faults"]]
    by_kind: dict[str, dict[str, Any]] = {}
    for kind in sorted({r["component_kind"] for r in comp}):
        rs = [r for r in comp if r["component_kind"] == kind]
        by_kind[kind] = {"cases": len(rs), "module_ok": sum(r["component_ok"] for r in rs),
                         "called": sum(r["component_call"] is not None for r in rs)}
    return {
        "cases": len(comp), "component_only": len(only), "combined": len(both),
        "only_with_sensor_declarations": sum(bool(r["component_sensor_declarations"])
                                             for r in only),
        "only_with_switches": sum(bool(r["component_switches"]) for r in only),
        "only_with_conservative": sum(bool(r["component_conservative"]) for r in only),
        "module_ok": sum(r["component_ok"] for r in comp),
        "called": sum(r["component_call"] is not None for r in comp),
        "timed": len(timed), "in_time": sum(bool(r["component_in_time"]) for r in timed),
        "latency_s": _pct([r["component_latency_s"] for r in comp]),
        "combined_faults": len(sensor),
        "combined_isolated": sum(f["isolated"] for f in sensor),
        "combined_wrong": sum(r["wrong_isolations"] for r in both),
        "combined_declared_before_sensor": sum(bool(r["component_sensor_declarations"])
                                               for r in both),
        "by_kind": by_kind,
        "declared_cases": [r["name"] for r in only if r["component_sensor_declarations"]],
    }




