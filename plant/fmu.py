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

from __future__ import annotations

import contextlib
import ctypes
import math
import shutil
import time
import tomllib
import weakref
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.errors import ConfigError, UserError
from bus.signals import HEALTH_PARAMS
from plant.engine import OUTPUT_INDEX, OUTPUT_KEYS, Ambient, EngineParams, Health, OperatingPoint
from plant.engine.model import TrimError

INSTALL_HINT = "the FMU plant needs fmpy: pip install 'duallane[fmi]'"

INPUT_UNITS: dict[str, str] = {"fuel_flow": "kg/s", "load": "W", "t0": "K", "p0": "Pa"}
"""The map's ``[inputs]`` (all required) and the rig's unit of each."""
REQUIRED_OUTPUTS = ("ngg", "npt", "p3", "t3", "texh", "wf", "pe")
"""What the plant's sensors and truth need from the engine (``wf``: the fuel flow the engine
takes; after initialisation, the steady state's)."""


def output_unit(key: str) -> str:
    """The rig's unit of engine output ``key`` (:data:`plant.engine.OUTPUT_KEYS`)."""
    if key in ("ngg", "npt"):
        return "rpm"
    if key.startswith("pw_") or key in ("pe", "load_w"):
        return "W"
    if key[0] == "p" and key[1:].isdigit():
        return "Pa"
    if key[0] == "t" and (key[1:].isdigit() or key == "texh"):
        return "K"
    if key in ("wf", "w_air", "w4", "w45"):
        return "kg/s"
    return "1"  # ratios, efficiencies, the flame-out flag


CONVERSIONS: dict[str, dict[str, tuple[float, float]]] = {
    "rpm": {"rpm": (1.0, 0.0), "1/min": (1.0, 0.0), "rev/min": (1.0, 0.0),
            "rad/s": (30.0 / math.pi, 0.0), "Hz": (60.0, 0.0)},
    "Pa": {"Pa": (1.0, 0.0), "hPa": (100.0, 0.0), "kPa": (1e3, 0.0), "MPa": (1e6, 0.0),
           "bar": (1e5, 0.0), "psi": (6894.757293168361, 0.0)},
    "K": {"K": (1.0, 0.0), "degC": (1.0, 273.15)},
    "kg/s": {"kg/s": (1.0, 0.0), "g/s": (1e-3, 0.0), "kg/h": (1.0 / 3600.0, 0.0),
             "lb/s": (0.45359237, 0.0)},
    "W": {"W": (1.0, 0.0), "kW": (1e3, 0.0), "MW": (1e6, 0.0)},
    "1": {"1": (1.0, 0.0), "": (1.0, 0.0)},
}
"""For each of the rig's units, the FMU units it converts from: (scale, offset)."""


@dataclass(frozen=True, slots=True)
class MapEntry:
    """One line of the map as written: the FMU variable, and optionally its unit and scale."""

    quantity: str  # the rig's name: fuel_flow, t3, comp_eff, ...
    section: str  # inputs, outputs or health
    name: str  # the FMU variable
    unit: str | None = None
    scale: float | None = None
    offset: float | None = None

    @property
    def field(self) -> str:
        return f"{self.section}.{self.quantity}"


@dataclass(frozen=True, slots=True)
class FmuMap:
    """A loaded map file (:func:`load_fmu_map`); units are resolved against the FMU later."""

    path: str
    rated_power_w: float
    wf_full_load_kgps: float
    inputs: tuple[MapEntry, ...]
    outputs: tuple[MapEntry, ...]
    health: tuple[MapEntry, ...]


@dataclass(frozen=True, slots=True)
class Conversion:
    """A mapped FMU variable with its resolved conversion: rig = fmu * scale + offset."""

    quantity: str
    name: str
    value_reference: int
    scale: float
    offset: float

    def to_rig(self, v: float) -> float:
        return v * self.scale + self.offset

    def to_fmu(self, v: float) -> float:
        return (v - self.offset) / self.scale


_ENTRY_KEYS = {"name", "unit", "scale", "offset"}


def _entry(path: str, section: str, quantity: str, raw: Any) -> MapEntry:
    where = f"{section}.{quantity}"
    if isinstance(raw, str):
        raw = {"name": raw}
    if not isinstance(raw, Mapping):
        raise ConfigError(path, where, "an FMU variable name or a table {name, unit, scale, "
                          "offset}", raw)
    unknown = sorted(set(raw) - _ENTRY_KEYS)
    if unknown:
        raise ConfigError(path, f"{where}.{unknown[0]}", "one of name, unit, scale, offset",
                          "an unknown key")
    name = raw.get("name")
    if not isinstance(name, str) or not name:
        raise ConfigError(path, f"{where}.name", "the FMU variable's name (a string)", name)
    unit = raw.get("unit")
    if unit is not None and not isinstance(unit, str):
        raise ConfigError(path, f"{where}.unit", "a unit (a string, e.g. 'K')", unit)
    nums: dict[str, float | None] = {}
    for key in ("scale", "offset"):
        v = raw.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                              or not math.isfinite(v) or (key == "scale" and v == 0.0)):
            raise ConfigError(path, f"{where}.{key}",
                              "a finite non-zero number" if key == "scale" else "a finite "
                              "number", v)
        nums[key] = None if v is None else float(v)
    return MapEntry(quantity, section, name, unit, nums["scale"], nums["offset"])


def load_fmu_map(path: str | Path) -> FmuMap:
    """Read and check a map file; a bad one is a :class:`ConfigError` naming the field."""
    p = str(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise UserError(f"--fmu-map {p}: no such file") from None
    except OSError as exc:
        raise UserError(f"--fmu-map {p}: cannot read it ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{p}: not valid TOML ({exc})") from None
    unknown = sorted(set(data) - {"rating", "inputs", "outputs", "health"})
    if unknown:
        raise ConfigError(p, unknown[0], "one of the tables rating, inputs, outputs, health",
                          "an unknown table")
    rating = data.get("rating", {})
    defaults = EngineParams()
    values = {}
    for key in ("rated_power_w", "wf_full_load_kgps"):
        v = rating.get(key, getattr(defaults, key))
        if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v)
                                                                          and v > 0):
            raise ConfigError(p, f"rating.{key}", "a finite number > 0", v)
        values[key] = float(v)
    if set(rating) - set(values):
        raise ConfigError(p, f"rating.{sorted(set(rating) - set(values))[0]}",
                          "rated_power_w or wf_full_load_kgps", "an unknown key")
    sections: dict[str, tuple[MapEntry, ...]] = {}
    allowed = {"inputs": tuple(INPUT_UNITS), "outputs": OUTPUT_KEYS, "health": HEALTH_PARAMS}
    for section, names in allowed.items():
        table = data.get(section, {})
        if not isinstance(table, Mapping):
            raise ConfigError(p, section, "a table", table)
        for quantity in table:
            if quantity not in names:
                raise ConfigError(p, f"{section}.{quantity}", f"one of {', '.join(names)}",
                                  "an unknown name")
        sections[section] = tuple(_entry(p, section, q, table[q])
                                  for q in names if q in table)
    need = {"inputs": tuple(INPUT_UNITS), "outputs": REQUIRED_OUTPUTS}
    for section, names in need.items():
        have = {e.quantity for e in sections[section]}
        for q in names:
            if q not in have:
                raise ConfigError(p, f"{section}.{q}", "the FMU variable of this "
                                  f"{'input' if section == 'inputs' else 'output'} (required)")
    return FmuMap(path=p, rated_power_w=values["rated_power_w"],
                  wf_full_load_kgps=values["wf_full_load_kgps"], inputs=sections["inputs"],
                  outputs=sections["outputs"], health=sections["health"])


def rig_unit(entry: MapEntry) -> str:
    if entry.section == "inputs":
        return INPUT_UNITS[entry.quantity]
    return "1" if entry.section == "health" else output_unit(entry.quantity)


def resolve(entry: MapEntry, fmu: str, declared: str | None, value_reference: int
            ) -> Conversion:
    """The conversion of ``entry`` given the FMU's declared unit of the variable; a unit
    mismatch the map cannot fix is a UserError naming the file, variable and units."""
    target = rig_unit(entry)
    unit = entry.unit if entry.unit is not None else (declared or target)
    if declared and entry.unit is not None and declared != entry.unit:
        raise UserError(f"{fmu}: variable '{entry.name}' ({entry.field}): the FMU declares "
                        f"unit '{declared}', the map expects '{entry.unit}'")
    known = CONVERSIONS[target].get(unit)
    if known is None:
        if entry.scale is None:
            raise UserError(f"{fmu}: variable '{entry.name}' ({entry.field}): unit '{unit}' "
                            f"has no known conversion to '{target}'; expected one of "
                            f"{', '.join(u for u in CONVERSIONS[target] if u)}, or scale "
                            f"(and offset) in the map")
        return Conversion(entry.quantity, entry.name, value_reference, entry.scale,
                          entry.offset or 0.0)
    scale = known[0] if entry.scale is None else entry.scale
    offset = known[1] if entry.offset is None else entry.offset
    if not (math.isclose(scale, known[0], rel_tol=1e-9)
            and math.isclose(offset, known[1], rel_tol=1e-9, abs_tol=1e-9)):
        raise UserError(f"{fmu}: variable '{entry.name}' ({entry.field}): scale {scale:g}, "
                        f"offset {offset:g} do not convert '{unit}' to '{target}'; expected "
                        f"scale {known[0]:g}, offset {known[1]:g}")
    return Conversion(entry.quantity, entry.name, value_reference, scale, offset)


def _fmpy() -> Any:
    try:
        import fmpy
    except ModuleNotFoundError:
        raise UserError(INSTALL_HINT) from None
    return fmpy


@dataclass(frozen=True, slots=True)
class FmuPlant:
    """An FMU checked against its map (:func:`open_fmu_plant`): what a plant node needs to
    build its :class:`FmuEngine`. Picklable paths and plain data only."""

    fmu_path: str
    map_path: str
    guid: str
    model_identifier: str
    rated_power_w: float
    wf_full_load_kgps: float
    inputs: tuple[Conversion, ...]
    outputs: tuple[Conversion, ...]
    health: tuple[Conversion, ...]

    @property
    def health_params(self) -> frozenset[str]:
        return frozenset(c.quantity for c in self.health)

    def engine_params(self) -> EngineParams:
        """The rating the plant's fuel and load fractions refer to."""
        return EngineParams(rated_power_w=self.rated_power_w,
                            wf_full_load_kgps=self.wf_full_load_kgps)

    def engine(self) -> FmuEngine:
        return FmuEngine(self)

    def check_scenario(self, scenario: Any) -> None:
        """Refuse (ConfigError) a scenario whose health or component faults act on a health
        multiplier the map gives the FMU no variable for."""
        from plant.node import check_health_params

        check_health_params(scenario, self.health_params)


def open_fmu_plant(fmu_path: str | Path, map_path: str | Path) -> FmuPlant:
    """Check ``fmu_path`` against the map at ``map_path``: a co-simulation FMU with a binary
    for this platform, every mapped variable present, of type Real, of the right causality and
    of a unit the map converts. Any failure is one :class:`UserError` line."""
    fmpy = _fmpy()
    from fmpy.model_description import read_model_description

    fmu = str(fmu_path)
    fmap = load_fmu_map(map_path)
    if not Path(fmu).is_file():
        raise UserError(f"--plant-fmu {fmu}: no such file")
    if not zipfile.is_zipfile(fmu):
        raise UserError(f"{fmu}: not an FMU (expected a zip archive with a "
                        "modelDescription.xml)")
    with zipfile.ZipFile(fmu) as zf:
        names = set(zf.namelist())
    if "modelDescription.xml" not in names:
        raise UserError(f"{fmu}: not an FMU (no modelDescription.xml in the archive)")
    try:
        md = read_model_description(fmu, validate=False)
    except Exception as exc:  # fmpy raises plain Exceptions and lxml/XML errors
        raise UserError(f"{fmu}: modelDescription.xml: cannot read it ({exc})".splitlines()[0]
                        ) from None
    if md.coSimulation is None:
        raise UserError(f"{fmu}: model exchange only; expected an FMU for co-simulation "
                        "(a CoSimulation element in modelDescription.xml)")
    if md.fmiVersion != "2.0":
        raise UserError(f"{fmu}: FMI {md.fmiVersion}; expected an FMI 2.0 co-simulation FMU")
    platforms = [p for p in fmpy.supported_platforms(fmu) if p != "c-code"]
    if fmpy.platform not in platforms:
        raise UserError(f"{fmu}: no binary for this platform; expected "
                        f"binaries/{fmpy.platform}/{md.coSimulation.modelIdentifier}"
                        f"{fmpy.sharedLibraryExtension} (the FMU has "
                        f"{', '.join(platforms) or 'none'})")
    variables = {v.name: v for v in md.modelVariables}
    wanted = {"inputs": ("input", "parameter"), "outputs": ("output", "local"),
              "health": ("input", "parameter")}
    resolved: dict[str, tuple[Conversion, ...]] = {}
    for section in ("inputs", "outputs", "health"):
        convs = []
        for entry in getattr(fmap, section):
            v = variables.get(entry.name)
            if v is None:
                raise UserError(f"{fmu}: no variable '{entry.name}' (named by {fmap.path} "
                                f"{entry.field}); expected a Real "
                                f"{'/'.join(wanted[section])} of that name")
            if v.type != "Real":
                raise UserError(f"{fmu}: variable '{entry.name}' ({entry.field}): type "
                                f"{v.type}; expected Real")
            if v.causality not in wanted[section]:
                raise UserError(f"{fmu}: variable '{entry.name}' ({entry.field}): causality "
                                f"{v.causality}; expected {' or '.join(wanted[section])}")
            if v.causality == "parameter" and v.variability != "tunable":
                raise UserError(f"{fmu}: variable '{entry.name}' ({entry.field}): a "
                                f"{v.variability} parameter; expected an input or a tunable "
                                "parameter (it changes during a run)")
            declared = v.unit or (v.declaredType.unit if v.declaredType is not None else None)
            convs.append(resolve(entry, fmu, declared, int(v.valueReference)))
        resolved[section] = tuple(convs)
    outputs = tuple(sorted(resolved["outputs"], key=lambda c: OUTPUT_INDEX[c.quantity]))
    return FmuPlant(fmu_path=str(Path(fmu).resolve()), map_path=str(Path(fmap.path).resolve()),
                    guid=md.guid,
                    model_identifier=md.coSimulation.modelIdentifier,
                    rated_power_w=fmap.rated_power_w,
                    wf_full_load_kgps=fmap.wf_full_load_kgps, inputs=resolved["inputs"],
                    outputs=outputs, health=resolved["health"])


FMI2_FATAL = 4  # fmi2Fatal: no FMI call of the instance is allowed after it (FMI 2.0, 2.1.3)


def _reset_pythonfmu(library: str) -> None:
    """Drop the interpreter handle a pythonfmu FMU's library keeps in a static, if it is one.

    pythonfmu 0.7's library keeps ``std::shared_ptr<PyState> pyState`` and resets it in an
    ``__attribute__((destructor))`` (``finalizePythonInterpreter``). Its C++ objects make the
    library unique-symbol, hence never unloaded by ``dlclose``, so both run in ``exit()``: the
    static's destructor first (it frees the state), then the ``.fini`` destructor, which
    releases the freed block again -- an atomic decrement inside a freed heap chunk, which
    glibc later reports as ``corrupted double-linked list`` once enough library copies (one
    per extracted FMU) are loaded. Resetting it here, before exit, leaves both empty."""
    from fmpy import freeLibrary

    try:
        lib = ctypes.CDLL(library)  # the copy already loaded (same path): no new load
    except OSError:
        return
    try:
        reset = getattr(lib, "finalizePythonInterpreter", None)  # pythonfmu's FMUs only
        if reset is not None:
            reset.argtypes, reset.restype = [], None
            reset()
    finally:
        freeLibrary(lib._handle)


class _Unpacked:
    """An extracted FMU, the instance living in it (at most one) and its release."""

    def __init__(self, folder: str, library: str) -> None:
        self.dir = folder
        self.library = str(Path(folder) / library)
        self.slave: Any = None
        self.loaded = False  # its library has been loaded (instantiated at least once)
        self.fatal = False  # the instance returned fmi2Fatal

    def free_instance(self) -> None:
        slave, self.slave = self.slave, None
        if slave is None:
            return
        if self.fatal:
            # No call after fmi2Fatal; pythonfmu has already dropped the instance's Python
            # objects then, and its fmi2FreeInstance would drop them a second time.
            self.fatal = False
            return
        try:
            slave.terminate()
        finally:
            slave.freeInstance()

    def release(self) -> None:
        """Instance freed, library state reset, folder removed: while Python still runs, so
        nothing is left for the library's exit-time destructors (see _reset_pythonfmu)."""
        try:
            with contextlib.suppress(Exception):  # an FMU refusing terminate must not stop exit
                self.free_instance()
            if self.loaded:
                _reset_pythonfmu(self.library)
        finally:
            shutil.rmtree(self.dir, ignore_errors=True)


class FmuEngine:
    """:class:`plant.engine.EngineCore` over an FMU instance (fmpy).

    Stateful, unlike :class:`plant.engine.EngineModel`: the FMU holds the engine's state, so
    ``x`` is only the FMU's time. :meth:`trim` (re)initialises a fresh instance at a load,
    ambient and health; :meth:`step` is one ``fmi2DoStep`` of ``dt_s``. ``step_ns`` counts
    the time spent in the FMU calls of the steps (set inputs, do step, get outputs). The
    instance and the extracted FMU are released when the engine goes, or at exit."""

    def __init__(self, spec: FmuPlant) -> None:
        fmpy = _fmpy()

        self.spec = spec
        self.health_params = spec.health_params
        library = (f"binaries/{fmpy.platform}/{spec.model_identifier}"
                   f"{fmpy.sharedLibraryExtension}")
        self._unpacked = _Unpacked(fmpy.extract(spec.fmu_path), library)
        self._dir = self._unpacked.dir
        # Freed when the engine goes, else at exit while Python still runs (before the folder
        # is removed): see _Unpacked.release.
        self._finalizer = weakref.finalize(self, self._unpacked.release)
        self._t = 0.0
        self._n = 0
        inputs = {c.quantity: c for c in spec.inputs}
        self._fuel, self._load = inputs["fuel_flow"], inputs["load"]
        self._t0, self._p0 = inputs["t0"], inputs["p0"]
        self._keys = tuple(c.quantity for c in spec.outputs)
        self._out_conv = tuple((c.scale, c.offset) for c in spec.outputs)
        vr_t = ctypes.c_uint * len(spec.outputs)
        self._out_vr = vr_t(*(c.value_reference for c in spec.outputs))
        self._out_val = (ctypes.c_double * len(spec.outputs))()
        self._in_vr = (ctypes.c_uint * 2)(self._fuel.value_reference, self._load.value_reference)
        self._in_val = (ctypes.c_double * 2)()
        self._ambient: Ambient | None = None
        self._health: Health | None = None
        self.step_ns = 0
        self.steps = 0

    # -------------------------------------------------------------------------- lifecycle
    @property
    def _slave(self) -> Any:
        return self._unpacked.slave

    def _instance(self) -> Any:
        from fmpy.fmi2 import FMU2Slave

        self.close()
        self._n += 1
        slave = FMU2Slave(guid=self.spec.guid, unzipDirectory=self._dir,
                          modelIdentifier=self.spec.model_identifier,
                          instanceName=f"plant{self._n}")
        self._unpacked.loaded = True
        slave.instantiate()
        self._unpacked.slave = slave
        return slave

    def close(self) -> None:
        """Terminate and free the FMU instance (a later :meth:`trim` makes a new one)."""
        self._unpacked.free_instance()

    def release(self) -> None:
        """Free the instance and remove the extracted FMU; the engine is unusable after.
        Runs by itself when the engine is garbage-collected, or at exit."""
        self._finalizer()

    def _set(self, conv: Conversion, value: float) -> None:
        self._slave.setReal([conv.value_reference], [conv.to_fmu(value)])

    def _set_conditions(self, ambient: Ambient, health: Health) -> None:
        """Ambient and health into the FMU, when they changed (the plant keeps both objects
        while they do not)."""
        if ambient is not self._ambient:
            self._set(self._t0, ambient.t0_k)
            self._set(self._p0, ambient.p0_pa)
            self._ambient = ambient
        if health is not self._health:
            values = health.as_dict()
            for conv in self.spec.health:
                self._set(conv, values[conv.quantity])
            self._health = health

    def _outputs(self) -> dict[str, float]:
        s = self._slave
        s.fmi2GetReal(s.component, self._out_vr, len(self._keys), self._out_val)
        return {k: v * sc + off for k, v, (sc, off) in
                zip(self._keys, self._out_val, self._out_conv, strict=True)}

    # ------------------------------------------------------------------------- EngineCore
    def trim(self, load_w: float, ambient: Ambient, health: Health) -> OperatingPoint:
        """A fresh instance initialised at ``load_w``, ``ambient`` and ``health``: the FMU's
        own steady state there, its fuel flow read from the ``wf`` output."""
        from fmpy.fmi1 import FMICallException

        try:
            s = self._instance()
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
            self._ambient = self._health = None
            self._set(self._load, load_w)
            self._set_conditions(ambient, health)
            s.exitInitializationMode()
        except FMICallException as exc:
            if getattr(exc, "status", None) == FMI2_FATAL:
                self._unpacked.fatal = True
            raise TrimError(f"{self.spec.fmu_path}: initialisation at load {load_w:g} W, "
                            f"{ambient}, {health} failed ({exc})") from None
        self._t = 0.0
        out = self._outputs()
        return OperatingPoint(x=(0.0,), wf_kgps=out["wf"], load_w=load_w, outputs=out)

    def step(self, x: tuple[float, ...], wf_kgps: float, load_w: float, ambient: Ambient,
             health: Health, dt_s: float) -> tuple[tuple[float, ...], dict[str, float]]:
        """One ``fmi2DoStep`` of ``dt_s`` with the inputs held; (FMU time, outputs)."""
        t0 = time.perf_counter_ns()
        s = self._slave
        self._set_conditions(ambient, health)
        self._in_val[0] = self._fuel.to_fmu(wf_kgps)
        self._in_val[1] = self._load.to_fmu(load_w)
        s.fmi2SetReal(s.component, self._in_vr, 2, self._in_val)
        s.fmi2DoStep(s.component, self._t, dt_s, 1)
        self._t += dt_s
        out = self._outputs()
        self.step_ns += time.perf_counter_ns() - t0
        self.steps += 1
        return (self._t,), out


__all__ = ["CONVERSIONS", "FmuEngine", "FmuMap", "FmuPlant", "load_fmu_map", "open_fmu_plant"]
