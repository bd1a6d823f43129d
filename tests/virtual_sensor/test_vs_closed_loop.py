"""Acceptance of the virtual sensor in closed loop against the Plant node.

Every plant here differs from the RTM in ways the RTM is not told: other duct losses
(``MISMATCHED_PLANT``), sensor calibration biases within spec, and (where stated) health.
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pytest
from vs_harness import (
    BIASES,
    DETERIORATED,
    KappaFromResiduals,
    run,
    scenario,
)

from bus.signals import HEALTH_PARAMS, SIGNALS
from plant.scenario import load_scenario
from plant.sensors import load_sensor_config
from virtual_sensor.config import TUNED_SIGNALS, VirtualConfig
from virtual_sensor.plots import write_tuner_plots

CFG = VirtualConfig()
SIGMA = {s: CFG.sigma[s] for s in SIGNALS}


def _window(tr: dict, a: float, b: float) -> np.ndarray:
    return (tr["t"] >= a) & (tr["t"] < b)


def _max_err_sigma(tr: dict, m: np.ndarray) -> dict[str, float]:
    return {s: float(np.max(np.abs(tr["virtual"][s][m] - tr["lagged"][s][m])) / SIGMA[s])
            for s in TUNED_SIGNALS}


@pytest.fixture(scope="module")
def deteriorated_run() -> dict:
    sc = scenario(100.0, {"initial_frac": 1.0, "changes": [{"t_s": 60.0, "frac": 0.1},
                                                          {"t_s": 80.0, "frac": 1.0}]},
                  DETERIORATED)
    tr, vs = run(sc, every=1)
    tr["informs"] = vs.informs
    return tr


def test_untuned_rtm_is_off_by_many_sigma() -> None:
    sc = scenario(15.0, {"initial_frac": 1.0}, DETERIORATED)
    frozen = dict.fromkeys(SIGNALS, 0.0)
    tr, vs = run(sc, kappa_fn=lambda t, m, v: frozen)
    err = _max_err_sigma(tr, _window(tr, 10.0, 15.0))
    assert all(h == 1.0 for h in vs.tuner.psi)
    assert max(err.values()) > 10.0, err
    assert sum(e > 3.0 for e in err.values()) >= 3, err


def test_tuned_virtual_signals_track_at_steady_state(deteriorated_run: dict) -> None:
    err = _max_err_sigma(deteriorated_run, _window(deteriorated_run, 45.0, 60.0))
    assert all(e < 1.0 for e in err.values()), err


def test_tuned_virtual_signals_track_through_load_rejection_and_acceptance(
        deteriorated_run: dict) -> None:
    tr = deteriorated_run
    assert np.ptp(tr["truth"]["npt"][_window(tr, 60.0, 100.0)]) > 500.0  # a real transient
    err = _max_err_sigma(tr, _window(tr, 60.0, 100.0))
    assert all(e < 3.0 for e in err.values()), err


def test_health_estimates_converge(deteriorated_run: dict) -> None:
    tr = deteriorated_run
    m = _window(tr, 55.0, 60.0)
    for p in HEALTH_PARAMS:
        est = 100.0 * float(np.mean(tr["health"][p][m] - 1.0))
        true = 100.0 * float(np.mean(tr["true_health"][p][m] - 1.0))
        assert abs(est - true) < 0.3, (p, est, true)


def _texh_drift(compensate: bool) -> tuple[dict, object]:
    sc = load_scenario("texh_drift_both")
    sensors = load_sensor_config({s: {"bias": b} for s, b in BIASES.items()}, "<test>")
    sc = dataclasses.replace(sc, sensors=sensors)
    sigma_a = {s: math.hypot(CFG.sigma[s] / math.sqrt(2.0), CFG.model_sigma[s])
               for s in TUNED_SIGNALS}
    kappa = KappaFromResiduals(sigma_a, tau_min=4.0, tau_max=8.0) if compensate else None
    return run(sc, kappa_fn=kappa, every=5)


@pytest.fixture(scope="module")
def texh_runs() -> dict[str, dict]:
    return {"with": _texh_drift(True)[0], "without": _texh_drift(False)[0]}


def test_texh_drift_compensation_stops_pt_eff_following(texh_runs: dict, tmp_path) -> None:
    """Seed 1 "Progressive Texh fault"; set DUALLANE_PLOT_DIR to keep the Fig. 7-8 plots."""
    plot_dir = os.environ.get("DUALLANE_PLOT_DIR") or tmp_path
    w, wo = texh_runs["with"], texh_runs["without"]
    at_start = _window(w, 28.0, 30.0)
    end = _window(w, 75.0, 80.0)

    during = _window(w, 30.0, 80.0)

    def moved(tr: dict, p: str, m: np.ndarray) -> float:
        """Largest departure of the estimate from its value before the drift [pp]."""
        ref = float(np.mean(tr["health"][p][at_start]))
        return 100.0 * float(np.max(np.abs(tr["health"][p][m] - ref)))

    # Without compensation the tuner explains the drifting reading away: pt_eff follows.
    assert moved(wo, "pt_eff", during) > 1.0, moved(wo, "pt_eff", during)
    assert moved(wo, "pt_eff", end) > 1.0, moved(wo, "pt_eff", end)
    # With it, texh is isolated (kappa -> 0), the part of the drift the tuner had absorbed
    # before the confirmation is rolled back, and pt_eff stays where it was.
    assert w["kappa"]["texh"][end].max() == 0.0
    assert w["kappa"]["texh"][at_start].min() == 1.0
    assert moved(w, "pt_eff", end) < 0.2, moved(w, "pt_eff", end)
    assert moved(w, "pt_eff", end) < 0.1 * moved(wo, "pt_eff", end)
    # Seed 1, Figs. 7-8: health indices and correction factors over time.
    for name, tr in texh_runs.items():
        idx = {p: 100.0 * (tr["health"][p] - 1.0) for p in HEALTH_PARAMS}
        true = {p: 100.0 * (tr["true_health"][p] - 1.0) for p in HEALTH_PARAMS}
        paths = write_tuner_plots(tr["t"], idx, tr["kappa"], plot_dir, prefix=f"{name}_",
                                  title=f"texh drift, {name} compensation", true_indices=true,
                                  events={"drift": 30.0})
        assert all(p.stat().st_size > 10_000 for p in paths)


def test_cdp_hard_fault_freezes_cdp_parameters_pt_eff_still_tracks() -> None:
    sc = scenario(70.0, {"initial_frac": 1.0}, {},
                  sensor_faults=[{"signal": "p3", "channel": "both", "kind": "bias",
                                  "start_s": 28.0, "value_pct": -10.0}],
                  component_faults=[{"param": "pt_eff", "kind": "step", "start_s": 35.0,
                                     "value": 0.99}])
    # The supervisor has isolated the CDP sensors; only their factor is fed.
    sigma_a = {"p3": math.hypot(CFG.sigma["p3"] / math.sqrt(2.0), CFG.model_sigma["p3"])}
    tr, vs = run(sc, kappa_fn=KappaFromResiduals(sigma_a), every=5)
    assert tr["kappa"]["p3"][_window(tr, 29.0, 70.0)].max() == 0.0
    frozen = vs.informs["p3"]
    assert frozen and "pt_eff" not in frozen
    after = _window(tr, 28.5, 70.0)
    for p in frozen:
        assert np.ptp(tr["health"][p][after]) < 1e-4, p
    m = _window(tr, 65.0, 70.0)
    assert abs(100.0 * float(np.mean(tr["health"]["pt_eff"][m]) - 0.99)) < 0.3
    before = _window(tr, 30.0, 35.0)
    assert float(np.mean(tr["health"]["pt_eff"][before])) > 0.995  # it did move
    pre = _window(tr, 26.0, 28.0)
    # and they hold the values from before the fault (the fault comes after the tuner's
    # acquisition: no roll-back target before it ends)
    for p in frozen:
        assert abs(float(np.mean(tr["health"][p][after]) - np.mean(tr["health"][p][pre]))) \
            < 5e-4, p
