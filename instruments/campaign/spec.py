"""Campaign spec: the envelope, the fault classes, the number of cases and the master seed.

A TOML file (``campaigns/*.toml``, every field documented in docs/campaigns.md) read by
:func:`load_spec` into frozen dataclasses. Errors are :class:`bus.errors.ConfigError`: one
line naming the file, the field and what was expected (``duallane campaign`` exits 2).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus.config import load_dataclass, read_toml
from bus.errors import ConfigError, UserError, did_you_mean
from bus.signals import HEALTH_PARAMS, SIGNALS
from plant.actuator import ACTUATOR_FAULT_KINDS as ACTUATOR_KINDS
from plant.faults import SENSOR_FAULT_KINDS
from plant.scenario import LOAD_FRAC_MAX

ONE_CHANNEL = ("bias", "drift", "stuck", "scale", "noise", "out_of_range")
"""Classes with one fault on one channel of one signal (the class names the kind)."""
MULTI = ("two_signals", "second_channel")
"""Two sensor faults: on two different signals / on both channels of one signal, in turn."""
COMMON = ("common_mode",)
"""One offset fault, the same on both channels of one signal at once (what the coefficient
monitor tells from a component fault)."""
COMPONENT = ("component", "component_sensor")
COMPONENT_KINDS = ("step", "deterioration", "pair", "fod")
"""Component fault kinds: a step of one parameter, a loss ramped over ``deterioration_s``
(one parameter), a step of two parameters at once, foreign-object damage (compressor flow
capacity and efficiency falling together)."""
ACTUATOR = ("actuator",)
"""One fault of the fuel actuator loop (instruments/campaign/actuator.py)."""
FAULT_CLASSES = ("fault_free", *ONE_CHANNEL, *MULTI, *COMMON, *COMPONENT, *ACTUATOR)
SIZED = ("bias", "drift", "scale")
"""Sensor fault kinds that take a size (``size_pct`` or ``size_tau``)."""

_COMMON = {"weight"}
_SENSOR = {"signals"}
_SIZE = {"size_pct", "size_tau", "sizes_sigma"}
_KINDS = {"kinds", "noise_factor"}
_COMP = {"params", "loss_pct", "component_kinds", "deterioration_s"}
CLASS_FIELDS: dict[str, set[str]] = {
    "fault_free": _COMMON,
    "bias": _COMMON | _SENSOR | _SIZE,
    "drift": _COMMON | _SENSOR | _SIZE,
    "scale": _COMMON | _SENSOR | _SIZE,
    "stuck": _COMMON | _SENSOR | {"load_move_frac", "load_delay_s"},
    "noise": _COMMON | _SENSOR | {"noise_factor"},
    "out_of_range": _COMMON | _SENSOR,
    "two_signals": _COMMON | _SENSOR | _SIZE | _KINDS,
    "second_channel": _COMMON | _SENSOR | _SIZE | _KINDS,
    "common_mode": _COMMON | _SENSOR | _SIZE | {"kinds"},
    "component": _COMMON | _COMP,
    "component_sensor": _COMMON | _SENSOR | _SIZE | _KINDS | _COMP,
    "actuator": _COMMON | {"actuator_kinds", "sluggish_factor", "flow_factor", "lvdt_bias_pct",
                           "lvdt_drift_pct_s", "load_move_frac", "load_delay_s"},
}
"""The fields each fault class accepts (anything else is an error)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class AmbientEnvelope:
    """Ambient per case, drawn uniformly; with probability ``change_prob`` one change."""

    t0_k: tuple[float, ...] = (288.15, 288.15)
    p0_kpa: tuple[float, ...] = (101.325, 101.325)
    change_prob: float = 0.0
    change_t0_k: tuple[float, ...] = (-10.0, 10.0)  # size of the change, K
    change_p0_kpa: tuple[float, ...] = (0.0, 0.0)  # size of the change, kPa
    change_ramp_s: tuple[float, ...] = (10.0, 30.0)


@dataclass(frozen=True, slots=True, kw_only=True)
class LoadEnvelope:
    """Load-profile generator: a number of steps and ramps at random times and sizes."""

    initial_frac: tuple[float, ...] = (1.0, 1.0)
    min_frac: float = 0.1
    max_frac: float = 1.0
    steps: tuple[int, ...] = (0, 0)  # how many steps, drawn in [lo, hi]
    ramps: tuple[int, ...] = (0, 0)  # how many ramps
    step_frac: tuple[float, ...] = (0.1, 0.5)  # size of a change, fraction of rated power
    ramp_s: tuple[float, ...] = (2.0, 20.0)  # ramp time
    spacing_s: float = 8.0  # least time between the starts of two changes
    start_s: float = 5.0  # no change before this
    capability_cap: bool = False  # levels capped at what the engine carries (generate.capability)


@dataclass(frozen=True, slots=True, kw_only=True)
class FaultClass:
    """One fault class: its weight and how sizes are drawn (docs/campaigns.md)."""

    name: str
    weight: float = 0.0
    signals: tuple[str, ...] = SIGNALS
    size_pct: tuple[float, ...] | None = None  # % of the signal's full-load value
    size_tau: tuple[float, ...] | None = None  # multiples of tau_min * sigma_a
    sizes_sigma: tuple[float, ...] | None = None  # multiples of the channel's sigma, one drawn
    kinds: tuple[str, ...] = ("bias", "drift")  # sensor kinds of the multi/combined classes
    noise_factor: tuple[float, ...] = (3.0, 10.0)
    load_move_frac: tuple[float, ...] = (0.1, 0.3)  # stuck: the load move after it
    load_delay_s: tuple[float, ...] = (1.0, 3.0)
    params: tuple[str, ...] = HEALTH_PARAMS
    loss_pct: tuple[float, ...] = (1.0, 4.0)  # component: health loss, % of new
    component_kinds: tuple[str, ...] = ("step", "deterioration")
    deterioration_s: tuple[float, ...] = (5.0, 15.0)  # deterioration: time to reach the loss
    actuator_kinds: tuple[str, ...] = ACTUATOR_KINDS  # actuator: the kinds drawn from
    sluggish_factor: tuple[float, ...] = (3.0, 8.0)  # actuator: on the servo time constant
    flow_factor: tuple[float, ...] = (0.85, 0.97)  # actuator: flow delivered, of the position's
    lvdt_bias_pct: tuple[float, ...] = (0.5, 3.0)  # actuator: % of stroke, either sign
    lvdt_drift_pct_s: tuple[float, ...] = (0.05, 0.5)  # actuator: % of stroke per second


@dataclass(frozen=True, slots=True, kw_only=True)
class FaultTiming:
    start_s: tuple[float, ...] = (15.0, 25.0)  # first fault
    second_delay_s: tuple[float, ...] = (3.0, 8.0)  # second fault after the first
    drift_ramp_s: float = 10.0  # a drift's size is what it reaches after this long
    band_edges_tau: tuple[float, ...] = (1.0, 2.0, 5.0, 20.0)  # size bands, tau_min*sigma_a
    band_edges_sigma: tuple[float, ...] = (1.5, 2.0, 3.0, 5.0, 10.0)  # size bands, sigma


@dataclass(frozen=True, slots=True, kw_only=True)
class CampaignSpec:
    name: str
    description: str
    n_cases: int
    seed: int
    duration_s: float
    frame_rate_hz: float = 100.0
    ambient: AmbientEnvelope = field(default_factory=AmbientEnvelope)
    load: LoadEnvelope = field(default_factory=LoadEnvelope)
    deterioration: dict[str, tuple[float, ...]] = field(default_factory=dict)  # loss, % of new
    timing: FaultTiming = field(default_factory=FaultTiming)
    classes: tuple[FaultClass, ...] = ()
    supervisor: dict[str, Any] = field(default_factory=dict)  # passed to every case
    path: str = ""

    def weights(self) -> list[float]:
        total = sum(c.weight for c in self.classes)
        return [c.weight / total for c in self.classes]


_TOP = {"name", "description", "n_cases", "seed", "duration_s", "frame_rate_hz"}
_TABLES = {"ambient", "load", "deterioration", "timing", "faults", "supervisor"}


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign spec file (a missing one: a UserError naming the
    closest spec beside it or in ``campaigns/``)."""
    p = str(path)
    if not Path(p).exists():
        near = {str(f) for d in {Path(p).parent, Path("campaigns")} if d.is_dir()
                for f in d.glob("*.toml")}
        by_stem = {Path(f).stem: f for f in sorted(near)}
        hint = did_you_mean(p, near) or did_you_mean(Path(p).stem, by_stem)
        for stem, f in by_stem.items():  # name the file, not its stem
            hint = hint.replace(repr(stem), repr(f))
        raise UserError(f"campaign spec {p!r} not found{hint}")
    return spec_from_table(read_toml(path), p)


def spec_from_table(table: Mapping[str, Any], path: str) -> CampaignSpec:
    """A :class:`CampaignSpec` from a parsed TOML table; ``path`` names it in errors."""
    for key in table:
        if key not in _TOP | _TABLES:
            raise ConfigError(path, key, "a campaign field: one of "
                              + ", ".join(sorted(_TOP | _TABLES)), "unknown field")
    kw: dict[str, Any] = {}
    for name, cls in (("ambient", AmbientEnvelope), ("load", LoadEnvelope),
                      ("timing", FaultTiming)):
        if name in table:
            kw[name] = load_dataclass(cls, _table(table[name], path, name), path, prefix=name)
    if "deterioration" in table:
        det = _table(table["deterioration"], path, "deterioration")
        for p in det:
            if p not in HEALTH_PARAMS:
                raise ConfigError(path, f"deterioration.{p}",
                                  "a health parameter: " + ", ".join(HEALTH_PARAMS), "unknown")
        kw["deterioration"] = {p: tuple(_range(v, path, f"deterioration.{p}", lo=-50.0, hi=50.0))
                               for p, v in det.items()}
    if "supervisor" in table:
        kw["supervisor"] = dict(_table(table["supervisor"], path, "supervisor"))
    faults = _table(table.get("faults", {}), path, "faults")
    kw["classes"] = tuple(_fault_class(n, faults[n], path) for n in faults)
    spec = load_dataclass(CampaignSpec, {k: table[k] for k in _TOP if k in table}, path)
    spec = dataclasses.replace(spec, path=path, **kw)
    _check(spec, path)
    return spec


def _table(value: Any, path: str, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(path, where, "a table", value)
    return value


def _range(value: Any, path: str, where: str, *, lo: float = -math.inf,
           hi: float = math.inf) -> tuple[float, float]:
    """A ``[lo, hi]`` pair of finite numbers with lo <= hi inside [lo, hi] bounds."""
    if (not isinstance(value, list | tuple) or len(value) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
        raise ConfigError(path, where, "a range [lo, hi] of two numbers", value)
    a, b = float(value[0]), float(value[1])
    if not (math.isfinite(a) and math.isfinite(b)) or a > b:
        raise ConfigError(path, where, "a range [lo, hi] of finite numbers, lo <= hi", value)
    if a < lo or b > hi:
        raise ConfigError(path, where, f"a range inside [{lo:g}, {hi:g}]", value)
    return a, b


def _fault_class(name: str, value: Any, path: str) -> FaultClass:
    where = f"faults.{name}"
    if name not in CLASS_FIELDS:
        raise ConfigError(path, where, "a fault class: one of " + ", ".join(FAULT_CLASSES),
                          "unknown class")
    data = dict(_table(value, path, where))
    for key in data:
        if key not in CLASS_FIELDS[name]:
            raise ConfigError(path, f"{where}.{key}", f"a field of class {name}: one of "
                              + ", ".join(sorted(CLASS_FIELDS[name])), "unknown field")
    fc = load_dataclass(FaultClass, {"name": name, **data}, path, prefix=where)
    if fc.weight < 0.0:
        raise ConfigError(path, f"{where}.weight", "a weight >= 0", fc.weight)
    for s in fc.signals:
        if s not in SIGNALS:
            raise ConfigError(path, f"{where}.signals", "signals from " + ", ".join(SIGNALS), s)
    if not fc.signals:
        raise ConfigError(path, f"{where}.signals", "at least one signal", [])
    if name == "two_signals" and len(fc.signals) < 2:
        raise ConfigError(path, f"{where}.signals", "at least two signals", list(fc.signals))
    for k in fc.kinds:
        if k not in SENSOR_FAULT_KINDS:
            raise ConfigError(path, f"{where}.kinds", "kinds from " + ", ".join(SENSOR_FAULT_KINDS),
                              k)
    for p in fc.params:
        if p not in HEALTH_PARAMS:
            raise ConfigError(path, f"{where}.params", "parameters from "
                              + ", ".join(HEALTH_PARAMS), p)
    for k in fc.component_kinds:
        if k not in COMPONENT_KINDS:
            raise ConfigError(path, f"{where}.component_kinds",
                              "kinds from " + ", ".join(COMPONENT_KINDS), k)
    for k in fc.actuator_kinds:
        if k not in ACTUATOR_KINDS:
            raise ConfigError(path, f"{where}.actuator_kinds",
                              "kinds from " + ", ".join(ACTUATOR_KINDS), k)
    if not fc.actuator_kinds:
        raise ConfigError(path, f"{where}.actuator_kinds", "at least one kind", [])
    for fld, lo, hi in (("sluggish_factor", 1.0001, 100.0), ("flow_factor", 0.0001, 0.9999),
                        ("lvdt_bias_pct", 0.0, 100.0), ("lvdt_drift_pct_s", 0.0, 100.0)):
        _range(getattr(fc, fld), path, f"{where}.{fld}", lo=lo, hi=hi)
    for fld, lo, hi in (("noise_factor", 1.0, 1e3), ("load_move_frac", 0.0, LOAD_FRAC_MAX),
                        ("load_delay_s", 0.0, 1e6), ("loss_pct", 0.0, 50.0),
                        ("deterioration_s", 0.0, 1e6)):
        _range(getattr(fc, fld), path, f"{where}.{fld}", lo=lo, hi=hi)
    if name in COMMON and any(k not in SIZED for k in fc.kinds):
        raise ConfigError(path, f"{where}.kinds", "offset kinds from " + ", ".join(SIZED),
                          list(fc.kinds))
    sized = name in SIZED or (name in (*MULTI, *COMMON, "component_sensor")
                              and any(k in SIZED for k in fc.kinds))
    given = [f for f in ("size_pct", "size_tau", "sizes_sigma") if getattr(fc, f) is not None]
    if len(given) > 1:
        raise ConfigError(path, f"{where}.{given[1]}",
                          "one of size_pct, size_tau or sizes_sigma", " and ".join(given))
    if sized and not given:
        raise ConfigError(path, f"{where}.size_pct",
                          "a size range (size_pct or size_tau) or sizes_sigma", "missing")
    if fc.sizes_sigma is not None and not (
            fc.sizes_sigma and all(math.isfinite(x) and x > 0.0 for x in fc.sizes_sigma)):
        raise ConfigError(path, f"{where}.sizes_sigma", "a list of sizes > 0 (sigma)",
                          list(fc.sizes_sigma))
    for fld in ("size_pct", "size_tau"):
        if getattr(fc, fld) is not None:
            _range(getattr(fc, fld), path, f"{where}.{fld}", lo=0.0)
    return fc


def _check(spec: CampaignSpec, path: str) -> None:
    if not spec.name:
        raise ConfigError(path, "name", "a non-empty string", spec.name)
    if spec.n_cases < 1:
        raise ConfigError(path, "n_cases", "an integer >= 1", spec.n_cases)
    if spec.seed < 0:
        raise ConfigError(path, "seed", "an integer >= 0", spec.seed)
    if not spec.duration_s > 0.0:
        raise ConfigError(path, "duration_s", "a duration > 0 s", spec.duration_s)
    if not 1.0 <= spec.frame_rate_hz <= 10_000.0:
        raise ConfigError(path, "frame_rate_hz", "a frame rate in [1, 10000] Hz",
                          spec.frame_rate_hz)
    a = spec.ambient
    _range(a.t0_k, path, "ambient.t0_k", lo=220.0, hi=340.0)
    _range(a.p0_kpa, path, "ambient.p0_kpa", lo=40.0, hi=110.0)
    if not 0.0 <= a.change_prob <= 1.0:
        raise ConfigError(path, "ambient.change_prob", "a probability in [0, 1]", a.change_prob)
    _range(a.change_t0_k, path, "ambient.change_t0_k", lo=-100.0, hi=100.0)
    _range(a.change_p0_kpa, path, "ambient.change_p0_kpa", lo=-70.0, hi=70.0)
    _range(a.change_ramp_s, path, "ambient.change_ramp_s", lo=0.0)
    ld = spec.load
    if not 0.0 <= ld.min_frac <= ld.max_frac <= LOAD_FRAC_MAX:
        raise ConfigError(path, "load.max_frac",
                          f"0 <= min_frac <= max_frac <= {LOAD_FRAC_MAX}", ld.max_frac)
    _range(ld.initial_frac, path, "load.initial_frac", lo=ld.min_frac, hi=ld.max_frac)
    for fld in ("steps", "ramps"):
        _range(getattr(ld, fld), path, f"load.{fld}", lo=0.0, hi=100.0)
    _range(ld.step_frac, path, "load.step_frac", lo=0.0, hi=LOAD_FRAC_MAX)
    _range(ld.ramp_s, path, "load.ramp_s", lo=0.0)
    if not (ld.spacing_s >= 0.0 and ld.start_s >= 0.0):
        raise ConfigError(path, "load.spacing_s", "spacing_s and start_s >= 0 s", ld.spacing_s)
    tm = spec.timing
    _range(tm.start_s, path, "timing.start_s", lo=0.0, hi=spec.duration_s)
    _range(tm.second_delay_s, path, "timing.second_delay_s", lo=0.0)
    if not tm.drift_ramp_s > 0.0:
        raise ConfigError(path, "timing.drift_ramp_s", "a time > 0 s", tm.drift_ramp_s)
    for fld in ("band_edges_tau", "band_edges_sigma"):
        edges = list(getattr(tm, fld))
        if not edges or edges != sorted(edges) or edges[0] <= 0.0:
            raise ConfigError(path, f"timing.{fld}", "rising numbers > 0", edges)
    if not spec.classes or not sum(c.weight for c in spec.classes) > 0.0:
        raise ConfigError(path, "faults", "at least one fault class with weight > 0",
                          [c.name for c in spec.classes])
