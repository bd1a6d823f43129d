"""Counting helpers of the campaign report: rates with their Poisson bounds, Cohen's kappa,
percentiles, and the worst cases of a campaign by how badly their diagnosis went."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.stats import chi2

from instruments.campaign.score import UNDETERMINED


def poisson_upper(n: int, exposure_h: float, conf: float = 0.95) -> float | None:
    """One-sided upper confidence bound of a Poisson rate [per hour] (3/T when n = 0)."""
    if exposure_h <= 0.0:
        return None
    return float(chi2.ppf(conf, 2 * (n + 1)) / 2.0 / exposure_h)



def cohen_kappa(matrix: Sequence[Sequence[int]]) -> float | None:
    """Cohen's kappa of a square confusion matrix (rows truth, columns call)."""
    m = np.asarray(matrix, dtype=float)
    n = m.sum()
    if n == 0:
        return None
    po = np.trace(m) / n
    pe = float((m.sum(axis=0) * m.sum(axis=1)).sum()) / (n * n)
    return None if pe >= 1.0 else float((po - pe) / (1.0 - pe))



def _pct(values: Sequence[float]) -> dict[str, float | int | None]:
    v = [x for x in values if x is not None]
    out: dict[str, float | int | None] = {"n": len(v)}
    for p in PERCENTILES:
        out[f"p{p}"] = round(float(np.percentile(v, p)), 4) if v else None
    out["max"] = round(max(v), 4) if v else None
    return out



def _rate(n: int, hours: float) -> dict[str, Any]:
    return {"count": n, "exposure_h": round(hours, 5),
            "per_h": round(n / hours, 4) if hours > 0 else None,
            "upper95_per_h": None if hours <= 0 else round(poisson_upper(n, hours), 4)}



def _ratio(a: int, b: int) -> float | None:
    return round(a / b, 4) if b else None



def _band_key(band: str) -> float:
    if band == "n/a":
        return math.inf
    return float(band.lstrip(">=").split("-")[0])



def _label_key(label: str) -> tuple[int, str]:
    return (1, "") if label == "none" else (0, label)



def badness(r: dict[str, Any]) -> tuple[float, list[str]]:
    """How bad a case went, and why (for the worst-case list)."""
    if "error" in r:
        return 100.0, [r["error"]]
    score, why = 0.0, []
    for f in r["faults"]:
        what = f"{f['kind']} {f['signal']}/{f['channel']}"
        if not f["detected"]:
            w = 10.0 if f["expected_class"] == "hard" else 3.0
            score += w
            why.append(f"missed {what}" + (" (masked)" if f.get("masked") else ""))
        elif not f["isolated"]:
            score += 2.0
            why.append(f"not isolated {what}")
        if f["switch_needed"] and not f["switch_in_time"]:
            score += 8.0
            lat = f["switch_latency_s"]
            why.append(f"switch {'missing' if lat is None else f'late ({lat:g} s)'}")
        score += min(f["detection_latency_s"] or 0.0, 10.0) / 10.0
    if r["wrong_isolations"]:
        score += 5.0 * r["wrong_isolations"]
        why.append("wrong isolation " + ", ".join(r["wrong"]))
    if r["false_alarms"]:
        score += 5.0 * r["false_alarms"]
        why.append(f"{r['false_alarms']} false alarm(s)")
    if not r["coef_ok"] and _determined(r):
        score += 1.0
        why.append(f"coefficient call {r['coef_call']} (truth {r['coef_expected']})")
    return score, why



def worst_cases(rows: Sequence[dict[str, Any]], out: str) -> list[dict[str, Any]]:
    scored = [(badness(r), r) for r in rows]
    scored = [x for x in scored if x[0][0] > 1.0]
    scored.sort(key=lambda x: (-x[0][0], x[1]["index"]))
    return [{"name": r["name"], "class": r["fault_class"], "score": round(s, 3),
             "why": "; ".join(why),
             "rerun": f"duallane run {out}/cases/{r['name']}.toml --full"}
            for (s, why), r in scored[:WORST_N]]



def throughput(rows: Sequence[dict[str, Any]],
               sessions: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Engine-hours per wall-hour of the sessions, and per worker from the case timings.

    The three rates read different clocks: the sessions' wall time (start-up, imports and
    idle workers included, all workers together), the workers' wall time inside the cases,
    and the workers' CPU time inside the cases. ``worker_busy`` ties the first two: the
    case wall time over the worker-seconds the sessions offered, so that
    ``per session = per worker x busy x workers`` with one worker count throughout.
    """
    sim = sum(s.get("sim_s", 0.0) for s in sessions)
    wall = sum(s.get("wall_s", 0.0) for s in sessions)
    offered = sum(s.get("wall_s", 0.0) * max(int(s.get("workers", 0) or 0), 1)
                  for s in sessions)
    ran = [s for s in sessions if s.get("cases_run")]
    case_sim = sum(r.get("sim_s", 0.0) for r in rows)
    case_wall = sum(r.get("wall_s", 0.0) for r in rows)
    case_cpu = sum(r.get("cpu_s", 0.0) for r in rows)
    return {
        "sessions": list(sessions),
        "workers": sorted({int(s.get("workers", 0) or 0) for s in ran}),
        "engine_hours_per_wall_hour": round(sim / wall, 3) if wall > 0 else None,
        "engine_hours_per_worker_hour": round(case_sim / case_wall, 3) if case_wall else None,
        # CPU time of the worker processes: what a free core would give (load-independent)
        "engine_hours_per_cpu_hour": round(case_sim / case_cpu, 3) if case_cpu else None,
        "worker_busy": round(min(case_wall / offered, 1.0), 4) if offered > 0 else None,
    }


PERCENTILES = (50, 90, 99)



WORST_N = 10



def _determined(r: dict[str, Any]) -> bool:
    """Whether the coefficient monitor made a call in this case (docs/campaigns.md)."""
    return r.get("coef_call") != UNDETERMINED
