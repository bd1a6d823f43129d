"""Component-based twin-shaft gas-turbine model, shared by the plant and the virtual sensor.

See docs/engine.md for the structure, equations, design point and operating line.
"""

from plant.engine.core import EngineCore
from plant.engine.model import (
    OUTPUT_INDEX,
    OUTPUT_KEYS,
    STATE_NAMES,
    EngineModel,
    Sizing,
    TrimError,
)
from plant.engine.params import Ambient, EngineParams, Health, OperatingPoint
from plant.engine.sensitivity import Sensitivity, sensitivity, sensitivity_steps

__all__ = [
    "OUTPUT_INDEX",
    "OUTPUT_KEYS",
    "STATE_NAMES",
    "Ambient",
    "EngineCore",
    "EngineModel",
    "EngineParams",
    "Health",
    "OperatingPoint",
    "Sensitivity",
    "Sizing",
    "TrimError",
    "sensitivity",
    "sensitivity_steps",
]
