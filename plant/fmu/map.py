"""The map file of an FMU plant (TOML, docs/running.md "Your own engine"): which FMU variable
is each of the rig's quantities, and in what unit (:data:`CONVERSIONS`); :func:`load_fmu_map`
reads it, :func:`resolve` settles one variable's conversion against the FMU's own
declaration."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.errors import ConfigError, UserError
from bus.signals import HEALTH_PARAMS
from plant.engine import OUTPUT_KEYS, EngineParams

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
