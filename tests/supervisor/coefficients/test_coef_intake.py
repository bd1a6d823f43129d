"""Seed 2 reproduced on the simulated intake air path (eqs. 20–23)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from supervisor.coefficients.diagnosis import BIAS
from supervisor.coefficients.intake import IntakeAirPath, IntakeFaults, flow_function
from supervisor.coefficients.paper import EQ17
from supervisor.coefficients.reproduce import IntakeStudy, intake_study


@pytest.fixture(scope="module")
def study() -> dict[str, Any]:
    return intake_study(IntakeStudy())


def test_flow_function_is_choked_below_the_critical_ratio() -> None:
    g = flow_function(np.array([0.1, 0.5, 0.9, 1.0]), 1.4)
    assert g[0] == pytest.approx(g[1])  # both below 0.528: choked
    assert g[2] < g[1] and g[3] == pytest.approx(0.0)


def test_leaks_change_the_maf_reading_the_way_the_physics_says() -> None:
    u = np.array([[0.6, 2.0], [0.35, 3.0]])
    base = IntakeAirPath().steady_maf_g_s(u)
    after = IntakeAirPath(faults=IntakeFaults(leak_after_m2=1.27e-4)).steady_maf_g_s(u)
    before = IntakeAirPath(faults=IntakeFaults(leak_before_per_kg_s=1.0)).steady_maf_g_s(u)
    biased = IntakeAirPath(faults=IntakeFaults(maf_bias=0.1)).steady_maf_g_s(u)
    assert np.all(after < base) and np.all(before < base)
    assert np.allclose(biased, 1.1 * base)


def test_probing_recovers_eq17(study: dict[str, Any]) -> None:
    assert set(study["probing"]["structure"]) == set(EQ17.names)


def test_alpha2n_lines_are_seen_but_neglected_like_the_paper(study: dict[str, Any]) -> None:
    joint = next(r for r in study["probing"]["runs"] if r["label"] == "all inputs")
    pk = next(p for p in joint["peaks"] if p["regressor"] == "tps^2*rpm")
    assert pk["above_floor_db"] > 15.0  # a real line (14 or 26 rad/s) ...
    assert not pk["kept"]  # ... but too weak against the strongest line to be kept


def test_healthy_engine_is_not_flagged(study: dict[str, Any]) -> None:
    r = study["cases"]["healthy"]
    assert not r["final"]["detected"]
    assert max(r["history"]["norm_E"]) < r["final"]["tau"]  # not even on the way


def test_maf_bias_is_isolated_and_sized(study: dict[str, Any]) -> None:
    r = study["cases"]["maf_bias_10pct"]
    f = r["final"]
    assert f["detected"] and f["isolated"] == BIAS
    assert abs(f["delta_mean"] - 0.10) <= 0.01
    e = np.array(f["E"])
    assert np.all(e < 0) and np.ptp(e) < 0.1  # every coefficient moved the same way


@pytest.mark.parametrize("case", ["leak_after_throttle", "leak_before_throttle"])
def test_leaks_are_detected_with_negative_delta(study: dict[str, Any], case: str) -> None:
    f = study["cases"][case]["final"]
    assert f["detected"]
    assert f["delta_mean"] < -0.03  # the MAF reads less than the healthy model expects
