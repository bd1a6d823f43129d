"""Fuel metering valve: first-order lag with rate and position limits.

The valve is modelled in flow units: its "position" is the metered fuel flow [kg/s]. Limits
are fractions of the engine's full-load fuel flow (``EngineParams.wf_full_load_kgps``) so the
same defaults fit any engine size:

============================  =======  ==================================================
field                         default  meaning
============================  =======  ==================================================
``tau_s``                     0.05     lag time constant [s] (a fast servo-driven valve)
``rate_frac_per_s``           4.0      slew limit, full-load flows per second (full stroke
                                       from zero to full-load flow in 0.25 s)
``wf_min_frac``               0.0      position limit, closed
``wf_max_frac``               1.6      position limit, fully open (a larger demand, up
                                       to the command limit of bus/messages.py, opens
                                       it fully)
============================  =======  ==================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True, kw_only=True)
class ActuatorConfig:
    tau_s: float = 0.05
    rate_frac_per_s: float = 4.0
    wf_min_frac: float = 0.0
    wf_max_frac: float = 1.6

    def __post_init__(self) -> None:
        if self.tau_s < 0.0:
            raise ValueError(f"tau_s must be >= 0 s, got {self.tau_s}")
        if self.rate_frac_per_s <= 0.0:
            raise ValueError(f"rate_frac_per_s must be > 0, got {self.rate_frac_per_s}")
        if not 0.0 <= self.wf_min_frac < self.wf_max_frac:
            raise ValueError("need 0 <= wf_min_frac < wf_max_frac, got "
                             f"{self.wf_min_frac}, {self.wf_max_frac}")


@dataclass(frozen=True, slots=True)
class FuelValve:
    """The valve's constants for one frame period, in kg/s (built once per run)."""

    a: float  # exp(-dt / tau)
    max_step_kgps: float  # rate limit times dt
    wf_min_kgps: float
    wf_max_kgps: float

    @classmethod
    def build(cls, config: ActuatorConfig, wf_full_load_kgps: float, dt_s: float) -> FuelValve:
        a = math.exp(-dt_s / config.tau_s) if config.tau_s > 0.0 else 0.0
        return cls(a=a, max_step_kgps=config.rate_frac_per_s * wf_full_load_kgps * dt_s,
                   wf_min_kgps=config.wf_min_frac * wf_full_load_kgps,
                   wf_max_kgps=config.wf_max_frac * wf_full_load_kgps)

    def step(self, wf_kgps: float, demand_kgps: float) -> float:
        """Valve flow after one frame [kg/s] from flow ``wf_kgps`` towards ``demand_kgps``.

        Exact discrete lag (``exp(-dt/tau)``), then the slew limit, then the position limits.
        """
        demand = min(max(demand_kgps, self.wf_min_kgps), self.wf_max_kgps)
        target = self.a * wf_kgps + (1.0 - self.a) * demand
        delta = min(max(target - wf_kgps, -self.max_step_kgps), self.max_step_kgps)
        return min(max(wf_kgps + delta, self.wf_min_kgps), self.wf_max_kgps)
