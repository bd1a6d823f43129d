"""Coefficient diagnostics on the engine model: sensor bias vs the component deterioration
that produces the same residual, over the envelope."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest

from plant.engine import Ambient, EngineModel, EngineParams, Health, TrimError
from supervisor.coefficients.engine import (
    CASES,
    EngineStudy,
    calibrate_engine,
    component_sensitivities,
    run_case,
)


def _steady_map() -> Any:
    model = EngineModel(EngineParams())

    def steady(load_w: float, t0_k: float, p0_pa: float,
               health: Mapping[str, float]) -> Mapping[str, float] | None:
        try:
            return model.trim(load_w, Ambient(t0_k=t0_k, p0_pa=p0_pa), Health(**health)).outputs
        except TrimError:
            return None

    return steady


@pytest.fixture(scope="module")
def setup() -> dict[str, Any]:
    steady = _steady_map()
    st = EngineStudy(calibrations=3, grid=(6, 3, 2))
    rng = np.random.default_rng(11)
    cals = calibrate_engine(steady, st, None, rng)
    sens = component_sensitivities(steady, st)
    results = {name: run_case(steady, cals, st, case["health"], case["bias"], 30, rng,
                              sensitivities=sens, bias_from=case.get("bias_from", 0))[-1]
               for name, case in CASES.items()}
    return {"results": results, "cals": cals}


def test_models_fit_the_map_over_the_envelope(setup: dict[str, Any]) -> None:
    # 10-100 % load, 240-320 K, 85-105 kPa: the quartic in sqrt(pe) stays within 0.1 % RMS.
    for c in setup["cals"]:
        assert c.fit_error < 1e-3, (c.output, c.fit_error)


def test_healthy_engine_raises_nothing(setup: dict[str, Any]) -> None:
    r = setup["results"]["healthy"]
    assert r["call"] == "healthy" and r["detected"] == []


def test_residual_alone_cannot_tell_cdp_bias_from_fouling(setup: dict[str, Any]) -> None:
    bias = setup["results"]["p3_bias"]["models"]["p3"]["delta_mean"]
    foul = setup["results"]["compressor_fouling"]["models"]["p3"]["delta_mean"]
    assert bias < -0.005 and foul < -0.005
    assert abs(bias - foul) < 0.002  # about the same p3 residual against the healthy model


@pytest.mark.parametrize(("case", "signal", "size"), [("p3_bias", "p3", -0.007),
                                                      ("texh_bias", "texh", -0.011)])
def test_sensor_bias_is_called_on_its_signal(setup: dict[str, Any], case: str, signal: str,
                                             size: float) -> None:
    r = setup["results"][case]
    assert r["call"] == "sensor_bias" and r["signal"] == signal, r
    assert r["delta"] == pytest.approx(size, abs=0.002)


@pytest.mark.parametrize(("case", "module"), [("compressor_fouling", "compressor"),
                                              ("pt_efficiency", "power_turbine"),
                                              ("worn", None)])
def test_component_faults_and_wear_are_not_called_a_sensor_bias(
        setup: dict[str, Any], case: str, module: str | None) -> None:
    r = setup["results"][case]
    assert r["call"] == "component" and r["signal"] is None, r
    assert module is None or r["component"] == module
    assert len(r["detected"]) >= 2


def test_a_bias_appearing_on_a_worn_engine_is_a_sensor_bias(setup: dict[str, Any]) -> None:
    # Against the new engine the texh bias hides inside the worn engine's losses; against
    # the engine as found (the baseline) it is a change that only the sensor explains.
    r = setup["results"]["worn_then_texh_bias"]
    assert r["call"] == "sensor_bias" and r["signal"] == "texh", r
    assert r["delta"] == pytest.approx(-0.01, abs=0.003)
