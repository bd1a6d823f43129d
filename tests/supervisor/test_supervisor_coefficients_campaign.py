"""The coefficient monitor through the campaign engine: a small campaign of worn engines
across the envelope, scored as `duallane campaign` scores it, and replayed from its recorded
steady points (`duallane coefficients --replay`)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from instruments.campaign.execute import RESULTS, case_job, run_case
from instruments.campaign.generate import generate
from instruments.campaign.score import score_row
from instruments.campaign.spec import spec_from_table
from instruments.coefficients import replay

# Worn engines (every parameter 2-3 % down), hot and cold days, one load level each: two
# fault-free, and texh reading 2 % of full load low on both channels from 12 s (a direction
# outside the component set: texh down). Points every 2 s from 2 s, the baseline after 6 s.
SPEC = {
    "name": "coef_small", "description": "coefficient monitor, small", "n_cases": 3,
    "seed": 4, "duration_s": 26.0,
    "ambient": {"t0_k": [250.0, 310.0], "p0_kpa": [88.0, 104.0]},
    "load": {"initial_frac": [0.4, 0.7]},
    "deterioration": {p: [2.0, 3.0] for p in ("comp_eff", "comp_flow", "ct_eff", "ct_flow",
                                              "pt_eff")},
    "timing": {"start_s": [12.0, 12.0]},
    "faults": {"fault_free": {"weight": 2},
               "common_mode": {"weight": 1, "signals": ["texh"], "kinds": ["bias"],
                               "size_pct": [2.0, 2.0]}},
}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict]]:
    spec = spec_from_table(SPEC, "coef_small.toml")
    cases = generate(spec)
    classes = [c.fault_class for c in cases]
    assert "common_mode" in classes and "fault_free" in classes, classes
    out = tmp_path_factory.mktemp("coef_campaign")
    rows = [run_case(case_job(c)) for c in cases]
    (out / RESULTS).write_text("".join(json.dumps(r) + "\n" for r in rows))
    return out, rows


def test_worn_engines_are_component(campaign: tuple[Path, list[dict]]) -> None:
    _, rows = campaign
    free = [r for r in rows if r["fault_class"] == "fault_free"]
    assert free
    for row in free:
        assert "error" not in row, row.get("error")
        r = score_row(row)
        assert r["coef_wrong_bias_calls"] == 0, r
        assert r["coef_expected"] == "component" and r["coef_call"] == "component", r
        points = [e for e in row["events"] if e["kind"] == "coefficient_point"]
        assert sum(e["detail"]["status"] == "used" for e in points) >= 6


@pytest.mark.xfail(strict=True, reason="with the envelope thresholds the residual logic "
                   "declares the texh bias common-mode on both channels; the power turbine "
                   "then leaves its rated speed and every later steady window is off the "
                   "map, so the monitor keeps its call from before the bias")
def test_a_common_bias_on_a_worn_engine_is_a_sensor_bias(
        campaign: tuple[Path, list[dict]]) -> None:
    _, rows = campaign
    row = next(r for r in rows if r["fault_class"] == "common_mode")
    r = score_row(row)
    # texh down on a worn engine: against the new engine inside the component set,
    # against the engine as found a bias of texh alone.
    assert r["coef_expected"] == "sensor_bias:texh", r
    assert r["coef_wrong_bias_calls"] == 0 and r["coef_call"] == "sensor_bias:texh", r


def test_replaying_the_recorded_points_gives_the_calls_of_the_run(
        campaign: tuple[Path, list[dict]]) -> None:
    out, rows = campaign
    online = [score_row(r) for r in rows]
    again = replay(out)
    assert [r["coef_call"] for r in again] == [r["coef_call"] for r in online]
    assert [r["coef_wrong_bias_calls"] for r in again] == \
        [r["coef_wrong_bias_calls"] for r in online]
