"""Envelope cases that made the diagnosis rules change, kept as regression runs (30 s each,
in process, virtual sensor and supervisor on; cases from ``envelope_cases``)."""

from __future__ import annotations

import pytest
from envelope_cases import make_case, run_case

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
