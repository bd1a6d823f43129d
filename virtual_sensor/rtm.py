"""The real-time engine model (RTM): the shared engine model run on-line, plus sensor lags.

Inputs are what an on-line model has (docs/virtual_sensor.md, "Driving the RTM"): the applied
fuel flow, ambient ``t0``/``p0``, and the island load demand ``load_w = pe / (npt / npt_rated)^k``
recovered from the measured electrical power ``pe`` and PT speed through the model's own load
law. The RTM integrates both shafts itself, so its ``npt`` is a virtual value (set by its own
power balance) and carries the power-turbine power mismatch the tuner needs.

:func:`linear_sensitivity` gives the quasi-steady sensitivity of the tuned signals and of the
state to the health parameters by linearising the dynamic model, in one frame; the trimmed
finite-difference version, :func:`plant.engine.sensitivity` (the tuner's H, seed 1 eq. 19,
and the state correction of eq. 13), lives with the engine and is re-exported here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from bus.signals import HEALTH_PARAMS, SIGNALS
from plant.engine import Ambient, EngineModel, Health, TrimError

# `sensitivity` is re-exported: `virtual_sensor.rtm.sensitivity` stays a valid name.
from plant.engine.sensitivity import N_CORRECTED_STATES, Sensitivity, sensitivity

__all__ = ["N_CORRECTED_STATES", "Sensitivity", "SensorLags", "linear_sensitivity", "sensitivity"]


class SensorLags:
    """First-order lag with whole-frame dead time per signal (seed 1, eq. 30), discretised
    exactly as the plant's instruments: ``y_k = a y_{k-1} + (1 - a) u_{k-d}``.

    Plain float lists, not numpy: ten signals per frame cost less as scalar arithmetic than as
    array calls, and the result is the same to the bit (the same IEEE operations per element).
    """

    def __init__(self, lag_s: Mapping[str, float], dead_s: Mapping[str, float], dt_s: float,
                 signals: Sequence[str] = SIGNALS) -> None:
        self.signals = tuple(signals)
        self._a = [math.exp(-dt_s / lag_s[s]) if lag_s[s] > 0.0 else 0.0 for s in self.signals]
        self._b = [1.0 - a for a in self._a]
        self._delay = [round(dead_s[s] / dt_s) for s in self.signals]
        self._depth = max(self._delay) + 1
        n = len(self.signals)
        self._slots = range(n)
        self._buf = [[0.0] * n for _ in range(self._depth)]
        self._ptr = 0
        self.y: list[float] = [0.0] * n

    def reset(self, u: Sequence[float]) -> None:
        row = [float(v) for v in u]
        self._buf = [list(row) for _ in range(self._depth)]
        self.y = row
        self._ptr = 0

    def step(self, u: Sequence[float]) -> list[float]:
        depth, buf = self._depth, self._buf
        self._ptr = ptr = (self._ptr + 1) % depth
        buf[ptr] = [float(v) for v in u]
        a, b, delay, y = self._a, self._b, self._delay, self.y
        self.y = [a[j] * y[j] + b[j] * buf[(ptr - delay[j]) % depth][j] for j in self._slots]
        return self.y

    def shift(self, delta: Sequence[float]) -> None:
        """Move the lag state and the dead-time history by ``delta`` (the state correction
        of eq. 13 applied to what the sensors would have read)."""
        d = [float(v) for v in delta]
        self._buf = [[b + e for b, e in zip(row, d, strict=True)] for row in self._buf]
        self.y = [y + e for y, e in zip(self.y, d, strict=True)]


def linear_sensitivity(model: EngineModel, x: Sequence[float], wf_kgps: float, load_w: float,
                       ambient: Ambient, health: Health, signals: Sequence[str],
                       step: float = 1e-4) -> Sensitivity:
    """Quasi-steady sensitivity by linearising the dynamic model at state ``x``.

    With ``f`` the state derivatives and ``g`` the outputs, at fixed fuel flow and load:
    ``Sx = -(df/dx)^-1 df/dh`` (where the state settles after a health change) and
    ``H = dg/dx Sx + dg/dh``. Forward differences of the public ``derivatives`` and
    ``outputs``: 11 evaluations of each, no trim, so it fits in one frame. At a steady state it
    equals :func:`sensitivity`; during a transient it is the quasi-steady direction at the
    current point. Raises :class:`plant.engine.TrimError` when df/dx is singular.
    """
    signals = tuple(signals)
    n = N_CORRECTED_STATES
    x0 = tuple(float(v) for v in x)
    base_h = health.as_tuple()

    def evaluate(xs: tuple[float, ...], h: Health) -> tuple[np.ndarray, np.ndarray]:
        d = model.derivatives(xs, wf_kgps, load_w, ambient, h)
        o = model.outputs(xs, wf_kgps, load_w, ambient, h)
        return np.array(d[:n]), np.array([o[s] for s in signals])

    f0, y0 = evaluate(x0, health)
    A = np.empty((n, n))
    C = np.empty((len(signals), n))
    for i in range(n):
        dx = step * max(abs(x0[i]), 1.0)
        xs = list(x0)
        xs[i] += dx
        f, y = evaluate(tuple(xs), health)
        A[:, i] = (f - f0) / dx
        C[:, i] = (y - y0) / dx
    B = np.empty((n, len(HEALTH_PARAMS)))
    D = np.empty((len(signals), len(HEALTH_PARAMS)))
    for j, name in enumerate(HEALTH_PARAMS):
        dh = -step if base_h[j] - step >= 0.3 else step
        f, y = evaluate(x0, health.replace(**{name: base_h[j] + dh}))
        B[:, j] = (f - f0) / dh
        D[:, j] = (y - y0) / dh
    try:
        Sx = -np.linalg.solve(A, B)
    except np.linalg.LinAlgError:
        raise TrimError("linear_sensitivity: singular state Jacobian") from None
    H = C @ Sx + D
    if not (np.all(np.isfinite(H)) and np.all(np.isfinite(Sx))):
        raise TrimError("linear_sensitivity: non-finite sensitivity")
    return Sensitivity(signals, H, Sx, float(load_w), base_h)
