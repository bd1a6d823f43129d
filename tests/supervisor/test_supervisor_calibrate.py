"""Threshold derivation on a synthetic campaign, and the calibrate command's input checks."""

from __future__ import annotations

import argparse
import itertools

import numpy as np
import pytest

from bus.errors import UserError
from bus.signals import SIGNALS
from deploy.calibrate import configure, main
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
        runs.append({"case": "synthetic", "seed": r, "z": z, "zv": zv, "frames": n,
                     "full_load": dict(zip(SIGNALS, LEVEL.tolist(), strict=True)),
                     "sigmas": dict(zip(SIGNALS, SIGMA.tolist(), strict=True)), "rate": 100.0})
    return runs


def test_derivation_covers_the_campaign_with_margin() -> None:
    runs = _runs()
    th, report = derive(runs)
    for j, s in enumerate(SIGNALS):
        t, st = th.signals[s], report["stats"][s]
        e = np.concatenate([r["z"][:, c, j] - r["zv"][:, j] for r in runs for c in range(2)])
        assert t.sigma_a == pytest.approx(np.sqrt(np.mean(e ** 2)))
        assert t.tau_min >= TAU_MIN_FLOOR and t.tau_max > t.tau_min
        assert t.tau_max >= MARGIN * st["r_max"] - 1e-9  # above every fault-free sample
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


@pytest.mark.parametrize("argv", [["--seeds", "0"], ["--duration", "2"], ["--workers", "0"]])
def test_bad_arguments(argv: list[str]) -> None:
    p = argparse.ArgumentParser()
    configure(p)
    with pytest.raises(UserError):
        main(p.parse_args(argv))


def test_envelope_cases_stay_in_the_envelope_and_under_capability() -> None:
    from deploy.calibrate import Envelope, capability, case_scenario

    env = Envelope()
    seen_t0, seen_p0 = [], []
    assert case_scenario("envelope", 3, 30.0) == case_scenario("envelope", 3, 30.0)
    for seed in range(15):
        sc = case_scenario("envelope", seed, 30.0)
        t0, p0 = sc.ambient.t0_k, sc.ambient.p0_pa
        seen_t0.append(t0)
        seen_p0.append(p0)
        assert env.t0_k[0] <= t0 <= env.t0_k[1] and env.p0_pa[0] <= p0 <= env.p0_pa[1]
        health = sc.health.as_dict()
        assert all(1.0 - env.deterioration <= v <= 1.0 + env.deterioration
                   for v in health.values())
        top = max(capability(t0, p0, health), env.load_frac[0] + 0.05)
        fracs = [sc.load.initial_frac] + [c.frac for c in sc.load.changes]
        assert all(env.load_frac[0] <= f <= top + 1e-9 for f in fracs), fracs
        assert all(abs(b - a) <= env.step_frac + 1e-9 for a, b in itertools.pairwise(fracs))
    assert max(seen_t0) - min(seen_t0) > 40.0 and max(seen_p0) - min(seen_p0) > 10_000.0
    # Capability: a new engine at ISO carries 85 % in this rough, safe-side rule; a hot,
    # thin, old day much less.
    assert capability(288.15, 101_325.0, {}) == pytest.approx(0.85)
    assert capability(320.0, 85_000.0, {"comp_eff": 0.96}) < 0.6


def test_thresholds_record_the_envelope_the_frames_covered(monkeypatch, tmp_path) -> None:
    import deploy.calibrate as cal

    runs = _runs(n_runs=2, n=1500)
    runs[0]["envelope"] = {"t0": (250.0, 260.0), "p0": (90_000.0, 95_000.0)}
    runs[1]["envelope"] = {"t0": (300.0, 310.0), "p0": (86_000.0, 88_000.0),
                           "pe": (2.0e6, 9.0e6)}
    it = iter(runs)
    monkeypatch.setattr(cal, "run_case", lambda job: next(it))
    th, _ = cal.calibrate([1, 2], 30.0, workers=1, envelope=cal.Envelope())
    assert th.envelope == {"t0": (250.0, 310.0), "p0": (86_000.0, 95_000.0),
                           "pe": (2.0e6, 9.0e6)}
    assert th.meta["cases"] == ["envelope"] and th.meta["envelope_drawn"]["t0_k"] == [240, 320]
    p = tmp_path / "th.toml"
    p.write_text(thresholds_to_toml(th))
    assert load_thresholds(p).envelope == th.envelope
    p.write_text(thresholds_to_toml(th).replace("t0 = [250.0, 310.0]", "t0 = [310.0, 250.0]"))
    with pytest.raises(Exception, match=r"envelope\.t0"):
        load_thresholds(p)
