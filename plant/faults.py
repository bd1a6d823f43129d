"""Sensor and component faults: data (frozen dataclasses) and the pure functions that apply them.

Sensor faults act on one signal of :data:`bus.signals.SIGNALS`, on channel ``"1"``, ``"2"`` or
``"both"``, from ``start_s`` until ``end_s`` (``None``: to the end of the run). Any number may
be active at once; their effects combine (offsets add, scale errors add, noise factors
multiply, the last forcing fault -- stuck or out of range -- wins).

================  =======================================  ===================================
kind              ``value`` (signal units)                 ``value_pct``
================  =======================================  ===================================
``bias``          offset added to the reading              offset, % of the full-load value
``drift``         ramp rate, units per second              rate, % of the full-load value / s
``stuck``         reading held at this value (none: the    held value, % of the full-load
                  reading when the fault becomes active)   value
``scale``         scale error, a fraction (0.02: reads     scale error in % (2.0: reads 2 %
                  2 % high)                                high)
``noise``         factor on the noise sigma (3.0: 3x)      not allowed
``out_of_range``  forced reading outside the sensor range  forced reading, % of the full-load
                  of ``bus.signals.SIGNAL_SPECS`` (none:   value (must be outside the range)
                  10 % of the span above the maximum)
================  =======================================  ===================================

Whether a bias is "soft" or "hard" is a matter of its size against the channel noise sigma
(seed 1: soft = small bias or drift, hard = large in-range step or out of range).

Component faults change a true health multiplier of :data:`bus.signals.HEALTH_PARAMS`:
``step`` multiplies it by ``factor`` or sets it to ``value`` at ``start_s`` (until ``end_s``,
if given); ``deterioration`` changes it linearly by ``rate_per_h`` or ``rate_per_s``
(multiplier units per hour/second, e.g. ``rate_per_h = -0.01``: one point of efficiency per
hour) from ``start_s`` and holds the reached value after ``end_s``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from bus.config import load_dataclass
from bus.errors import ConfigError
from bus.signals import HEALTH_PARAMS, SIGNAL_SPECS, SIGNALS
from plant.actuator import ACTUATOR_FAULT_KINDS, ActuatorFault, parse_actuator_fault

SensorFaultKind = Literal["bias", "drift", "stuck", "scale", "noise", "out_of_range"]
SENSOR_FAULT_KINDS: tuple[str, ...] = ("bias", "drift", "stuck", "scale", "noise", "out_of_range")
ComponentFaultKind = Literal["step", "deterioration"]
CHANNEL_CHOICES: tuple[str, ...] = ("1", "2", "both")

OUT_OF_RANGE_MARGIN = 0.10
"""Default out-of-range reading: this fraction of the sensor span above ``range_max``."""


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorFault:
    """One sensor fault as specified (scenario file ``[[sensor_faults]]`` or ``inject/fault``)."""

    signal: str
    kind: SensorFaultKind
    start_s: float
    channel: str = "both"
    end_s: float | None = None
    value: float | None = None
    value_pct: float | None = None

    @property
    def channels(self) -> tuple[int, ...]:
        """Channel indices (0 for channel 1, 1 for channel 2) the fault acts on."""
        return (0, 1) if self.channel == "both" else (int(self.channel) - 1,)

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s and (self.end_s is None or t_s < self.end_s)

    def as_dict(self) -> dict[str, Any]:
        return {"type": "sensor", **dataclasses.asdict(self)}


@dataclass(frozen=True, slots=True, kw_only=True)
class ComponentFault:
    """A change of one true health multiplier (``[[component_faults]]`` or ``inject/fault``)."""

    param: str
    kind: ComponentFaultKind
    start_s: float
    end_s: float | None = None
    factor: float | None = None
    value: float | None = None
    rate_per_h: float | None = None
    rate_per_s: float | None = None

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s and (self.end_s is None or t_s < self.end_s)

    def as_dict(self) -> dict[str, Any]:
        return {"type": "component", **dataclasses.asdict(self)}


Fault = SensorFault | ComponentFault | ActuatorFault


# ---------------------------------------------------------------------------------- validation


def _check_times(start_s: float, end_s: float | None, path: str, where: str) -> None:
    if start_s < 0.0:
        raise ConfigError(path, f"{where}.start_s", "a time >= 0 s", start_s)
    if end_s is not None and end_s <= start_s:
        raise ConfigError(path, f"{where}.end_s", f"a time after start_s ({start_s} s)", end_s)


def parse_sensor_fault(table: Mapping[str, Any], path: str, where: str) -> SensorFault:
    """Build and check a :class:`SensorFault`; errors name ``path`` and ``where.field``."""
    if not isinstance(table, Mapping):
        raise ConfigError(path, where, "a table (sensor fault)", table)
    data = dict(table)
    data.pop("type", None)
    if isinstance(data.get("channel"), int) and not isinstance(data.get("channel"), bool):
        data["channel"] = str(data["channel"])
    f = load_dataclass(SensorFault, data, path, prefix=where)
    if f.signal not in SIGNALS:
        raise ConfigError(path, f"{where}.signal", "one of " + ", ".join(SIGNALS), f.signal)
    if f.channel not in CHANNEL_CHOICES:
        raise ConfigError(path, f"{where}.channel", "1, 2 or \"both\"", f.channel)
    _check_times(f.start_s, f.end_s, path, where)
    if f.value is not None and f.value_pct is not None:
        raise ConfigError(path, f"{where}.value_pct", "either value or value_pct, not both",
                          f.value_pct)
    has_size = f.value is not None or f.value_pct is not None
    if f.kind in ("bias", "drift", "scale", "noise") and not has_size:
        raise ConfigError(path, f"{where}.value", f"a number (required for a {f.kind} fault)",
                          "missing")
    if f.kind == "noise":
        if f.value_pct is not None:
            raise ConfigError(path, f"{where}.value_pct", "value (a noise factor), not value_pct",
                              f.value_pct)
        if f.value is not None and f.value < 0.0:
            raise ConfigError(path, f"{where}.value", "a noise factor >= 0", f.value)
    if f.kind == "scale":
        frac = f.value if f.value is not None else (f.value_pct or 0.0) / 100.0
        if frac <= -1.0:
            raise ConfigError(path, f"{where}.value", "a scale error > -1 (fraction)", frac)
    if f.kind == "out_of_range" and f.value is not None:
        spec = SIGNAL_SPECS[f.signal]
        if spec.range_min <= f.value <= spec.range_max:
            raise ConfigError(
                path, f"{where}.value",
                f"a reading outside the sensor range [{spec.range_min}, {spec.range_max}]",
                f.value)
    return f


def parse_component_fault(table: Mapping[str, Any], path: str, where: str) -> ComponentFault:
    """Build and check a :class:`ComponentFault`; errors name ``path`` and ``where.field``."""
    if not isinstance(table, Mapping):
        raise ConfigError(path, where, "a table (component fault)", table)
    data = dict(table)
    data.pop("type", None)
    f = load_dataclass(ComponentFault, data, path, prefix=where)
    if f.param not in HEALTH_PARAMS:
        raise ConfigError(path, f"{where}.param", "one of " + ", ".join(HEALTH_PARAMS), f.param)
    _check_times(f.start_s, f.end_s, path, where)
    if f.kind == "step":
        if (f.factor is None) == (f.value is None):
            raise ConfigError(path, f"{where}.factor", "exactly one of factor or value",
                              "both" if f.factor is not None else "neither")
        size = f.factor if f.factor is not None else f.value
        if size is not None and not 0.0 < size <= 2.0:
            raise ConfigError(path, f"{where}.{'factor' if f.factor is not None else 'value'}",
                              "a health multiplier in (0, 2]", size)
        if f.rate_per_h is not None or f.rate_per_s is not None:
            raise ConfigError(path, f"{where}.rate_per_h", "no rate for a step fault", "a rate")
    else:
        if (f.rate_per_h is None) == (f.rate_per_s is None):
            raise ConfigError(path, f"{where}.rate_per_h",
                              "exactly one of rate_per_h or rate_per_s",
                              "both" if f.rate_per_h is not None else "neither")
        if f.factor is not None or f.value is not None:
            raise ConfigError(path, f"{where}.factor", "no factor/value for a deterioration",
                              "a factor or value")
    return f


def parse_fault(table: Mapping[str, Any], path: str, where: str) -> Fault:
    """A fault of any family: ``signal`` makes it a sensor fault, ``param`` a component one,
    ``type = "actuator"`` (or an actuator kind without either) an actuator one."""
    if not isinstance(table, Mapping):
        raise ConfigError(path, where, "a table (fault)", table)
    kind = table.get("type")
    if kind == "sensor" or (kind is None and "signal" in table):
        return parse_sensor_fault(table, path, where)
    if kind == "component" or (kind is None and "param" in table):
        return parse_component_fault(table, path, where)
    if kind == "actuator" or (kind is None and table.get("kind") in ACTUATOR_FAULT_KINDS):
        return parse_actuator_fault(table, path, where)
    raise ConfigError(path, where, "a sensor fault (with 'signal'), a component fault "
                      "(with 'param') or an actuator fault (type = \"actuator\", kind one of "
                      + ", ".join(ACTUATOR_FAULT_KINDS) + ")", dict(table))


# ------------------------------------------------------------------------------- resolution


def resolve_sensor_fault(f: SensorFault, full_load: Mapping[str, float], path: str = "<fault>",
                         where: str = "fault") -> SensorFault:
    """Express the fault in signal units: ``value_pct`` -> ``value``; default out-of-range level.

    ``full_load`` maps each signal to its full-load value (the reference for percentages).
    For a scale fault ``value_pct`` is the scale error in percent, so ``value`` = pct / 100.
    """
    if f.value_pct is not None:
        if f.kind == "scale":
            value = f.value_pct / 100.0
        else:
            value = f.value_pct / 100.0 * full_load[f.signal]
        f = dataclasses.replace(f, value=value, value_pct=None)
    if f.kind == "out_of_range":
        spec = SIGNAL_SPECS[f.signal]
        if f.value is None:
            f = dataclasses.replace(
                f, value=spec.range_max + OUT_OF_RANGE_MARGIN * (spec.range_max - spec.range_min))
        elif spec.range_min <= f.value <= spec.range_max:
            raise ConfigError(path, f"{where}.value_pct",
                              f"a reading outside the sensor range [{spec.range_min}, "
                              f"{spec.range_max}] (after % of full load)", f.value)
    return f


# ---------------------------------------------------------------------------------- effects


@dataclass(frozen=True, slots=True)
class FaultEffects:
    """What the active sensor faults do to one frame, per channel (index 0, 1) and slot.

    ``reading = base * (1 + scale) + add + noise * noise_factor``, then ``override`` (slot ->
    value) replaces the reading. Plain lists: the per-frame path is small-vector Python.
    """

    add: tuple[list[float], list[float]]
    scale: tuple[list[float], list[float]]
    noise_factor: tuple[list[float], list[float]]
    override: tuple[dict[int, float], dict[int, float]]


def no_effects(n_slots: int) -> FaultEffects:
    """Effects of an empty fault list."""
    return FaultEffects(([0.0] * n_slots, [0.0] * n_slots), ([0.0] * n_slots, [0.0] * n_slots),
                        ([1.0] * n_slots, [1.0] * n_slots), ({}, {}))


def sensor_fault_effects(
    faults: Sequence[SensorFault],
    t_s: float,
    slot: Mapping[str, int],
    n_slots: int,
    latched: Mapping[int, tuple[float, float]] | None = None,
) -> FaultEffects | None:
    """Combined effects at ``t_s`` of resolved faults (see :func:`resolve_sensor_fault`);
    None when no fault is active.

    ``slot`` maps a signal to its column; ``latched[i]`` is the (ch1, ch2) reading a
    ``stuck`` fault ``faults[i]`` without a value holds (taken when it became active).
    """
    active = [(i, f) for i, f in enumerate(faults) if f.active(t_s)]
    if not active:
        return None
    e = no_effects(n_slots)
    for i, f in active:
        j = slot[f.signal]
        for c in f.channels:
            if f.kind == "bias":
                e.add[c][j] += f.value or 0.0
            elif f.kind == "drift":
                e.add[c][j] += (f.value or 0.0) * (t_s - f.start_s)
            elif f.kind == "scale":
                e.scale[c][j] += f.value or 0.0
            elif f.kind == "noise":
                e.noise_factor[c][j] *= f.value if f.value is not None else 1.0
            elif f.kind in ("stuck", "out_of_range"):
                if f.value is not None:
                    e.override[c][j] = f.value
                elif latched is not None and i in latched:
                    e.override[c][j] = latched[i][c]
    return e


def health_at(
    t_s: float, base: Mapping[str, float], faults: Sequence[ComponentFault]
) -> dict[str, float]:
    """True health multipliers at ``t_s``: ``base`` changed by the component faults, in order."""
    h = dict(base)
    for f in faults:
        if t_s < f.start_s:
            continue
        if f.kind == "step":
            if f.end_s is not None and t_s >= f.end_s:
                continue
            if f.value is not None:
                h[f.param] = f.value
            else:
                h[f.param] *= f.factor if f.factor is not None else 1.0
        else:
            rate = f.rate_per_s if f.rate_per_s is not None else (f.rate_per_h or 0.0) / 3600.0
            t_end = t_s if f.end_s is None else min(t_s, f.end_s)
            h[f.param] += rate * (t_end - f.start_s)
    for name, v in h.items():
        # Deterioration must not drive a multiplier through zero (a nonsense engine).
        if not math.isfinite(v) or v < 0.05:
            h[name] = 0.05
    return h
