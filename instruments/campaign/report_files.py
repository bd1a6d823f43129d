"""The campaign report's files from its summary (:func:`instruments.campaign.report.summarise`):
``OUT/report.json``, ``OUT/report.md`` (:func:`markdown`) and the PNGs (:func:`plot`).
Definitions: docs/campaigns.md.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from instruments.campaign.actuator import actuator_lines
from instruments.campaign.limits import limits_lines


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
