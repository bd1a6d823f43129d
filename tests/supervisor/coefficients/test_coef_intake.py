"""Seed 2 reproduced on the simulated intake air path (eqs. 20–23) with a free engine speed."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from instruments.studies.intake import IntakeAirPath
from instruments.studies.intake_parts import IntakeFaults, IntakeParams, Sensors, flow_function
from instruments.studies.paper import EQ17, LEAK_AFTER, LEAK_BEFORE, TABLE1_NORMAL
from instruments.studies.reproduce import (
    IntakeStudy,
    batch_calls,
    cycle_steady,
    intake_study,
)
from supervisor.coefficients.diagnosis import BIAS

HALF_INCH = 1.27e-4  # m²
THREE_QUARTER_INCH = 2.85e-4  # m²
U = np.array([[0.35, 1.6], [0.5, 3.2], [0.65, 2.2], [0.78, 3.4]])  # (tps rad, krpm)
SEEDS = (2, 3, 4, 5, 6)
LEAKS_AFTER = {
    "0.5in": IntakeFaults(leak_after_m2=HALF_INCH),
    "0.375in": IntakeFaults(leak_after_m2=7.1e-5),
}
LEAKS_BEFORE = {
    "0.75in": IntakeFaults(leak_before_m2=THREE_QUARTER_INCH),
    "0.5in": IntakeFaults(leak_before_m2=HALF_INCH),
}


@pytest.fixture(scope="module")
def study() -> dict[str, Any]:
    return intake_study(IntakeStudy(seeds=(2, 3, 4), seed_signals=()))


@pytest.fixture(scope="module")
def batch() -> dict[tuple[int, str], dict[str, dict[str, Any]]]:
    """Batch-fit calls (exact adaptation) for every seed and leak, every signal convention."""
    out = {}
    for seed in SEEDS:
        st = IntakeStudy(seed=seed)
        healthy = cycle_steady(st, IntakeFaults())
        cases = {f"after_{k}": v for k, v in LEAKS_AFTER.items()}
        cases |= {f"before_{k}": v for k, v in LEAKS_BEFORE.items()}
        cases["voltage_bias"] = IntakeFaults(maf_voltage_bias=0.10)
        for name, f in cases.items():
            out[seed, name] = batch_calls(st, EQ17.regressors, healthy, cycle_steady(st, f))
    return out


def test_flow_function_is_choked_below_the_critical_ratio() -> None:
    g = flow_function(np.array([0.1, 0.5, 0.9, 1.0]), 1.4)
    assert g[0] == pytest.approx(g[1])  # both below 0.528: choked
    assert g[2] < g[1] and g[3] == pytest.approx(0.0)


def test_filter_is_mostly_darcy_and_steady_flows_balance() -> None:
    p = IntakeParams()
    plant = IntakeAirPath(faults=IntakeFaults(leak_before_m2=HALF_INCH, leak_after_m2=HALF_INCH))
    rated = float(plant.filter_drop_pa(0.2))
    assert 2000.0 <= rated <= 3000.0  # a clean paper element at rated flow
    assert p.filter_lin_pa_s_kg * 0.2 >= 0.7 * rated  # mostly the element's laminar loss
    st = plant.held_speed(U)
    dp = p.p_atm_pa - st.pu_pa
    assert np.allclose(dp, plant.filter_drop_pa(st.maf_kg_s), rtol=1e-9)
    assert np.allclose(plant.filter_kg_s(st.pu_pa), st.maf_kg_s, rtol=1e-9)
    assert np.allclose(st.maf_kg_s + st.leak_before_kg_s, st.throttle_kg_s, rtol=1e-7)
    assert np.allclose(st.throttle_kg_s + st.leak_after_kg_s, st.cylinders_kg_s, rtol=1e-7)


def test_leaks_change_the_maf_reading_the_way_the_physics_says() -> None:
    base = IntakeAirPath().steady_maf_g_s(U)
    after = IntakeAirPath(faults=IntakeFaults(leak_after_m2=HALF_INCH)).steady_maf_g_s(U)
    before = IntakeAirPath(faults=IntakeFaults(leak_before_m2=HALF_INCH)).steady_maf_g_s(U)
    biased = IntakeAirPath(faults=IntakeFaults(maf_bias=0.1)).steady_maf_g_s(U)
    assert np.all(after < base) and np.all(before < base)
    assert np.allclose(biased, 1.1 * base)


def test_voltage_bias_is_a_gain_on_v_maf_and_a_larger_flow_error() -> None:
    h = IntakeAirPath().held_speed(U)
    b = IntakeAirPath(faults=IntakeFaults(maf_voltage_bias=0.1)).held_speed(U)
    assert np.allclose(b.reading_v, 1.1 * h.reading_v)
    assert np.allclose(b.maf_kg_s, h.maf_kg_s)  # the air path does not change
    flow_error = b.reading_g_s / h.reading_g_s - 1.0
    assert np.all(flow_error > 0.2)  # square-root law: about twice the voltage error
    s = Sensors()
    q = np.array([0.0, 4.0, 60.0, 250.0])
    assert np.allclose(s.maf_flow_g_s(s.maf_volts(q)), q)
    assert s.maf_volts(0.0) == pytest.approx(0.5) and s.maf_volts(250.0) == pytest.approx(4.5)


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


def test_before_throttle_hole_takes_the_largest_share_at_low_flow() -> None:
    # Darcy filter (Δp ∝ ṁ) against an orifice (ṁ ∝ √Δp): the hole's share falls with flow,
    # so the MAF error is not a pure gain.
    u = np.column_stack([np.linspace(0.3, 0.8, 9), np.linspace(1.5, 3.5, 9)])
    st = IntakeAirPath(faults=IntakeFaults(leak_before_m2=THREE_QUARTER_INCH)).held_speed(u)
    share = st.leak_before_kg_s / st.throttle_kg_s
    order = np.argsort(st.throttle_kg_s)
    assert np.ptp(st.throttle_kg_s) > 0.5 * st.throttle_kg_s.mean()
    assert np.all(np.diff(share[order]) < 0)
    assert share[order[0]] > 1.3 * share[order[-1]]


def test_before_throttle_leak_is_a_near_constant_maf_voltage_offset() -> None:
    # Share ∝ 1/√ṁ (Darcy against orifice) times King's law (V − V0 ∝ √ṁ): the voltage
    # deficit is nearly the same at every point, while the flow deficit is not.
    st = IntakeStudy()
    f = cycle_steady(st, IntakeFaults(leak_before_m2=THREE_QUARTER_INCH))
    ref = IntakeAirPath().held_speed(np.column_stack([f.tps_rad, f.rpm_krpm]))
    dv = ref.reading_v - f.reading_v
    dq = 1.0 - f.reading_g_s / ref.reading_g_s
    assert np.all(dv > 0) and np.ptp(dv) < 0.1 * dv.mean()
    assert np.ptp(dq) > 0.25 * dq.mean()


def test_after_throttle_leak_is_choked_orifice_flow_falling_as_the_throttle_opens() -> None:
    u = np.column_stack([np.linspace(0.05, 0.8, 16), np.full(16, 2.5)])
    st = IntakeAirPath(faults=IntakeFaults(leak_after_m2=HALF_INCH)).held_speed(u)
    ratio = st.pm_pa / IntakeParams().p_atm_pa
    choked = ratio < 0.528
    assert choked.sum() >= 2 and (~choked).sum() >= 2
    assert np.ptp(st.leak_after_kg_s[choked]) < 1e-9  # choked: independent of P_m
    assert np.all(np.diff(st.leak_after_kg_s[~choked]) < 0)  # subsonic: falls with P_m
    share = st.leak_after_kg_s / st.cylinders_kg_s
    assert np.all(np.diff(share) < 0)  # largest share at the smallest throttle


def test_paper_voltages_give_table1s_coefficient_signs(
    batch: dict[tuple[int, str], dict[str, dict[str, Any]]],
) -> None:
    # With the sensor voltages of eq. 16 the healthy model has the sign pattern of Table 1
    # (and the small rpm coefficient), not with centred engineering units.
    want = np.sign(TABLE1_NORMAL)
    for seed in SEEDS:
        calls = batch[seed, "after_0.5in"]
        h = np.array(calls["voltage"]["H"])
        assert np.array_equal(np.sign(h), want), (seed, h)
        assert abs(h[4]) < abs(h[5]) * 1.5  # rpm coefficient small against tps·rpm's span
        assert not np.array_equal(np.sign(calls["engineering"]["H"]), want)


@pytest.mark.parametrize("seed", SEEDS)
def test_batch_calls_with_the_papers_sensor_voltages(
    batch: dict[tuple[int, str], dict[str, dict[str, Any]]], seed: int
) -> None:
    assert batch[seed, "voltage_bias"]["voltage"]["isolated"] == BIAS
    # Leak after the throttle: with a 0.9 V closed-throttle signal, the bias direction.
    for k in LEAKS_AFTER:
        v = batch[seed, f"after_{k}"]["voltage"]
        assert v["isolated"] == BIAS and v["norm_E"] > 0.3
        e = np.abs(v["E"])
        # The rpm coefficient moves about as much as any (in Table 1 it moves most) ...
        assert e[4] > 0.9 * np.max(e)
        # ... but the TPS terms move by a fair part of it too (Table 1: under 6 % of it).
        assert np.min(e[1:4]) > 0.2 * np.max(e)
    # Leak before the throttle: a constant voltage offset, on the constant term, too small
    # for τ = 0.1 because the raw-voltage constant coefficient is large.
    for k in LEAKS_BEFORE:
        v = batch[seed, f"before_{k}"]["voltage"]
        e = np.abs(v["E"])
        assert v["norm_E"] < 0.1
        assert e[0] > 3.0 * np.max(e[1:])


@pytest.mark.parametrize("seed", SEEDS)
def test_batch_calls_reach_the_papers_paths_only_without_a_throttle_signal_offset(
    batch: dict[tuple[int, str], dict[str, dict[str, Any]]], seed: int
) -> None:
    for k in LEAKS_AFTER:
        calls = batch[seed, f"after_{k}"]
        z = calls["voltage_tps_0V"]
        assert z["isolated"] == LEAK_AFTER
        # ... because the healthy rpm coefficient nearly vanishes there, so its relative
        # change dominates E.
        h = np.abs(z["H"])
        assert h[4] < 0.2 * h[5] and np.argmax(np.abs(z["E"])) == 4
        assert calls["voltage_tps_0.5V"]["isolated"] != LEAK_AFTER
        assert calls["engineering"]["isolated"] != LEAK_AFTER
    for k in LEAKS_BEFORE:
        calls = batch[seed, f"before_{k}"]
        assert calls["voltage_tps_0V"]["isolated"] == LEAK_BEFORE
        assert calls["voltage_tps_0V"]["norm_E"] > 0.1 or k == "0.5in"
        assert calls["engineering"]["isolated"] == BIAS  # in flow units: near a gain
        assert calls["flow_raw"]["isolated"] == BIAS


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
    for row in study["seeds"]["engineering"].values():
        assert not row["cases"]["healthy"]["detected"]


def test_maf_bias_is_isolated_and_sized(study: dict[str, Any]) -> None:
    r = study["cases"]["maf_bias_10pct"]
    f = r["final"]
    assert f["detected"] and f["isolated"] == BIAS
    e = np.array(f["E"])
    assert np.all(e < 0) and np.ptp(e) < 0.1  # every coefficient moved the same way
    for row in study["seeds"]["engineering"].values():
        c = row["cases"]["maf_bias_10pct"]
        assert c["isolated"] == BIAS and abs(c["delta_mean"] - 0.10) <= 0.01


@pytest.mark.parametrize("case", ["leak_after_0.5in", "leak_after_0.375in", "leak_before_0.75in"])
def test_leaks_are_detected_with_negative_delta_but_not_on_their_paths(
    study: dict[str, Any], case: str
) -> None:
    own = LEAK_AFTER if case.startswith("leak_after") else LEAK_BEFORE
    for row in study["seeds"]["engineering"].values():
        c = row["cases"][case]
        assert c["detected"]
        assert c["delta_mean"] < -0.03  # the MAF reads less than the healthy model expects
        assert c["isolated"] != own


def test_after_throttle_leak_moves_speed_but_its_effect_follows_the_throttle(
    study: dict[str, Any],
) -> None:
    # The engine speeds up (the paper's argument for Dir3) ...
    ph = study["cases"]["leak_after_0.5in"]["physics"]
    assert ph["speed_change_krpm"][1] > 0.1
    # ... but the MAF map at a given (tps, rpm) is fixed by the air path, however the speed
    # came about, and the leak's fractional effect on it varies across the envelope at least
    # as much with throttle as with speed.
    assert abs(ph["delta_slope_tps"]) > abs(ph["delta_slope_rpm"])
