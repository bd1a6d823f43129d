"""The engine coefficient monitor as the supervisor runs it, once per frame.

Per frame the supervisor hands over electrical power ``pe``, ambient ``t0`` and one value per
modelled output (the usable channels' mean, or None); :meth:`OnlineCoefficients.push` only
adds them to block sums, so a frame costs a few additions. Every ``block_s`` the block means
are kept; when the last ``window_blocks`` block means all lie within their bands, the window
is a steady point (seed 2 §2.3.3): its ensemble average goes to
:meth:`CoefficientMonitor.update`, which adapts each model at most once per operating point,
and the summary and combined call are rebuilt. Only then does RLS and diagnosis run.

Combined call (published as ``call``): ``undetermined`` (fewer than ``min_points`` steady
points inside the calibrated envelope so far: no call either way), ``healthy``,
``sensor_bias:<signal>`` (one model
moved; δ is the bias), ``component`` (the models moved in the pattern of a component fault;
``component`` names it) or ``both`` (a component fault and a sensor bias on top).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

from bus.corrected import P_STD_PA, divisors, finite_ambient
from supervisor.coefficients.components import CallConfig
from supervisor.coefficients.engine import EngineCalibration, model_inputs
from supervisor.coefficients.monitor import MonitorConfig
from supervisor.coefficients.rls import AdapterConfig
from supervisor.config import CoefficientConfig

INPUT_NAMES = ("pe", "spe", "t0", "p0")
"""What a steady point offers the models: (corrected) power, its square root, ambient."""
UNDETERMINED = "undetermined"
"""The call before ``min_points`` steady points: the monitor has not seen enough to say."""


def monitor_config(cfg: CoefficientConfig) -> MonitorConfig:
    """The :class:`MonitorConfig` of the online monitor (steady detection is done here)."""
    return MonitorConfig(
        adapter=AdapterConfig(cfg.forgetting, cfg.tolerance, cfg.prior_points, cfg.min_move),
        delta_window=cfg.delta_window,
        call=CallConfig(cfg.detect_sigma, cfg.bias_sigma, cfg.signature_error),
        baseline_points=cfg.min_points,
        baseline_load_band=cfg.baseline_load_band,
    )


def combined_call(result: dict[str, Any]) -> str:
    """The monitor's call in the published vocabulary (see the module docstring)."""
    call = result["call"]
    if call == "sensor_bias":
        return f"sensor_bias:{result['signal']}"
    if call == "component+sensor_bias":
        return "both"
    return str(call)


class OnlineCoefficients:
    """Block-averaged steady-point detection in front of a :class:`CoefficientMonitor`."""

    def __init__(
        self, calibration: EngineCalibration, cfg: CoefficientConfig, frame_rate_hz: float
    ) -> None:
        self.monitor = calibration.monitor(monitor_config(cfg))
        self.outputs: tuple[str, ...] = self.monitor.outputs
        missing = [n for n in self.monitor.inputs if n not in INPUT_NAMES]
        if missing:
            raise ValueError(
                f"calibration models need inputs {missing}; online only "
                f"{', '.join(INPUT_NAMES)} are fed"
            )
        self.cfg = cfg
        self.envelope = calibration.envelope
        self.conditions = dict(calibration.conditions)
        self.fed: tuple[str, ...] = (*self.outputs, *self.conditions)
        """What :meth:`push` takes in ``ys``, in order: the outputs, then the held conditions."""
        self._div: tuple[str, ...] | None = self.outputs if calibration.corrected else None
        """Outputs referred to ISO ambient before averaging (None: physical models)."""
        self._div_names = ("pe", *self.outputs)
        self.block = max(1, round(cfg.block_s * frame_rate_hz))
        n = _OUT + len(self.fed)
        self._n = 0
        self._sum = [0.0] * n
        self._count = [0] * n
        self._blocks: deque[list[float]] = deque(maxlen=cfg.window_blocks)
        self._bands = [cfg.pe_band_w, cfg.t0_band_k]
        self._trend = [cfg.output_trend.get(o, 0.002) for o in self.outputs]
        self.points = 0
        self.outside = 0
        self.off_map = 0
        self.point: dict[str, Any] | None = None
        """The latest steady window (inputs, outputs, what became of it) until taken."""
        self.summary: dict[str, Any] = self._summary(self.monitor.result())
        self.summary.update(call=UNDETERMINED)
        self.call = UNDETERMINED

    def restart(self) -> None:
        """Drop the window (an input went missing: the next point starts afresh)."""
        self._reset_block()
        self._blocks.clear()

    def _reset_block(self) -> None:
        self._n = 0
        self._sum = [0.0] * len(self._sum)
        self._count = [0] * len(self._count)

    def push(self, pe: float, t0: float, ys: Sequence[float | None],
             p0: float = P_STD_PA) -> bool:
        """One frame; True when a steady point closed and :attr:`summary` was rebuilt.

        Physical readings in (``p0`` the ambient pressure [Pa]); with a corrected calibration
        ``pe`` and the outputs are referred to ISO ambient here, conditions are not.
        """
        if not (math.isfinite(pe) and math.isfinite(t0)):
            self.restart()
            return False
        if self._div is not None:
            if not finite_ambient(t0, p0):
                self.restart()
                return False
            div = divisors(self._div_names, t0, p0)  # pe, then the outputs
            pe = pe / div[0]
            n_div = len(self._div)
            ys = [y if y is None or i >= n_div else y / div[i + 1] for i, y in enumerate(ys)]
        s, c = self._sum, self._count
        s[0] += pe
        s[1] += t0
        s[2] += p0 if math.isfinite(p0) else P_STD_PA
        for i, y in enumerate(ys, _OUT):
            if y is not None:
                s[i] += y
                c[i] += 1
        self._n += 1
        if self._n < self.block:
            return False
        return self._close_block()

    def _close_block(self) -> bool:
        n = self._n
        # A signal missing in more than a fifth of a block is missing for the block (nan);
        # fewer gaps (e.g. a frame whose cross-check exceeded its threshold while both
        # channels are flagged) only thin its average.
        need = 0.8 * n
        mean = [self._sum[i] / n for i in range(_OUT)] + [
            self._sum[i] / self._count[i] if self._count[i] >= need else math.nan
            for i in range(_OUT, len(self._sum))
        ]
        self._reset_block()
        self._blocks.append(mean)
        if len(self._blocks) < self._blocks.maxlen:  # type: ignore[operator]
            return False
        cols = list(zip(*self._blocks, strict=True))
        for i, band in enumerate(self._bands):
            if max(cols[i]) - min(cols[i]) > band:
                return False
        pe, t0, p0 = (sum(cols[i]) / len(cols[i]) for i in range(_OUT))
        point: dict[str, float] = model_inputs(pe, t0, p0)
        half = len(cols[0]) // 2
        for j, name in enumerate(self.outputs, _OUT):
            col = cols[j]
            if any(math.isnan(x) for x in col):
                continue  # not measured throughout: the monitor skips this model
            avg = sum(col) / len(col)
            first = sum(col[:half]) / half
            second = sum(col[-half:]) / half
            if abs(second - first) > self._trend[j - _OUT] * abs(avg):
                return False  # still settling
            point[name] = avg
        self._blocks.clear()
        record: dict[str, Any] = {k: _num(v) for k, v in point.items()}
        self.point = record
        for j, (name, value) in enumerate(self.conditions.items(), _OUT + len(self.outputs)):
            avg = sum(cols[j]) / len(cols[j])  # nan when not measured throughout
            record[name] = _num(avg)
            if not abs(avg - value) <= self.cfg.condition_band_frac * value:
                self.off_map += 1  # e.g. the PT off its rated speed: not the calibrated map
                self.summary["off_map"] = self.off_map
                record["status"] = "off_map"
                return False
        return self.offer(point, record)

    def offer(self, point: Mapping[str, float], record: dict[str, Any] | None = None) -> bool:
        """A steady point on the map (model inputs and outputs): used when inside the
        calibrated envelope (True: the summary and call are rebuilt), else only counted.
        ``record`` receives its status and, when used, each model's δ. Replaying a run's
        ``coefficient_point`` events through this gives the calls the run made."""
        rec = {} if record is None else record
        for name, (lo, hi) in self.envelope.items():
            if name in point and not lo <= point[name] <= hi:
                self.outside += 1
                self.summary["outside_envelope"] = self.outside
                rec["status"] = "outside_envelope"
                return False
        rec["status"] = "used"
        self.points += 1
        result = self.monitor.update(point)
        rec["deltas"] = {o: _num(m["delta"]) for o, m in result["models"].items()}
        self.summary = self._summary(result)
        if self.points < self.cfg.min_points:
            self.summary.update(call=UNDETERMINED, signal=None, delta=None, component=None)
        self.call = self.summary["call"]
        return True

    def _summary(self, r: dict[str, Any]) -> dict[str, Any]:
        """The JSON-ready dict for ``Diagnosis.extra["coefficients"]``."""
        models = {}
        for out, m in r["models"].items():
            models[out] = {
                "norm_E": _num(m["norm_E"]),
                "tau": _num(m["tau"]),
                "detected": out in r["detected"],
                "isolated": m["isolated"],
                "delta": _num(m["delta_mean"]),
                "updates": int(m["updates"]),
            }
        out: dict[str, Any] = {
            "state": "on",
            "call": combined_call(r),
            "signal": r["signal"],
            "delta": _num(r["delta"]),
            "component": r["component"],
            "detected": list(r["detected"]),
            "points": self.points,
            "outside_envelope": self.outside,
            "off_map": self.off_map,
            "updated": list(r["updated"]),
            "models": models,
        }
        if r.get("z") is not None:
            out["z"] = {k: _num(v) for k, v in r["z"].items()}
            out["residual"] = _num(r.get("residual"))
            out["health"] = (None if r.get("health") is None
                             else {k: _num(v) for k, v in r["health"].items()})
        return out


    def take_point(self) -> dict[str, Any] | None:
        """The latest steady window's record (once; None when no window closed since)."""
        point, self.point = self.point, None
        return point


_OUT = 3
"""Block sums start with the three inputs (corrected pe, t0, p0); then what is fed."""


def _num(x: Any) -> float | None:
    """A number as published: the codec wants finite floats (None when there is none)."""
    if x is None:
        return None
    v = float(x)
    return round(v, 6) if math.isfinite(v) else None
