"""An FMI 2.0 co-simulation FMU as the plant's engine (run with fmpy).

The plant node keeps everything around the engine -- the valve, the fuel-source fallback,
the two sensor channels and their faults, the load schedule and the truth -- and hands the
engine core (:class:`plant.engine.EngineCore`) the fuel flow after the valve, the load demand,
the ambient and the health. :class:`FmuEngine` is that core over an FMU: one ``fmi2DoStep`` of
the frame period per frame.

The map file (TOML, docs/running.md "Your own engine") names the FMU's variables::

    [rating]                       # the engine the rig's fuel and load fractions refer to
    rated_power_w = 15.0e6
    wf_full_load_kgps = 0.875
    [inputs]                       # all four required
    fuel_flow = "wf_kgps"          # a name, or a table {name, unit, scale, offset}
    load = "load_demand_w"
    t0 = "t0_k"
    p0 = { name = "p0_pa", unit = "kPa" }
    [outputs]                      # ngg npt p3 t3 texh wf pe required, more welcome
    t3 = { name = "T3", unit = "degC" }
    [health]                       # optional: the health multipliers the FMU takes
    comp_eff = "comp_eff"

The rig's value is ``fmu_value * scale + offset`` in its own unit (SI, speeds in rpm). A
known unit (:data:`CONVERSIONS`) gives scale and offset; an unknown one needs them in the map.
The FMU must start in steady state: its initialisation trims the engine at the inputs' load,
ambient and health, and its ``wf`` output then gives that steady state's fuel flow.

Every check of the FMU against the map runs in :func:`open_fmu_plant`, before anything
starts; each failure is one line naming the file, the variable and what was expected.
"""

from plant.fmu.checked import open_fmu_plant
from plant.fmu.engine import INSTALL_HINT, FmuEngine, FmuPlant
from plant.fmu.map import (
    CONVERSIONS,
    INPUT_UNITS,
    REQUIRED_OUTPUTS,
    Conversion,
    FmuMap,
    MapEntry,
    load_fmu_map,
    output_unit,
    resolve,
    rig_unit,
)

__all__ = ["CONVERSIONS", "INPUT_UNITS", "INSTALL_HINT", "REQUIRED_OUTPUTS", "Conversion",
           "FmuEngine", "FmuMap", "FmuPlant", "MapEntry", "load_fmu_map", "open_fmu_plant",
           "output_unit", "resolve", "rig_unit"]
