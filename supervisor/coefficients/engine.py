"""Coefficient diagnostics applied to the twin-shaft engine.

Steady-state models of ``p3`` (CDP), ``texh``, ``wf`` and ``ngg`` against electrical power
``pe`` and ambient temperature ``t0``, in corrected quantities
(``EngineStudy.corrected``). Why those inputs: with the power turbine held at rated
speed by the generator, a steady point of a healthy engine is fixed by two things, load and
ambient, so only two inputs vary independently. ``(ngg, wf, t0)`` together are collinear at
steady state (ngg follows from wf and t0) and cannot be identified; ``pe`` and ``t0`` are
single, non-redundant instruments that no fault case here touches.

The code here needs the engine only as a *steady map*: a callable
``steady(load_w, t0_k, health) -> outputs`` (``health`` a mapping of health multipliers,
e.g. ``{"comp_flow": 0.97}``), so it does not import the plant; tests and the CLI pass
``plant.engine.EngineModel.trim`` wrapped in one.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bus.corrected import corrected
from bus.errors import ConfigError, UserError
from bus.resources import package_file
from supervisor.coefficients.model import Structure
from supervisor.coefficients.monitor import (
    Calibration,
    CoefficientMonitor,
    MonitorConfig,
    calibrate,
    calibration_from_dict,
)
from supervisor.coefficients.probing import ProbingConfig, ProbingResult, probe
from supervisor.coefficients.rls import AdapterConfig

SteadyMap = Callable[[float, float, Mapping[str, float]], Mapping[str, float]]

INPUTS = ("pe", "t0")
OUTPUTS = ("p3", "texh", "wf", "ngg")


@dataclass(frozen=True)
class EngineStudy:
    """Envelope, noise and sizes of the engine study.

    - ``load_w``, ``t0_k``: operating envelope (electrical load, ambient temperature).
    - ``scales``, ``offsets``: input normalisation ``(u - offset) / scale`` (pe, t0).
    - ``sigma``: per-sample noise of each measured signal (the plant's channel sigmas).
    - ``samples_per_point``: samples averaged per steady point (ensemble average, §2.3.3).
    - ``calibrations``, ``calibration_points``: healthy runs for H and τ (eq. 10); every run
      visits the same grid of points (like the paper's five runs of the 106 FTP points), so
      τ reflects measurement noise, not where the points fell.
    - ``kappa``, ``min_tau``: τ = max(κ‖σ‖₂, min_tau).
    """

    load_w: tuple[float, float] = (6.0e6, 14.0e6)
    t0_k: tuple[float, float] = (268.0, 303.0)
    scales: tuple[float, float] = (4.0e6, 17.5)
    offsets: tuple[float, float] = (10.0e6, 285.5)
    sigma: dict[str, float] = field(default_factory=lambda: {
        "p3": 1500.0, "texh": 0.61, "wf": 0.001, "ngg": 5.0, "pe": 20_000.0, "t0": 0.2})
    samples_per_point: int = 200
    calibrations: int = 5
    calibration_points: int = 49
    kappa: float = 2.0
    min_tau: float = 0.0
    outputs: tuple[str, ...] = OUTPUTS
    corrected: bool = True
    """Models in corrected quantities (``bus.corrected``): pe / (delta sqrt(theta))
    against t0, outputs p3 / delta, texh / theta, wf / (delta sqrt(theta)), ngg / sqrt(theta).
    The steady map is run at ISO pressure; the correction carries the models to any p0."""


def measure(
    steady: SteadyMap, load_w: float, t0_k: float, health: Mapping[str, float],
    bias: Mapping[str, float], study: EngineStudy, rng: np.random.Generator,
) -> dict[str, float]:
    """Ensemble-averaged measurements at one steady point (true value × (1 + bias) + noise)."""
    out = steady(load_w, t0_k, health)
    vals = {}
    n = study.samples_per_point
    for name in (*INPUTS, *study.outputs):
        true = float(out[name])
        sd = study.sigma.get(name, 0.0) / np.sqrt(n)
        vals[name] = true * (1.0 + bias.get(name, 0.0)) + float(rng.normal(0.0, sd))
    if study.corrected:
        t0 = vals["t0"]
        vals = {k: (v if k == "t0" else corrected(k, v, t0)) for k, v in vals.items()}
    return vals


def grid_points(study: EngineStudy, n: int) -> NDArray[np.float64]:
    """About ``n`` points on a square grid over the envelope (load, t0)."""
    k = max(2, round(np.sqrt(n)))
    a, b = np.meshgrid(np.linspace(*study.load_w, k), np.linspace(*study.t0_k, k))
    return np.column_stack([a.ravel(), b.ravel()])


def random_points(study: EngineStudy, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
    lo = np.array([study.load_w[0], study.t0_k[0]])
    hi = np.array([study.load_w[1], study.t0_k[1]])
    return lo + (hi - lo) * rng.random((n, 2))


def probe_output(
    steady: SteadyMap, output: str, study: EngineStudy, duration_s: float = 10 * np.pi,
) -> ProbingResult:
    """System probing of one output on the steady map (slow sinusoids in load and t0)."""
    mid = [0.5 * sum(study.load_w), 0.5 * sum(study.t0_k)]
    amp = [0.5 * (study.load_w[1] - study.load_w[0]), 0.5 * (study.t0_k[1] - study.t0_k[0])]
    cfg = ProbingConfig(offsets=tuple(mid), amplitudes=tuple(amp), omegas_rad_s=(10.0, 6.0),
                        duration_s=duration_s, settle_s=0.0, fs_hz=20.0, snr_db=15.0,
                        range_db=60.0, max_rounds=2)

    def simulate(t: NDArray, u: NDArray) -> NDArray:
        return np.array([float(steady(float(a), float(b), {})[output]) for a, b in u])

    # The steady map is the system: pe equals the load at steady state.
    return probe(simulate, INPUTS, cfg, study.scales, study.offsets)


def default_structure(study: EngineStudy) -> Structure:
    """The structure probing finds for every output of the engine (see docs/coefficients.md)."""
    return Structure.from_names(INPUTS, ("1", "pe", "pe^2", "t0", "pe*t0", "t0^2"),
                                study.scales, study.offsets)


def calibrate_engine(
    steady: SteadyMap, study: EngineStudy, structures: Mapping[str, Structure] | None,
    rng: np.random.Generator,
) -> list[Calibration]:
    """Repeated healthy calibrations of each output's model (eq. 10)."""
    runs: dict[str, list[tuple[NDArray, NDArray]]] = {o: [] for o in study.outputs}
    pts = grid_points(study, study.calibration_points)
    for _ in range(study.calibrations):
        meas = [measure(steady, a, b, {}, {}, study, rng) for a, b in pts]
        u = np.array([[m[i] for i in INPUTS] for m in meas])
        for o in study.outputs:
            runs[o].append((u, np.array([m[o] for m in meas])))
    out = []
    for o in study.outputs:
        s = (structures or {}).get(o) or default_structure(study)
        out.append(calibrate(o, s, runs[o], study.kappa, study.min_tau))
    return out


def monitor_config(frame_rate_hz: float = 100.0) -> MonitorConfig:
    """Monitor settings for the engine: adapt when the model is off by more than 0.2 %.

    For :meth:`CoefficientMonitor.step` (one call per frame): a steady point is 2 s of frames
    in which the electrical power stays within 100 kW and ambient within 0.5 K.
    """
    return MonitorConfig(adapter=AdapterConfig(tolerance=0.002, prior_points=10.0,
                                               min_move=0.05), delta_window=20,
                         steady_window=max(2, round(2.0 * frame_rate_hz)),
                         steady_band={"pe": 100_000.0, "t0": 0.5})


def build_monitor(
    steady: SteadyMap, study: EngineStudy | None = None, seed: int = 0,
    frame_rate_hz: float = 100.0,
) -> CoefficientMonitor:
    """A calibrated engine monitor with the component signatures (what a run wires in)."""
    st = study or EngineStudy()
    cals = calibrate_engine(steady, st, None, np.random.default_rng(seed))
    return CoefficientMonitor(cals, monitor_config(frame_rate_hz),
                              signatures=component_signatures(steady, st))


def run_case(
    steady: SteadyMap, calibrations: Sequence[Calibration], study: EngineStudy,
    health: Mapping[str, float], bias: Mapping[str, float], n_points: int,
    rng: np.random.Generator, config: MonitorConfig | None = None,
    signatures: Mapping[str, Mapping[str, float]] | None = None,
) -> list[dict[str, Any]]:
    """Feed a fresh monitor ``n_points`` random steady points of one case; all results."""
    for name in bias:
        if name not in (*INPUTS, *study.outputs):
            raise UserError(f"bias on unknown signal {name!r}")
    mon = CoefficientMonitor(calibrations, config or monitor_config(), signatures=signatures)
    results = []
    for a, b in random_points(study, n_points, rng):
        results.append(mon.update(measure(steady, a, b, health, bias, study, rng)))
    return results


#: The engine cases: a sensor bias and the component fault whose residual looks like it.
CASES: dict[str, dict[str, dict[str, float]]] = {
    "healthy": {"health": {}, "bias": {}},
    "p3_bias": {"health": {}, "bias": {"p3": -0.007}},
    "compressor_fouling": {"health": {"comp_flow": 0.97, "comp_eff": 0.98}, "bias": {}},
    "texh_bias": {"health": {}, "bias": {"texh": 0.011}},
    "pt_efficiency": {"health": {"pt_eff": 0.97}, "bias": {}},
    "fouling_and_p3_bias": {"health": {"comp_flow": 0.97, "comp_eff": 0.98},
                            "bias": {"p3": 0.01}},
}

#: Component faults whose δ signatures the monitor knows (health multipliers).
COMPONENT_FAULTS: dict[str, dict[str, float]] = {
    "compressor_fouling": {"comp_flow": 0.97, "comp_eff": 0.98},
    "ct_efficiency": {"ct_eff": 0.98},
    "ct_flow": {"ct_flow": 0.98},
    "pt_efficiency": {"pt_eff": 0.97},
}


def component_signatures(
    steady: SteadyMap, study: EngineStudy,
    faults: Mapping[str, Mapping[str, float]] | None = None, n_points: int = 9,
) -> dict[str, dict[str, float]]:
    """Mean δ of every modelled output under each component fault (noise-free steady map).

    At a fixed load and ambient a component fault changes each output by almost the same
    fraction everywhere in the envelope, so its mean δ over a few grid points is its
    signature on the set of models.
    """
    pts = grid_points(study, n_points)
    base = [steady(a, b, {}) for a, b in pts]
    out = {}
    for name, health in (faults or COMPONENT_FAULTS).items():
        sig = {}
        faulty = [steady(a, b, health) for a, b in pts]
        for o in study.outputs:
            sig[o] = float(np.mean([f[o] / h[o] - 1.0 for f, h in zip(faulty, base,
                                                                       strict=True)]))
        out[name] = sig
    return out


def engine_cases(
    steady: SteadyMap, study: EngineStudy | None = None, n_points: int = 40, seed: int = 3,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Calibrate, then run every case of :data:`CASES`; a JSON-ready summary.

    For each case the residual-only view is given too: the δ of the faulty signal's own model
    against the healthy one, which is all a residual check sees (it is the same for a sensor
    bias and the component fault that mimics it).
    """
    st = study or EngineStudy()
    say = progress or (lambda _msg: None)
    rng = np.random.default_rng(seed)
    say(f"engine: {st.calibrations} healthy calibrations of {st.calibration_points} points")
    cals = calibrate_engine(steady, st, None, rng)
    say("engine: component-fault signatures")
    sigs = component_signatures(steady, st)
    cases = {}
    for name, case in CASES.items():
        say(f"engine case {name}: {n_points} steady points")
        res = run_case(steady, cals, st, case["health"], case["bias"], n_points, rng,
                       signatures=sigs)
        cases[name] = res[-1]
    return {"outputs": list(st.outputs), "calibrations": [c.as_dict() for c in cals],
            "signatures": sigs, "cases": cases,
            "case_definitions": {k: dict(v) for k, v in CASES.items()}}


# ------------------------------------------------------------------ shipped calibration file

#: The calibration the supervisor loads by default (``duallane coefficients --calibration``).
DEFAULT_CALIBRATION_PATH = package_file("supervisor", "coefficients_engine.json")


@dataclass(frozen=True)
class EngineCalibration:
    """What a supervisor without an engine model needs to run the engine monitor.

    - ``calibrations``: one per output (healthy H, τ, information, fit error; eqs. 5, 10).
    - ``signatures``: mean δ of every output under each known component fault.
    - ``envelope``: per input, the (low, high) range the models were calibrated over; a
      steady point outside it is not used (a polynomial is not trusted beyond its data).
    - ``conditions``: measured signals the steady map holds fixed, with their value (the
      power-turbine speed, held at rated by the generator); a steady point where one is off
      is not on the map the models describe.
    - ``corrected``: the models are in corrected quantities (``EngineStudy.corrected``); the
      online monitor then refers pe and the outputs to ISO ambient before it averages them.
      The envelope of ``pe`` is in corrected power then; conditions stay physical (the
      generator holds the physical power-turbine speed).
    - ``meta``: provenance (command, study settings); not used by the monitor.
    """

    calibrations: tuple[Calibration, ...]
    signatures: dict[str, dict[str, float]]
    envelope: dict[str, tuple[float, float]]
    conditions: dict[str, float] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    corrected: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {"meta": dict(self.meta), "corrected": self.corrected,
                "envelope": {k: list(v) for k, v in self.envelope.items()},
                "conditions": dict(self.conditions),
                "signatures": {k: dict(v) for k, v in self.signatures.items()},
                "calibrations": [c.as_dict() for c in self.calibrations]}

    def monitor(self, config: MonitorConfig | None = None) -> CoefficientMonitor:
        return CoefficientMonitor(self.calibrations, config or monitor_config(),
                                  signatures=self.signatures)


def engine_calibration(
    steady: SteadyMap, study: EngineStudy | None = None, seed: int = 0,
) -> EngineCalibration:
    """Healthy calibrations (eq. 10) and component signatures from the steady map."""
    st = study or EngineStudy()
    cals = calibrate_engine(steady, st, None, np.random.default_rng(seed))
    meta = {"inputs": list(INPUTS), "outputs": list(st.outputs), "seed": seed,
            "calibrations": st.calibrations, "calibration_points": st.calibration_points,
            "samples_per_point": st.samples_per_point, "kappa": st.kappa,
            "sigma": dict(st.sigma), "component_faults": COMPONENT_FAULTS}
    mid = steady(0.5 * sum(st.load_w), 0.5 * sum(st.t0_k), {})
    conditions = {"npt": float(mid["npt"])} if "npt" in mid else {}
    return EngineCalibration(tuple(cals), component_signatures(steady, st),
                             {"pe": st.load_w, "t0": st.t0_k}, conditions, meta,
                             corrected=st.corrected)


def save_engine_calibration(path: str | Path, cal: EngineCalibration) -> None:
    """Write ``cal`` as JSON (read back by :func:`load_engine_calibration`)."""
    Path(path).write_text(json.dumps(cal.as_dict(), indent=1) + "\n")


def load_engine_calibration(path: str | Path) -> EngineCalibration:
    """Read and validate a calibration file; a bad one is a ConfigError naming the field."""
    p = Path(path)
    where = str(p)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(where, "<file>", "an existing JSON file", "not found") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(where, "<file>", "a readable JSON file", str(exc)) from None
    if not isinstance(data, dict):
        raise ConfigError(where, "<file>", "a JSON object", type(data).__name__)
    for key in ("calibrations", "signatures", "envelope"):
        if key not in data:
            raise ConfigError(where, key, "a value", "missing")
    raw = data["calibrations"]
    if not isinstance(raw, list) or not raw:
        raise ConfigError(where, "calibrations", "a non-empty list of calibrations", raw)
    cals = tuple(calibration_from_dict(d, f"{where}: calibrations[{i}]")
                 for i, d in enumerate(raw))
    outputs = [c.output for c in cals]
    if len(set(outputs)) != len(outputs):
        raise ConfigError(where, "calibrations", "one model per output", outputs)
    inputs = sorted({i for c in cals for i in c.model.structure.inputs})
    env_raw = data["envelope"]
    if not isinstance(env_raw, dict):
        raise ConfigError(where, "envelope", "a table of input -> [low, high]", env_raw)
    envelope: dict[str, tuple[float, float]] = {}
    for name in inputs:
        v = env_raw.get(name)
        if not (isinstance(v, list) and len(v) == 2 and all(_number(x) for x in v)
                and v[0] < v[1]):
            raise ConfigError(where, f"envelope.{name}", "[low, high] with low < high", v)
        envelope[name] = (float(v[0]), float(v[1]))
    sig_raw = data["signatures"]
    if not isinstance(sig_raw, dict):
        raise ConfigError(where, "signatures", "a table of fault -> {output: delta}", sig_raw)
    sigs: dict[str, dict[str, float]] = {}
    for name, sig in sig_raw.items():
        if not isinstance(sig, dict) or not sig:
            raise ConfigError(where, f"signatures.{name}", "a table output -> delta", sig)
        for o, x in sig.items():
            if o not in outputs:
                raise ConfigError(where, f"signatures.{name}.{o}",
                                  "one of " + ", ".join(outputs), "unmodelled output")
            if not _number(x):
                raise ConfigError(where, f"signatures.{name}.{o}", "a finite number", x)
        sigs[name] = {o: float(x) for o, x in sig.items()}
    cond_raw = data.get("conditions", {})
    if not isinstance(cond_raw, dict):
        raise ConfigError(where, "conditions", "a table of signal -> value", cond_raw)
    for name, x in cond_raw.items():
        if not (_number(x) and x > 0.0):
            raise ConfigError(where, f"conditions.{name}", "a finite number > 0", x)
    meta = data.get("meta", {})
    corr = data.get("corrected", False)
    if not isinstance(corr, bool):
        raise ConfigError(where, "corrected", "true or false", corr)
    return EngineCalibration(cals, sigs, envelope,
                             {k: float(v) for k, v in cond_raw.items()},
                             meta if isinstance(meta, dict) else {}, corrected=corr)


def _number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
