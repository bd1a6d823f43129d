"""Corrected (referred) parameters: standard gas-turbine practice, pure functions.

theta = T0 / 288.15 K and delta = p0 / 101.325 kPa. At the same corrected operating point an
engine runs at the same corrected values on any day: speeds N / sqrt(theta), pressures
p / delta, temperatures T / theta, fuel flow Wf / (delta sqrt(theta)), power
P / (delta sqrt(theta)). Every steady map and model-based expectation (the lanes'
schedules, the supervisor's models) is written in them, so that a hot day or a low ambient
pressure is not read as a fault.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

T_STD_K = 288.15
P_STD_PA = 101_325.0

EXPONENTS: dict[str, tuple[float, float]] = {
    "ngg": (0.0, 0.5), "npt": (0.0, 0.5),  # N / sqrt(theta)
    "p3": (1.0, 0.0),  # p / delta
    "t3": (0.0, 1.0), "texh": (0.0, 1.0),  # T / theta
    "wf": (1.0, 0.5), "pe": (1.0, 0.5),  # Wf, P / (delta sqrt(theta))
}
"""Per quantity the exponents (a, b) of its divisor delta^a theta^b."""


def divisor(name: str, t0_k: float, p0_pa: float) -> float:
    """delta^a theta^b of ``name`` (1 for a quantity that is not corrected)."""
    return divisors((name,), t0_k, p0_pa)[0]


def divisors(names: Sequence[str], t0_k: float, p0_pa: float) -> list[float]:
    """:func:`divisor` of each of ``names`` at one ambient (delta and theta formed once)."""
    delta, theta = p0_pa / P_STD_PA, t0_k / T_STD_K
    return [delta ** a * theta ** b for a, b in map(_exponents, names)]


def _exponents(name: str) -> tuple[float, float]:
    return EXPONENTS.get(name, (0.0, 0.0))


def corrected(name: str, value: float, t0_k: float, p0_pa: float = P_STD_PA) -> float:
    """``value`` of ``name`` (SI, speeds in rpm) referred to ISO ambient."""
    return value / divisor(name, t0_k, p0_pa)


def finite_ambient(t0_k: float, p0_pa: float) -> bool:
    """True when the ambient readings can be used for a correction."""
    return math.isfinite(t0_k) and math.isfinite(p0_pa) and t0_k > 0.0 and p0_pa > 0.0
