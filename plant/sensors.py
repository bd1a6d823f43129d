"""Engine instrumentation on two hardware channels (seed 1, eqs. 29-32).

Every reading is ``Z_m = g(Z, u) + v`` (eq. 29): a systematic part ``g`` (lag, dead time,
bias, scale, temperature coupling) plus zero-mean white Gaussian noise ``v`` added at the
sensor output, so the reading's standard deviation about its clean value is the configured
sigma. Models, by kind:

- ``speed`` probe: first-order lag with dead time, ``G(s) = e^{-s C_D} / (1 + s C_L)``
  (eq. 30), plus noise.
- ``thermocouple``: lag + bias + white noise, ``T_m = T + b + v`` (eq. 31, ``T`` lagged). The
  exhaust rake averages ``elements`` thermocouples, each with its own noise of sigma
  ``sigma``; the averaged reading's sigma is ``sigma / sqrt(elements)``.
- ``pressure`` transducer: lag + bias + scale with temperature coupling + noise,
  ``P_m = P (1 + s + k (T - T_ref)) + b + v`` (eq. 32), ``T`` the lagged true value of
  ``temp_signal``.
- ``flow`` meter (fuel) and ``plain`` (ambient, electrical power): lag + noise.

Lags are discretised exactly for an input sampled at the frame, ``y_k = a y_{k-1} +
(1 - a) u_k`` with ``a = exp(-dt / C_L)``. Dead time is quantised to whole frames
(``round(C_D / dt)``).

Default parameters (per channel; sigmas are about 0.05-0.2 % of the full-load value of a
10-25 MW twin-shaft engine, lags from public engine models):

======  ============  =======  ========  ====================================  ==============
signal  kind          lag [s]  dead [s]  sigma (per channel, at the output)    note
======  ============  =======  ========  ====================================  ==============
ngg     speed         0.02     0.01      5 rpm (~0.05 % of ~10 000 rpm)
npt     speed         0.02     0.01      3 rpm (~0.05 % of ~6 000 rpm)
p3      pressure      0.04     0         1500 Pa (~0.1 % of ~1.5 MPa)          k = 5e-6 /K
t3      thermocouple  0.7      0         0.7 K (~0.1 % of ~700 K)
texh    thermocouple  0.7      0         1.5 K per element, 6 elements ->      rake average
                                         0.61 K (~0.08 % of ~760 K)
wf      flow          0.05     0         0.001 kg/s (~0.1 % of ~1.1 kg/s)
t0      plain         0.7      0         0.2 K                                 non-redundant
p0      pressure      0.04     0         50 Pa                                 non-redundant
pe      plain         0.02     0         20 kW (0.1 % of 20 MW)                non-redundant
======  ============  =======  ========  ====================================  ==============

The non-redundant ``t0``, ``p0`` and ``pe`` come from one instrument each: both channel frames
carry the same reading. Readings of the six redundant signals saturate one sensor span outside
their calibrated range (the transducer's electrical limit), so no fault, however large, puts
an implausible number on the bus.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from operator import add, mul
from types import MappingProxyType
from typing import Any, Literal

import numpy as np

from bus.config import load_dataclass
from bus.errors import ConfigError
from bus.signals import SIGNAL_SPECS, SIGNALS

SensorKind = Literal["speed", "thermocouple", "pressure", "flow", "plain"]

NON_REDUNDANT: tuple[str, ...] = ("t0", "p0", "pe")
MEASURED: tuple[str, ...] = (*SIGNALS, *NON_REDUNDANT)
"""Every sensor slot, in array order: the six redundant signals, then ``t0``, ``p0``, ``pe``."""
SLOT: dict[str, int] = {name: i for i, name in enumerate(MEASURED)}


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorSpec:
    """One instrument (the same on both channels; the noise of each channel is independent)."""

    kind: SensorKind
    lag_s: float  # first-order lag time constant C_L [s]; 0 = none
    sigma: float  # per-element noise standard deviation [signal units]
    dead_s: float = 0.0  # dead time C_D [s], quantised to whole frames
    elements: int = 1  # thermocouples averaged in a rake
    bias: tuple[float, float] = (0.0, 0.0)  # calibration bias b per channel [signal units]
    scale: float = 0.0  # calibration scale error s (fraction)
    temp_coeff_per_k: float = 0.0  # pressure: temperature coupling k [1/K]
    temp_ref_k: float = 600.0  # pressure: temperature at which the coupling is zero [K]
    temp_signal: str = ""  # pressure: which true temperature the transducer sees

    @property
    def sigma_out(self) -> float:
        """Standard deviation of the reading (the rake average for several elements)."""
        return self.sigma / math.sqrt(self.elements)


DEFAULT_SPECS: Mapping[str, SensorSpec] = MappingProxyType({
    "ngg": SensorSpec(kind="speed", lag_s=0.02, dead_s=0.01, sigma=5.0),
    "npt": SensorSpec(kind="speed", lag_s=0.02, dead_s=0.01, sigma=3.0),
    "p3": SensorSpec(kind="pressure", lag_s=0.04, sigma=1500.0, temp_coeff_per_k=5e-6,
                     temp_signal="t3"),
    "t3": SensorSpec(kind="thermocouple", lag_s=0.7, sigma=0.7),
    "texh": SensorSpec(kind="thermocouple", lag_s=0.7, sigma=1.5, elements=6),
    "wf": SensorSpec(kind="flow", lag_s=0.05, sigma=0.001),
    "t0": SensorSpec(kind="plain", lag_s=0.7, sigma=0.2),
    "p0": SensorSpec(kind="pressure", lag_s=0.04, sigma=50.0),
    "pe": SensorSpec(kind="plain", lag_s=0.02, sigma=20_000.0),
})
"""Default instrument of every measured signal (the table of the module docstring)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorConfig:
    """Instrumentation of both channels; see the module docstring for the defaults' origin."""

    ngg: SensorSpec = field(default=DEFAULT_SPECS["ngg"])
    npt: SensorSpec = field(default=DEFAULT_SPECS["npt"])
    p3: SensorSpec = field(default=DEFAULT_SPECS["p3"])
    t3: SensorSpec = field(default=DEFAULT_SPECS["t3"])
    texh: SensorSpec = field(default=DEFAULT_SPECS["texh"])
    wf: SensorSpec = field(default=DEFAULT_SPECS["wf"])
    t0: SensorSpec = field(default=DEFAULT_SPECS["t0"])
    p0: SensorSpec = field(default=DEFAULT_SPECS["p0"])
    pe: SensorSpec = field(default=DEFAULT_SPECS["pe"])

    def spec(self, signal: str) -> SensorSpec:
        return getattr(self, signal)

    def sigma(self, signal: str) -> float:
        """Per-channel noise standard deviation of ``signal``'s reading [signal units]."""
        return self.spec(signal).sigma_out

    def sigmas(self) -> dict[str, float]:
        """:meth:`sigma` of every measured signal."""
        return {s: self.sigma(s) for s in MEASURED}


def load_sensor_config(
    table: Mapping[str, Any], path: str, prefix: str = "sensors"
) -> SensorConfig:
    """Build a :class:`SensorConfig` from a TOML table whose sub-tables override the defaults.

    ``[sensors.texh] lag_s = 1.0`` changes only the exhaust thermocouple lag.
    """
    if not isinstance(table, Mapping):
        raise ConfigError(path, prefix, "a table of per-signal sensor settings", table)
    default = SensorConfig()
    changes: dict[str, SensorSpec] = {}
    for name, sub in table.items():
        where = f"{prefix}.{name}"
        if name not in MEASURED:
            raise ConfigError(path, where, "one of " + ", ".join(MEASURED), "unknown signal")
        if not isinstance(sub, Mapping):
            raise ConfigError(path, where, "a table (sensor settings)", sub)
        base = {f.name: getattr(default.spec(name), f.name)
                for f in dataclasses.fields(SensorSpec)}
        spec = load_dataclass(SensorSpec, {**base, **sub}, path, prefix=where)
        _check_spec(spec, path, where)
        changes[name] = spec
    return dataclasses.replace(default, **changes)


def _check_spec(s: SensorSpec, path: str, where: str) -> None:
    if s.lag_s < 0.0:
        raise ConfigError(path, f"{where}.lag_s", "a time constant >= 0 s", s.lag_s)
    if s.dead_s < 0.0:
        raise ConfigError(path, f"{where}.dead_s", "a dead time >= 0 s", s.dead_s)
    if s.sigma < 0.0:
        raise ConfigError(path, f"{where}.sigma", "a standard deviation >= 0", s.sigma)
    if s.elements < 1:
        raise ConfigError(path, f"{where}.elements", "an integer >= 1", s.elements)
    if len(s.bias) != 2:
        raise ConfigError(path, f"{where}.bias", "two numbers (channel 1, channel 2)", s.bias)
    if s.temp_signal and s.temp_signal not in MEASURED:
        raise ConfigError(path, f"{where}.temp_signal", "one of " + ", ".join(MEASURED),
                          s.temp_signal)


def channel_generators(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """One independent generator per hardware channel, derived from the scenario seed."""
    ss1, ss2 = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(ss1), np.random.default_rng(ss2)


SATURATION_SPANS = 1.0
"""Readings of the six redundant signals saturate this many sensor spans (``range_max -
range_min`` of ``bus.signals.SIGNAL_SPECS``) outside the calibrated range."""

NOISE_BLOCK_FRAMES = 256
"""Frames of noise drawn per generator call (same seed, same stream: runs stay bit-exact)."""


class SensorBank:
    """Both channels' instruments; :meth:`sample` turns true values into two readings per frame.

    State: the dead-time ring buffer and the lag outputs (shared by the channels, whose lags
    see the same true input), plus one noise generator per channel. The per-frame path is
    plain Python on lists of nine floats (numpy's per-call overhead dominates at this size);
    the noise is drawn with numpy in blocks of :data:`NOISE_BLOCK_FRAMES` frames.
    """

    def __init__(self, config: SensorConfig, dt_s: float, seed: int) -> None:
        self.config = config
        self.dt_s = dt_s
        specs = [config.spec(s) for s in MEASURED]
        n = self.n = len(specs)
        self._a = [math.exp(-dt_s / s.lag_s) if s.lag_s > 0.0 else 0.0 for s in specs]
        self._b = [1.0 - a for a in self._a]
        self._delay = [round(s.dead_s / dt_s) for s in specs]
        self._depth = max(self._delay) + 1
        self._slots = range(n)
        self._bias = [[s.bias[c] for s in specs] for c in (0, 1)]
        self._gain = [1.0 + s.scale for s in specs]
        spans = [SIGNAL_SPECS[s] for s in SIGNALS]
        self._sat_lo = [p.range_min - SATURATION_SPANS * (p.range_max - p.range_min) for p in spans]
        self._sat_hi = [p.range_max + SATURATION_SPANS * (p.range_max - p.range_min) for p in spans]
        self._unit_gain = all(g == 1.0 for g in self._gain)
        self._no_bias = all(b == 0.0 for row in self._bias for b in row)
        self._plain = self._unit_gain and self._no_bias
        # Pressure transducers: (slot, temperature slot, k, T_ref) of eq. 32's coupling.
        self._temp = [(i, SLOT[s.temp_signal], s.temp_coeff_per_k, s.temp_ref_k)
                      for i, s in enumerate(specs) if s.temp_signal and s.temp_coeff_per_k]
        # Noise: one standard-normal number per element; W maps elements to slots so that a
        # rake slot gets the mean of its elements' noises (each of sigma ``s.sigma``).
        n_elem = sum(s.elements for s in specs)
        w = np.zeros((n_elem, n))
        e = 0
        for i, s in enumerate(specs):
            for _ in range(s.elements):
                w[e, i] = s.sigma / s.elements
                e += 1
        self._w = w
        self._n_elem = n_elem
        self.sigma_out = [s.sigma_out for s in specs]
        self._rng = channel_generators(seed)
        self._noise: list[list[list[float]]] = [[], []]
        self._noise_i = NOISE_BLOCK_FRAMES
        self._buf = [[0.0] * n for _ in range(self._depth)]
        self._ptr = 0
        self._y = [0.0] * n
        self._last: list[list[float]] = [[0.0] * n, [0.0] * n]

    def reset(self, true: Sequence[float]) -> None:
        """Start in steady state at the true values (frame 0 = trimmed engine)."""
        self._buf = [[float(v) for v in true] for _ in range(self._depth)]
        self._y = [float(v) for v in true]
        self._ptr = 0

    @property
    def last(self) -> list[list[float]]:
        """The readings of the latest frame, [channel 1 list, channel 2 list]; do not modify."""
        return self._last

    def clean(self, true: Sequence[float]) -> list[float]:
        """Advance dead time and lags by one frame; the noise-free, fault-free lagged values."""
        depth = self._depth
        if depth > 1:
            self._ptr = ptr = (self._ptr + 1) % depth
            self._buf[ptr] = list(true)
            buf = self._buf
            delayed = [buf[(ptr - d) % depth][i] for i, d in enumerate(self._delay)]
        else:
            delayed = true
        a, b, y = self._a, self._b, self._y
        self._y = [a[i] * y[i] + b[i] * delayed[i] for i in self._slots]
        return self._y

    def noise(self) -> tuple[list[float], list[float]]:
        """This frame's output noise of channel 1 and channel 2 (per slot)."""
        i = self._noise_i
        if i >= NOISE_BLOCK_FRAMES:
            for c in (0, 1):
                z = self._rng[c].standard_normal((NOISE_BLOCK_FRAMES, self._n_elem))
                self._noise[c] = (z @ self._w).tolist()
            i = 0
        self._noise_i = i + 1
        return self._noise[0][i], self._noise[1][i]

    def sample(self, true: Sequence[float], effects: Any = None,
               advance: bool = True) -> list[list[float]]:
        """Readings of both channels for one frame, [channel 1, channel 2], from true values.

        ``effects`` is a :class:`plant.faults.FaultEffects` (or None for no fault).
        ``advance=False`` samples the current lag state without stepping it (frame 0).
        """
        y = self.clean(true) if advance else self._y
        # Fewest passes over the lists: this is the plant's per-frame hot path.
        base = y if self._unit_gain else list(map(mul, self._gain, y))
        if self._temp:
            base = list(base)
            for i, j, k, t_ref in self._temp:
                base[i] += y[i] * k * (y[j] - t_ref)
        v1, v2 = self.noise()
        b1, b2 = self._bias
        if effects is None and self._no_bias:
            out1 = list(map(add, base, v1))
            out2 = list(map(add, base, v2))
        elif effects is None:
            out1 = list(map(add, map(add, base, b1), v1))  # (x + b) + v
            out2 = list(map(add, map(add, base, b2), v2))
        else:
            rows = []
            for c, bias, v in ((0, b1, v1), (1, b2, v2)):
                s, a, f = effects.scale[c], effects.add[c], effects.noise_factor[c]
                row = [base[i] * (1.0 + s[i]) + bias[i] + a[i] + v[i] * f[i]
                       for i in self._slots]
                for j, val in effects.override[c].items():
                    row[j] = val
                rows.append(row)
            out1, out2 = rows
        if effects is not None or not self._plain:
            # A transducer's output saturates at its electrical limits (SATURATION_SPANS
            # beyond the calibrated range), whatever the fault or calibration error. (Noise
            # alone cannot get there: nothing to check on a plain frame.)
            lo, hi = self._sat_lo, self._sat_hi
            for row in (out1, out2):
                for i in range(len(lo)):
                    v = row[i]
                    if not lo[i] <= v <= hi[i]:
                        row[i] = lo[i] if v < lo[i] or v != v else hi[i]
        # Non-redundant instruments: one reading, shown on both channels.
        nr = len(SIGNALS)
        out2[nr:] = out1[nr:]
        self._last = [out1, out2]
        return self._last
