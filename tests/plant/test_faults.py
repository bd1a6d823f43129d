"""Sensor and component faults: each kind produces the reading it should; validation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bus.errors import ConfigError
from bus.signals import SIGNAL_SPECS
from plant.faults import (
    ComponentFault,
    SensorFault,
    health_at,
    parse_component_fault,
    parse_fault,
    parse_sensor_fault,
    resolve_sensor_fault,
    sensor_fault_effects,
)
from plant.sensors import (
    DEFAULT_SPECS,
    MEASURED,
    SATURATION_SPANS,
    SLOT,
    SensorBank,
    SensorConfig,
)

DT = 0.01
TRUE = [10_000.0, 7_000.0, 1.5e6, 690.0, 770.0, 0.8, 288.15, 101_325.0, 1.5e7]
FULL_LOAD = {"ngg": 11_200.0, "npt": 7_500.0, "p3": 1.7e6, "t3": 692.0, "texh": 772.0,
             "wf": 0.875}


def quiet_bank(sigma_scale: float = 0.0) -> SensorBank:
    """No lags (readings follow the true value at once); noise scaled by ``sigma_scale``."""
    specs = {s: dataclasses.replace(DEFAULT_SPECS[s], lag_s=0.0, dead_s=0.0,
                                    sigma=DEFAULT_SPECS[s].sigma * sigma_scale,
                                    temp_coeff_per_k=0.0) for s in MEASURED}
    bank = SensorBank(SensorConfig(**specs), DT, seed=5)
    bank.reset(TRUE)
    return bank


def readings(faults: list[SensorFault], frames: int, bank: SensorBank | None = None,
             latched: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Times and readings (frames, 2, slots) with ``faults`` applied (already resolved)."""
    bank = bank or quiet_bank()
    ts, out = [], []
    for k in range(frames):
        t = k * DT
        eff = sensor_fault_effects(faults, t, SLOT, len(MEASURED), latched)
        out.append(bank.sample(TRUE, eff))
        ts.append(t)
    return np.array(ts), np.array(out)


def fault(**kw) -> SensorFault:
    return resolve_sensor_fault(parse_sensor_fault(kw, "t.toml", "f"), FULL_LOAD)


def test_bias_offsets_only_the_chosen_channel_in_its_window() -> None:
    f = fault(signal="t3", kind="bias", channel=1, start_s=0.1, end_s=0.3, value=12.0)
    t, r = readings([f], 40)
    j = SLOT["t3"]
    on = (t >= 0.1 - 1e-9) & (t < 0.3 - 1e-9)
    np.testing.assert_allclose(r[on, 0, j], TRUE[j] + 12.0)
    np.testing.assert_allclose(r[~on, 0, j], TRUE[j])
    np.testing.assert_allclose(r[:, 1, j], TRUE[j])


def test_bias_in_percent_of_full_load() -> None:
    f = fault(signal="p3", kind="bias", start_s=0.0, value_pct=-5.0)
    assert f.value == pytest.approx(-0.05 * FULL_LOAD["p3"])
    _, r = readings([f], 3)
    np.testing.assert_allclose(r[:, :, SLOT["p3"]], TRUE[SLOT["p3"]] - 0.05 * FULL_LOAD["p3"])


def test_drift_has_the_configured_slope() -> None:
    f = fault(signal="texh", kind="drift", channel="both", start_s=0.2, value=0.5)
    t, r = readings([f], 100)
    j = SLOT["texh"]
    on = t >= 0.2 - 1e-9
    slope = np.polyfit(t[on], r[on, 0, j], 1)[0]
    assert slope == pytest.approx(0.5, rel=1e-9)
    np.testing.assert_allclose(r[on, 1, j] - TRUE[j], 0.5 * (t[on] - 0.2), atol=1e-9)
    np.testing.assert_allclose(r[~on, :, j], TRUE[j])


def test_stuck_at_value_and_at_current_value_hold() -> None:
    bank = quiet_bank(sigma_scale=1.0)
    f = fault(signal="ngg", kind="stuck", channel=2, start_s=0.0, value=9_000.0)
    _, r = readings([f], 20, bank)
    np.testing.assert_array_equal(r[:, 1, SLOT["ngg"]], 9_000.0)
    assert np.std(r[:, 0, SLOT["ngg"]]) > 0.0  # channel 1 still noisy
    # without a value: held at the reading latched when it became active
    g = fault(signal="npt", kind="stuck", channel="both", start_s=0.0)
    latched = {0: (7_001.5, 6_998.0)}
    _, r = readings([g], 20, quiet_bank(sigma_scale=1.0), latched)
    np.testing.assert_array_equal(r[:, 0, SLOT["npt"]], 7_001.5)
    np.testing.assert_array_equal(r[:, 1, SLOT["npt"]], 6_998.0)


def test_scale_error_as_fraction_and_percent() -> None:
    f = fault(signal="wf", kind="scale", start_s=0.0, value_pct=2.0)
    assert f.value == pytest.approx(0.02)
    _, r = readings([f], 3)
    np.testing.assert_allclose(r[:, :, SLOT["wf"]], TRUE[SLOT["wf"]] * 1.02)


def test_noise_factor_multiplies_sigma() -> None:
    n = 3000
    f = fault(signal="t3", kind="noise", channel=1, start_s=0.0, value=4.0)
    _, r = readings([f], n, quiet_bank(sigma_scale=1.0))
    sigma = DEFAULT_SPECS["t3"].sigma
    se = sigma / math.sqrt(2 * (n - 1))
    assert abs(r[:, 0, SLOT["t3"]].std(ddof=1) - 4.0 * sigma) < 5 * 4.0 * se
    assert abs(r[:, 1, SLOT["t3"]].std(ddof=1) - sigma) < 5 * se


def test_out_of_range_reads_beyond_the_sensor_range() -> None:
    f = fault(signal="texh", kind="out_of_range", start_s=0.0)
    _, r = readings([f], 3)
    assert np.all(r[:, :, SLOT["texh"]] > SIGNAL_SPECS["texh"].range_max)
    low = fault(signal="p3", kind="out_of_range", start_s=0.0, value=-1.0)
    _, r = readings([low], 3)
    assert np.all(r[:, :, SLOT["p3"]] < SIGNAL_SPECS["p3"].range_min)


def test_several_faults_combine() -> None:
    a = fault(signal="t3", kind="bias", start_s=0.0, value=3.0)
    b = fault(signal="t3", kind="drift", start_s=0.0, value=1.0)
    t, r = readings([a, b], 50)
    np.testing.assert_allclose(r[:, 0, SLOT["t3"]], TRUE[SLOT["t3"]] + 3.0 + t, atol=1e-9)


def test_no_active_fault_gives_no_effects() -> None:
    f = fault(signal="t3", kind="bias", start_s=5.0, value=3.0)
    assert sensor_fault_effects([f], 1.0, SLOT, len(MEASURED)) is None


@pytest.mark.parametrize("table, field", [
    ({"signal": "egt", "kind": "bias", "start_s": 1.0, "value": 1.0}, "f.signal"),
    ({"signal": "t3", "kind": "wobble", "start_s": 1.0, "value": 1.0}, "f.kind"),
    ({"signal": "t3", "kind": "bias", "start_s": -1.0, "value": 1.0}, "f.start_s"),
    ({"signal": "t3", "kind": "bias", "start_s": 2.0, "end_s": 1.0, "value": 1.0}, "f.end_s"),
    ({"signal": "t3", "kind": "bias", "start_s": 1.0}, "f.value"),
    ({"signal": "t3", "kind": "bias", "start_s": 1.0, "value": 1.0, "value_pct": 1.0},
     "f.value_pct"),
    ({"signal": "t3", "kind": "noise", "start_s": 1.0, "value_pct": 1.0}, "f.value_pct"),
    ({"signal": "t3", "kind": "out_of_range", "start_s": 1.0, "value": 500.0}, "f.value"),
    ({"signal": "t3", "kind": "bias", "start_s": 1.0, "value": 1.0, "channel": 3}, "f.channel"),
    ({"signal": "t3", "kind": "bias", "start_s": 1.0, "value": math.nan}, "f.value"),
    ({"signal": "t3", "kind": "bias", "start_s": 1.0, "value": 1.0, "size": 2}, "f.size"),
])
def test_bad_sensor_fault_names_the_field(table: dict, field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_sensor_fault(table, "t.toml", "f")
    assert exc.value.field == field
    assert str(exc.value).startswith("t.toml: field ")


def test_parse_fault_dispatches_on_signal_or_param() -> None:
    assert isinstance(parse_fault({"signal": "t3", "kind": "bias", "start_s": 0.0, "value": 1.0},
                                  "x", "f"), SensorFault)
    assert isinstance(parse_fault({"param": "pt_eff", "kind": "step", "start_s": 0.0,
                                   "factor": 0.98}, "x", "f"), ComponentFault)
    with pytest.raises(ConfigError):
        parse_fault({"kind": "bias"}, "x", "f")


def test_health_step_factor_and_set() -> None:
    base = {"comp_eff": 1.0, "pt_eff": 1.0}
    fs = [parse_component_fault({"param": "comp_eff", "kind": "step", "start_s": 10.0,
                                 "factor": 0.97}, "x", "c"),
          parse_component_fault({"param": "pt_eff", "kind": "step", "start_s": 20.0,
                                 "value": 0.95, "end_s": 30.0}, "x", "c")]
    assert health_at(5.0, base, fs) == base
    assert health_at(15.0, base, fs)["comp_eff"] == pytest.approx(0.97)
    assert health_at(25.0, base, fs)["pt_eff"] == pytest.approx(0.95)
    assert health_at(35.0, base, fs)["pt_eff"] == pytest.approx(1.0)


def test_deterioration_rate_per_hour_and_hold_after_end() -> None:
    base = {"ct_eff": 1.0}
    f = parse_component_fault({"param": "ct_eff", "kind": "deterioration", "start_s": 0.0,
                               "rate_per_h": -0.036, "end_s": 100.0}, "x", "c")
    assert health_at(50.0, base, [f])["ct_eff"] == pytest.approx(1.0 - 0.036 * 50 / 3600)
    assert health_at(500.0, base, [f])["ct_eff"] == pytest.approx(1.0 - 0.036 * 100 / 3600)
    g = parse_component_fault({"param": "ct_eff", "kind": "deterioration", "start_s": 0.0,
                               "rate_per_s": -1e-4}, "x", "c")
    assert health_at(100.0, base, [g])["ct_eff"] == pytest.approx(0.99)


@pytest.mark.parametrize("table, field", [
    ({"param": "fan_eff", "kind": "step", "start_s": 0.0, "factor": 0.9}, "c.param"),
    ({"param": "pt_eff", "kind": "step", "start_s": 0.0}, "c.factor"),
    ({"param": "pt_eff", "kind": "step", "start_s": 0.0, "factor": 0.9, "value": 0.9},
     "c.factor"),
    ({"param": "pt_eff", "kind": "step", "start_s": 0.0, "factor": -1.0}, "c.factor"),
    ({"param": "pt_eff", "kind": "deterioration", "start_s": 0.0}, "c.rate_per_h"),
])
def test_bad_component_fault_names_the_field(table: dict, field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_component_fault(table, "x", "c")
    assert exc.value.field == field


def test_huge_fault_saturates_at_the_electrical_limit() -> None:
    spec = SIGNAL_SPECS["p3"]
    span = spec.range_max - spec.range_min
    up = fault(signal="p3", kind="bias", channel=1, start_s=0.0, value=1e9)
    down = fault(signal="p3", kind="bias", channel=2, start_s=0.0, value=-1e9)
    _, r = readings([up, down], 2)
    np.testing.assert_array_equal(r[:, 0, SLOT["p3"]], spec.range_max + SATURATION_SPANS * span)
    np.testing.assert_array_equal(r[:, 1, SLOT["p3"]], spec.range_min - SATURATION_SPANS * span)
