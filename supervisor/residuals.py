"""Residuals and the tuner correction factor (seed 1, eqs. 3–9 and 28). Pure functions."""

from __future__ import annotations

import math


def cross_check_residual(z1: float, z2: float, sigma: float) -> float:
    """r_cc = |z1 - z2| / sigma, dimensionless (seed 1 eq. 3).

    ``sigma`` is one channel's noise standard deviation in the signal's unit; for two healthy
    channels z1 - z2 ~ N(0, 2 sigma^2), so the 3-sigma rule puts the threshold at
    3*sqrt(2) ~ 4.24, which seed 1 eq. 9 rounds up to 4.5.
    """
    return abs(z1 - z2) / sigma


def analytical_residual(z: float, z_virtual: float, sigma_a: float) -> float:
    """r_a = |z - z_v| / sigma_a, dimensionless (seed 1 eqs. 4–6).

    ``sigma_a`` is the measured spread of z - z_v in fault-free runs: sensor noise plus the
    model error Delta y of y = y_mdl + Delta y + epsilon.
    """
    return abs(z - z_virtual) / sigma_a


def correction_factor(r: float, tau_min: float, tau_max: float) -> float:
    """Tuner correction factor kappa (seed 1 eq. 28), 0..1.

    1 for r <= tau_min (eq. 28.1), (tau_max - r) / (tau_max - tau_min) in between (eq. 28.2),
    0 for r >= tau_max (eq. 28.3). A non-finite residual gives 0: the sensor is not trusted.
    """
    if not math.isfinite(r):
        return 0.0
    if r <= tau_min:
        return 1.0
    if r >= tau_max:
        return 0.0
    return (tau_max - r) / (tau_max - tau_min)


def lowpass_alpha(filter_tau_s: float, dt_s: float) -> float:
    """Weight of the new sample in a first-order low-pass y += alpha * (x - y).

    Exact discretisation of 1 / (tau s + 1) with a zero-order hold: alpha = 1 - exp(-dt/tau);
    tau = 0 gives alpha = 1 (no filtering).
    """
    if filter_tau_s <= 0.0:
        return 1.0
    return 1.0 - math.exp(-dt_s / filter_tau_s)


def in_range(value: float, range_min: float, range_max: float) -> bool:
    """True when a reading is finite and inside the transducer's calibrated span."""
    return math.isfinite(value) and range_min <= value <= range_max
