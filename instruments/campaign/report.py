"""The campaign report: ``OUT/report.json``, ``OUT/report.md`` and PNGs from the result rows.

:func:`summarise` is pure (rows and session records in, a JSON-ready dict out); everything but
its ``throughput`` part depends only on the rows, sorted by case index, so an interrupted and
resumed campaign reports the same as one run in one go. Definitions: docs/campaigns.md.
"""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from instruments.campaign.actuator import actuator_lines, actuator_summary
from instruments.campaign.limits import limits_lines, limits_summary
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


def component_lines(c: dict[str, Any] | None) -> list[str]:
    """The report's section on component faults (none without component cases)."""
    if not c:
        return []
    lat = c["latency_s"]
    only = c["component_only"]
    lines = [
        "", "## Component faults", "",
        "| what | value |", "| --- | --- |",
        f"| cases: component only, then a sensor fault | {only}, {c['combined']} |",
        f"| component-only cases with a sensor declared | "
        f"{frac(c['only_with_sensor_declarations'], only)} |",
        f"| component-only cases with a lane switch | {frac(c['only_with_switches'], only)} |",
        f"| component-only cases entering conservative mode | "
        f"{frac(c['only_with_conservative'], only)} |",
        f"| `component_fault` called | {frac(c['called'], c['cases'])} |",
        f"| module right | {frac(c['module_ok'], c['cases'])} |",
        f"| in time (step of 1.5 % or more: 5 s; ramp: 15 s after its end) | "
        f"{frac(c['in_time'], c['timed'])} |",
        f"| latency p50 / max [s] | {_f(lat.get('p50'))} / {_f(lat.get('max'))} |",
        f"| then a sensor fault: isolated | "
        f"{frac(c['combined_isolated'], c['combined_faults'])} |",
        f"| then a sensor fault: wrong isolations | {c['combined_wrong']} |",
        "", "| kind | cases | called | module right |", "| --- | --- | --- | --- |"]
    lines += [f"| {k} | {v['cases']} | {frac(v['called'], v['cases'])} | "
              f"{frac(v['module_ok'], v['cases'])} |" for k, v in c["by_kind"].items()]
    if c["declared_cases"]:
        lines += ["", "Component-only cases with a sensor declared: "
                  + ", ".join(c["declared_cases"][:20])]
    return lines


# ------------------------------------------------------------------------------- writing


def write_report(out: Path, summary: dict[str, Any], rows: Sequence[dict[str, Any]]) -> None:
    (out / "report.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / "report.md").write_text(markdown(summary))
    plot(out, summary, rows)


def _f(x: Any, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def frac(n: int | None, of: int | None) -> str:
    """A count and its rate in one cell, e.g. ``5/5 (100 %)``; ``-`` with nothing to count."""
    if n is None or not of:
        return "-"
    return f"{n}/{of} ({100.0 * n / of:.3g} %)"


def markdown(s: dict[str, Any]) -> str:
    c, h, fa = s["campaign"], s["headline"], s["false_alarms"]
    lat = s["latency_s"]
    tp = s["throughput"]
    res, coef = fa["residual_logic"], fa["coefficient_monitor"]
    right_or_wrong = h["isolated_faults"] + h["wrong_isolation_pairs"]
    busy = "-" if tp["worker_busy"] is None else f"{100.0 * tp['worker_busy']:.3g} %"
    lines = [
        f"# Campaign {c.get('name', '')}", "",
        f"{c['cases']} cases ({c['errors']} failed), {c['engine_hours']:.3f} engine-hours; "
        f"spec `{c.get('spec', '')}`.", "",
        "| metric | value |", "| --- | --- |",
        f"| sensor faults | {h['sensor_faults']} |",
        f"| detected: all / hard / soft | {frac(h['detected_faults'], h['sensor_faults'])} / "
        f"{frac(h['hard_detected'], h['hard_faults'])} / "
        f"{frac(h['soft_detected'], h['soft_faults'])} |",
        f"| masked (channel isolated before the fault); detected among the others | "
        f"{h['masked_faults']}; {frac(h['unmasked_detected'], h['unmasked_faults'])} |",
        f"| isolated: faults whose signal and channel were isolated | "
        f"{frac(h['isolated_faults'], h['sensor_faults'])} |",
        f"| wrong isolations: isolation events on a signal/channel without a fault, after "
        f"the first fault | {h['wrong_isolations']} on {h['wrong_isolation_pairs']} "
        f"signal/channel pair(s) in {h['cases_with_wrong_isolations']} case(s) |",
        f"| isolations right: of the signal/channel pairs isolated after a fault, those "
        f"with one | {frac(h['isolated_faults'], right_or_wrong)} |",
        f"| Cohen's kappa (one-channel + fault-free cases) | {_f(h['kappa'])} |",
        f"| detection latency p50 / p90 / max [s] | {_f(lat['detection_all']['p50'])} / "
        f"{_f(lat['detection_all']['p90'])} / {_f(lat['detection_all']['max'])} |",
        f"| needed switches in the critical time | "
        f"{frac(h['switches_in_time'], h['switches_needed'])} |",
        f"| false alarms, residual logic [/engine-h] | {res['count']} in "
        f"{res['exposure_h']:.3f} h: {_f(res['per_h'])} (95 % upper {_f(res['upper95_per_h'])}) |",
        f"| false alarms, coefficient monitor [/engine-h] | {coef['count']} in "
        f"{coef['exposure_h']:.3f} h: {_f(coef['per_h'])} (95 % upper "
        f"{_f(coef['upper95_per_h'])}) |",
        f"| coefficient-monitor calls right, of the cases with a call | "
        f"{frac(h['coef_right'], h['coef_called'])}; {h['coef_undetermined']} case(s) "
        f"undetermined |",
        f"| coefficient-monitor bias calls naming a signal without a bias on both channels | "
        f"{h['coef_wrong_bias_calls']} in {h['coef_cases_with_wrong_bias_calls']} case(s) |",
        f"| engine-hours per session wall-hour, all workers (workers: "
        f"{', '.join(map(str, tp['workers'])) or '-'}; start-up included) | "
        f"{_f(tp['engine_hours_per_wall_hour'])} |",
        f"| engine-hours per worker wall-hour, inside the cases | "
        f"{_f(tp['engine_hours_per_worker_hour'])} |",
        f"| engine-hours per worker CPU-hour, inside the cases | "
        f"{_f(tp['engine_hours_per_cpu_hour'])} |",
        f"| workers busy (case wall time / session wall time x workers) | "
        f"{busy} |",
        "", "## Per fault class and size band", "",
        "Size bands in multiples of each signal's tau_min*sigma_a.", "",
        "| class | band | faults | detected | isolated | class right | detection p50 [s] |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    lines += [f"| {b['class']} | {b['band']} | {b['faults']} | "
              f"{frac(b['detected'], b['faults'])} | {frac(b['isolated'], b['faults'])} | "
              f"{frac(b['class_right'], b['class_scored'])} | "
              f"{_f(b['detection_p50_s'])} |" for b in s["by_class_band"]]
    lines += ["", "## Per fault class and size band in sigma", "",
              "Size bands in multiples of each signal's channel noise sigma; isolated within "
              "5 s and 10 s of the onset (drifts: before they reach 5 sigma).", "",
              "| class | band [sigma] | faults | detected | isolated | isolation p50 / p90 / max "
              "[s] | within 5 s | within 10 s | drift before 5 sigma |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += [f"| {b['class']} | {b['band']} | {b['faults']} | "
              f"{frac(b['detected'], b['faults'])} | {frac(b['isolated'], b['faults'])} | "
              f"{_f(b['isolation_latency_s']['p50'])} / {_f(b['isolation_latency_s']['p90'])}"
              f" / {_f(b['isolation_latency_s']['max'])} | "
              f"{frac(b['within_5s'], b['faults'])} | {frac(b['within_10s'], b['faults'])} | "
              f"{frac(b['before_5_sigma'], b['faults']) if 'before_5_sigma' in b else '-'} |"
              for b in s.get("by_class_band_sigma", [])]
    lines += ["", "## Per case class", "",
              "| class | cases | all detected | all isolated | wrong isolations | false alarms "
              "| coefficient call right |", "| --- | --- | --- | --- | --- | --- | --- |"]
    lines += [f"| {b['class']} | {b['cases']} | "
              f"{frac(b['cases_all_detected'], b['cases_with_sensor_faults'])} | "
              f"{frac(b['cases_all_isolated'], b['cases_with_sensor_faults'])} | "
              f"{b['wrong_isolations']} | {b['false_alarms']} | "
              f"{frac(b['coef_right'], b['coef_called'])} |" for b in s["by_class"]]
    labels, m = s["confusion"]["labels"], s["confusion"]["matrix"]
    lines += ["", "## Confusion matrix (rows: true signal/channel, columns: first isolation)",
              "", "| true \\ isolated | " + " | ".join(labels) + " |",
              "| --- |" + " --- |" * len(labels)]
    lines += [f"| {lab} | " + " | ".join(str(x) for x in row) + " |"
              for lab, row in zip(labels, m, strict=True)]
    lines += ["", "## Latency [s]", "", "| what | n | p50 | p90 | p99 | max |",
              "| --- | --- | --- | --- | --- | --- |"]
    lines += [f"| {k} | {v['n']} | {_f(v['p50'])} | {_f(v['p90'])} | {_f(v['p99'])} | "
              f"{_f(v['max'])} |" for k, v in lat.items()]
    ctl = s["control"]
    lines += ["", "## Control", "", "| what | n | p50 | p90 | max |",
              "| --- | --- | --- | --- | --- |"]
    lines += [f"| {k} | {v['n']} | {_f(v['p50'])} | {_f(v['p90'])} | {_f(v['max'])} |"
              for k, v in ctl.items()]
    lines += ["", "## Coefficient monitor calls", "",
              "The truth is the monitor's expected call at the end of the case; "
              "`component` comes from a component fault of the case or from the wear the "
              "engine starts with.", "",
              "| truth | why | final call | cases |", "| --- | --- | --- | --- |"]
    lines += [f"| {x['truth']} | {x['cause']} | {x['call']} | {x['cases']} |"
              for x in s["coefficient_calls"]]
    lines += component_lines(s.get("component"))
    lines += actuator_lines(s.get("actuator"))
    lines += limits_lines(s.get("engine_limits"))
    lines += ["", "## Worst cases", ""]
    if s["worst"]:
        lines += ["| case | class | why | rerun |", "| --- | --- | --- | --- |"]
        lines += [f"| {w['name']} | {w['class']} | {w['why']} | `{w['rerun']}` |"
                  for w in s["worst"]]
    else:
        lines.append("none: no case missed a fault, left one unisolated, isolated a healthy "
                     "channel, raised a false alarm, switched late or failed.")
    lines += ["", "## Throughput", "", "| started (UTC) | workers | scheduler | cases | "
              "engine-h | wall [s] | engine-h per wall-h | collector CPU [s] |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for ses in tp["sessions"]:
        ratio = ses["sim_s"] / ses["wall_s"] if ses.get("wall_s") else None
        lines.append(f"| {ses['started_utc']} | {ses.get('workers', 0)} | {ses['scheduler']} | "
                     f"{ses['cases_run']} | {ses['sim_s'] / 3600:.4f} | {ses['wall_s']:.1f} | "
                     f"{_f(ratio)} | {_f(ses.get('collector_cpu_s'))} |")
    return "\n".join(lines) + "\n"


def plot(out: Path, s: dict[str, Any], rows: Sequence[dict[str, Any]]) -> None:
    """detection.png, confusion.png, latency.png (skipped without matplotlib)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    bands = s["by_class_band"]
    if bands:
        fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(bands)), 4.0))
        x = np.arange(len(bands))
        ax.bar(x - 0.2, [b["detection_rate"] or 0.0 for b in bands], 0.4, label="detected")
        ax.bar(x + 0.2, [b["isolation_accuracy"] or 0.0 for b in bands], 0.4, label="isolated")
        ax.set_xticks(x, [f"{b['class']}\n{b['band']}" for b in bands], rotation=60,
                      fontsize=7)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("fraction of faults")
        ax.set_title("per class and size band (tau_min*sigma_a)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "detection.png", dpi=110)
        plt.close(fig)
    labels, m = s["confusion"]["labels"], np.asarray(s["confusion"]["matrix"])
    if labels:
        fig, ax = plt.subplots(figsize=(1.0 + 0.5 * len(labels), 1.0 + 0.45 * len(labels)))
        ax.imshow(m, cmap="Blues")
        for i in range(len(labels)):
            for j in range(len(labels)):
                if m[i, j]:
                    ax.text(j, i, str(m[i, j]), ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(labels)), labels, rotation=90, fontsize=7)
        ax.set_yticks(range(len(labels)), labels, fontsize=7)
        ax.set_xlabel("first isolation")
        ax.set_ylabel("true fault")
        ax.set_title(f"confusion, kappa {_f(s['headline']['kappa'])}")
        fig.tight_layout()
        fig.savefig(out / "confusion.png", dpi=110)
        plt.close(fig)
    det = [f["detection_latency_s"] for r in rows if "error" not in r for f in r["faults"]]
    fig, ax = plt.subplots(figsize=(6.0, 3.5))
    v = sorted(x for x in det if x is not None)
    if v:
        ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post")
        if v[0] > 0.0:
            ax.set_xscale("log")
    ax.set_xlabel("detection latency [s]")
    ax.set_ylabel("fraction of detected faults")
    fig.tight_layout()
    fig.savefig(out / "latency.png", dpi=110)
    plt.close(fig)

