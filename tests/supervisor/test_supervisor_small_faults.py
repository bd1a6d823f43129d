"""A small one-channel bias on the in-process rig: isolated to its channel by the sequential
test within 10 s, soft (conservative mode, no lane switch), nothing else declared."""

from __future__ import annotations

import pytest

from deploy.api import run
from plant.scenario import scenario_from_table
from supervisor.config import load_thresholds

ONSET_S = 16.0


@pytest.mark.parametrize(("signal", "channel"), [("p3", 1), ("texh", 2)])
def test_a_2_sigma_bias_is_isolated_on_its_channel_within_10_s(signal: str, channel: int) -> None:
    sigma = load_thresholds().signals[signal].sigma
    table = {
        "name": "small_bias", "description": "2 sigma bias", "duration_s": 27.0,
        "frame_rate_hz": 100.0, "seed": 5,
        "ambient": {"t0_k": 300.0, "p0_pa": 95000.0},
        "health": {"comp_eff": 0.99, "pt_eff": 0.985},
        "load": {"initial_frac": 0.7, "changes": []},
        "sensor_faults": [{"signal": signal, "channel": channel, "kind": "bias",
                           "start_s": ONSET_S, "value": -2.0 * sigma}],
        "supervisor": {"sequential": {"enabled": True}},  # the default, said here
    }
    r = run(scenario_from_table(table, "small_bias"))
    iso = r.events_of("fault_isolated")
    assert [(e["detail"]["signal"], e["detail"]["channel"], e["detail"]["state"],
             e["detail"]["reason"]) for e in iso] == [(signal, channel, "soft", "sequential")]
    assert ONSET_S < iso[0]["t"] <= ONSET_S + 10.0
    conf = r.events_of("fault_confirmed")
    assert [(e["detail"]["signal"], e["detail"]["by"]) for e in conf] == [(signal, "sequential")]
    assert not r.events_of("lane_switched")
    modes = r.events_of("mode_changed")
    assert [e["detail"]["to"] for e in modes] == ["conservative"]
    assert modes[0]["t"] >= ONSET_S


# Two slow one-channel drifts of campaigns/acceptance_small.toml (cases 00023 and 00025): a p3
# drift of 5 sigma in 30 s through a load ramp up and down, and a texh drift of 3 sigma in
# 30 s at steady part load, both on channel 2. Until the sequential test held the tuner, the
# model followed both channels' mean and the placing named the healthy channel 1.
_DRIFTS = {
    "p3_through_load_ramps": {
        "seed": 1835897130, "ambient": {"t0_k": 302.64, "p0_pa": 104516.0},
        "health": {"comp_eff": 0.96836, "comp_flow": 0.99314, "ct_eff": 0.97645,
                   "ct_flow": 0.97022, "comb_eff": 0.99877, "pt_eff": 0.98618},
        "load": {"initial_frac": 0.172,
                 "changes": [{"t_s": 15.99, "frac": 0.575, "ramp_s": 13.1},
                             {"t_s": 27.89, "frac": 0.114, "ramp_s": 12.78}]},
        "fault": ("p3", 17.91, 5.0),
    },
    "texh_at_steady_load": {
        "seed": 874184179, "ambient": {"t0_k": 307.49, "p0_pa": 100183.0},
        "health": {"comp_eff": 0.98495, "comp_flow": 0.96675, "ct_eff": 0.98343,
                   "ct_flow": 0.98958, "comb_eff": 0.99061, "pt_eff": 0.99914},
        "load": {"initial_frac": 0.395, "changes": []},
        "fault": ("texh", 16.91, 3.0),
    },
}


@pytest.mark.parametrize("case", sorted(_DRIFTS))
def test_a_slow_one_channel_drift_is_placed_on_its_own_channel(case: str) -> None:
    c = _DRIFTS[case]
    signal, start, size_sigma = c["fault"]
    sigma = load_thresholds().signals[signal].sigma
    rate = size_sigma * sigma / 30.0  # reaches size_sigma 30 s after its start
    table = {
        "name": case, "description": "slow drift", "duration_s": 45.0,
        "frame_rate_hz": 100.0, "seed": c["seed"], "ambient": c["ambient"],
        "health": c["health"], "load": c["load"],
        "sensor_faults": [{"signal": signal, "channel": 2, "kind": "drift",
                           "start_s": start, "value": rate}],
        "supervisor": {"sequential": {"enabled": True}},
    }
    r = run(scenario_from_table(table, case))
    iso = r.events_of("fault_isolated")
    assert iso, "the drift was never isolated"
    assert [(e["detail"]["signal"], e["detail"]["channel"]) for e in iso] == [(signal, 2)]
    # Before it reached 5 sigma (the drift target, docs/diagnosis.md "Small faults").
    assert iso[0]["t"] < start + 30.0 * 5.0 / size_sigma
