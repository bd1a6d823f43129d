"""Threshold derivation on a synthetic campaign, and the calibrate command's input checks."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from bus.errors import UserError
from bus.signals import SIGNALS
from instruments.calibrate import calibrate, configure, load_runs, main
from instruments.campaign.execute import case_job, read_results
from instruments.campaign.generate import capability, generate
from instruments.campaign.spec import load_spec, spec_from_table
from supervisor.calibrate import MARGIN, TAU_MIN_FLOOR, derive
from supervisor.config import SupervisorConfig, load_thresholds, thresholds_to_toml

LEVEL = np.array([10_000.0, 6_000.0, 1.5e6, 700.0, 760.0, 1.1])
SIGMA = np.array([5.0, 3.0, 1500.0, 0.7, 0.61, 0.001])


def _runs(n_runs: int = 3, n: int = 3000, model_err: float = 3.0) -> list[dict]:
    runs = []
    for r in range(n_runs):
        rng = np.random.default_rng(r)
        t = np.arange(n) / 100.0
        # A slow, non-white model error (a transient bump) on top of white sensor noise.
        err = model_err * SIGMA * np.exp(-((t - 10.0) ** 2))[:, None]
        zv = LEVEL + np.zeros((n, 1))
        z = np.stack([LEVEL + err + SIGMA * rng.standard_normal((n, 6)) for _ in range(2)],
                     axis=1)
        runs.append({"e": z - zv[:, None, :], "zv": zv, "frames": n,
                     "full_load": dict(zip(SIGNALS, LEVEL.tolist(), strict=True)),
                     "sigmas": dict(zip(SIGNALS, SIGMA.tolist(), strict=True)), "rate": 100.0})
    return runs


def test_derivation_covers_the_campaign_with_margin() -> None:
    runs = _runs()
    th, report = derive(runs)
    for j, s in enumerate(SIGNALS):
        t, st = th.signals[s], report["stats"][s]
        e = np.concatenate([r["e"][:, c, j] for r in runs for c in range(2)])
        assert t.sigma_a == pytest.approx(np.sqrt(np.mean(e ** 2)))
        assert t.tau_min >= TAU_MIN_FLOOR and t.tau_max > t.tau_min
        assert t.tau_max >= MARGIN * st["r_hard_max"] - 1e-9  # above every 3-frame run
        assert st["r_hard_max"] <= st["r_max"]
        assert st["sigma_cc_measured"] == pytest.approx(SIGMA[j], rel=0.05)
        assert st["hard_reachable"]  # 5 % of full load is far above these residuals
    assert sum(report["replay_confirmed"].values()) == 0
    assert report["false_alarms_per_engine_hour"] < 1e-3


def test_larger_model_error_widens_sigma_a() -> None:
    small, _ = derive(_runs(model_err=1.0))
    large, _ = derive(_runs(model_err=10.0))
    for s in SIGNALS:
        assert large.signals[s].sigma_a > 1.5 * small.signals[s].sigma_a


def test_written_file_loads_back(tmp_path) -> None:
    th, _ = derive(_runs(n_runs=1))
    p = tmp_path / "th.toml"
    p.write_text(thresholds_to_toml(th))
    back = load_thresholds(p)
    assert back.signals["p3"].tau_max == pytest.approx(th.signals["p3"].tau_max, rel=1e-5)


def test_no_frames_is_a_user_error() -> None:
    with pytest.raises(UserError):
        derive([])
    with pytest.raises(UserError):
        derive([{**_runs(1, 10)[0], "frames": 0}], SupervisorConfig())


@pytest.mark.parametrize("argv", [["--cases", "0"], ["--workers", "0"]])
def test_bad_arguments(argv: list[str]) -> None:
    p = argparse.ArgumentParser()
    configure(p)
    with pytest.raises(UserError):
        main(p.parse_args(argv))


def test_calibration_spec_stays_in_the_envelope_and_under_capability() -> None:
    spec = load_spec(Path(__file__).resolve().parents[2] / "campaigns" / "calibration.toml")
    assert spec.load.capability_cap and [c.name for c in spec.classes] == ["fault_free"]
    seen_t0, seen_p0 = [], []
    for case in generate(spec, 30):
        amb = case.table["ambient"]
        days = [amb, *amb.get("changes", [])]
        seen_t0.append(amb["t0_k"])
        seen_p0.append(amb["p0_pa"])
        assert 240.0 <= amb["t0_k"] <= 320.0 and 85e3 <= amb["p0_pa"] <= 105e3
        health = case.table["health"]
        assert all(0.96 <= v <= 1.0 for v in health.values())
        top = max(spec.load.min_frac, min(capability(d["t0_k"], d["p0_pa"], health)
                                          for d in days))
        load = case.table["load"]
        fracs = [load["initial_frac"]] + [c["frac"] for c in load["changes"]]
        assert all(0.1 <= f <= top + 5e-4 for f in fracs), (fracs, top)  # 3 decimals
        assert len(load["changes"]) >= 2  # steps and ramps in every case
    assert max(seen_t0) - min(seen_t0) > 40.0 and max(seen_p0) - min(seen_p0) > 10_000.0
    # Capability: a new engine at ISO carries 85 % in this rough, safe-side rule; a hot,
    # thin, old day much less.
    assert capability(288.15, 101_325.0, {}) == pytest.approx(0.85)
    assert capability(320.0, 85_000.0, {"comp_eff": 0.96}) < 0.6


SMALL = {"name": "calsmall", "description": "two short cases", "n_cases": 2, "seed": 7,
         "duration_s": 24.0, "ambient": {"t0_k": [250.0, 310.0], "p0_kpa": [88.0, 102.0]},
         "load": {"initial_frac": [0.3, 0.7], "steps": [1, 1], "ramps": [0, 1],
                  "start_s": 12.0, "spacing_s": 5.0, "capability_cap": True},
         "deterioration": {"comp_eff": [0.0, 4.0], "pt_eff": [0.0, 4.0]},
         "timing": {"start_s": [14.0, 20.0]}, "faults": {"fault_free": {"weight": 1}}}


def test_calibrate_runs_campaign_cases_and_keeps_the_frames(tmp_path) -> None:
    spec = spec_from_table(SMALL, "calsmall.toml")
    data = tmp_path / "cal"
    th, report = calibrate(spec, data, workers=1)
    assert report["session"]["cases_run"] == 2
    jobs = [case_job(c) for c in generate(spec)]
    runs = load_runs(data, jobs)
    assert [r["name"] for r in runs] == [j["name"] for j in jobs]
    assert (data / "cases" / "calsmall_00000.toml").exists()
    for r in runs:  # frames after the settle time only, residuals finite and small
        assert r["frames"] == len(r["e"]) == len(r["zv"]) == len(r["amb"]) > 500
        assert r["k"][0] >= 10.0 * r["rate"] and np.isfinite(r["e"]).all()
    # The file records the envelope the frames covered: each case's ambient.
    t0s = [c.table["ambient"]["t0_k"] for c in generate(spec)]
    assert th.envelope["t0"][0] == pytest.approx(min(t0s), abs=1.0)
    assert th.envelope["t0"][1] == pytest.approx(max(t0s), abs=1.0)
    assert th.meta["cases"] == 2 and th.meta["hours"] == pytest.approx(
        sum(r["frames"] for r in runs) / 100.0 / 3600.0, abs=1e-4)
    assert th.meta["envelope_drawn"]["t0_k"] == [250.0, 310.0]
    # A second call runs nothing and refits the same thresholds from the stored frames.
    again, rep2 = calibrate(spec, data, workers=1)
    assert rep2["session"]["cases_run"] == 0
    assert again.signals == th.signals and len(read_results(data)) == 2
    p = tmp_path / "th.toml"
    p.write_text(thresholds_to_toml(th))
    assert load_thresholds(p).envelope == th.envelope


def test_a_spec_with_faults_is_refused(tmp_path) -> None:
    table = {**SMALL, "faults": {"noise": {"weight": 1}}}
    with pytest.raises(UserError, match="fault_free"):
        calibrate(spec_from_table(table, "x.toml"), tmp_path, workers=1)


def test_a_one_frame_model_jump_does_not_set_tau_max() -> None:
    base, _ = derive(_runs())
    spiked = _runs()
    spiked[0]["e"][500, 0, 1] += 40.0 * SIGMA[1]  # one frame, 40 sigma, on npt
    one, rep = derive(spiked)
    assert rep["stats"]["npt"]["r_max"] > 20.0
    assert one.signals["npt"].tau_max == pytest.approx(base.signals["npt"].tau_max, rel=0.05)
    spiked[0]["e"][500:503, 0, 1] += 40.0 * SIGMA[1]  # three frames: the hard class's run
    three, _ = derive(spiked)
    assert three.signals["npt"].tau_max > 3.0 * base.signals["npt"].tau_max


def test_settle_time_restarts_after_a_dropout_and_unheld_engines_are_left_out() -> None:
    from instruments.calibrate import engine_held, settled

    ready = np.r_[np.zeros(5), np.ones(20), np.zeros(3), np.ones(20)].astype(bool)
    use = settled(ready, 10)
    assert np.flatnonzero(use).tolist() == list(range(15, 25)) + list(range(38, 48))
    run = {"zv": np.full((4, 6), 7500.0), "e": np.zeros((4, 2, 6))}
    assert engine_held(run)
    run["zv"][2, 1] = 0.0  # the power turbine stopped: a flameout, a control limit
    assert not engine_held(run)
