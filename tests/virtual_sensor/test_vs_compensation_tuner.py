"""Correction factors (eq. 28), parameter factors (eq. 27) and the Kalman tuner core."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from virtual_sensor.compensation import correction_factor, parameter_factors
from virtual_sensor.tuner import KalmanTuner


def test_correction_factor_shape() -> None:
    assert correction_factor(0.5, 2.0, 6.0) == 1.0
    assert correction_factor(2.0, 2.0, 6.0) == 1.0
    assert correction_factor(4.0, 2.0, 6.0) == pytest.approx(0.5)
    assert correction_factor(-5.0, 2.0, 6.0) == pytest.approx(0.25)
    assert correction_factor(6.0, 2.0, 6.0) == 0.0
    assert correction_factor(60.0, 2.0, 6.0) == 0.0
    assert correction_factor(math.nan, 2.0, 6.0) == 0.0
    with pytest.raises(ValueError):
        correction_factor(1.0, 3.0, 3.0)


@given(st.floats(0, 100), st.floats(0, 100))
def test_correction_factor_monotone_and_bounded(a: float, b: float) -> None:
    lo, hi = sorted((a, b))
    ka, kb = correction_factor(lo, 2.0, 6.0), correction_factor(hi, 2.0, 6.0)
    assert 0.0 <= kb <= ka <= 1.0


def test_parameter_factors_product_of_informing_sensors() -> None:
    informs = {"p3": ("comp_eff", "comp_flow"), "texh": ("pt_eff", "comp_flow")}
    lam = parameter_factors({"p3": 0.5, "texh": 0.4, "ngg": 0.0}, informs,
                            params=("comp_eff", "comp_flow", "pt_eff", "comb_eff"))
    np.testing.assert_allclose(lam, [0.5, 0.2, 0.4, 1.0])
    lam = parameter_factors({"p3": math.nan, "texh": 7.0}, informs,
                            params=("comp_eff", "comp_flow", "pt_eff"))
    np.testing.assert_allclose(lam, [0.0, 0.0, 1.0])


def _tuner(n: int) -> KalmanTuner:
    return KalmanTuner(np.ones(n), np.full(n, 0.05), np.full(n, 1e-4), (0.8, 1.2), gate=5.0)


def test_tuner_converges_on_linear_model() -> None:
    rng = np.random.default_rng(1)
    n, m = 4, 5
    H = rng.normal(size=(m, n))
    truth = np.array([0.98, 1.01, 0.97, 1.02])
    tuner = _tuner(n)
    R = np.full(m, 0.01**2)
    lam = np.ones(n)
    for _ in range(300):
        tuner.predict(lam)
        z = H @ (truth - tuner.psi) + rng.normal(0, 0.01, m)
        tuner.update(z, H, R, lam)
    np.testing.assert_allclose(tuner.psi, truth, atol=3e-3)
    assert tuner.gated < 10


def test_tuner_freezes_parameters_with_zero_factor() -> None:
    rng = np.random.default_rng(2)
    H = rng.normal(size=(5, 3))
    tuner = _tuner(3)
    lam = np.array([1.0, 0.0, 1.0])
    P11 = tuner.P[1, 1]
    for _ in range(50):
        tuner.predict(lam)
        tuner.update(H @ (np.array([0.95, 0.95, 0.95]) - tuner.psi), H, np.full(5, 1e-4), lam)
    assert tuner.psi[1] == 1.0
    assert tuner.P[1, 1] <= P11
    assert abs(tuner.psi[0] - 1.0) > 1e-3


def test_tuner_rejects_nan_and_outliers_and_stays_bounded() -> None:
    H = np.eye(3)
    tuner = _tuner(3)
    lam = np.ones(3)
    ok = tuner.update(np.array([math.nan, 0.0, 1e6]), H, np.full(3, 1e-4), lam)
    assert ok.tolist() == [False, True, False]
    assert tuner.gated == 2
    for _ in range(1000):
        tuner.predict(lam)
        tuner.update(np.array([0.3, -0.3, 0.3]), H, np.full(3, 1e-2), lam)
    assert np.all(tuner.psi <= 1.2) and np.all(tuner.psi >= 0.8)
    assert np.all(np.isfinite(tuner.P))
    assert np.all(np.linalg.eigvalsh(tuner.P) >= -1e-12)
