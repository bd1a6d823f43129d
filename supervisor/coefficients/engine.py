"""Coefficient diagnostics applied to the twin-shaft engine.

Steady-state models of ``p3`` (CDP), ``texh``, ``wf`` and ``ngg`` against electrical power and
ambient, in corrected quantities (``bus.corrected``): inputs ``spe`` = sqrt(pe / 1 MW) of the
corrected power, ``t0`` and ``p0``; outputs p3 / delta, texh / theta, wf / (delta sqrt(theta)),
ngg / sqrt(theta). Why those inputs: with the power turbine held at rated speed by the
generator, a steady point of a healthy engine is fixed by load and ambient, so only those vary
independently (``(ngg, wf, t0)`` together are collinear at steady state). The square root of
the power, not the power, because over 10-100 % load the outputs bend at the low end: a
quartic in spe fits the map to 0.02 % RMS where a cubic in pe is 0.3 % off. ``t0`` and ``p0``
carry what similarity leaves (the power turbine runs at its physical speed; fixed losses).

The code here needs the engine only as a *steady map*: a callable
``steady(load_w, t0_k, p0_pa, health) -> outputs or None`` (``health`` a mapping of health
multipliers, e.g. ``{"comp_flow": 0.97}``; None where the engine has no steady state), so it
does not import the plant; tests and the CLI pass ``plant.engine.EngineModel.trim`` wrapped in
one.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bus.corrected import P_STD_PA, corrected
from bus.errors import ConfigError, UserError
from bus.resources import package_file
from supervisor.coefficients.components import Sensitivities, sensitivities_from_dict
from supervisor.coefficients.model import Structure
from supervisor.coefficients.monitor import (
    Calibration,
    CoefficientMonitor,
    MonitorConfig,
    calibrate,
    calibration_from_dict,
    window_delta,
)
from supervisor.coefficients.rls import AdapterConfig

SteadyMap = Callable[[float, float, float, Mapping[str, float]], Mapping[str, float] | None]

INPUTS = ("spe", "t0", "p0")
OUTPUTS = ("p3", "texh", "wf", "ngg")
LOAD_UNIT_W = 1.0e6
"""``spe`` is the square root of the (corrected) electrical power in this unit."""

REGRESSORS = ("1", "spe", "spe^2", "spe^3", "spe^4", "t0", "spe*t0", "t0^2", "spe^2*t0",
              "p0", "spe*p0")
"""The engine models' structure (eq. 2): a quartic in spe, quadratic in t0, linear in p0."""

MODULES: dict[str, str] = {
    "comp_eff": "compressor", "comp_flow": "compressor", "comb_eff": "combustor",
    "ct_eff": "compressor_turbine", "ct_flow": "compressor_turbine", "pt_eff": "power_turbine",
}
"""Engine module of each health parameter: what a component call names."""


def model_inputs(pe_w: float, t0_k: float, p0_pa: float) -> dict[str, float]:
    """What a steady point offers the models: ``pe`` [W], ``spe`` = sqrt(pe / 1 MW), t0, p0."""
    return {"pe": pe_w, "spe": math.sqrt(max(pe_w, 0.0) / LOAD_UNIT_W), "t0": t0_k,
            "p0": p0_pa}


@dataclass(frozen=True)
class EngineStudy:
    """Envelope, noise and sizes of the engine study.

    - ``load_w``, ``t0_k``, ``p0_pa``: operating envelope (electrical load, ambient); a grid
      point the engine cannot hold (no steady state) is left out.
    - ``scales``, ``offsets``: input normalisation ``(u - offset) / scale`` (spe, t0, p0).
    - ``sigma``: per-sample noise of each measured signal (the plant's channel sigmas).
    - ``samples_per_point``: samples averaged per steady point (ensemble average, §2.3.3).
    - ``calibrations``, ``grid``: healthy runs for H and τ (eq. 10); every run visits the same
      grid of points (loads x t0 x p0), so τ reflects measurement noise, not where the points
      fell.
    - ``kappa``, ``min_tau``: τ = max(κ‖σ‖₂, min_tau).
    - ``loss``: health loss at which the sensitivities are taken (finite differences).
    - ``loss_max``: largest loss per health parameter the component fit considers.
    - ``two_sided``: health parameters that may move either way (an eroded turbine passes
      more, a fouled one less).
    """

    load_w: tuple[float, float] = (1.5e6, 15.0e6)
    t0_k: tuple[float, float] = (240.0, 320.0)
    p0_pa: tuple[float, float] = (85_000.0, 105_000.0)
    scales: tuple[float, float, float] = (1.3, 40.0, 10_000.0)
    offsets: tuple[float, float, float] = (2.6, 280.0, 95_000.0)
    sigma: dict[str, float] = field(default_factory=lambda: {
        "p3": 1500.0, "texh": 0.61, "wf": 0.001, "ngg": 5.0, "pe": 20_000.0, "t0": 0.2,
        "p0": 50.0})
    samples_per_point: int = 200
    calibrations: int = 5
    grid: tuple[int, int, int] = (10, 5, 3)
    kappa: float = 2.0
    min_tau: float = 0.0
    outputs: tuple[str, ...] = OUTPUTS
    loss: float = 0.02
    loss_max: float = 0.10
    two_sided: tuple[str, ...] = ()


def measure(
    steady: SteadyMap, load_w: float, t0_k: float, p0_pa: float, health: Mapping[str, float],
    bias: Mapping[str, float], study: EngineStudy, rng: np.random.Generator,
) -> dict[str, float] | None:
    """Ensemble-averaged measurements at one steady point (true value x (1 + bias) + noise),
    as the models see them (:func:`model_inputs`, corrected outputs); None without a steady
    state there."""
    out = steady(load_w, t0_k, p0_pa, health)
    if out is None:
        return None
    n = study.samples_per_point
    raw = {}
    for name in ("pe", "t0", "p0", *study.outputs):
        true = float(out[name])
        sd = study.sigma.get(name, 0.0) / np.sqrt(n)
        raw[name] = true * (1.0 + bias.get(name, 0.0)) + float(rng.normal(0.0, sd))
    t0, p0 = raw["t0"], raw["p0"]
    vals = model_inputs(corrected("pe", raw["pe"], t0, p0), t0, p0)
    vals.update({o: corrected(o, raw[o], t0, p0) for o in study.outputs})
    return vals


def grid_points(study: EngineStudy) -> NDArray[np.float64]:
    """The calibration grid: (load, t0, p0) rows, loads evenly spaced in sqrt(load)."""
    nl, nt, npr = study.grid
    loads = np.linspace(*np.sqrt(study.load_w), nl) ** 2
    a, b, c = np.meshgrid(loads, np.linspace(*study.t0_k, nt), np.linspace(*study.p0_pa, npr))
    return np.column_stack([a.ravel(), b.ravel(), c.ravel()])


def random_points(study: EngineStudy, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
    lo = np.array([study.load_w[0], study.t0_k[0], study.p0_pa[0]])
    hi = np.array([study.load_w[1], study.t0_k[1], study.p0_pa[1]])
    return lo + (hi - lo) * rng.random((n, 3))


def default_structure(study: EngineStudy) -> Structure:
    """The structure of every engine model (:data:`REGRESSORS`, docs/coefficients.md)."""
    return Structure.from_names(INPUTS, REGRESSORS, study.scales, study.offsets)


def calibrate_engine(
    steady: SteadyMap, study: EngineStudy, structures: Mapping[str, Structure] | None,
    rng: np.random.Generator,
) -> list[Calibration]:
    """Repeated healthy calibrations of each output's model over the grid (eq. 10)."""
    runs: dict[str, list[tuple[NDArray, NDArray]]] = {o: [] for o in study.outputs}
    pts = grid_points(study)
    for _ in range(study.calibrations):
        meas = [m for a, b, c in pts
                if (m := measure(steady, a, b, c, {}, {}, study, rng)) is not None]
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
                         steady_band={"spe": 0.02, "t0": 0.5})


def component_sensitivities(steady: SteadyMap, study: EngineStudy) -> Sensitivities:
    """∂δ/∂h of every output for each health parameter, as a quadratic in spe.

    Finite differences on the noise-free steady map at ``study.loss`` over the calibration
    grid (corrected outputs, so ambient enters only through what similarity leaves); the
    spread with t0 and p0 at one load is a few % of the effect, covered by the call's
    ``signature_error``.
    """
    params = tuple(MODULES)
    pts = grid_points(study)
    base = {}
    for a, b, c in pts:
        o = steady(a, b, c, {})
        if o is not None:
            base[(a, b, c)] = o
    off, sc = study.offsets[0], study.scales[0]
    rows = []
    for prm in params:
        xs, ys = [], []
        for (a, b, c), h in base.items():
            f = steady(a, b, c, {prm: 1.0 - study.loss})
            if f is None:
                continue
            xs.append((math.sqrt(corrected("pe", float(h["pe"]), b, c) / LOAD_UNIT_W) - off)
                      / sc)
            ys.append([(corrected(o, float(f[o]), b, c) / corrected(o, float(h[o]), b, c)
                        - 1.0) / study.loss for o in study.outputs])
        x = np.array(xs)
        a_mat = np.column_stack([np.ones_like(x), x, x * x])
        coef, *_ = np.linalg.lstsq(a_mat, np.array(ys), rcond=None)
        rows.append(tuple(tuple(float(v) for v in coef[:, j]) for j in range(len(study.outputs))))
    bounds = tuple((-study.loss_max if p in study.two_sided else 0.0, study.loss_max)
                   for p in params)
    return Sensitivities(params, tuple(study.outputs), "spe", off, sc, tuple(rows), bounds,
                         tuple(MODULES[p] for p in params))


def build_monitor(
    steady: SteadyMap, study: EngineStudy | None = None, seed: int = 0,
    frame_rate_hz: float = 100.0,
) -> CoefficientMonitor:
    """A calibrated engine monitor with the component sensitivities (for offline studies)."""
    st = study or EngineStudy()
    cals = calibrate_engine(steady, st, None, np.random.default_rng(seed))
    return CoefficientMonitor(cals, monitor_config(frame_rate_hz),
                              sensitivities=component_sensitivities(steady, st))


def run_case(
    steady: SteadyMap, calibrations: Sequence[Calibration], study: EngineStudy,
    health: Mapping[str, float], bias: Mapping[str, float], n_points: int,
    rng: np.random.Generator, config: MonitorConfig | None = None,
    sensitivities: Sensitivities | None = None, bias_from: int = 0,
) -> list[dict[str, Any]]:
    """Feed a fresh monitor ``n_points`` random steady points of one case (the bias from
    point ``bias_from`` on); all results."""
    for name in bias:
        if name not in ("pe", "t0", "p0", *study.outputs):
            raise UserError(f"bias on unknown signal {name!r}")
    mon = CoefficientMonitor(calibrations, config or monitor_config(),
                             sensitivities=sensitivities)
    results = []
    for k, (a, b, c) in enumerate(random_points(study, n_points, rng)):
        m = measure(steady, a, b, c, health, bias if k >= bias_from else {}, study, rng)
        if m is not None:
            results.append(mon.update(m))
    return results


WORN = {"comp_eff": 0.975, "comp_flow": 0.985, "ct_eff": 0.97, "ct_flow": 0.98,
        "pt_eff": 0.965}
"""A worn engine: five health parameters 1.5-3.5 % down at once."""

#: The engine cases: sensor biases, component faults whose residual looks like them, a worn
#: engine (several small losses) and a bias appearing on it (``bias_from``: from that point).
CASES: dict[str, dict[str, Any]] = {
    "healthy": {"health": {}, "bias": {}},
    "p3_bias": {"health": {}, "bias": {"p3": -0.007}},
    "compressor_fouling": {"health": {"comp_flow": 0.97, "comp_eff": 0.98}, "bias": {}},
    "texh_bias": {"health": {}, "bias": {"texh": -0.011}},
    "pt_efficiency": {"health": {"pt_eff": 0.97}, "bias": {}},
    "worn": {"health": WORN, "bias": {}},
    "worn_then_texh_bias": {"health": WORN, "bias": {"texh": -0.01}, "bias_from": 10},
}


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
    say(f"engine: {st.calibrations} healthy calibrations over the grid {st.grid}")
    cals = calibrate_engine(steady, st, None, rng)
    say("engine: component sensitivities")
    sens = component_sensitivities(steady, st)
    cases = {}
    for name, case in CASES.items():
        say(f"engine case {name}: {n_points} steady points")
        res = run_case(steady, cals, st, case["health"], case["bias"], n_points, rng,
                       sensitivities=sens, bias_from=case.get("bias_from", 0))
        cases[name] = res[-1]
    return {"outputs": list(st.outputs), "calibrations": [c.as_dict() for c in cals],
            "sensitivities": sens.as_dict(), "cases": cases,
            "case_definitions": {k: dict(v) for k, v in CASES.items()}}


# ------------------------------------------------------------------ shipped calibration file

#: The calibration the supervisor loads by default (``duallane coefficients --calibration``).
DEFAULT_CALIBRATION_PATH = package_file("supervisor", "coefficients_engine.json")


@dataclass(frozen=True)
class EngineCalibration:
    """What a supervisor without an engine model needs to run the engine monitor.

    - ``calibrations``: one per output (healthy H, τ, information, fit error, the spread of
      δ̄ measured across the envelope; eqs. 5, 10).
    - ``sensitivities``: δ of every output per unit loss of each health parameter
      (:mod:`supervisor.coefficients.components`).
    - ``envelope``: per input, the (low, high) range the models were calibrated over; a
      steady point outside it is not used (a polynomial is not trusted beyond its data).
    - ``conditions``: measured signals the steady map holds fixed, with their value (the
      power-turbine speed, held at rated by the generator); a steady point where one is off
      is not on the map the models describe.
    - ``corrected``: the models are in corrected quantities; the online monitor then refers
      pe and the outputs to ISO ambient before it averages them. The envelope of ``spe`` is
      in corrected power then; conditions stay physical (the generator holds the physical
      power-turbine speed).
    - ``meta``: provenance (command, study settings, campaign); not used by the monitor.
    """

    calibrations: tuple[Calibration, ...]
    sensitivities: Sensitivities
    envelope: dict[str, tuple[float, float]]
    conditions: dict[str, float] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    corrected: bool = True

    def as_dict(self) -> dict[str, Any]:
        return {"meta": dict(self.meta), "corrected": self.corrected,
                "envelope": {k: list(v) for k, v in self.envelope.items()},
                "conditions": dict(self.conditions),
                "sensitivities": self.sensitivities.as_dict(),
                "calibrations": [c.as_dict() for c in self.calibrations]}

    def monitor(self, config: MonitorConfig | None = None) -> CoefficientMonitor:
        return CoefficientMonitor(self.calibrations, config or monitor_config(),
                                  sensitivities=self.sensitivities)


def engine_calibration(
    steady: SteadyMap, study: EngineStudy | None = None, seed: int = 0,
) -> EngineCalibration:
    """Healthy calibrations (eq. 10) and component sensitivities from the steady map."""
    st = study or EngineStudy()
    cals = calibrate_engine(steady, st, None, np.random.default_rng(seed))
    meta = {"inputs": list(INPUTS), "outputs": list(st.outputs), "seed": seed,
            "calibrations": st.calibrations, "grid": list(st.grid),
            "samples_per_point": st.samples_per_point, "kappa": st.kappa,
            "sigma": dict(st.sigma), "sensitivity_loss": st.loss}
    mid = steady(st.load_w[1] / 2.0, sum(st.t0_k) / 2.0, P_STD_PA, {})
    conditions = {"npt": float(mid["npt"])} if mid is not None and "npt" in mid else {}
    # The corrected power the grid covered (a cold day at low pressure takes the physical
    # full load to 1.3 times the corrected one).
    spe = [m["spe"] for a, b, c in grid_points(st)
           if (m := measure(steady, a, b, c, {}, {}, dataclasses.replace(st, sigma={}),
                            np.random.default_rng(0))) is not None]
    return EngineCalibration(tuple(cals), component_sensitivities(steady, st),
                             {"spe": (min(spe), max(spe)), "t0": st.t0_k, "p0": st.p0_pa},
                             conditions, meta, corrected=True)


def window_deltas(values: Sequence[float], window: int) -> list[float]:
    """δ̄ after each point, over the last ``window`` values, as online (eq. 15)."""
    return [window_delta(values[max(0, k - window + 1):k + 1]) for k in range(len(values))]


def spread_from_points(
    cal: EngineCalibration, cases: Iterable[Sequence[Mapping[str, float]]], window: int,
    min_points: int,
) -> dict[str, Any]:
    """The spread of δ̄ per model on fault-free new-engine runs, and where they went.

    ``cases``: per run, its steady points in order (model inputs and outputs, as the online
    monitor averaged them); points outside ``cal.envelope`` are left out, as online. δ of each
    point against the healthy model, δ̄ over ``window`` points as online, from the
    ``min_points``-th point on (no call before it); the spread is the RMS of those δ̄ over
    every run. Returns ``sigma`` per output, the
    number of runs, points and means, the envelope the points covered and the largest |δ̄|.
    """
    models = {c.output: c.model for c in cal.calibrations}
    means: dict[str, list[float]] = {o: [] for o in models}
    n_runs = n_points = 0
    lo: dict[str, float] = {}
    hi: dict[str, float] = {}
    env = cal.envelope
    for pts in cases:
        pts = [p for p in pts if all(p.get(o) is not None for o in models)
               and all(lo_ <= p[k] <= hi_ for k, (lo_, hi_) in env.items())]
        if not pts:
            continue
        n_runs += 1
        n_points += len(pts)
        for p in pts:
            for k in INPUTS:
                lo[k] = min(lo.get(k, math.inf), p[k])
                hi[k] = max(hi.get(k, -math.inf), p[k])
        for o, m in models.items():
            inputs = [[p[i] for i in m.structure.inputs] for p in pts]
            pred = m.predict(inputs)
            d = [float(p[o]) / float(y) - 1.0 for p, y in zip(pts, pred, strict=True)]
            means[o] += window_deltas(d, window)[min_points - 1:]
    if not any(means.values()):
        raise UserError("no steady points to calibrate the spread from (a fault-free campaign "
                        "with the coefficient monitor on, new engines)")
    sigma = {o: float(np.sqrt(np.mean(np.square(v)))) for o, v in means.items()}
    return {"sigma": sigma, "runs": n_runs, "points": n_points,
            "means": len(next(iter(means.values()))),
            "largest": {o: float(np.max(np.abs(v))) for o, v in means.items()},
            "covered": {k: [lo[k], hi[k]] for k in lo}}


def with_spread(cal: EngineCalibration, sigma: Mapping[str, float],
                meta: Mapping[str, Any]) -> EngineCalibration:
    """``cal`` with the measured spread of δ̄ per model (and its provenance in ``meta``)."""
    cals = tuple(dataclasses.replace(c, delta_sigma=float(sigma[c.output]))
                 for c in cal.calibrations)
    return dataclasses.replace(cal, calibrations=cals, meta={**cal.meta, **meta})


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
    for key in ("calibrations", "sensitivities", "envelope"):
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
    sens = sensitivities_from_dict(data["sensitivities"], where)
    if sens.outputs != tuple(outputs):
        raise ConfigError(where, "sensitivities.outputs", f"the model outputs {outputs}",
                          list(sens.outputs))
    cond_raw = data.get("conditions", {})
    if not isinstance(cond_raw, dict):
        raise ConfigError(where, "conditions", "a table of signal -> value", cond_raw)
    for name, x in cond_raw.items():
        if not (_number(x) and x > 0.0):
            raise ConfigError(where, f"conditions.{name}", "a finite number > 0", x)
    meta = data.get("meta", {})
    corr = data.get("corrected", True)
    if not isinstance(corr, bool):
        raise ConfigError(where, "corrected", "true or false", corr)
    return EngineCalibration(cals, sens, envelope,
                             {k: float(v) for k, v in cond_raw.items()},
                             meta if isinstance(meta, dict) else {}, corrected=corr)


def _number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)

