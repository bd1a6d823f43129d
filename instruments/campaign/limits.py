"""The engine's limits over a campaign: surge margin and power-turbine run-downs.

Per case the scorer keeps the lowest true surge margin (``surge_margin_min_pct``), the
longest stretch the true power-turbine speed spent under the load's shed speed
(``npt_below_shed_s``), the ``load_shed`` events and whether a run-down went unanswered
(``rundown_unshed``: under the shed speed for the protection's delay, nothing shed);
docs/engine.md "Surge line" and docs/scenarios.md "Loads" give the physics.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from lanes.config import LaneConfig

SM_MIN_PCT = LaneConfig().sm_min_pct
"""The margin the lanes' acceleration protection holds by default [%]."""


def limits_summary(rows: Sequence[dict[str, Any]],
                   sm_min_pct: float = SM_MIN_PCT) -> dict[str, Any] | None:
    """Headline of the engine's limits, None for rows scored before they were kept."""
    sm = [(float(r["surge_margin_min_pct"]), r["name"]) for r in rows
          if r.get("surge_margin_min_pct") is not None]
    if not sm:
        return None
    values = np.array([v for v, _ in sm])
    below = sorted(sm)[:5]
    return {
        "cases": len(sm),
        "sm_min_pct": sm_min_pct,
        "surge_margin_min_pct": {"min": round(float(values.min()), 3),
                                 "p1": round(float(np.percentile(values, 1)), 3),
                                 "p50": round(float(np.percentile(values, 50)), 3)},
        "cases_below_sm_min": int(np.sum(values < sm_min_pct)),
        "lowest": [{"name": n, "surge_margin_min_pct": round(v, 3)} for v, n in below],
        "cases_under_shed_speed": sum(r.get("npt_below_shed_s", 0.0) > 0.0 for r in rows),
        "cases_with_load_shed": sum(bool(r.get("load_sheds")) for r in rows),
        "rundowns_unshed": [r["name"] for r in rows if r.get("rundown_unshed")],
    }


def limits_lines(s: dict[str, Any] | None) -> list[str]:
    """The report's "Engine limits" section."""
    if s is None:
        return []
    m = s["surge_margin_min_pct"]
    un = s["rundowns_unshed"]
    lines = ["", "## Engine limits", "",
             "Per case the lowest true compressor surge margin and the power turbine's time "
             "under the load's shed speed (docs/engine.md).", "",
             "| what | value |", "| --- | --- |",
             f"| cases | {s['cases']} |",
             f"| lowest surge margin of a case, min / p1 / p50 [%] | {m['min']} / {m['p1']} / "
             f"{m['p50']} |",
             f"| cases below sm_min ({s['sm_min_pct']} %) | {s['cases_below_sm_min']} |",
             f"| cases under the shed speed; with a `load_shed` | "
             f"{s['cases_under_shed_speed']}; {s['cases_with_load_shed']} |",
             f"| run-downs not shed (under the shed speed for the delay, no `load_shed`) | "
             f"{len(un)}{': ' + ', '.join(un[:10]) if un else ''} |",
             "", "Lowest margins: " + ", ".join(
                 f"{x['name']} {x['surge_margin_min_pct']} %" for x in s["lowest"]) + "."]
    return lines
