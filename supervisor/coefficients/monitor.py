"""Online coefficient diagnostics over several steady-state models (seed 2, §2.2–2.3).

:func:`calibrate` turns repeated healthy calibrations of one model into a
:class:`Calibration` (healthy coefficients H, threshold τ of eq. 10, the information matrix
that weights the RLS prior, the fit error that sets the adaptation tolerance).

:class:`CoefficientMonitor` holds one adapted model per output signal. ``update(values)``
takes one steady point (ensemble-averaged measurements by name), adapts each model at most
once there (§2.3.3), and returns a plain result dict (floats, strings, lists, dicts: ready for
``Diagnosis.extra["coefficients"]``). ``step(values)`` takes raw samples, detects steady
stretches and calls ``update`` with their averages.

The cross-model call is this project's addition to the paper: a sensor bias scales one
model (the bias direction) and leaves the models of the other signals alone; a component
fault moves the models of every signal it affects. On an engine whose operating point is fixed
by load and ambient, a component fault changes each output almost by the same fraction
everywhere, so inside one model it points to the bias direction too; only the other models
tell it apart.
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bus.errors import ConfigError, UserError
from supervisor.coefficients.components import (
    CallConfig,
    Sensitivities,
    component_call,
    mean_matrix,
)
from supervisor.coefficients.diagnosis import (
    BIAS,
    assess,
    fault_size,
    structure_directions,
    threshold_from_calibrations,
)
from supervisor.coefficients.model import PolynomialModel, Structure, fit_least_squares
from supervisor.coefficients.rls import AdapterConfig, SteadyDetector, SteadyPointAdapter


@dataclass(frozen=True)
class Calibration:
    """A healthy model and what the monitor needs to judge changes of it.

    - ``output``: the measured signal the model predicts.
    - ``model``: healthy coefficients H (mean over the calibrations, eq. 5).
    - ``tau``: detection threshold (eq. 10).
    - ``information``: mean ``φ φᵀ`` over the calibration points (weights the RLS prior).
    - ``fit_error``: RMS relative error of the healthy model on the calibration points.
    - ``spread``: per-coefficient σ over the calibrations, normalised by |H| (units of E).
    - ``delta_sigma``: spread of the mean fault size δ̄ (eq. 15, over ``delta_window`` points)
      of a new engine, measured on fault-free runs across the envelope; the unit of the
      cross-model call (:mod:`supervisor.coefficients.components`). 0: not measured.
    """

    output: str
    model: PolynomialModel
    tau: float
    information: tuple[tuple[float, ...], ...]
    fit_error: float
    spread: tuple[float, ...] = field(default=())
    delta_sigma: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        s = self.model.structure
        return {
            "output": self.output, "inputs": list(s.inputs), "regressors": list(s.names),
            "scales": list(s.scales), "offsets": list(s.offsets),
            "coefficients": list(self.model.coefficients), "tau": self.tau,
            "fit_error": self.fit_error, "spread": list(self.spread),
            "delta_sigma": self.delta_sigma,
            "information": [list(r) for r in self.information],
        }


def calibration_from_dict(d: Any, where: str = "<calibration>") -> Calibration:
    """Inverse of :meth:`Calibration.as_dict`; errors name the field (ConfigError)."""
    if not isinstance(d, dict):
        raise ConfigError(where, "<table>", "a table", type(d).__name__)

    def get(key: str, kind: type) -> Any:
        if key not in d:
            raise ConfigError(where, key, f"a value ({kind.__name__})", "missing")
        v = d[key]
        if kind is float:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(where, key, "a finite number", v)
            return float(v)
        if kind is list:
            if not isinstance(v, list):
                raise ConfigError(where, key, "a list", v)
            return v
        if not isinstance(v, kind):
            raise ConfigError(where, key, f"a {kind.__name__}", v)
        return v

    def numbers(key: str) -> tuple[float, ...]:
        v = get(key, list)
        if not all(isinstance(x, int | float) and not isinstance(x, bool)
                   and math.isfinite(x) for x in v):
            raise ConfigError(where, key, "a list of finite numbers", v)
        return tuple(float(x) for x in v)

    inputs = get("inputs", list)
    if not all(isinstance(x, str) for x in inputs):
        raise ConfigError(where, "inputs", "a list of names", inputs)
    regs = get("regressors", list)
    try:
        structure = Structure.from_names(inputs, regs, numbers("scales"), numbers("offsets"))
        model = PolynomialModel(structure, numbers("coefficients"))
    except UserError as exc:
        raise ConfigError(where, "regressors/coefficients", str(exc)) from None
    n = len(structure)
    info = get("information", list)
    if len(info) != n or not all(isinstance(r, list) and len(r) == n for r in info):
        raise ConfigError(where, "information", f"a {n}x{n} matrix", "wrong shape")
    rows = [numbers_of(r, where) for r in info]
    tau = get("tau", float)
    if tau <= 0.0:
        raise ConfigError(where, "tau", "a positive number", tau)
    sigma = get("delta_sigma", float) if "delta_sigma" in d else 0.0
    if sigma < 0.0:
        raise ConfigError(where, "delta_sigma", "a number >= 0", sigma)
    return Calibration(get("output", str), model, tau, tuple(rows), get("fit_error", float),
                       numbers("spread") if "spread" in d else (), sigma)


def numbers_of(row: list[Any], where: str) -> tuple[float, ...]:
    if not all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
               for x in row):
        raise ConfigError(where, "information", "finite numbers", row)
    return tuple(float(x) for x in row)


def save_calibrations(path: str | Path, calibrations: Sequence[Calibration]) -> None:
    """Write calibrations as JSON (one list), for a supervisor that has no engine model."""
    Path(path).write_text(json.dumps([c.as_dict() for c in calibrations], indent=1))


def load_calibrations(path: str | Path) -> list[Calibration]:
    """Read :func:`save_calibrations` output; a bad file is a ConfigError naming the field."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(str(p), "<file>", "an existing JSON file", "not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(str(p), "<file>", "valid JSON", str(exc)) from None
    if not isinstance(data, list) or not data:
        raise ConfigError(str(p), "<file>", "a non-empty list of calibrations")
    return [calibration_from_dict(d, f"{p}[{i}]") for i, d in enumerate(data)]


def calibrate(
    output: str,
    structure: Structure,
    runs: Sequence[tuple[ArrayLike, ArrayLike]],
    kappa: float = 1.0,
    min_tau: float = 0.0,
) -> Calibration:
    """Fit ``structure`` to each healthy run ``(u, y)``; H = mean, τ = κ‖σ‖₂ (eq. 10).

    ``min_tau`` floors τ (the paper rounds 0.06 up to 0.1).
    """
    if len(runs) < 2:
        raise UserError("calibration needs at least two healthy runs (eq. 10)")
    coefs, infos, errs = [], [], []
    for u, y in runs:
        m = fit_least_squares(structure, u, y)
        coefs.append(m.vector)
        phi = structure.matrix(u)
        infos.append(phi.T @ phi / phi.shape[0])
        yy = np.asarray(y, dtype=float)
        errs.append((m.predict(u) - yy) / yy)
    h, tau = threshold_from_calibrations(np.array(coefs), kappa, normalised=True)
    spread = np.std(np.array(coefs), axis=0, ddof=1) / np.abs(h)
    model = PolynomialModel(structure, tuple(float(c) for c in h))
    info = np.mean(infos, axis=0)
    fit_error = float(np.sqrt(np.mean(np.concatenate(errs) ** 2)))
    return Calibration(output, model, max(tau, min_tau),
                       tuple(tuple(float(x) for x in row) for row in info), fit_error,
                       tuple(float(x) for x in spread))


@dataclass(frozen=True)
class MonitorConfig:
    """Settings of :class:`CoefficientMonitor`.

    - ``adapter``: RLS and gating settings (its ``tolerance`` is a floor).
    - ``tolerance_factor``: the adaptation tolerance of a model is
      ``max(adapter.tolerance, tolerance_factor · fit_error)``, so a model is not adapted to
      its own approximation error.
    - ``delta_window``: δ̄ is the median δ over this many latest steady points (eq. 15).
    - ``steady_window``: samples per ensemble average in :meth:`CoefficientMonitor.step`.
    - ``steady_band``: per input, the range within a window that still counts as steady
      (same units as the input); inputs not named are not checked.
    - ``call``: thresholds of the cross-model call when the monitor has sensitivities
      (:class:`supervisor.coefficients.components.CallConfig`).
    - ``baseline_points``: δ̄ after this many points is the engine as found, against which
      the cross-model call also tests the change (0: no baseline).
    - ``baseline_load_band``: the change since the baseline is tested only while the load
      inputs of the points behind the baseline and behind δ̄ all lie within this of each
      other (same units as the sensitivities' input; 0: always). The sensitivities' load
      dependence is fitted, not exact: across a large load change the same engine reads as
      a small change of one model.
    - ``delta_floor``: a model counts as detected only when, besides ‖E‖ > τ, its mean |δ|
      exceeds this (0: ‖E‖ alone). On models whose small coefficients make E large after a
      single update, this keeps one marginal adaptation from making a call on its own.
    - ``detect_delta``: a model whose mean |δ| exceeds this counts as detected whatever ‖E‖
      (0: off). With few steady points, all at one ambient, the adapted coefficients are
      not well determined: an offset bias, once RLS has followed it, moves mostly the
      constant term and ‖E‖ can sink back below τ while the model is plainly off (eq. 15).
    """

    adapter: AdapterConfig = field(default_factory=AdapterConfig)
    tolerance_factor: float = 3.0
    delta_window: int = 20
    steady_window: int = 50
    steady_band: dict[str, float] = field(default_factory=dict)
    call: CallConfig = field(default_factory=CallConfig)
    baseline_points: int = 3
    baseline_load_band: float = 0.0
    delta_floor: float = 0.0
    detect_delta: float = 0.0

    def __post_init__(self) -> None:
        if self.delta_window < 1:
            raise ValueError(f"delta_window must be >= 1, got {self.delta_window}")
        if self.steady_window < 2:
            raise ValueError(f"steady_window must be >= 2, got {self.steady_window}")
        if not self.tolerance_factor >= 0.0:
            raise ValueError(f"tolerance_factor must be >= 0, got {self.tolerance_factor}")
        if not self.delta_floor >= 0.0:
            raise ValueError(f"delta_floor must be >= 0, got {self.delta_floor}")
        if not self.detect_delta >= 0.0:
            raise ValueError(f"detect_delta must be >= 0, got {self.detect_delta}")


class _Tracked:
    """One model: its calibration, adapter, directions and recent δ."""

    def __init__(self, cal: Calibration, cfg: MonitorConfig,
                 directions: Mapping[str, ArrayLike] | None) -> None:
        tol = max(cfg.adapter.tolerance, cfg.tolerance_factor * cal.fit_error)
        acfg = AdapterConfig(cfg.adapter.forgetting, tol, cfg.adapter.prior_points,
                             cfg.adapter.min_move)
        self.cal = cal
        self.adapter = SteadyPointAdapter(cal.model, np.array(cal.information), acfg)
        self.directions = (dict(directions) if directions is not None
                           else structure_directions(cal.model.structure))
        self.deltas: deque[float] = deque(maxlen=cfg.delta_window)
        self.tolerance = tol


class CoefficientMonitor:
    """Adapted steady-state models of several signals and the call they add up to."""

    def __init__(
        self,
        calibrations: Sequence[Calibration],
        config: MonitorConfig | None = None,
        directions: Mapping[str, Mapping[str, ArrayLike]] | None = None,
        sensitivities: Sensitivities | None = None,
    ) -> None:
        if not calibrations:
            raise UserError("the monitor needs at least one calibrated model")
        self.config = config or MonitorConfig()
        outs = [c.output for c in calibrations]
        if len(set(outs)) != len(outs):
            raise UserError(f"two models for the same output in {outs}")
        dirs = directions or {}
        self._models = {c.output: _Tracked(c, self.config, dirs.get(c.output))
                        for c in calibrations}
        self.sensitivities = sensitivities
        if sensitivities is not None and sensitivities.outputs != tuple(outs):
            raise UserError(f"sensitivities are for outputs {list(sensitivities.outputs)}, "
                            f"the models for {outs}")
        # Without a measured spread, twice the model's fit error (at least 0.02 %; on the rig
        # the measured spread is 0.7-1.6 times that).
        self.sigma = [c.delta_sigma or max(2.0 * c.fit_error, 2e-4) for c in calibrations]
        self._loads: deque[float] = deque(maxlen=self.config.delta_window)
        self.baseline: tuple[list[float], NDArray[np.float64]] | None = None
        self._baseline_loads: list[float] = []
        names: list[str] = []
        for c in calibrations:
            names += [i for i in c.model.structure.inputs if i not in names]
        self.inputs = tuple(names)
        band = [self.config.steady_band.get(n, math.inf) for n in self.inputs]
        self._detector = SteadyDetector(self.config.steady_window, band)
        self.points = 0
        self.rejected = 0
        self._last: dict[str, Any] = self._result([], {})

    @property
    def outputs(self) -> tuple[str, ...]:
        return tuple(self._models)

    def adapted(self, output: str) -> PolynomialModel:
        return self._models[output].adapter.adapted

    def update(self, values: Mapping[str, float]) -> dict[str, Any]:
        """One steady point: adapt (at most once per point), assess, return the result."""
        clean = {k: float(v) for k, v in values.items()
                 if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)}
        updated: list[str] = []
        skipped: dict[str, str] = {}
        used = False
        for out, tr in self._models.items():
            s = tr.cal.model.structure
            need = (*s.inputs, out)
            missing = [n for n in need if n not in clean]
            if missing:
                skipped[out] = "missing or non-finite: " + ", ".join(missing)
                continue
            u = np.array([clean[n] for n in s.inputs])
            y = clean[out]
            y_h = float(tr.cal.model.predict(u)[0])
            if y_h == 0.0 or y == 0.0:
                skipped[out] = "zero output"
                continue
            used = True
            tr.deltas.append(float(fault_size(y, y_h)))
            if tr.adapter.offer(u, y):
                updated.append(out)
        if used:
            self.points += 1
            if self.sensitivities is not None and self.sensitivities.input in clean:
                self._loads.append(clean[self.sensitivities.input])
        else:
            self.rejected += 1
        self._last = self._result(updated, skipped)
        return self._last

    def step(self, values: Mapping[str, float]) -> dict[str, Any] | None:
        """One raw sample; returns a fresh result when a steady window closed, else None.

        Samples with a missing or non-finite input or output restart the window.
        """
        try:
            u = [float(values[n]) for n in self.inputs]
            y = [float(values[o]) for o in self._models]
        except (KeyError, TypeError, ValueError):
            self._detector.push([math.nan], [math.nan])
            return None
        point = self._detector.push(u, y)
        if point is None:
            return None
        avg = dict(zip(self.inputs, (float(x) for x in point[0]), strict=True))
        avg.update(zip(self._models, (float(x) for x in point[1]), strict=True))
        return self.update(avg)

    def result(self) -> dict[str, Any]:
        """The latest result (the same dict ``update`` returned last)."""
        return self._last

    def _result(self, updated: list[str], skipped: dict[str, str]) -> dict[str, Any]:
        models: dict[str, Any] = {}
        detected: list[str] = []
        for out, tr in self._models.items():
            a = assess(tr.cal.model.vector, tr.adapter.rls.theta, tr.cal.tau, tr.directions)
            d = a.as_dict()
            d.pop("E")
            d["E"] = [round(x, 6) for x in a.e]
            d["delta"] = tr.deltas[-1] if tr.deltas else None
            d["delta_mean"] = window_delta(tr.deltas) if tr.deltas else None
            d["updates"] = tr.adapter.updates
            d["tolerance"] = tr.tolerance
            models[out] = d
            floor, big = self.config.delta_floor, self.config.detect_delta
            dm = abs(d["delta_mean"] or 0.0)
            if (a.detected and (floor == 0.0 or dm > floor)) or (big > 0.0 and dm > big):
                detected.append(out)
        out: dict[str, Any] = {
            "call": "healthy", "signal": None, "delta": None, "component": None,
            "size": None, "detected": detected, "points": self.points, "updated": updated,
            "skipped": skipped, "models": models,
        }
        sens = self.sensitivities
        if sens is not None:
            deltas = [m["delta_mean"] or 0.0 for m in models.values()]
            if not self._loads:
                return out
            s = mean_matrix(sens, list(self._loads))
            if self.baseline is None and 0 < self.config.baseline_points <= self.points:
                self.baseline = (list(deltas), s)
                self._baseline_loads = list(self._loads)
            band = self.config.baseline_load_band
            both = [*self._baseline_loads, *self._loads]
            near = band <= 0.0 or max(both) - min(both) <= band
            out.update(component_call(deltas, s, sens, self.sigma, self.config.call,
                                      self.baseline if near else None),
                       baseline=None if self.baseline is None else self.baseline[0])
            return out
        if not detected:
            return out
        if len(detected) == 1 and models[detected[0]]["isolated"] == BIAS:
            out.update(call="sensor_bias", signal=detected[0],
                       delta=models[detected[0]]["delta_mean"])
        else:
            out["call"] = "component"
        return out


def window_delta(deltas: Sequence[float]) -> float:
    """δ̄ of a model: the median δ (eq. 15) over its latest points. A median, not a mean, so
    that one point taken while the engine was still settling does not carry the window."""
    return float(np.median(np.asarray(deltas, dtype=float)))


def result_vector(result: Mapping[str, Any], key: str) -> NDArray[np.float64]:
    """``result["models"][out][key]`` for every model, in monitor order."""
    return np.array([m[key] if m[key] is not None else np.nan
                     for m in result["models"].values()], dtype=float)
