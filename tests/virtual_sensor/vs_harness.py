"""Closed-loop test rig for the virtual sensor: the Plant node (real sensor models and faults)
under a plain PI speed governor, with a plant that differs from the RTM in ways the RTM is not
told: its own duct losses (map/loss mismatch), health, and sensor biases within spec.

``kappa_from_residuals`` stands in for the supervisor's tuner correction: eq. 28 on the
channel-average analytical residual, filtered, latched at 0 once a sensor is hard-failed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bus.messages import Assignment, LaneCommand
from bus.signals import HEALTH_PARAMS, SIGNALS
from plant.engine import EngineParams
from plant.node import Plant, PlantInputs
from plant.scenario import scenario_from_table
from virtual_sensor.compensation import correction_factor
from virtual_sensor.config import TUNED_SIGNALS, VirtualConfig
from virtual_sensor.node import VirtualInputs, VirtualSensor
from virtual_sensor.rtm import SensorLags

MISMATCHED_PLANT = EngineParams(inlet_loss_frac=0.0115, exhaust_loss_frac=0.0285)
"""The "real" engine: duct and combustor losses a few tenths of a percent off the RTM's."""

DETERIORATED = {"comp_eff": 0.98, "comp_flow": 0.98, "ct_eff": 0.985, "pt_eff": 0.99}

BIASES = {"ngg": [4.0, -3.0], "npt": [-2.0, 2.0], "p3": [1200.0, -800.0],
          "t3": [0.5, -0.4], "texh": [0.4, -0.5]}
"""Calibration biases per channel, within one sigma of each instrument."""


_P3, _T3 = SIGNALS.index("p3"), SIGNALS.index("t3")


class Governor:
    """PI on PT speed with fuel limits: a stand-in for a lane so the plant runs closed loop."""

    def __init__(self, wf0: float, npt_ref: float, wf_min: float, wf_max: float,
                 dt_s: float) -> None:
        self.i = wf0
        self.ref = npt_ref
        self.wf_min, self.wf_max, self.dt = wf_min, wf_max, dt_s
        self.kp, self.ki = 4e-4, 4e-4  # kg/s per rpm, kg/s per rpm s

    def step(self, npt: float) -> float:
        e = self.ref - npt
        self.i = min(max(self.i + self.ki * e * self.dt, self.wf_min), self.wf_max)
        return min(max(self.i + self.kp * e, self.wf_min), self.wf_max)


@dataclass
class Trace:
    t: list[float] = field(default_factory=list)
    truth: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in SIGNALS})
    lagged: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in SIGNALS})
    meas: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in SIGNALS})
    virtual: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in SIGNALS})
    health: dict[str, list[float]] = field(default_factory=lambda: {p: [] for p in HEALTH_PARAMS})
    true_health: dict[str, list[float]] = field(
        default_factory=lambda: {p: [] for p in HEALTH_PARAMS})
    kappa: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in SIGNALS})
    status: list[str] = field(default_factory=list)

    def arrays(self) -> dict[str, Any]:
        out: dict[str, Any] = {"t": np.array(self.t), "status": self.status}
        for name in ("truth", "lagged", "meas", "virtual", "health", "true_health", "kappa"):
            out[name] = {k: np.array(v) for k, v in getattr(self, name).items()}
        return out


def scenario(duration_s: float, load: Mapping[str, Any], health: Mapping[str, float],
             sensor_faults: Sequence[Mapping[str, Any]] = (), seed: int = 7,
             biases: Mapping[str, Sequence[float]] = BIASES,
             component_faults: Sequence[Mapping[str, Any]] = ()) -> Any:
    table = {
        "name": "virtual_sensor_test", "description": "", "duration_s": duration_s,
        "seed": seed, "load": dict(load), "health": dict(health),
        "sensors": {s: {"bias": list(b)} for s, b in biases.items()},
        "sensor_faults": [dict(f) for f in sensor_faults],
        "component_faults": [dict(f) for f in component_faults],
    }
    return scenario_from_table(table, "<test>")


KappaFn = Callable[[float, Mapping[str, float], Mapping[str, float]], Mapping[str, float] | None]


class KappaFromResiduals:
    """Eq. 28 on the 1 s mean of the normalised channel-average analytical residual; a factor
    that reached 0 stays 0 (the sensor is isolated)."""

    def __init__(self, sigma_a: Mapping[str, float], tau_min: float = 4.0,
                 tau_max: float = 8.0, window: int = 100, start_s: float = 0.0) -> None:
        self.sigma_a = dict(sigma_a)
        self.tau_min, self.tau_max, self.window, self.start_s = tau_min, tau_max, window, start_s
        self.hist: dict[str, list[float]] = {s: [] for s in sigma_a}
        self.kappa = dict.fromkeys(sigma_a, 1.0)

    def __call__(self, t: float, meas: Mapping[str, float],
                 virtual: Mapping[str, float]) -> Mapping[str, float] | None:
        if t < self.start_s:
            return None
        for s, sig in self.sigma_a.items():
            h = self.hist[s]
            h.append((meas[s] - virtual[s]) / sig)
            if len(h) > self.window:
                del h[0]
            r = abs(sum(h) / len(h))
            k = correction_factor(r, self.tau_min, self.tau_max)
            self.kappa[s] = 0.0 if self.kappa[s] == 0.0 else k
        return dict(self.kappa)


def run(sc: Any, *, config: VirtualConfig | None = None,
        plant_params: EngineParams = MISMATCHED_PLANT, kappa_fn: KappaFn | None = None,
        channels: Callable[[float], Mapping[str, tuple[int, ...]]] | None = None,
        mutate: Callable[[int, tuple[Any, Any]], tuple[Any, Any]] | None = None,
        every: int = 10, vs: VirtualSensor | None = None) -> tuple[dict[str, Any], VirtualSensor]:
    """Run ``sc`` closed loop with a virtual sensor; record every ``every`` frames."""
    plant = Plant(sc, params=plant_params)
    vs = vs or VirtualSensor(config or VirtualConfig())
    out = plant.step(PlantInputs())
    p = plant_params
    gov = Governor(out.actuator.wf_applied, p.npt_rated_rpm, 0.22 * p.wf_full_load_kgps,
                   1.4 * p.wf_full_load_kgps, sc.dt_s)
    trace = Trace()
    # The plant's instruments without noise, calibration bias or faults (lag, dead time and
    # the CDP temperature coupling kept): what "true" means for a reading.
    spec = sc.sensors
    lags = SensorLags({s: spec.spec(s).lag_s for s in SIGNALS},
                      {s: spec.spec(s).dead_s for s in SIGNALS}, sc.dt_s)
    lags.reset(np.array([out.truth.values[s] for s in SIGNALS]))
    kappa: Mapping[str, float] | None = None
    for k in range(sc.frames):
        frames = out.sensors
        if mutate is not None:
            frames = mutate(k, frames)
        t = out.truth.t
        true_now = np.array([out.truth.values[s] for s in SIGNALS])
        lagged = (lags.step(true_now) if k else lags.y).copy()
        p3s = spec.spec("p3")
        lagged[_P3] *= 1.0 + p3s.temp_coeff_per_k * (lagged[_T3] - p3s.temp_ref_k)
        assignment = None
        if channels is not None:
            assignment = Assignment(k=k, t=t, src="supervisor", epoch=1, active_lane="A",
                                    mode="normal", sources={}, kappa={}, channels=channels(t))
        est = vs.step(VirtualInputs(sensors=frames, actuator=out.actuator,
                                    assignment=assignment, kappa=kappa))
        meas = {s: 0.5 * (out.sensors[0].values[s] + out.sensors[1].values[s]) for s in SIGNALS}
        if kappa_fn is not None:
            kappa = kappa_fn(t, meas, est.values)
        if k % every == 0:
            trace.t.append(t)
            trace.status.append(est.status)
            for s in SIGNALS:
                trace.truth[s].append(out.truth.values[s])
                trace.lagged[s].append(float(lagged[SIGNALS.index(s)]))
                trace.meas[s].append(meas[s])
                trace.virtual[s].append(est.values[s])
                trace.kappa[s].append(est.kappa[s])
            for hp in HEALTH_PARAMS:
                trace.health[hp].append(est.health[hp])
                trace.true_health[hp].append(out.truth.health[hp])
        npt = 0.5 * (out.sensors[0].values["npt"] + out.sensors[1].values["npt"])
        wf = gov.step(npt if math.isfinite(npt) else p.npt_rated_rpm)
        cmd = LaneCommand(k=k, t=t, src="lane_A", lane="A", wf_demand=wf, mode="normal",
                          role="active", epoch=0, limiter="speed")
        if k + 1 < sc.frames:
            out = plant.step(PlantInputs(commands={"A": cmd}))
    return trace.arrays(), vs


def tuned_sigma(config: VirtualConfig) -> dict[str, float]:
    """Channel-average noise sigma per tuned signal."""
    return {s: config.sigma[s] / math.sqrt(2.0) for s in TUNED_SIGNALS}


__all__ = ["DETERIORATED", "MISMATCHED_PLANT", "KappaFromResiduals", "dataclasses", "run",
           "scenario", "tuned_sigma"]
