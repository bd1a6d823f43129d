"""Quasi-steady sensitivity of the engine's signals and state to its health parameters.

:func:`sensitivity` gives the sensitivity of the chosen signals and of the state to the health
parameters at fixed fuel flow and load (the virtual sensor's tuner H, seed 1 eq. 19, and the
state correction of eq. 13), by finite differences of :meth:`EngineModel.trim`. It lives with
the engine because both the virtual sensor and the supervisor's component diagnosis use it.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from bus.signals import HEALTH_PARAMS
from plant.engine.model import EngineModel, TrimError
from plant.engine.params import Ambient, Health

N_CORRECTED_STATES = 4
"""States moved by the correction of eq. 13: ngg, npt, p3, p45 (not the flame latch)."""


@dataclass(frozen=True, slots=True)
class Sensitivity:
    """Quasi-steady sensitivities at one operating point, per unit multiplier change.

    ``H[i, j]`` = d signal_i / d health_j [signal units] for ``signals``; ``Sx[i, j]`` =
    d state_i / d health_j for the corrected states; both at fixed fuel flow and load.
    """

    signals: tuple[str, ...]
    H: np.ndarray
    Sx: np.ndarray
    load_w: float
    health: tuple[float, ...]


def _steady_vector(model: EngineModel, load_w: float, npt_rpm: float, ambient: Ambient,
                   health: Health, signals: Sequence[str]) -> tuple[np.ndarray, np.ndarray,
                                                                    float]:
    op = model.trim(load_w, ambient, health, npt_rpm=npt_rpm)
    y = np.array([op.outputs[s] for s in signals])
    x = np.array(op.x[:N_CORRECTED_STATES])
    return y, x, op.wf_kgps


def sensitivity_steps(model: EngineModel, load_w: float, npt_rpm: float, ambient: Ambient,
                      health: Health, signals: Sequence[str], step: float
                      ) -> Iterator[Sensitivity | None]:
    """Compute :class:`Sensitivity` one trim per ``next()`` (8 trims; yields None until the
    last, which yields the result), so the cost can be spread over frames.

    ``trim`` holds the PT speed and frees the fuel flow; the sensitivity at fixed fuel flow
    follows by moving along the PT-speed direction until the fuel flow is back:
    ``dy/dh|wf = dy/dh|npt - dy/dnpt|load * (dwf/dh|npt) / (dwf/dnpt|load)``.
    Raises :class:`plant.engine.TrimError` when a trim fails.
    """
    signals = tuple(signals)
    y0, x0, wf0 = _steady_vector(model, load_w, npt_rpm, ambient, health, signals)
    yield None
    dn = max(1.0, 1e-3 * npt_rpm)
    y1, x1, wf1 = _steady_vector(model, load_w, npt_rpm + dn, ambient, health, signals)
    dy_dn, dx_dn, dwf_dn = (y1 - y0) / dn, (x1 - x0) / dn, (wf1 - wf0) / dn
    if not abs(dwf_dn) > 1e-12:
        raise TrimError("sensitivity: fuel flow does not depend on PT speed here")
    base = health.as_tuple()
    H = np.zeros((len(signals), len(HEALTH_PARAMS)))
    Sx = np.zeros((N_CORRECTED_STATES, len(HEALTH_PARAMS)))
    for j, name in enumerate(HEALTH_PARAMS):
        yield None
        # Step downwards (deterioration side) unless that leaves the model's range.
        h = base[j] - step if base[j] - step >= 0.3 else base[j] + step
        d = h - base[j]
        yh, xh, wfh = _steady_vector(model, load_w, npt_rpm, ambient,
                                     health.replace(**{name: h}), signals)
        move = -(wfh - wf0) / dwf_dn
        H[:, j] = (yh - y0 + dy_dn * move) / d
        Sx[:, j] = (xh - x0 + dx_dn * move) / d
    yield Sensitivity(signals, H, Sx, float(load_w), base)


def sensitivity(model: EngineModel, load_w: float, npt_rpm: float, ambient: Ambient,
                health: Health, signals: Sequence[str], step: float = 0.002) -> Sensitivity:
    """:func:`sensitivity_steps` run to the end."""
    results = list(sensitivity_steps(model, load_w, npt_rpm, ambient, health, signals, step))
    final = results[-1]
    assert final is not None
    return final
