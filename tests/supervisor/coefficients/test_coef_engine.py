"""Coefficient diagnostics on the engine model: sensor bias vs the component fault that
produces the same residual."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest

from plant.engine import Ambient, EngineModel, EngineParams, Health
from supervisor.coefficients.engine import (
    CASES,
    EngineStudy,
    calibrate_engine,
    component_signatures,
    run_case,
)


@pytest.fixture(scope="module")
def setup() -> dict[str, Any]:
    model = EngineModel(EngineParams())

    def steady(load_w: float, t0_k: float, health: Mapping[str, float]) -> Mapping[str, float]:
        return model.trim(load_w, Ambient(t0_k=t0_k), Health(**health)).outputs

    st = EngineStudy()
    rng = np.random.default_rng(11)
    cals = calibrate_engine(steady, st, None, rng)
    sigs = component_signatures(steady, st)
    results = {}
    for name, case in CASES.items():
        res = run_case(steady, cals, st, case["health"], case["bias"], 40, rng,
                       signatures=sigs)
        results[name] = res[-1]
    return {"results": results, "sigs": sigs}


def test_healthy_engine_raises_nothing(setup: dict[str, Any]) -> None:
    r = setup["results"]["healthy"]
    assert r["call"] == "healthy" and r["detected"] == []


def test_residual_alone_cannot_tell_cdp_bias_from_fouling(setup: dict[str, Any]) -> None:
    bias = setup["results"]["p3_bias"]["models"]["p3"]["delta_mean"]
    foul = setup["results"]["compressor_fouling"]["models"]["p3"]["delta_mean"]
    assert bias < -0.005 and foul < -0.005
    assert abs(bias - foul) < 0.001  # same p3 residual against the healthy model


@pytest.mark.parametrize(("case", "signal", "size"), [("p3_bias", "p3", -0.007),
                                                      ("texh_bias", "texh", 0.011)])
def test_sensor_bias_is_called_on_its_signal(setup: dict[str, Any], case: str, signal: str,
                                             size: float) -> None:
    r = setup["results"][case]
    assert r["call"] == "sensor_bias" and r["signal"] == signal
    assert r["detected"] == [signal]
    assert r["delta"] == pytest.approx(size, abs=0.001)


@pytest.mark.parametrize("case", ["compressor_fouling", "pt_efficiency"])
def test_component_fault_is_not_called_a_sensor_bias(setup: dict[str, Any], case: str) -> None:
    r = setup["results"][case]
    assert r["call"] == "component" and r["component"] == case
    assert len(r["detected"]) >= 2 and r["signal"] is None


def test_combined_fault_names_both(setup: dict[str, Any]) -> None:
    r = setup["results"]["fouling_and_p3_bias"]
    assert r["call"] == "component+sensor_bias"
    assert r["component"] == "compressor_fouling" and r["signal"] == "p3"
    assert r["delta"] == pytest.approx(CASES["fouling_and_p3_bias"]["bias"]["p3"], abs=0.003)


def test_texh_bias_and_pt_loss_look_alike_on_texh(setup: dict[str, Any]) -> None:
    res = setup["results"]
    a = res["texh_bias"]["models"]["texh"]["delta_mean"]
    b = res["pt_efficiency"]["models"]["texh"]["delta_mean"]
    assert abs(a - b) < 0.002 and res["texh_bias"]["call"] != res["pt_efficiency"]["call"]


def test_per_frame_step_uses_only_steady_stretches() -> None:
    from supervisor.coefficients.engine import build_monitor

    model = EngineModel(EngineParams())

    def steady(load_w: float, t0_k: float, health: Mapping[str, float]) -> Mapping[str, float]:
        return model.trim(load_w, Ambient(t0_k=t0_k), Health(**health)).outputs

    mon = build_monitor(steady, frame_rate_hz=10.0)  # 20-frame windows
    rng = np.random.default_rng(12)
    op = dict(steady(10e6, 288.15, {}))
    ramp = [mon.step({**op, "pe": 8e6 + 1e5 * k}) for k in range(40)]  # 1 MW/s: never steady
    assert all(r is None for r in ramp) and mon.points == 0
    out = [mon.step({k: v + rng.normal(0, 1e-4 * abs(v)) for k, v in op.items()})
           for _ in range(20)]
    assert out[-1] is not None and mon.points == 1 and out[-1]["call"] == "healthy"


def test_shipped_models_hold_at_reduced_ambient_pressure() -> None:
    # Envelope case: at 91 kPa the physical p3, wf and pe are 10 % below their ISO values at
    # the same corrected point; the monitor used to read that as sensor_bias:p3 or both.
    # In corrected quantities the healthy models predict the engine within the monitor's
    # detection threshold (0.4 %; what is left is the engine's own departure from
    # similarity, up to 0.34 % on wf at 86 kPa), and the same point read physically is
    # several percent off.
    from bus.corrected import corrected, divisor
    from supervisor.coefficients.engine import DEFAULT_CALIBRATION_PATH, load_engine_calibration

    cal = load_engine_calibration(DEFAULT_CALIBRATION_PATH)
    assert cal.corrected
    model = EngineModel(EngineParams())
    worst_corr = 0.0
    worst_raw = 0.0
    for t0, p0, pe_c in ((300.0, 91_000.0, 9.0e6), (275.0, 86_000.0, 12.0e6),
                         (290.0, 104_000.0, 7.0e6)):
        load = pe_c * divisor("pe", t0, p0)
        out = model.trim(load, Ambient(t0_k=t0, p0_pa=p0), Health()).outputs
        for c in cal.calibrations:
            y_model = float(c.model.predict([pe_c, t0])[0])
            y_corr = corrected(c.output, float(out[c.output]), t0, p0)
            worst_corr = max(worst_corr, abs(y_corr / y_model - 1.0))
            y_iso = float(c.model.predict([corrected("pe", load, t0), t0])[0])
            y_raw = corrected(c.output, float(out[c.output]), t0)  # p0 ignored
            worst_raw = max(worst_raw, abs(y_raw / y_iso - 1.0))
    assert worst_corr < 0.004, worst_corr
    assert worst_raw > 0.02, worst_raw
