"""The virtual-sensor node on its own: bad input, configuration, defaults, observability."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from vs_harness import DETERIORATED, run, scenario

from bus.errors import ConfigError
from bus.messages import Actuator, Assignment, SensorFrame
from bus.signals import HEALTH_PARAMS, SIGNALS
from plant.sensors import SensorConfig
from virtual_sensor import observability
from virtual_sensor.config import TUNED_SIGNALS, VirtualConfig, load_virtual_config
from virtual_sensor.node import VirtualInputs, VirtualSensor


@pytest.fixture(scope="module")
def vs_and_frames() -> tuple[VirtualSensor, dict[str, float]]:
    vs = VirtualSensor()
    return vs, dict(vs._fallback, t0=288.15, p0=101325.0, pe=15.0e6)


def _frames(values: dict[str, float], k: int) -> tuple[SensorFrame, SensorFrame]:
    return tuple(SensorFrame(k=k, t=k * 0.01, src="plant", channel=c, values=dict(values))
                 for c in (1, 2))  # type: ignore[return-value]


def test_sensor_defaults_match_the_plant_instruments() -> None:
    cfg, plant = VirtualConfig(), SensorConfig()
    for s in SIGNALS:
        assert cfg.lag_s[s] == plant.spec(s).lag_s, s
        assert cfg.dead_s[s] == plant.spec(s).dead_s, s
        assert cfg.sigma[s] == pytest.approx(plant.sigma(s), rel=1e-3), s
    assert cfg.pe_lag_s == plant.spec("pe").lag_s
    assert cfg.p3_temp_coeff_per_k == plant.spec("p3").temp_coeff_per_k
    assert cfg.p3_temp_ref_k == plant.spec("p3").temp_ref_k


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match=r"sigma\.texh"):
        load_virtual_config({"sigma": {"texh": -1.0}}, "s.toml")
    with pytest.raises(ConfigError, match="bogus"):
        load_virtual_config({"bogus": 1}, "s.toml")
    with pytest.raises(ConfigError, match="tuner_divider"):
        load_virtual_config({"tuner_divider": 0}, "s.toml")
    with pytest.raises(ConfigError, match="informs"):
        load_virtual_config({"informs": {"texh": ["nonsense"]}}, "s.toml")
    cfg = load_virtual_config({"sigma": {"texh": 0.8}, "gate": 9.0}, "s.toml")
    assert cfg.sigma["texh"] == 0.8 and cfg.sigma["ngg"] == 5.0 and cfg.gate == 9.0


def test_garbage_frames_are_rejected_and_counted(vs_and_frames) -> None:
    vs = VirtualSensor()
    good = vs_and_frames[1]
    est = vs.step(VirtualInputs(sensors=_frames(good, 0)))
    assert est.status == "tuning"
    bad = dict(good, ngg=math.nan, p3=-5.0, t3=math.inf, texh="hot", npt=None)
    weird = SensorFrame(k=1, t=0.01, src="plant", channel=2, values="not a map")  # type: ignore[arg-type]
    for k, sensors in enumerate([(_frames(bad, 1)[0], weird), (None, None),
                                 (SensorFrame(k=3, t=0.03, src="x", channel=1, values={}), None)],
                                start=1):
        est = vs.step(VirtualInputs(sensors=sensors,  # type: ignore[arg-type]
                                    actuator=Actuator(k=k, t=k * 0.01, src="plant",
                                                      wf_demand=0.8, wf_applied=math.nan,
                                                      lane="A", epoch=0, source="assigned")))
        assert all(math.isfinite(v) for v in est.values.values())
        assert all(math.isfinite(v) for v in est.health.values())
    est = vs.step(VirtualInputs(sensors=None))  # type: ignore[arg-type]
    assert all(math.isfinite(v) for v in est.values.values())
    for s in ("ngg", "p3", "t3", "texh", "npt"):
        assert vs.rejected[s] >= 1, s
    assert vs.rejected["actuator"] >= 1


def test_assignment_channels_and_kappa_are_used(vs_and_frames) -> None:
    vs = VirtualSensor()
    good = vs_and_frames[1]
    f1, f2 = _frames(good, 0)
    f2 = msgspec.structs.replace(f2, values=dict(good, texh=good["texh"] + 500.0))
    a = Assignment(k=0, t=0.0, src="supervisor", epoch=3, active_lane="A", mode="normal",
                   sources={}, kappa={"texh": 0.25, "p3": 7.0},
                   channels={"texh": (1,)})
    vs.step(VirtualInputs(sensors=(f1, f2), assignment=a))
    avg, count = vs._measure(VirtualInputs(sensors=(f1, f2), assignment=a))
    assert avg["texh"] == good["texh"] and count["texh"] == 1
    est = vs.step(VirtualInputs(sensors=(f1, f2), assignment=a))
    assert est.kappa["texh"] == 0.25 and est.kappa["p3"] == 1.0
    assert est.status == "degraded"
    est = vs.step(VirtualInputs(sensors=(f1, f2), assignment=a, kappa={"texh": 0.0}))
    assert est.kappa["texh"] == 0.0 and est.kappa["p3"] == 1.0  # override wins


def test_never_diverges_under_stuck_zero_nan_and_load_step() -> None:
    def mutate(k: int, frames: tuple) -> tuple:
        f1, f2 = frames
        v1, v2 = dict(f1.values), dict(f2.values)
        if k >= 800:  # CDP stuck at zero on both channels (in range, so not rejected)
            v1["p3"] = v2["p3"] = 0.0
        if k % 7 == 0:
            v1["texh"] = math.nan
        if k % 11 == 0:
            v2["npt"] = math.inf
        return (msgspec.structs.replace(f1, values=v1), msgspec.structs.replace(f2, values=v2))

    sc = scenario(30.0, {"initial_frac": 0.8, "changes": [{"t_s": 4.0, "frac": 0.3},
                                                         {"t_s": 14.0, "frac": 1.0,
                                                          "ramp_s": 3.0}]}, DETERIORATED)
    tr, vs = run(sc, mutate=mutate, every=5)
    lo, hi = vs.config.health_bounds
    for p in HEALTH_PARAMS:
        h = tr["health"][p]
        assert np.all(np.isfinite(h)) and np.all((h >= lo) & (h <= hi)), p
    for s in SIGNALS:
        assert np.all(np.isfinite(tr["virtual"][s])), s
    assert vs.rejected["texh"] > 0 and vs.rejected["npt"] > 0
    assert vs.tuner.gated > 0  # the stuck CDP innovations
    assert np.all(np.isfinite(vs.tuner.P)) and np.all(np.linalg.eigvalsh(vs.tuner.P) > -1e-12)
    # The good signals still track through the load steps.
    m = tr["t"] > 20.0
    for s in ("ngg", "npt", "t3"):
        err = np.abs(tr["virtual"][s][m] - tr["lagged"][s][m]).max() / vs.config.sigma[s]
        assert err < 5.0, (s, err)


def test_observability_table_from_the_model() -> None:
    from plant.engine import EngineModel

    cfg = VirtualConfig()
    model = EngineModel()
    table = observability.informs_table(model, cfg)
    assert set(table) == set(TUNED_SIGNALS)
    # Seed 1: a CDP fault leaves power-turbine efficiency estimable ...
    assert "pt_eff" not in table["p3"] and table["p3"]
    # ... and power-turbine efficiency is informed by the exhaust temperature.
    assert "pt_eff" in table["texh"]
    # pt_eff does not act on the gas generator: no ngg, p3 or t3 sensitivity.
    H = observability.design_h(model, cfg)
    j = HEALTH_PARAMS.index("pt_eff")
    for s in ("ngg", "p3", "t3"):
        assert abs(H[TUNED_SIGNALS.index(s), j]) < 1e-3 * np.abs(H[TUNED_SIGNALS.index(s)]).max()
    # All six free: one direction is not observable; comb_eff pinned by its prior removes it.
    Hn = observability.normalised(H, TUNED_SIGNALS, cfg)
    assert np.linalg.matrix_rank(Hn, tol=1e-6 * np.abs(Hn).max()) == 5
    assert np.all(observability.observability(Hn, observability.free_params(cfg)) >= 0.95)


def test_observability_cli_prints_the_tables(capsys) -> None:
    assert observability.main(["--load", "1.0"]) == 0
    out = capsys.readouterr().out
    assert "Compensation table" in out and "comb_eff" in out


def test_bench_virtual_runs_and_writes_json(tmp_path) -> None:
    import json

    from deploy.cli import main

    out = tmp_path / "virtual.json"
    assert main(["bench", "virtual", "--quick", "--seconds", "1", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["frames"] == 100 and r["tuner_updates"] >= 9
    assert 0.0 < r["p50_ms"] <= r["p99_ms"] <= r["max_ms"]
    assert main(["bench", "virtual", "--seconds", "-1"]) == 2


def test_linearised_sensitivity_matches_trimmed_differences() -> None:
    from plant.engine import Ambient, EngineModel, Health, sensitivity
    from virtual_sensor.rtm import linear_sensitivity

    model = EngineModel()
    h = Health(comp_eff=0.98, ct_flow=1.01, pt_eff=0.99)
    op = model.trim(10e6, Ambient(), h)
    a = sensitivity(model, 10e6, op.x[1], Ambient(), h, TUNED_SIGNALS)
    b = linear_sensitivity(model, op.x, op.wf_kgps, 10e6, Ambient(), h, TUNED_SIGNALS)
    scale = np.abs(a.H).max(axis=1, keepdims=True)
    assert np.abs(a.H - b.H).max() / scale.max() < 5e-3
    assert np.all(np.abs(a.H - b.H) / scale < 1e-2)


def test_estimates_pass_the_bus_codec(vs_and_frames) -> None:
    from bus.codec import decode, encode
    from bus.messages import VirtualEstimate

    vs = VirtualSensor()
    good = vs_and_frames[1]
    # Frame 0 without any usable reading still gives a finite, valid estimate ...
    est0 = vs.step(VirtualInputs(sensors=(None, None)))
    assert est0.status == "init"
    # ... and so do normal frames.
    for k in range(3):
        est = vs.step(VirtualInputs(sensors=_frames(good, k)))
        back = decode(encode(est), VirtualEstimate)
        assert back.values == est.values and back.status == est.status
    decode(encode(est0), VirtualEstimate)
