"""Threshold derivation on a synthetic campaign, and the calibrate command's input checks."""

from __future__ import annotations

import argparse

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
