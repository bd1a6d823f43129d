"""The coefficient monitor online in the supervisor (seed 2 applied to the engine).

The combined scenarios run on the in-process rig (plant, lanes, virtual sensor, supervisor);
the monitor's call is read from ``Diagnosis.extra["coefficients"]`` and the
``coefficient_call`` events. Look-alike pairs: a CDP bias on both channels against compressor
fouling, an exhaust-temperature bias on both channels against a power-turbine efficiency loss.
"""

from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path
from typing import Any

import pytest

from bus import codec
from bus.corrected import P_STD_PA, divisor
from bus.errors import ConfigError
from bus.messages import Diagnosis, Event, SensorFrame
from bus.signals import SIGNALS
from deploy.rig.inprocess import build_rig
from plant.scenario import load_scenario
from supervisor.coefficients.engine import (
    DEFAULT_CALIBRATION_PATH,
    load_engine_calibration,
    model_inputs,
)
from supervisor.coefficients.online import OnlineCoefficients
from supervisor.config import CoefficientConfig, SupervisorConfig, load_thresholds
from supervisor.node import Supervisor, SupervisorInputs

FAULT_START_S = 10.0  # every coef_* scenario injects its fault here


@cache
def _run(name: str) -> dict[str, Any]:
    """One scenario in process: every diagnosis' coefficient dict, the supervisor's events,
    the per-signal channel states seen, and the last diagnosis message."""
    sc = load_scenario(name)
    if name == "no_fault":
        sc = sc.with_duration(30.0)  # full load, then 10 %: both outside the envelope
    rig = build_rig(sc, with_virtual=True, with_supervisor=True)
    coef: list[dict[str, Any]] = []
    events: list[Event] = []
    states: dict[str, set[tuple[str, str]]] = {s: set() for s in SIGNALS}
    last: Diagnosis | None = None
    for _ in range(sc.frames):
        fr = rig.step()
        assert fr.diagnosis is not None
        last = fr.diagnosis
        coef.append(fr.diagnosis.extra["coefficients"])
        events += [e for e in fr.events if e.src == "supervisor"]
        for s, st in fr.diagnosis.state.items():
            states[s].add(st)
    return {"coef": coef, "events": events, "states": states, "last": last}


def _calls(run: dict[str, Any]) -> list[Event]:
    return [e for e in run["events"] if e.kind == "coefficient_call"]


@pytest.mark.parametrize(
    ("scenario", "signal", "lo", "hi"),
    [
        # -0.7 % of full-load CDP is -0.74 % of the reading at 90 % load, -1.2 % at 50 %.
        ("coef_cdp_bias", "p3", -0.015, -0.006),
        # +8.6 K is +1.1 % of full-load texh, more of the reading at part load.
        ("coef_texh_bias", "texh", 0.009, 0.016),
    ],
)
def test_sensor_bias_on_both_channels_is_called_a_sensor_bias(
    scenario: str, signal: str, lo: float, hi: float
) -> None:
    run = _run(scenario)
    final = run["coef"][-1]
    assert final["state"] == "on"
    assert final["call"] == f"sensor_bias:{signal}", final
    assert final["signal"] == signal and lo <= final["delta"] <= hi, final
    # Only the biased signal's model moved: the others stay near their healthy models.
    for out, m in final["models"].items():
        if out != signal:
            assert abs(m["delta"]) < 0.003, (out, m)
    assert final["models"][signal]["updates"] >= 1
    # The residual logic sees nothing: the tuner, still acquiring, takes a bias common to
    # both channels into the health within about 2 s (texh +8.6 K, 10 sigma_a, is back
    # under 1 sigma_a by then), and the cross-check cannot see it. Telling a sensor from the
    # engine is the coefficient monitor's part.
    assert all(st == ("ok", "ok") for st in run["states"][signal]), run["states"][signal]


@pytest.mark.parametrize(
    ("scenario", "component", "moved"),
    [
        ("coef_compressor_fouling", "compressor", ("p3", "texh", "wf")),
        ("coef_pt_efficiency", "power_turbine", ("p3", "texh", "wf")),
    ],
)
def test_component_fault_is_called_a_component_fault(
    scenario: str, component: str, moved: tuple[str, ...]
) -> None:
    run = _run(scenario)
    final = run["coef"][-1]
    assert final["call"] == "component", final
    assert final["component"] == component, final
    assert final["signal"] is None and final["delta"] is None
    # Several models moved, each by more than noise: the pattern is what tells it from a bias.
    for out in moved:
        assert abs(final["models"][out]["delta"]) > 0.001, (out, final["models"][out])
    # Explained by losses within their bounds: nothing is left for a sensor bias.
    assert final["residual"] <= CoefficientConfig().bias_sigma
    assert max(final["health"].values()) > 0.005


@pytest.mark.parametrize(
    "scenario", ["coef_cdp_bias", "coef_texh_bias", "coef_compressor_fouling", "coef_pt_efficiency"]
)
def test_the_call_is_published_as_an_event_after_the_fault(scenario: str) -> None:
    run = _run(scenario)
    calls = _calls(run)
    assert calls, "no coefficient_call event"
    # The first call is the monitor's first judgement (undetermined -> healthy, before the
    # fault); the first other call comes after the fault.
    assert calls[0].detail["previous"] == "undetermined"
    first = next(c for c in calls if c.detail["call"] != "healthy")
    assert first.t >= FAULT_START_S
    assert calls[-1].detail["call"] == run["coef"][-1]["call"]
    for ev in calls:
        assert set(ev.detail) >= {"call", "previous", "signal", "delta", "component", "points"}
        codec.decode(codec.encode(ev), Event)
    # The event's call is the one published on the diagnosis of the same frame.
    k0 = run["coef"][0]
    assert k0["call"] == "undetermined"
    assert run["coef"][first.k]["call"] == first.detail["call"]


@pytest.mark.parametrize("scenario", ["coef_healthy", "no_fault"])
def test_healthy_runs_stay_healthy(scenario: str) -> None:
    run = _run(scenario)
    assert all(c["call"] in ("undetermined", "healthy") for c in run["coef"])
    assert [c.detail["call"] for c in _calls(run)] in ([], ["healthy"])
    final = run["coef"][-1]
    if scenario == "coef_healthy":
        # The monitor did run: about one steady point per load level, all in the envelope.
        assert final["points"] >= 8 and final["outside_envelope"] == 0, final
    else:
        # The seed 1 manoeuvre (100 % and 10 % load) lies inside the envelope now.
        assert final["points"] >= 5 and final["outside_envelope"] == 0, final


def test_coefficients_are_on_every_diagnosis_and_pass_the_codec() -> None:
    run = _run("coef_cdp_bias")
    assert all(c["state"] == "on" for c in run["coef"])
    msg: Diagnosis = run["last"]
    back = codec.decode(codec.encode(msg), Diagnosis)
    c = back.extra["coefficients"]
    assert c["call"] == msg.extra["coefficients"]["call"]
    assert set(c["models"]) == {"p3", "texh", "wf", "ngg"}
    for m in c["models"].values():
        assert set(m) == {"norm_E", "tau", "detected", "isolated", "delta", "updates"}
    started = [e for e in run["events"] if e.kind == "coefficient_monitor"]
    assert len(started) == 1 and started[0].detail["state"] == "on"
    # Every steady window is an event with what the models saw (a campaign's calibration
    # reads them); the used ones carry each model's delta at that point.
    points = [e for e in run["events"] if e.kind == "coefficient_point"]
    used = [e for e in points if e.detail["status"] == "used"]
    assert len(used) == c["points"] and len(points) >= len(used)
    for e in used:
        assert {"pe", "spe", "t0", "p0", "p3", "texh", "wf", "ngg", "npt"} <= set(e.detail)
        assert set(e.detail["deltas"]) == {"p3", "texh", "wf", "ngg"}
        codec.decode(codec.encode(e), Event)


# ------------------------------------------------------------------ without the rig


def _frame(k: int, ch: int, values: dict[str, float]) -> SensorFrame:
    return SensorFrame(
        k=k, t=k / 100.0, src="plant", t_wall=1.0 + k / 100.0, channel=ch, values=dict(values)
    )


def test_missing_calibration_turns_the_monitor_off_with_an_event(tmp_path: Path) -> None:
    missing = tmp_path / "nope.json"
    cfg = SupervisorConfig(coefficients=CoefficientConfig(calibration=str(missing)))
    sup = Supervisor(cfg, load_thresholds())
    values = {s: 1.0 for s in SIGNALS} | {"pe": 9e6, "t0": 288.15}
    out = sup.step(SupervisorInputs(sensors=(_frame(0, 1, values), _frame(0, 2, values))))
    ev = [e for e in out.events if e.kind == "coefficient_monitor"]
    assert len(ev) == 1 and ev[0].detail["state"] == "off"
    assert str(missing) in ev[0].detail["reason"]
    assert out.diagnosis.extra["coefficients"]["state"] == "off"
    out = sup.step(SupervisorInputs(sensors=(_frame(1, 1, values), _frame(1, 2, values))))
    assert out.diagnosis.extra["coefficients"]["state"] == "off"
    codec.decode(codec.encode(out.diagnosis), Diagnosis)


def test_bad_calibration_file_names_file_and_field(tmp_path: Path) -> None:
    data = json.loads(DEFAULT_CALIBRATION_PATH.read_text())
    data["calibrations"][1]["tau"] = -1.0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(ConfigError) as exc:
        load_engine_calibration(bad)
    assert str(bad) in str(exc.value) and "calibrations[1]" in str(exc.value)
    assert "'tau'" in str(exc.value)
    data = json.loads(DEFAULT_CALIBRATION_PATH.read_text())
    del data["sensitivities"]["coefficients"]["pt_eff"]
    bad.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=r"sensitivities\.pt_eff"):
        load_engine_calibration(bad)
    data = json.loads(DEFAULT_CALIBRATION_PATH.read_text())
    data["calibrations"][0]["delta_sigma"] = -1.0
    bad.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=r"delta_sigma"):
        load_engine_calibration(bad)
    data = json.loads(DEFAULT_CALIBRATION_PATH.read_text())
    data["envelope"]["spe"] = [4.0, 2.0]
    bad.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=r"envelope\.spe"):
        load_engine_calibration(bad)
    # The supervisor does not crash on it: the monitor is off and says why.
    sup = Supervisor(
        SupervisorConfig(coefficients=CoefficientConfig(calibration=str(bad))), load_thresholds()
    )
    assert sup.coef is None and "envelope.spe" in sup.coef_status["reason"]


def test_shipped_calibration_covers_the_engine_models() -> None:
    cal = load_engine_calibration(DEFAULT_CALIBRATION_PATH)
    assert [c.output for c in cal.calibrations] == ["p3", "texh", "wf", "ngg"]
    assert set(cal.sensitivities.params) == {"comp_eff", "comp_flow", "comb_eff", "ct_eff",
                                             "ct_flow", "pt_eff"}
    # The envelope of the campaigns: 240-320 K, 85-105 kPa, 10-100 % load (corrected).
    assert cal.envelope["t0"] == (240.0, 320.0) and cal.envelope["p0"] == (85e3, 105e3)
    assert cal.envelope["spe"][0] < 1.25 and cal.envelope["spe"][1] > 4.0
    for c in cal.calibrations:
        assert c.tau > 0.0 and c.fit_error < 0.002
        # The spread of the mean fault size was measured on a fault-free campaign.
        assert 0.0 < c.delta_sigma < 0.002
    assert cal.meta["spread"]["runs"] >= 30


def _feed(
    mon: OnlineCoefficients,
    models: dict[str, Any],
    pe: float,
    t0: float,
    frames: int,
    bias: dict[str, float],
) -> list[int]:
    """Frames of the healthy models' own outputs at (pe, t0, ISO pressure), times (1 + bias);
    returns the frames at which a steady point closed."""
    point = model_inputs(pe / divisor("pe", t0, P_STD_PA), t0, P_STD_PA)
    ys = [float(models[o].predict([[point[i] for i in models[o].structure.inputs]])[0])
          * divisor(o, t0, P_STD_PA) * (1.0 + bias.get(o, 0.0)) for o in mon.outputs]
    ys += [mon.conditions[c] * (1.0 + bias.get(c, 0.0)) for c in mon.conditions]
    return [i for i in range(frames) if mon.push(pe, t0, ys)]


def test_steady_points_close_once_per_window_and_tell_a_bias() -> None:
    cfg = CoefficientConfig()
    cal = load_engine_calibration(DEFAULT_CALIBRATION_PATH)
    models = {c.output: c.model for c in cal.calibrations}
    mon = OnlineCoefficients(cal, cfg, 100.0)
    window = round(cfg.block_s * 100) * cfg.window_blocks
    closed = _feed(mon, models, 9e6, 288.15, 3 * window, {})
    assert closed == [window - 1, 2 * window - 1, 3 * window - 1]
    assert mon.call == "healthy" and mon.summary["points"] == 3
    assert all(m["updates"] == 0 for m in mon.summary["models"].values())
    # A moving input is no steady point.
    for i in range(2 * window):
        assert not mon.push(9e6 + 2000.0 * i, 288.15, [1.0] * len(mon.fed))
    # A point outside the envelope is counted, not used.
    _feed(mon, models, 1e6, 288.15, window, {})
    assert mon.summary["points"] == 3 and mon.summary["outside_envelope"] == 1
    # So is a point with the power turbine off its rated speed (not the calibrated map).
    assert mon.fed == ("p3", "texh", "wf", "ngg", "npt")
    _feed(mon, models, 10e6, 288.15, window, {"npt": -0.05})
    assert mon.summary["points"] == 3 and mon.summary["off_map"] == 1
    # p3 reads 1 % low at six load levels: the p3 model alone moves.
    mon = OnlineCoefficients(cal, cfg, 100.0)
    for pe in (7e6, 9e6, 11e6, 13e6, 8e6, 12e6):
        assert len(_feed(mon, models, pe, 288.15, window, {"p3": -0.01})) == 1
    assert mon.call == "sensor_bias:p3", mon.summary
    assert math.isclose(mon.summary["delta"], -0.01, abs_tol=1e-3)
    assert mon.summary["models"]["p3"]["updates"] >= 1
    assert all(m["updates"] == 0 for o, m in mon.summary["models"].items() if o != "p3")


def test_shipped_calibration_is_what_the_documented_command_writes(tmp_path: Path) -> None:
    # The models, sensitivities and envelope come from the steady map (the command without
    # --campaign writes them alone); the spread of the mean fault size from the campaign
    # named in the file, whose results are not part of the repository.
    from deploy.cli import main

    out = tmp_path / "cal.json"
    assert main(["coefficients", "--calibration", str(out), "--quiet"]) == 0
    new, shipped = load_engine_calibration(out), load_engine_calibration(DEFAULT_CALIBRATION_PATH)
    for a, b in zip(new.calibrations, shipped.calibrations, strict=True):
        assert a.output == b.output and a.tau == pytest.approx(b.tau, rel=1e-9)
        assert a.model.coefficients == pytest.approx(b.model.coefficients, rel=1e-9)
        assert a.delta_sigma == 0.0 < b.delta_sigma
    # least squares through BLAS: the last bits follow the CPU's kernel
    ns, ss = new.sensitivities, shipped.sensitivities
    assert (ns.params, ns.outputs, ns.input, ns.bounds, ns.modules) == (
        ss.params, ss.outputs, ss.input, ss.bounds, ss.modules)
    assert (ns.offset, ns.scale) == pytest.approx((ss.offset, ss.scale), rel=1e-12)
    for row_new, row_shipped in zip(ns.coefficients, ss.coefficients, strict=True):
        for c_new, c_shipped in zip(row_new, row_shipped, strict=True):
            assert c_new == pytest.approx(c_shipped, rel=1e-9, abs=1e-12)
    assert new.envelope == shipped.envelope and new.conditions == shipped.conditions
    assert "--campaign" in shipped.meta["generated_by"]
    # Asked to write into a directory: a clear error, exit code 2; so is a campaign
    # directory without results.
    assert main(["coefficients", "--calibration", str(tmp_path), "--quiet"]) == 2
    assert main(["coefficients", "--calibration", str(out), "--campaign", str(tmp_path),
                 "--quiet"]) == 2
