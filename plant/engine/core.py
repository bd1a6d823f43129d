"""The seam between the engine and the plant node around it.

The plant node (:mod:`plant.node`) owns the valve, the load, the sensors, the faults and the
truth; the engine core only turns fuel flow, load, ambient and health into the engine's
signals. :class:`plant.engine.EngineModel` is the native core, :class:`plant.fmu.FmuEngine`
one over an FMI co-simulation FMU.
"""

from __future__ import annotations

from typing import Protocol

from plant.engine.params import Ambient, Health, OperatingPoint


class EngineCore(Protocol):
    """What the plant node asks of an engine."""

    health_params: frozenset[str]
    """The health multipliers the engine takes (the others stay nominal)."""

    def trim(self, load_w: float, ambient: Ambient, health: Health) -> OperatingPoint:
        """The steady state at electrical load ``load_w`` [W]; raises ``TrimError``.
        The plant steps on from the last trim it asked for."""
        ...

    def step(self, x: tuple[float, ...], wf_kgps: float, load_w: float, ambient: Ambient,
             health: Health, dt_s: float) -> tuple[tuple[float, ...], dict[str, float]]:
        """Advance ``dt_s`` from state ``x`` with the inputs held: (next state, outputs).
        The outputs hold at least the measured signals (``plant.engine.OUTPUT_KEYS``'
        ngg, npt, p3, t3, texh, wf) and ``pe``; ``x`` is opaque to the plant."""
        ...
