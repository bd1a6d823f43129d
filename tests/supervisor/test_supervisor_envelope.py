"""Envelope cases that made the diagnosis rules change, kept as regression runs (30 s each,
in process, virtual sensor and supervisor on; cases from ``envelope_cases``)."""

from __future__ import annotations

import tomllib

import pytest
from envelope_cases import Case, make_case, run_case

from supervisor.config import load_thresholds

pytestmark = pytest.mark.slow


def test_hot_day_deteriorated_load_step_declares_nothing() -> None:
    # 313 K, 91 kPa, 2.5 % deteriorated, 20 % -> 50 % load: the roll-back to the start-up
    # estimate moved the model by 40-75 sigma_a on five signals at the end of the settle
    # time, all declared common-mode hard; then texh soft on both channels (model error).
    r = run_case(make_case("hot_day", 0))
    assert r["isolated"] == [] and r["switched"] == [], r["isolated"]
    assert r["modes"] == ["normal"]
    assert r["envelope_events"] == []  # inside the envelope the thresholds were measured over


@pytest.mark.parametrize("seed", [1, 3])
def test_second_texh_fault_does_not_cascade_to_npt(seed: int) -> None:
    # seed 1: texh channel 1, then channel 2: texh goes virtual, kappa 0, the PT efficiency
    # freezes and the model's npt drifts; npt used to be declared hard on both channels.
    # seed 3: the healthy channel 2 was declared hard in duplex on the model's error alone
    # before its own fault started (the duplex witness, docs/diagnosis.md).
    case = make_case("sequence", seed)
    r = run_case(case)
    assert r["wrong"] == [], r["isolated"]
    assert all(lat is not None for lat in r["latency_s"].values()), r["latency_s"]
    assert {(i[1], i[2]) for i in r["isolated"]} == {("texh", 1), ("texh", 2)}


@pytest.mark.parametrize("seed", [5, 6, 14])
def test_small_soft_bias_is_isolated_soft_within_3_s(seed: int) -> None:
    # seed 6: t3 channel 2, 1.77 x tau_min * sigma_a at 86 kPa: confirmed by the cross-check,
    # never isolated, nothing said (1.77 x tau_min is at t3's tau_max: soft or hard is
    # the noise's call). seed 5: ngg channel 2, 1.54 x, on a 302 K day: with the ISO
    # thresholds the model drifted towards the faulty channel and the healthy channel 1 was
    # isolated. seed 14: texh channel 1, 2.4 x, 301 K: channel 1 hard, then the healthy
    # channel 2 hard in duplex on the model's error alone (the duplex witness).
    case = make_case("soft", seed)
    r = run_case(case)
    f = case.faults[0]
    assert r["wrong"] == [], r["isolated"]
    lat = r["latency_s"][f"{f['signal']}/{f['channel']}"]
    assert lat is not None and lat <= 3.0, r
    first = next(i for i in r["isolated"] if (i[1], i[2]) == (f["signal"], f["channel"]))
    th = load_thresholds().signals[f["signal"]]
    if case.meta["factor"] * th.tau_min < 0.9 * th.tau_max:  # clearly in the soft class
        assert first[3] == "soft"
    assert r["silent"] == []


_CAMPAIGN_CASES = {
    # A drift of 2 x tau_min on npt channel 2 at 23 s, then a load rejection (260 K, 88 kPa,
    # worn): kappa 0 on npt rolled pt_eff back to an estimate from the acquisition and the
    # state correction moved the model's npt by 190 rpm: both channels declared hard.
    "npt_drift_load_rejection": """
        duration_s = 27.0
        frame_rate_hz = 100.0
        seed = 1366785875
        [ambient]
        t0_k = 260.1
        p0_pa = 88020.0
        [health]
        comp_eff = 0.96716
        comp_flow = 0.98259
        ct_eff = 0.99532
        ct_flow = 0.97229
        comb_eff = 0.9969
        pt_eff = 0.97536
        [load]
        initial_frac = 0.245
        changes = [{ t_s = 14.46, frac = 0.618 }, { t_s = 24.63, frac = 0.203 }]
        [[sensor_faults]]
        signal = "npt"
        channel = 2
        kind = "drift"
        start_s = 23.12
        value = -9.7934""",
    # Noise 5.9 x sigma on p3 channel 2 (258 K, 88 kPa, worn): confirmed by the cross-check,
    # then nothing (a zero-mean fault moves neither filtered residual).
    "p3_noise": """
        duration_s = 30.0
        frame_rate_hz = 100.0
        seed = 123385642
        [ambient]
        t0_k = 258.0
        p0_pa = 88056.0
        [health]
        comp_eff = 0.99507
        comp_flow = 0.97895
        ct_eff = 0.98738
        ct_flow = 0.98585
        comb_eff = 0.99726
        pt_eff = 0.97005
        [load]
        initial_frac = 0.85
        changes = [{ t_s = 18.14, frac = 0.652, ramp_s = 4.89 }]
        [[sensor_faults]]
        signal = "p3"
        channel = 2
        kind = "noise"
        start_s = 25.52
        value = 5.919""",
}


@pytest.mark.parametrize("name", sorted(_CAMPAIGN_CASES))
def test_campaign_case_is_isolated_on_its_channel_alone(name: str) -> None:
    table = tomllib.loads(_CAMPAIGN_CASES[name])
    table.update(name=name, description=name)
    r = run_case(Case(name, "campaign", table, tuple(table["sensor_faults"])))
    f = table["sensor_faults"][0]
    assert r["wrong"] == [], r["isolated"]
    assert (f["signal"], f["channel"]) in {(i[1], i[2]) for i in r["isolated"]}, r
    assert r["silent"] == []
