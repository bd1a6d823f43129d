"""Scenarios: what a run does (TOML in ``scenarios/``, documented in docs/scenarios.md).

A scenario gives the run length and frame rate, the seed, ambient conditions, the true
engine health, a load schedule (steps and ramps, fractions of rated power), sensor and
component faults, and optional settings tables for the plant, sensors, actuator, lanes,
virtual sensor and supervisor. :func:`load_scenario` validates everything; every error is a
:class:`bus.errors.ConfigError` naming the file, the field and what was expected.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus.config import load_dataclass, read_toml
from bus.errors import ConfigError, did_you_mean
from bus.resources import package_file
from bus.signals import HEALTH_PARAMS
from plant.actuator import ActuatorConfig, ActuatorFault, parse_actuator_fault
from plant.faults import ComponentFault, SensorFault, parse_component_fault, parse_sensor_fault
from plant.sensors import SensorConfig, load_sensor_config

SCENARIO_DIR = package_file("scenarios")
"""Where scenario names resolve (``no_fault`` -> ``scenarios/no_fault.toml``, package data)."""

LOAD_FRAC_MAX = 1.2
"""Largest load a schedule or request may ask for, fraction of rated power."""


@dataclass(frozen=True, slots=True, kw_only=True)
class AmbientChange:
    """From ``t_s`` the ambient moves to ``t0_k`` and/or ``p0_pa``, linearly over ``ramp_s``."""

    t_s: float
    t0_k: float | None = None
    p0_pa: float | None = None
    ramp_s: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True)
class AmbientConfig:
    """Ambient conditions (ISO defaults), optionally changing during the run."""

    t0_k: float = 288.15
    p0_pa: float = 101_325.0
    changes: tuple[AmbientChange, ...] = ()


@dataclass(frozen=True, slots=True, kw_only=True)
class HealthConfig:
    """True engine health, multipliers on nominal (seed 1 eq. 12); 1.0 = new engine."""

    comp_eff: float = 1.0
    comp_flow: float = 1.0
    ct_eff: float = 1.0
    ct_flow: float = 1.0
    comb_eff: float = 1.0
    pt_eff: float = 1.0

    def as_dict(self) -> dict[str, float]:
        return {p: getattr(self, p) for p in HEALTH_PARAMS}


@dataclass(frozen=True, slots=True, kw_only=True)
class LoadChange:
    """From ``t_s`` the load moves to ``frac`` of rated power, linearly over ``ramp_s``."""

    t_s: float
    frac: float
    ramp_s: float = 0.0


LOAD_KINDS = ("island_generator", "mechanical_drive", "grid")
"""Values of ``[load] kind`` (docs/scenarios.md "Loads")."""


@dataclass(frozen=True, slots=True, kw_only=True)
class LoadSchedule:
    """The load the power turbine drives and its schedule (fractions of rated power).

    ``kind``: ``island_generator`` (power ~ speed, constant torque; with an under-frequency
    protection: below ``shed_speed_frac`` of rated PT speed for ``shed_delay_s`` it sheds
    ``shed_step_frac`` of the connected load, again after every further ``shed_delay_s``
    under it); ``mechanical_drive`` (torque ~ speed^2, power ~ speed^3: a pump or compressor);
    ``grid`` (the schedule is the power dispatched, the grid holds the speed with a
    synchronising power of ``grid_stiffness_pu`` per pu speed).
    """

    initial_frac: float = 1.0
    changes: tuple[LoadChange, ...] = ()
    kind: str = "island_generator"
    shed_speed_frac: float = 0.60
    shed_delay_s: float = 2.0
    shed_step_frac: float = 0.5
    grid_stiffness_pu: float = 50.0


@dataclass(frozen=True, slots=True, kw_only=True)
class PlantConfig:
    """Fuel-source fallback of the plant (docs/architecture.md "One frame").

    ``max_age_frames``: a command for frame k-1-n is still fresh for n <= this (0 in
    inprocess/lockstep; realtime runs may allow 1-2). ``hold_s``: how long the last good fuel
    demand is held (fail-fixed) when no lane gives a fresh, valid command. Then the plant
    sheds: the demand falls at ``shed_rate_frac_per_s`` (full-load flows per second, slow
    enough for the air flow to follow, so the flame stays in) down to ``shed_frac`` of
    full-load fuel flow (above the no-load fuel flow at rated speed, about 0.1).
    ``supervisor_deadline_frames``: the supervisor is lost when its newest assignment is older
    than this (or its token is gone); the plant says so (``supervisor_lost``) and keeps
    applying the last assignment (``bus.supervision``).
    """

    max_age_frames: int = 0
    hold_s: float = 0.5
    shed_frac: float = 0.15
    shed_rate_frac_per_s: float = 0.1
    supervisor_deadline_frames: int = 10

    def __post_init__(self) -> None:
        if self.max_age_frames < 0:
            raise ValueError(f"max_age_frames must be >= 0, got {self.max_age_frames}")
        if self.hold_s < 0.0:
            raise ValueError(f"hold_s must be >= 0 s, got {self.hold_s}")
        if not 0.0 < self.shed_frac <= 1.0:
            raise ValueError(f"shed_frac must be in (0, 1], got {self.shed_frac}")
        if self.shed_rate_frac_per_s <= 0.0:
            raise ValueError(f"shed_rate_frac_per_s must be > 0, got {self.shed_rate_frac_per_s}")
        if self.supervisor_deadline_frames < 1:
            raise ValueError("supervisor_deadline_frames must be >= 1, got "
                             f"{self.supervisor_deadline_frames}")


@dataclass(frozen=True, slots=True, kw_only=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    seed: int
    frame_rate_hz: float = 100.0
    ambient: AmbientConfig = field(default_factory=AmbientConfig)
    health: HealthConfig = field(default_factory=HealthConfig)
    load: LoadSchedule = field(default_factory=LoadSchedule)
    sensor_faults: tuple[SensorFault, ...] = ()
    component_faults: tuple[ComponentFault, ...] = ()
    actuator_faults: tuple[ActuatorFault, ...] = ()
    sensors: SensorConfig = field(default_factory=SensorConfig)
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    # Settings of the other nodes, validated by their owners when the rig builds them.
    lanes: dict[str, Any] = field(default_factory=dict)
    virtual_sensor: dict[str, Any] = field(default_factory=dict)
    supervisor: dict[str, Any] = field(default_factory=dict)
    path: str = ""

    @property
    def dt_s(self) -> float:
        return 1.0 / self.frame_rate_hz

    @property
    def frames(self) -> int:
        """Frames in the run, frame 0 (the trimmed state) included."""
        return round(self.duration_s * self.frame_rate_hz) + 1

    def with_duration(self, duration_s: float) -> Scenario:
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ConfigError(self.path or self.name, "duration_s", "a duration > 0 s", duration_s)
        return dataclasses.replace(self, duration_s=duration_s)


_SIMPLE = {"name", "description", "duration_s", "seed", "frame_rate_hz"}
_TABLES = {"ambient": AmbientConfig, "health": HealthConfig, "actuator": ActuatorConfig,
           "plant": PlantConfig}
_NODE_TABLES = {"lanes", "virtual_sensor", "supervisor"}
_KNOWN = _SIMPLE | set(_TABLES) | _NODE_TABLES | {"load", "sensor_faults", "component_faults",
                                                  "actuator_faults", "sensors"}


def resolve_scenario_path(name_or_path: str) -> Path:
    """A scenario name (``no_fault``) resolves to the shipped ``scenarios/<name>.toml``; a path
    (it ends in ``.toml``, exists or has a ``/``) stays as given, relative to the current
    directory."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or "/" in name_or_path:
        return p
    shipped = SCENARIO_DIR / f"{name_or_path}.toml"
    if not shipped.is_file():
        known = sorted(f.stem for f in SCENARIO_DIR.glob("*.toml"))
        raise ConfigError(name_or_path, "<scenario>",
                          f"a TOML path or a shipped scenario: {', '.join(known)}", "not found",
                          hint=did_you_mean(name_or_path, known))
    return shipped


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read and validate a scenario file (or a scenario name, see :func:`resolve_scenario_path`)."""
    path = resolve_scenario_path(str(name_or_path))
    return scenario_from_table(read_toml(path), str(path))


def _array_of_tables(value: Any, path: str, where: str) -> list[Mapping[str, Any]]:
    if not isinstance(value, list):
        raise ConfigError(path, where, "an array of tables", value)
    for i, item in enumerate(value):
        if not isinstance(item, Mapping):
            raise ConfigError(path, f"{where}[{i}]", "a table", item)
    return value


def _check_non_finite(value: Any, path: str, where: str) -> None:
    """TOML allows ``nan`` and ``inf``; no scenario field may hold one (node tables included)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(path, where, "a finite number", value)
    if isinstance(value, Mapping):
        for k, v in value.items():
            _check_non_finite(v, path, f"{where}.{k}" if where else str(k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_non_finite(v, path, f"{where}[{i}]")


def scenario_from_table(table: Mapping[str, Any], path: str) -> Scenario:
    """Build a :class:`Scenario` from a parsed TOML table; ``path`` names it in errors."""
    for key in table:
        if key not in _KNOWN:
            raise ConfigError(path, key, "a scenario field: one of " + ", ".join(sorted(_KNOWN)),
                              "unknown field")
    _check_non_finite(dict(table), path, "")
    simple = {k: table[k] for k in _SIMPLE if k in table}
    kw: dict[str, Any] = {}
    for name, cls in _TABLES.items():
        if name in table:
            if not isinstance(table[name], Mapping):
                raise ConfigError(path, name, f"a table ({cls.__name__})", table[name])
            kw[name] = load_dataclass(cls, dict(table[name]), path, prefix=name)
    for name in _NODE_TABLES:
        if name in table:
            if not isinstance(table[name], Mapping):
                raise ConfigError(path, name, "a table", table[name])
            kw[name] = dict(table[name])
    if "sensors" in table:
        kw["sensors"] = load_sensor_config(table["sensors"], path)
    if "load" in table:
        kw["load"] = _load_schedule(table["load"], path)
    if "sensor_faults" in table:
        items = _array_of_tables(table["sensor_faults"], path, "sensor_faults")
        kw["sensor_faults"] = tuple(parse_sensor_fault(t, path, f"sensor_faults[{i}]")
                                    for i, t in enumerate(items))
    if "component_faults" in table:
        items = _array_of_tables(table["component_faults"], path, "component_faults")
        kw["component_faults"] = tuple(parse_component_fault(t, path, f"component_faults[{i}]")
                                       for i, t in enumerate(items))
    if "actuator_faults" in table:
        items = _array_of_tables(table["actuator_faults"], path, "actuator_faults")
        kw["actuator_faults"] = tuple(parse_actuator_fault(t, path, f"actuator_faults[{i}]")
                                      for i, t in enumerate(items))
    # The simple fields go through load_dataclass for type checks; tables are already built.
    sc = load_dataclass(Scenario, simple, path)
    sc = dataclasses.replace(sc, path=path, **kw)
    _check_scenario(sc, path)
    return sc


def _load_schedule(value: Any, path: str) -> LoadSchedule:
    if not isinstance(value, Mapping):
        raise ConfigError(path, "load", "a table (initial_frac, changes)", value)
    data = dict(value)
    changes = data.pop("changes", [])
    _array_of_tables(changes, path, "load.changes")
    sched = load_dataclass(LoadSchedule, data, path, prefix="load")
    items = tuple(load_dataclass(LoadChange, dict(c), path, prefix=f"load.changes[{i}]")
                  for i, c in enumerate(changes))
    return dataclasses.replace(sched, changes=items)


def _check_ambient(t0_k: float | None, p0_pa: float | None, path: str, where: str) -> None:
    # The engine model's accepted ambient range, a little inside it.
    if t0_k is not None and not 220.0 <= t0_k <= 340.0:
        raise ConfigError(path, f"{where}.t0_k", "an ambient temperature in [220, 340] K", t0_k)
    if p0_pa is not None and not 40_000.0 <= p0_pa <= 110_000.0:
        raise ConfigError(path, f"{where}.p0_pa", "an ambient pressure in [40000, 110000] Pa",
                          p0_pa)


def _check_schedule(changes: Sequence[Any], path: str, where: str) -> None:
    """Times of a change list are >= 0 and in order; ramps are >= 0."""
    last = -1.0
    for i, c in enumerate(changes):
        at = f"{where}[{i}]"
        if c.t_s < 0.0:
            raise ConfigError(path, f"{at}.t_s", "a time >= 0 s", c.t_s)
        if c.t_s < last:
            raise ConfigError(path, f"{at}.t_s", f"a time >= the previous change ({last} s)",
                              c.t_s)
        if c.ramp_s < 0.0:
            raise ConfigError(path, f"{at}.ramp_s", "a ramp time >= 0 s", c.ramp_s)
        last = c.t_s


def _check_load_frac(frac: float, path: str, where: str) -> None:
    if not 0.0 <= frac <= LOAD_FRAC_MAX:
        raise ConfigError(path, where, f"a load fraction in [0, {LOAD_FRAC_MAX}]", frac)


def _check_scenario(sc: Scenario, path: str) -> None:
    if not sc.name:
        raise ConfigError(path, "name", "a non-empty string", sc.name)
    if sc.duration_s <= 0.0:
        raise ConfigError(path, "duration_s", "a duration > 0 s", sc.duration_s)
    if not 1.0 <= sc.frame_rate_hz <= 10_000.0:
        raise ConfigError(path, "frame_rate_hz", "a frame rate in [1, 10000] Hz", sc.frame_rate_hz)
    if sc.seed < 0:
        raise ConfigError(path, "seed", "an integer >= 0", sc.seed)
    _check_ambient(sc.ambient.t0_k, sc.ambient.p0_pa, path, "ambient")
    _check_schedule(sc.ambient.changes, path, "ambient.changes")
    for i, a in enumerate(sc.ambient.changes):
        where = f"ambient.changes[{i}]"
        if a.t0_k is None and a.p0_pa is None:
            raise ConfigError(path, f"{where}.t0_k", "t0_k and/or p0_pa", "neither")
        _check_ambient(a.t0_k, a.p0_pa, path, where)
    for p in HEALTH_PARAMS:
        v = getattr(sc.health, p)
        if not 0.5 <= v <= 1.5:
            raise ConfigError(path, f"health.{p}", "a health multiplier in [0.5, 1.5]", v)
    ld = sc.load
    if ld.kind not in LOAD_KINDS:
        raise ConfigError(path, "load.kind", f"one of {', '.join(LOAD_KINDS)}", ld.kind)
    if not 0.0 < ld.shed_speed_frac < 1.0:
        raise ConfigError(path, "load.shed_speed_frac", "a fraction of rated PT speed in (0, 1)",
                          ld.shed_speed_frac)
    if not 0.0 < ld.shed_delay_s <= 600.0:
        raise ConfigError(path, "load.shed_delay_s", "a delay in (0, 600] s", ld.shed_delay_s)
    if not 0.0 < ld.shed_step_frac <= 1.0:
        raise ConfigError(path, "load.shed_step_frac", "a fraction in (0, 1]", ld.shed_step_frac)
    if not 1.0 <= ld.grid_stiffness_pu <= 1000.0:
        raise ConfigError(path, "load.grid_stiffness_pu", "a stiffness in [1, 1000] pu/pu",
                          ld.grid_stiffness_pu)
    _check_load_frac(sc.load.initial_frac, path, "load.initial_frac")
    _check_schedule(sc.load.changes, path, "load.changes")
    for i, c in enumerate(sc.load.changes):
        _check_load_frac(c.frac, path, f"load.changes[{i}].frac")


# --------------------------------------------------------------------------------- the load


def schedule_at(t_s: float, initial: float,
                changes: Sequence[tuple[float, float, float]]) -> float:
    """Value at ``t_s`` of a schedule of ``(t_s, target, ramp_s)`` changes sorted by time.

    Each change starts from whatever the value is at its time (so a change during a ramp
    continues from the ramp's current value) and reaches its target after ``ramp_s``.
    """
    v0 = initial  # value at the start of the current segment
    cur: tuple[float, float, float] | None = None
    for c in changes:
        if c[0] > t_s:
            break
        v0 = _segment(v0, cur, c[0])
        cur = c
    return _segment(v0, cur, t_s)


def _segment(v0: float, c: tuple[float, float, float] | None, t_s: float) -> float:
    if c is None:
        return v0
    t_c, target, ramp = c
    if ramp <= 0.0:
        return target
    return v0 + (target - v0) * min(1.0, (t_s - t_c) / ramp)


def load_at(t_s: float, initial_frac: float, changes: Sequence[LoadChange]) -> float:
    """Load fraction of rated power at ``t_s``; ``changes`` sorted by ``t_s``."""
    return schedule_at(t_s, initial_frac, [(c.t_s, c.frac, c.ramp_s) for c in changes])


def ambient_at(t_s: float, ambient: AmbientConfig) -> tuple[float, float]:
    """Ambient (T0 [K], P0 [Pa]) at ``t_s``; each quantity follows the changes that name it."""
    if not ambient.changes:
        return ambient.t0_k, ambient.p0_pa
    t0 = schedule_at(t_s, ambient.t0_k, [(c.t_s, c.t0_k, c.ramp_s) for c in ambient.changes
                                          if c.t0_k is not None])
    p0 = schedule_at(t_s, ambient.p0_pa, [(c.t_s, c.p0_pa, c.ramp_s) for c in ambient.changes
                                           if c.p0_pa is not None])
    return t0, p0
