"""Fault sizes in multiples of the channel's noise sigma: the spec field, the generated
faults, the sigma size bands in the scores and in the report."""

from __future__ import annotations

import pytest

from bus.errors import ConfigError
from instruments.campaign.generate import generate
from instruments.campaign.report import summarise
from instruments.campaign.report_files import markdown
from instruments.campaign.score import Truth, score_case
from instruments.campaign.spec import load_spec, spec_from_table
from supervisor.config import load_thresholds


def _table(**bias) -> dict:
    return {"name": "s", "description": "d", "n_cases": 12, "seed": 5, "duration_s": 30.0,
            "timing": {"start_s": [15.0, 20.0], "drift_ramp_s": 30.0},
            "faults": {"bias": {"weight": 1, **bias},
                       "drift": {"weight": 1, "sizes_sigma": [3.0]}}}


def test_sizes_sigma_are_drawn_in_the_channel_sigma() -> None:
    spec = spec_from_table(_table(sizes_sigma=[1.5, 2.0]), "s.toml")
    th = load_thresholds()
    cases = generate(spec)
    seen = set()
    for c in cases:
        (f,) = c.table["sensor_faults"]
        (info,) = c.faults
        sigma = th.signals[f["signal"]].sigma
        ramp = 30.0 if f["kind"] == "drift" else 1.0
        assert abs(f["value"]) * ramp == pytest.approx(info["size_sigma"] * sigma, rel=1e-5)
        seen.add((f["kind"], info["size_sigma"]))
        assert c.meta["band_edges_sigma"] == [1.5, 2.0, 3.0, 5.0, 10.0]
    assert seen <= {("bias", 1.5), ("bias", 2.0), ("drift", 3.0)} and len(seen) == 3


@pytest.mark.parametrize(("bias", "match"), [
    ({"sizes_sigma": [2.0], "size_tau": [1.0, 2.0]}, r"faults\.bias\.sizes_sigma"),
    ({"sizes_sigma": [0.0, 2.0]}, r"faults\.bias\.sizes_sigma.*sizes > 0"),
    ({}, r"faults\.bias\.size_pct.*sizes_sigma"),
])
def test_bad_sizes_sigma_are_refused(bias, match) -> None:
    with pytest.raises(ConfigError, match=match):
        spec_from_table(_table(**bias), "s.toml")


def test_the_shipped_small_spec_loads() -> None:
    spec = load_spec("campaigns/acceptance_small.toml")
    assert {c.name for c in spec.classes} == {"bias", "drift"}
    assert spec.timing.band_edges_sigma == (1.5, 2.0, 3.0, 5.0, 10.0)


def _ev(t: float, kind: str, **detail) -> dict:
    return {"k": round(t * 100), "t": t, "src": "supervisor", "kind": kind, "detail": detail}


def test_sigma_bands_in_scores_and_report() -> None:
    start = [_ev(0.0, "supervisor_started", critical_time_s=0.1),
             _ev(0.0, "decision", epoch=1, active_lane="A", mode="normal")]
    rows = []
    for i, (size, kind, lat) in enumerate([(2.0, "bias", 3.0), (2.0, "bias", 12.0),
                                           (3.0, "drift", 15.0), (3.0, "drift", None)]):
        f = {"signal": "p3", "channel": 1, "kind": kind, "start_s": 20.0, "size_tau": 0.3,
             "size_sigma": size}
        ev = start + ([_ev(20.0 + lat, "fault_isolated", signal="p3", channel=1, state="soft",
                           reason="sequential")] if lat is not None else [])
        info = {"name": f"c{i}", "index": i, "fault_class": kind, "faults": [f],
                "tau_ratio": {"p3": 1.5}, "drift_ramp_s": 30.0,
                "band_edges_sigma": [1.5, 2.0, 3.0, 5.0, 10.0]}
        rows.append(score_case(ev, Truth(duration_s=60.0, dt_s=0.01), info))
    assert [r["faults"][0]["band_sigma"] for r in rows] == ["2-3", "2-3", "3-5", "3-5"]
    s = summarise(rows, meta={"out": "OUT"})
    bias, drift = s["by_class_band_sigma"]
    assert (bias["class"], bias["band"], bias["isolated"], bias["within_5s"],
            bias["within_10s"]) == ("bias", "2-3", 2, 1, 1)
    # A 3 sigma-in-30 s drift reaches 5 sigma after 50 s: isolated at 15 s is in time.
    assert (drift["isolated"], drift["before_5_sigma"]) == (1, 1)
    md = markdown(s)
    assert "## Per fault class and size band in sigma" in md
    assert "| bias | 2-3 | 2 | 2/2 (100 %) | 2/2 (100 %) |" in md
