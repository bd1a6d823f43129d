"""Model, probing, RLS, detection/isolation/estimation and the monitor, on small systems."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from bus.errors import UserError
from instruments.studies.paper import EQ17
from supervisor.coefficients import (
    BIAS,
    AdapterConfig,
    CoefficientMonitor,
    MonitorConfig,
    ProbingConfig,
    RecursiveLeastSquares,
    SteadyDetector,
    SteadyPointAdapter,
    Structure,
    calibrate,
    error_vector,
    fault_size,
    fit_least_squares,
    isolate,
    probe,
    projections,
    structure_directions,
    threshold_from_calibrations,
)

S = Structure.from_names(("a", "b"), ("1", "a", "a^2", "a*b"))
TRUE = np.array([1.0, 2.0, 0.5, 0.8])


def _data(n: int, rng: np.random.Generator, coef: np.ndarray = TRUE, noise: float = 0.0):
    u = rng.uniform([0.5, 0.5], [2.0, 2.0], (n, 2))
    return u, S.matrix(u) @ coef + rng.normal(0.0, noise, n) if noise else S.matrix(u) @ coef


def test_structure_names_round_trip_and_errors() -> None:
    s = Structure.from_names(("tps", "rpm"), ("1", "tps^2*rpm", "rpm"))
    assert s.regressors == ((0, 0), (2, 1), (0, 1))
    assert s.names == ("1", "tps^2*rpm", "rpm")
    with pytest.raises(UserError):
        Structure.from_names(("tps",), ("1", "rpm"))
    with pytest.raises(UserError):
        Structure.from_names(("tps",), ("1", "1"))
    with pytest.raises(UserError):
        Structure(("tps",), ((0,),), scales=(0.0,))


def test_offsets_and_scales_normalise_inputs() -> None:
    s = Structure.from_names(("x",), ("1", "x", "x^2"), scales=(2.0,), offsets=(10.0,))
    assert np.allclose(s.matrix([[12.0]]), [[1.0, 1.0, 1.0]])


def test_least_squares_recovers_coefficients() -> None:
    u, y = _data(50, np.random.default_rng(0))
    assert np.allclose(fit_least_squares(S, u, y).vector, TRUE, atol=1e-9)
    with pytest.raises(UserError):
        fit_least_squares(S, u[:3], y[:3])


def test_error_vector_of_a_uniform_scale_is_uniform() -> None:
    h = np.array([-3.0, 7.0, 0.4])
    assert np.allclose(error_vector(h, 1.1 * h), -0.1)
    with pytest.raises(UserError):
        error_vector([0.0, 1.0], [1.0, 1.0])


def test_eq11_directions_for_eq17() -> None:
    d = structure_directions(EQ17)
    # EQ17 order: 1, tps, tps^2, tps^3, rpm, tps*rpm
    assert np.allclose(d["tps"], np.array([0, 1, 1, 1, 0, 1]) / 2.0)
    assert np.allclose(d["rpm"], np.array([0, 0, 0, 0, 1, 1]) / math.sqrt(2.0))
    assert np.allclose(d[BIAS], np.ones(6) / math.sqrt(6.0))


def test_projection_isolates_the_path_the_change_lies_on() -> None:
    d = structure_directions(EQ17)
    e = np.array([0.0, 0.0, 0.0, 0.0, 0.3, 0.25])
    assert isolate(projections(e, d)) == "rpm"
    assert isolate(projections(-0.1 * np.ones(6), d)) == BIAS


def test_threshold_is_kappa_times_norm_of_spread() -> None:
    runs = np.array([[1.0, 10.0], [1.2, 10.0], [0.8, 10.0]])
    h, tau = threshold_from_calibrations(runs, kappa=2.0, normalised=False)
    assert np.allclose(h, [1.0, 10.0])
    assert tau == pytest.approx(2.0 * 0.2)
    _, tau_n = threshold_from_calibrations(runs, kappa=1.0, normalised=True)
    assert tau_n == pytest.approx(0.2)
    with pytest.raises(UserError):
        threshold_from_calibrations(runs, kappa=0.5)


def test_fault_size_is_fraction_of_healthy_model() -> None:
    assert fault_size(110.0, 100.0) == pytest.approx(0.10)


def test_rls_converges_and_forgetting_tracks_a_change() -> None:
    rng = np.random.default_rng(1)
    rls = RecursiveLeastSquares(np.zeros(4), 1e4, forgetting=0.95)
    u, y = _data(300, rng)
    for ui, yi in zip(u, y, strict=True):
        rls.update(S.matrix(ui)[0], yi)
    assert np.allclose(rls.theta, TRUE, atol=1e-6)
    changed = TRUE * np.array([1.0, 1.0, 1.0, 0.5])
    u, y = _data(300, rng, changed)
    for ui, yi in zip(u, y, strict=True):
        rls.update(S.matrix(ui)[0], yi)
    assert np.allclose(rls.theta, changed, atol=1e-4)
    with pytest.raises(UserError):
        RecursiveLeastSquares(np.zeros(2), 1.0, forgetting=1.5)


def test_adapter_updates_once_per_point_and_only_on_error() -> None:
    rng = np.random.default_rng(2)
    u, y = _data(40, rng)
    healthy = fit_least_squares(S, u, y)
    info = S.matrix(u).T @ S.matrix(u) / len(u)
    ad = SteadyPointAdapter(healthy, info, AdapterConfig(tolerance=0.01, min_move=0.1))
    p = np.array([1.0, 1.5])
    y_ok = float(healthy.predict(p)[0])
    assert not ad.offer(p, y_ok * 1.005)  # within tolerance: no new information
    assert ad.offer(p, y_ok * 1.2)
    assert not ad.offer(p + 0.01, y_ok * 1.2)  # same operating point
    assert ad.offer(p + 0.5, float(healthy.predict(p + 0.5)[0]) * 1.2)
    assert ad.updates == 2


def test_steady_detector_averages_only_steady_windows() -> None:
    det = SteadyDetector(4, [0.1])
    assert det.push([1.0], [5.0]) is None
    for v in (1.05, 1.0):
        assert det.push([v], [5.0]) is None
    got = det.push([1.02], [7.0])
    assert got is not None and got[0][0] == pytest.approx(1.0175) and got[1][0] == 5.5
    for v in (1.0, 2.0, 1.0, 1.0):  # a step inside the window: not steady
        assert det.push([v], [1.0]) is None
    assert det.push([1.0], [math.nan]) is None  # non-finite restarts


def test_probing_recovers_a_known_static_structure() -> None:
    # y = 1 + 2a + 0.5a² + 0.8ab: b enters only through the cross term.
    def sim(t: np.ndarray, u: np.ndarray) -> np.ndarray:
        return S.matrix(u) @ TRUE

    cfg = ProbingConfig(offsets=(1.0, 1.0), amplitudes=(0.5, 0.5), omegas_rad_s=(10.0, 6.0),
                        duration_s=20 * np.pi, settle_s=0.0, fs_hz=50.0, noise_sd=0.01)
    res = probe(sim, ("a", "b"), cfg)
    assert set(res.structure.names) == {"1", "a", "a^2", "b", "a*b"}
    # b alone shows a line at ω2 (from a*b with a at its offset): eq. 4's ambiguity; no b^2,
    # no a^3, no a^2*b.
    assert "a^3" not in res.structure.names and "a^2*b" not in res.structure.names


def test_probing_config_rejects_integer_multiple_frequencies() -> None:
    with pytest.raises(ValueError):
        ProbingConfig(offsets=(0, 0), amplitudes=(1, 1), omegas_rad_s=(12.0, 6.0))


def _calibrated(rng: np.random.Generator):
    runs = [_data(40, rng, noise=0.01) for _ in range(5)]
    return calibrate("y", S, runs, kappa=2.0)


def test_monitor_detects_and_isolates_a_sensor_scale_change() -> None:
    rng = np.random.default_rng(3)
    cal = _calibrated(rng)
    mon = CoefficientMonitor([cal], MonitorConfig(adapter=AdapterConfig(
        tolerance=0.01, prior_points=5.0, min_move=0.01)))
    res = None
    for _ in range(200):
        ua = rng.uniform([0.5, 0.5], [2.0, 2.0])
        res = mon.update({"a": ua[0], "b": ua[1], "y": 1.1 * float(S.matrix(ua)[0] @ TRUE)})
    assert res is not None
    m = res["models"]["y"]
    assert m["detected"] and m["isolated"] == BIAS
    assert m["delta_mean"] == pytest.approx(0.10, abs=0.005)
    assert res["call"] == "sensor_bias" and res["signal"] == "y"
    msgpack.packb(res)  # publishable as Diagnosis.extra["coefficients"]


def test_monitor_stays_healthy_and_survives_bad_input() -> None:
    rng = np.random.default_rng(4)
    mon = CoefficientMonitor([_calibrated(rng)])
    for bad in ({"a": 1.0, "b": 1.0}, {"a": math.nan, "b": 1.0, "y": 3.0},
                {"a": "x", "b": 1.0, "y": 3.0}, {}):
        res = mon.update(bad)  # type: ignore[arg-type]
        assert res["call"] == "healthy" and "y" in res["skipped"]
    assert mon.rejected == 4 and mon.points == 0
    for _ in range(50):
        ua = rng.uniform([0.5, 0.5], [2.0, 2.0])
        res = mon.update({"a": ua[0], "b": ua[1],
                          "y": float(S.matrix(ua)[0] @ TRUE) + rng.normal(0, 0.01)})
    assert res["call"] == "healthy" and not res["detected"]
    assert mon.step({"a": 1.0}) is None  # missing output: no crash


def test_monitor_step_averages_steady_samples() -> None:
    rng = np.random.default_rng(5)
    mon = CoefficientMonitor([_calibrated(rng)], MonitorConfig(steady_window=10,
                                                               steady_band={"a": 0.05}))
    out = [mon.step({"a": 1.0, "b": 1.2, "y": float(S.matrix([1.0, 1.2])[0] @ TRUE)})
           for _ in range(10)]
    assert out[:9] == [None] * 9 and out[9] is not None and mon.points == 1


def test_calibrations_round_trip_through_a_file(tmp_path) -> None:
    from supervisor.coefficients import load_calibrations, save_calibrations

    rng = np.random.default_rng(6)
    cal = _calibrated(rng)
    path = tmp_path / "cal.json"
    save_calibrations(path, [cal])
    back = load_calibrations(path)[0]
    assert back.model.structure == cal.model.structure
    assert np.allclose(back.model.vector, cal.model.vector) and back.tau == cal.tau
    point = {"a": 1.3, "b": 0.9, "y": 1.05 * float(S.matrix([1.3, 0.9])[0] @ TRUE)}
    assert CoefficientMonitor([back]).update(point) == CoefficientMonitor([cal]).update(point)


def test_bad_calibration_files_name_the_problem(tmp_path) -> None:
    import json

    from bus.errors import ConfigError
    from supervisor.coefficients import load_calibrations, save_calibrations

    with pytest.raises(ConfigError, match="not found"):
        load_calibrations(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="valid JSON"):
        load_calibrations(bad)
    save_calibrations(bad, [_calibrated(np.random.default_rng(7))])
    data = json.loads(bad.read_text())
    data[0]["tau"] = float("nan")
    bad.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="tau"):
        load_calibrations(bad)
    data[0]["tau"] = 0.1
    data[0]["information"] = [[1.0]]
    bad.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="information"):
        load_calibrations(bad)
