"""Tuner compensation for sensor faults (seed 1, eqs. 20–28).

Each sensor ``j`` has a correction factor ``kappa_j`` (eq. 28), a pure function of its
analytical residual. Each health parameter ``i`` gets the factor
``lambda_i = prod(kappa_j for the sensors j that inform i)`` (eq. 27: the compensation matrix
is the product of one diagonal matrix per sensor), which scales that parameter's transition
and gain (eq. 26), so a parameter freezes when a sensor it depends on fails.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from bus.signals import HEALTH_PARAMS


def correction_factor(r: float, tau_min: float, tau_max: float) -> float:
    """Correction factor kappa for one sensor (seed 1, eq. 28).

    ``r`` is the normalised analytical residual ``|z - z_v| / sigma_a`` (dimensionless),
    ``tau_min < tau_max`` the soft and hard thresholds. Returns 1 for ``r <= tau_min``, falls
    linearly to 0 at ``tau_max`` (eq. 28.2), 0 above. A NaN residual counts as a failed sensor.
    """
    if not tau_max > tau_min:
        raise ValueError(f"tau_max ({tau_max}) must exceed tau_min ({tau_min})")
    if math.isnan(r):
        return 0.0
    r = abs(r)
    if r <= tau_min:
        return 1.0
    if r >= tau_max:
        return 0.0
    return (tau_max - r) / (tau_max - tau_min)


def parameter_factors(
    kappa: Mapping[str, float],
    informs: Mapping[str, Sequence[str]],
    params: Sequence[str] = HEALTH_PARAMS,
) -> np.ndarray:
    """Per-parameter compensation factors ``lambda_i`` (eq. 27), in ``params`` order.

    ``kappa`` maps signal -> factor in [0, 1] (missing signals count as 1, values are clipped
    to [0, 1], NaN counts as 0); ``informs`` maps signal -> the health parameters it informs.
    """
    lam = np.ones(len(params))
    index = {p: i for i, p in enumerate(params)}
    for signal, k in kappa.items():
        k = 0.0 if math.isnan(k) else min(1.0, max(0.0, float(k)))
        if k >= 1.0:
            continue
        for p in informs.get(signal, ()):
            if p in index:
                lam[index[p]] *= k
    return lam
