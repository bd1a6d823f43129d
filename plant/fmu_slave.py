"""The project's engine as an FMI 2.0 co-simulation slave (pythonfmu).

``duallane fmu export`` packs this module (as ``duallane_engine.py``) into an FMU with
pythonfmu's builder. The FMU runs :class:`plant.engine.EngineModel` itself, so it needs, on
the machine that loads it, a Python 3.11+ that can import this package (``pip install
duallane``) and pythonfmu's shared library for the platform (the FMU carries it).

* Inputs: ``wf_kgps`` (fuel flow after the valve), ``load_demand_w`` (electrical load demand),
  ``t0_k`` and ``p0_pa`` (ambient), and the six health multipliers (seed 1, eq. 12) --
  inputs rather than parameters because component faults change them during a run.
* Outputs: every key of :data:`plant.engine.OUTPUT_KEYS`, SI, speeds in rpm.
* Initialisation (``fmi2ExitInitializationMode``) trims the engine at the inputs' load,
  ambient and health (:meth:`EngineModel.trim`); the output ``wf`` then holds the fuel flow of
  that steady state, which the importer applies from its first step on.
* ``fmi2DoStep(t, h)`` is :meth:`EngineModel.advance` over ``h`` with the inputs held: the same
  code and the same doubles as the native plant, so a rig on this FMU matches the native one.
"""

from __future__ import annotations

from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

from bus.signals import HEALTH_PARAMS
from plant.engine import OUTPUT_KEYS, Ambient, EngineModel, Health
from plant.engine.model import TrimError
from plant.fmu import output_unit

INPUTS: dict[str, tuple[str, float, str]] = {
    "wf_kgps": ("kg/s", 0.0, "fuel mass flow into the combustor (after the metering valve)"),
    "load_demand_w": ("W", 15.0e6, "electrical load demand at the generator terminals"),
    "t0_k": ("K", 288.15, "ambient (compressor inlet flange) temperature"),
    "p0_pa": ("Pa", 101325.0, "ambient pressure"),
    "comp_eff": ("1", 1.0, "health: compressor efficiency multiplier"),
    "comp_flow": ("1", 1.0, "health: compressor flow capacity multiplier"),
    "ct_eff": ("1", 1.0, "health: compressor-turbine efficiency multiplier"),
    "ct_flow": ("1", 1.0, "health: compressor-turbine flow capacity multiplier"),
    "comb_eff": ("1", 1.0, "health: combustion efficiency multiplier"),
    "pt_eff": ("1", 1.0, "health: power-turbine efficiency multiplier"),
}
"""The FMU's inputs: unit, start value, description."""
HEALTH_INPUTS = HEALTH_PARAMS  # the order of Health's fields


class _UnitReal(Real):
    """A Real variable with a declared unit (pythonfmu's Real has none)."""

    def __init__(self, name: str, unit: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.unit = unit

    def to_xml(self) -> Element:
        node = super().to_xml()
        real = node.find("Real")
        if real is not None and self.unit != "1":
            real.set("unit", self.unit)
        return node


class DuallaneEngine(Fmi2Slave):
    """The duallane twin-shaft engine (plant/engine), one instance per FMU instance."""

    author = "duallane"
    description = ("duallane twin-shaft industrial gas turbine (15 MW class): fuel flow, load, "
                   "ambient and health in; stations, speeds and powers out")

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._model = EngineModel()
        self._x: tuple[float, ...] = self._model.design_state()
        for name, (unit, start, text) in INPUTS.items():
            setattr(self, name, start)
            self.register_variable(_UnitReal(name, unit, causality=Fmi2Causality.input,
                                             variability=Fmi2Variability.continuous,
                                             description=text))
        op = self._model.trim(self.load_demand_w)
        self._set_outputs(tuple(op.outputs[k] for k in OUTPUT_KEYS))
        for key in OUTPUT_KEYS:
            self.register_variable(_UnitReal(key, output_unit(key),
                                             causality=Fmi2Causality.output,
                                             variability=Fmi2Variability.continuous))
        self._conditions: tuple[tuple[float, ...], Ambient, Health] | None = None

    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """pythonfmu's description plus what FMI 2.0 asks for and pythonfmu leaves out: the
        unit definitions the variables refer to (right after the CoSimulation element) and
        the outputs among the initial unknowns."""
        root = super().to_xml(model_options or {})
        structure = root.find("ModelStructure")
        initial = SubElement(structure, "InitialUnknowns")
        for index, var in enumerate(self.vars.values(), start=1):
            if var.causality == Fmi2Causality.output:
                SubElement(initial, "Unknown", {"index": str(index)})
        units = sorted({v.unit for v in self.vars.values() if v.unit != "1"})
        defs = Element("UnitDefinitions")
        for unit in units:
            SubElement(defs, "Unit", {"name": unit})
        cosim = root.find("CoSimulation")
        root.insert(list(root).index(cosim) + 1, defs)
        return root

    def _set_outputs(self, values: tuple[float, ...]) -> None:
        for key, value in zip(OUTPUT_KEYS, values, strict=True):
            setattr(self, key, float(value))

    def _inputs(self) -> tuple[Ambient, Health]:
        """Ambient and health from the inputs; rebuilt only when they change."""
        key = (self.t0_k, self.p0_pa, *(getattr(self, h) for h in HEALTH_INPUTS))
        if self._conditions is None or self._conditions[0] != key:
            amb = Ambient(t0_k=float(self.t0_k), p0_pa=float(self.p0_pa))
            health = Health(*(float(v) for v in key[2:]))
            self._conditions = (key, amb, health)
        return self._conditions[1], self._conditions[2]

    def exit_initialization_mode(self) -> None:
        amb, health = self._inputs()
        try:
            op = self._model.trim(float(self.load_demand_w), amb, health)
        except TrimError as exc:
            self.log(str(exc), category="logStatusError")
            raise
        self._x = tuple(op.x)
        self._set_outputs(tuple(op.outputs[k] for k in OUTPUT_KEYS))
        self.wf = float(op.wf_kgps)

    def do_step(self, current_time: float, step_size: float) -> bool:
        amb, health = self._inputs()
        self._x, out = self._model.advance(self._x, float(self.wf_kgps), float(self.load_demand_w),
                                           amb, health, step_size)
        self._set_outputs(out)
        return True
