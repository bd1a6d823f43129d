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
        "supervisor": {"sequential": {"enabled": True}},  # off by default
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
