"""The fuel metering valve's nominal dynamics, shared by the plant (plant/actuator.py, which
drives it) and the supervisor (supervisor/actuator.py, which checks the LVDTs and coils
against it): written once.

A first-order lag of ``tau_s`` from the demanded to the delivered flow (an exact discrete
lag), then the slew limit ``rate_frac_per_s`` (full-load flows per second), then the position
limits ``wf_min_frac`` .. ``wf_max_frac`` of the full-load flow. The field table is in
plant/actuator.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True, kw_only=True)
class ValveParams:
    """The nominal fuel metering valve and its instruments (plant/actuator.py gives the
    table of fields and the dynamics): the plant drives it, the supervisor checks the LVDTs
    and coils against it."""

    tau_s: float = 0.05
    rate_frac_per_s: float = 4.0
    wf_min_frac: float = 0.0
    wf_max_frac: float = 1.6
    lvdt_sigma: float = 0.0005
    coil_gain_ma: float = 500.0
    coil_null_ma: float = 5.0
    coil_test_ma: float = 5.0
    coil_max_ma: float = 50.0
    coil_sigma_ma: float = 0.1

    def __post_init__(self) -> None:
        if self.tau_s < 0.0:
            raise ValueError(f"tau_s must be >= 0 s, got {self.tau_s}")
        if self.rate_frac_per_s <= 0.0:
            raise ValueError(f"rate_frac_per_s must be > 0, got {self.rate_frac_per_s}")
        if not 0.0 <= self.wf_min_frac < self.wf_max_frac:
            raise ValueError("need 0 <= wf_min_frac < wf_max_frac, got "
                             f"{self.wf_min_frac}, {self.wf_max_frac}")
        for name in ("lvdt_sigma", "coil_sigma_ma", "coil_gain_ma", "coil_null_ma",
                     "coil_test_ma"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.coil_max_ma <= 0.0:
            raise ValueError(f"coil_max_ma must be > 0, got {self.coil_max_ma}")


@dataclass(frozen=True, slots=True)
class FuelValve:
    """The valve's constants for one frame period, in kg/s (built once per run)."""

    a: float  # exp(-dt / tau)
    max_step_kgps: float  # rate limit times dt
    wf_min_kgps: float
    wf_max_kgps: float

    @classmethod
    def build(cls, config: ValveParams, wf_full_load_kgps: float, dt_s: float) -> FuelValve:
        a = math.exp(-dt_s / config.tau_s) if config.tau_s > 0.0 else 0.0
        return cls(a=a, max_step_kgps=config.rate_frac_per_s * wf_full_load_kgps * dt_s,
                   wf_min_kgps=config.wf_min_frac * wf_full_load_kgps,
                   wf_max_kgps=config.wf_max_frac * wf_full_load_kgps)

    def step(self, wf_kgps: float, demand_kgps: float, a: float | None = None) -> float:
        """Valve flow after one frame [kg/s] from flow ``wf_kgps`` towards ``demand_kgps``.

        Exact discrete lag (``exp(-dt/tau)``, or ``a`` for a slowed servo), then the slew
        limit, then the position limits.
        """
        if a is None:
            a = self.a
        demand = min(max(demand_kgps, self.wf_min_kgps), self.wf_max_kgps)
        target = a * wf_kgps + (1.0 - a) * demand
        delta = min(max(target - wf_kgps, -self.max_step_kgps), self.max_step_kgps)
        return min(max(wf_kgps + delta, self.wf_min_kgps), self.wf_max_kgps)
