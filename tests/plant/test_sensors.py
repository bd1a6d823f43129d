"""Sensor models: noise statistics, lags, dead time, coupling, seeding (seed 1 eqs. 29-32)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bus.errors import ConfigError
from plant.sensors import (
    DEFAULT_SPECS,
    MEASURED,
    SLOT,
    SensorBank,
    SensorConfig,
    channel_generators,
    load_sensor_config,
)

DT = 0.01
TRUE = [10_000.0, 7_000.0, 1.5e6, 690.0, 770.0, 0.8, 288.15, 101_325.0, 1.5e7]


def quiet_config(**changes: dict) -> SensorConfig:
    """Every sensor noiseless; ``changes`` override fields per signal."""
    specs = {s: dataclasses.replace(DEFAULT_SPECS[s], sigma=0.0, temp_coeff_per_k=0.0)
             for s in MEASURED}
    for s, kw in changes.items():
        specs[s] = dataclasses.replace(specs[s], **kw)
    return SensorConfig(**specs)


def run(bank: SensorBank, inputs: list[list[float]]) -> np.ndarray:
    return np.array([bank.sample(x) for x in inputs])  # (frames, 2, slots)


def test_noise_sigma_matches_configuration_on_both_channels() -> None:
    cfg = SensorConfig()
    bank = SensorBank(cfg, DT, seed=7)
    bank.reset(TRUE)
    n = 4000
    r = run(bank, [TRUE] * n)
    clean = np.array(bank.clean(TRUE))  # constant input: the clean value stays the true one
    for s in ("ngg", "npt", "t3", "texh", "wf"):
        j = SLOT[s]
        sigma = cfg.sigma(s)
        for c in (0, 1):
            sd = r[:, c, j].std(ddof=1)
            # standard error of a sample sigma is sigma / sqrt(2 (n - 1)); allow 5 of them
            assert abs(sd - sigma) < 5 * sigma / math.sqrt(2 * (n - 1)), (s, c, sd, sigma)
            assert abs(r[:, c, j].mean() - clean[j]) < 5 * sigma / math.sqrt(n)
        # independent channels: correlation within 5 / sqrt(n) of zero
        rho = np.corrcoef(r[:, 0, j], r[:, 1, j])[0, 1]
        assert abs(rho) < 5 / math.sqrt(n)


def test_rake_average_sigma_follows_from_elements() -> None:
    cfg = SensorConfig()
    spec = cfg.spec("texh")
    assert spec.elements > 1
    assert cfg.sigma("texh") == pytest.approx(spec.sigma / math.sqrt(spec.elements))
    assert cfg.sigmas()["texh"] == cfg.sigma("texh")


def test_non_redundant_signals_are_one_reading_on_both_channels() -> None:
    bank = SensorBank(SensorConfig(), DT, seed=1)
    bank.reset(TRUE)
    r = run(bank, [TRUE] * 20)
    for s in ("t0", "p0", "pe"):
        np.testing.assert_array_equal(r[:, 0, SLOT[s]], r[:, 1, SLOT[s]])
    assert not np.array_equal(r[:, 0, SLOT["ngg"]], r[:, 1, SLOT["ngg"]])


@pytest.mark.parametrize("signal", ["texh", "p3", "wf"])
def test_lag_has_the_configured_time_constant(signal: str) -> None:
    tau = DEFAULT_SPECS[signal].lag_s
    bank = SensorBank(quiet_config(), DT, seed=1)
    bank.reset(TRUE)
    j = SLOT[signal]
    stepped = list(TRUE)
    stepped[j] = TRUE[j] * 1.1
    frames = int(5 * tau / DT) + 5
    r = run(bank, [stepped] * frames)[:, 0, j]
    frac = (r - TRUE[j]) / (stepped[j] - TRUE[j])
    n = np.arange(1, frames + 1)
    np.testing.assert_allclose(frac, 1.0 - np.exp(-n * DT / tau), rtol=1e-9, atol=1e-12)
    # the 63.2 % point is reached at t = tau (to one frame)
    k63 = int(np.argmax(frac >= 1.0 - math.exp(-1.0)))
    assert abs((k63 + 1) * DT - tau) <= DT + 1e-12


def test_dead_time_delays_the_speed_probe() -> None:
    cfg = quiet_config(npt={"lag_s": 0.0, "dead_s": 0.05})
    bank = SensorBank(cfg, DT, seed=1)
    bank.reset(TRUE)
    j = SLOT["npt"]
    stepped = list(TRUE)
    stepped[j] += 100.0
    r = run(bank, [stepped] * 10)[:, 1, j]
    # 0.05 s = 5 frames: the reading moves at the 6th frame after the step is applied
    np.testing.assert_array_equal(r[:5], TRUE[j])
    np.testing.assert_array_equal(r[5:], stepped[j])


def test_pressure_scale_bias_and_temperature_coupling() -> None:
    k, t_ref = 2e-5, 600.0
    cfg = quiet_config(p3={"lag_s": 0.0, "temp_coeff_per_k": k, "temp_ref_k": t_ref,
                           "scale": 0.01, "bias": (500.0, -500.0)},
                       t3={"lag_s": 0.0})
    bank = SensorBank(cfg, DT, seed=1)
    bank.reset(TRUE)
    r = np.array(bank.sample(TRUE))
    p, t = TRUE[SLOT["p3"]], TRUE[SLOT["t3"]]
    expected = p * (1 + 0.01 + k * (t - t_ref))
    assert r[0, SLOT["p3"]] == pytest.approx(expected + 500.0, rel=1e-12)
    assert r[1, SLOT["p3"]] == pytest.approx(expected - 500.0, rel=1e-12)


def test_same_seed_same_readings_different_seed_different() -> None:
    def readings(seed: int) -> np.ndarray:
        bank = SensorBank(SensorConfig(), DT, seed=seed)
        bank.reset(TRUE)
        return run(bank, [TRUE] * 600)  # crosses a noise-block boundary

    a, b, c = readings(3), readings(3), readings(4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[:, :, :6], c[:, :, :6])


def test_channel_generators_are_independent_streams() -> None:
    g1, g2 = channel_generators(11)
    assert not np.array_equal(g1.standard_normal(8), g2.standard_normal(8))


def test_partial_sensor_table_keeps_other_defaults() -> None:
    cfg = load_sensor_config({"texh": {"lag_s": 1.0}}, "x.toml")
    assert cfg.spec("texh").lag_s == 1.0
    assert cfg.spec("texh").elements == DEFAULT_SPECS["texh"].elements
    assert cfg.spec("ngg") == DEFAULT_SPECS["ngg"]


@pytest.mark.parametrize("table, field", [
    ({"egt": {"lag_s": 1.0}}, "sensors.egt"),
    ({"texh": {"lag_s": -1.0}}, "sensors.texh.lag_s"),
    ({"texh": {"sigma": "big"}}, "sensors.texh.sigma"),
    ({"texh": {"elements": 0}}, "sensors.texh.elements"),
])
def test_bad_sensor_table_names_the_field(table: dict, field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load_sensor_config(table, "x.toml")
    assert exc.value.field == field
    assert "x.toml" in str(exc.value)
