"""The cross-model call on synthetic mean fault sizes δ̄ (supervisor/coefficients/components.py).

δ̄ is built from the shipped calibration's sensitivities S (δ per unit loss of each health
parameter, from the engine's steady map) and its spread σ (measured across the envelope):
a combination of losses is S h, a sensor bias adds b on one output, noise is a fraction of σ.
"""

from __future__ import annotations

import numpy as np
import pytest

from supervisor.coefficients.components import CallConfig, component_call
from supervisor.coefficients.engine import DEFAULT_CALIBRATION_PATH, load_engine_calibration

CAL = load_engine_calibration(DEFAULT_CALIBRATION_PATH)
SENS = CAL.sensitivities
SIGMA = np.array([c.delta_sigma for c in CAL.calibrations])
OUTS = SENS.outputs
CFG = CallConfig()
LOAD = 3.0  # spe = sqrt(9 MW): 60 % load


def _worn(rng: np.random.Generator) -> np.ndarray:
    """Every health parameter 0-4 % down (combustion 0-1 %), as the envelope campaigns."""
    return np.array([rng.uniform(0.0, 0.01 if p == "comb_eff" else 0.04) for p in SENS.params])


def _call(d: np.ndarray, baseline: np.ndarray | None = None, base_load: float = LOAD) -> dict:
    return component_call(list(d), SENS.matrix(LOAD), SENS, list(SIGMA), CFG,
                          None if baseline is None else (list(baseline),
                                                         SENS.matrix(base_load)))


def _noise(rng: np.random.Generator) -> np.ndarray:
    return rng.normal(0.0, 1.0, len(OUTS)) * SIGMA


def test_the_shipped_spread_was_measured() -> None:
    assert all(0.0 < s < 0.002 for s in SIGMA), SIGMA


def test_new_engine_is_healthy() -> None:
    rng = np.random.default_rng(1)
    for _ in range(30):
        r = _call(_noise(rng))
        assert r["call"] == "healthy" and r["detected"] == [], r


def test_any_combination_of_losses_is_a_component_deterioration() -> None:
    # No single fault signature matches a worn engine; the set of loss combinations does.
    rng = np.random.default_rng(2)
    s = SENS.matrix(LOAD)
    for _ in range(40):
        h = _worn(rng)
        if h.max() < 0.01:
            continue
        d = s @ h * (1.0 + rng.uniform(-0.03, 0.03, len(OUTS))) + _noise(rng)
        r = _call(d)
        assert r["call"] == "component" and r["signal"] is None, (h, r)


def test_one_component_fault_names_its_module() -> None:
    s = SENS.matrix(LOAD)
    for param, module in (("comp_eff", "compressor"), ("pt_eff", "power_turbine"),
                          ("ct_eff", "compressor_turbine")):
        h = np.array([0.02 if p == param else 0.0 for p in SENS.params])
        r = _call(s @ h)
        assert r["call"] == "component" and r["component"] == module, (param, r)


@pytest.mark.parametrize(("signal", "size"), [("p3", -0.007), ("texh", 0.011),
                                              ("texh", -0.008), ("wf", -0.01),
                                              ("ngg", -0.004)])
def test_a_bias_on_a_new_engine_is_a_sensor_bias(signal: str, size: float) -> None:
    d = np.zeros(len(OUTS))
    d[OUTS.index(signal)] = size
    r = _call(d + _noise(np.random.default_rng(3)))
    assert r["call"] == "sensor_bias" and r["signal"] == signal, r
    assert r["delta"] == pytest.approx(size, abs=3 * SIGMA[OUTS.index(signal)])


@pytest.mark.parametrize(("signal", "size"), [("p3", -0.01), ("texh", -0.01),
                                              ("wf", -0.015), ("ngg", -0.005)])
def test_a_bias_on_top_of_a_worn_engine_is_a_sensor_bias(signal: str, size: float) -> None:
    # Against the new engine the bias hides in the worn engine's losses (called component);
    # against the engine as found (the baseline, before the bias) only the sensor explains it.
    # (Biases the way a loss moves the signal, e.g. texh up, stay ambiguous: docs.)
    rng = np.random.default_rng(4)
    s = SENS.matrix(LOAD)
    for _ in range(5):
        worn = s @ _worn(rng)
        bias = np.zeros(len(OUTS))
        bias[OUTS.index(signal)] = size
        r = _call(worn + bias + _noise(rng), baseline=worn + _noise(rng))
        assert r["call"] == "sensor_bias" and r["signal"] == signal, r
        assert r["since"] == "baseline"


def test_a_worn_engine_at_another_load_is_no_change() -> None:
    # The sensitivities depend on the load: the same wear gives another δ̄ at 35 % load than
    # at 95 %; against the baseline that is not a bias.
    rng = np.random.default_rng(6)
    for _ in range(15):
        h = _worn(rng)
        for lo, hi in ((2.3, 3.75), (3.75, 2.3)):
            d0 = SENS.matrix(lo) @ h + _noise(rng)
            d1 = SENS.matrix(hi) @ h + _noise(rng)
            r = component_call(list(d1), SENS.matrix(hi), SENS, list(SIGMA), CFG,
                               (list(d0), SENS.matrix(lo)))
            assert r["call"] == "component", (h, r)


def test_a_new_component_fault_on_a_worn_engine_stays_component() -> None:
    rng = np.random.default_rng(5)
    s = SENS.matrix(LOAD)
    for _ in range(10):
        h0 = _worn(rng)
        h1 = h0.copy()
        h1[int(rng.integers(len(h1)))] += rng.uniform(0.01, 0.04)
        r = _call(s @ h1 + _noise(rng), baseline=s @ h0 + _noise(rng))
        assert r["call"] == "component", r


def test_a_bias_and_a_new_loss_together_are_both() -> None:
    s = SENS.matrix(LOAD)
    h0 = np.array([0.02, 0.01, 0.0, 0.02, 0.01, 0.02])
    h1 = h0.copy()
    h1[SENS.params.index("ct_eff")] += 0.03  # a compressor-turbine loss on top
    bias = np.zeros(len(OUTS))
    bias[OUTS.index("p3")] = -0.012
    r = _call(s @ h1 + bias, baseline=s @ h0)
    assert r["call"] == "component+sensor_bias" and r["signal"] == "p3", r


def test_a_bias_that_looks_like_a_loss_is_called_component() -> None:
    # An ngg bias upwards is what a compressor flow loss does: the models cannot tell.
    d = np.zeros(len(OUTS))
    d[OUTS.index("ngg")] = 0.004
    r = _call(d)
    assert r["call"] == "component" and r["component"] == "compressor", r
