"""Seed 2 reproduced on the simulated intake air path (eqs. 20–23) with a free engine speed."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from supervisor.coefficients.diagnosis import BIAS
from supervisor.coefficients.intake import (
    IntakeAirPath,
    IntakeFaults,
    IntakeParams,
    flow_function,
)
from supervisor.coefficients.paper import EQ17
from supervisor.coefficients.reproduce import IntakeStudy, intake_study

HALF_INCH = 1.27e-4  # m²
U = np.array([[0.35, 1.6], [0.5, 3.2], [0.65, 2.2], [0.78, 3.4]])  # (tps rad, krpm)


@pytest.fixture(scope="module")
def study() -> dict[str, Any]:
    return intake_study(IntakeStudy())


def test_flow_function_is_choked_below_the_critical_ratio() -> None:
    g = flow_function(np.array([0.1, 0.5, 0.9, 1.0]), 1.4)
    assert g[0] == pytest.approx(g[1])  # both below 0.528: choked
    assert g[2] < g[1] and g[3] == pytest.approx(0.0)


def test_filter_drop_is_quadratic_in_flow_and_steady_flows_balance() -> None:
    st = IntakeAirPath(faults=IntakeFaults(leak_before_m2=HALF_INCH,
                                           leak_after_m2=HALF_INCH)).held_speed(U)
    p = IntakeParams()
    dp = p.p_atm_pa - st.pu_pa
    assert np.allclose(dp, p.filter_k_pa_s2_kg2 * st.maf_kg_s**2, rtol=1e-9)
    assert np.allclose(st.maf_kg_s + st.leak_before_kg_s, st.throttle_kg_s, rtol=1e-7)
    assert np.allclose(st.throttle_kg_s + st.leak_after_kg_s, st.cylinders_kg_s, rtol=1e-7)


def test_leaks_change_the_maf_reading_the_way_the_physics_says() -> None:
    base = IntakeAirPath().steady_maf_g_s(U)
    after = IntakeAirPath(faults=IntakeFaults(leak_after_m2=HALF_INCH)).steady_maf_g_s(U)
    before = IntakeAirPath(faults=IntakeFaults(leak_before_m2=HALF_INCH)).steady_maf_g_s(U)
    biased = IntakeAirPath(faults=IntakeFaults(maf_bias=0.1)).steady_maf_g_s(U)
    assert np.all(after < base) and np.all(before < base)
    assert np.allclose(biased, 1.1 * base)


def test_speed_is_the_outcome_of_the_torque_balance() -> None:
    healthy = IntakeAirPath()
    s = healthy.load_setting_nm(U)
    assert np.all(s > 0)
    h = healthy.free_speed(U[:, 0], s)
    assert np.allclose(h.rpm_krpm, U[:, 1], atol=1e-6)  # the setting holds the point
    assert np.allclose(h.trim, 0.0, atol=1e-9)
    # Leak after the throttle: more air and, through the trim, more fuel: faster.
    a = IntakeAirPath(faults=IntakeFaults(leak_after_m2=HALF_INCH)).free_speed(U[:, 0], s)
    assert np.all(a.rpm_krpm > h.rpm_krpm + 1e-3) and np.all(a.trim > 0.0)
    assert np.all(a.trim <= IntakeParams().trim_limit + 1e-12)
    # A MAF bias or a leak before the throttle is trimmed out: the cylinders get the same
    # air and fuel, so the speed stays.
    for f in (IntakeFaults(maf_bias=0.1), IntakeFaults(leak_before_m2=HALF_INCH)):
        o = IntakeAirPath(faults=f).free_speed(U[:, 0], s)
        assert np.allclose(o.rpm_krpm, h.rpm_krpm, atol=5e-3)
    b = IntakeAirPath(faults=IntakeFaults(maf_bias=0.1)).free_speed(U[:, 0], s)
    assert np.allclose(b.trim, 1.0 / 1.1 - 1.0, atol=1e-6)


def test_a_load_the_engine_cannot_carry_gives_nan_speed() -> None:
    # On a fan-law curve any setting meets the engine at some low speed; this one only
    # below the lowest speed looked at (0.4 krpm), where the engine stalls.
    st = IntakeAirPath().free_speed([0.3, 0.3], [1.0e5, 200.0])
    assert np.isnan(st.rpm_krpm[0]) and np.isfinite(st.rpm_krpm[1])


def test_settling_the_dynamics_reaches_the_steady_point() -> None:
    plant = IntakeAirPath(faults=IntakeFaults(leak_after_m2=HALF_INCH))
    s = IntakeAirPath().load_setting_nm(U[:2])
    want = plant.free_speed(U[:2, 0], s)
    got = plant.settle(U[:2, 0], s, duration_s=10.0, dt_s=4e-3, n0_krpm=2.6)
    assert np.allclose(got.rpm_krpm, want.rpm_krpm, atol=2e-3)
    assert np.allclose(got.trim, want.trim, atol=2e-3)


def test_before_throttle_bypass_share_is_constant_against_a_quadratic_filter() -> None:
    # Two quadratic resistances in parallel from ambient (filter, orifice) split any flow
    # in a fixed ratio: the physical reason this leak scales the MAF map like a gain error.
    u = np.column_stack([np.linspace(0.3, 0.8, 9), np.linspace(1.5, 3.5, 9)])
    st = IntakeAirPath(faults=IntakeFaults(leak_before_m2=2.85e-4)).held_speed(u)
    share = st.leak_before_kg_s / st.maf_kg_s
    assert np.ptp(st.maf_kg_s) > 0.5 * st.maf_kg_s.mean()  # a wide range of flows ...
    assert np.ptp(share) < 0.01 * share.mean()  # ... one share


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


@pytest.mark.parametrize("case", ["leak_after_0.5in", "leak_after_0.375in",
                                  "leak_before_0.75in"])
def test_leaks_are_detected_with_negative_delta(study: dict[str, Any], case: str) -> None:
    f = study["cases"][case]["final"]
    assert f["detected"]
    assert f["delta_mean"] < -0.03  # the MAF reads less than the healthy model expects


def test_after_throttle_leak_moves_speed_but_its_effect_follows_the_throttle(
        study: dict[str, Any]) -> None:
    # The engine speeds up (the paper's argument for Dir3) ...
    ph = study["cases"]["leak_after_0.5in"]["physics"]
    assert ph["speed_change_krpm"][1] > 0.1
    # ... but the MAF map at a given (tps, rpm) is fixed by the air path, however the speed
    # came about, and the leak's fractional effect on it varies across the envelope more
    # with throttle than with speed: the change lands on the TPS terms.
    assert abs(ph["delta_slope_tps"]) > abs(ph["delta_slope_rpm"])
