"""Configuration of the virtual sensor (RTM + Kalman tuner), loadable from TOML.

``[virtual_sensor]`` in a scenario file maps onto :class:`VirtualConfig` through
:func:`load_virtual_config`. Per-signal tables are keyed by :data:`bus.signals.SIGNALS`.
Defaults are documented field by field; docs/virtual_sensor.md explains the choices.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from bus.config import load_dataclass
from bus.errors import ConfigError
from bus.signals import HEALTH_PARAMS, SIGNALS

TUNED_SIGNALS: tuple[str, ...] = ("ngg", "npt", "p3", "t3", "texh")
"""Signals whose innovations drive the tuner; ``wf`` is an input of the RTM, not an output."""


@dataclass(frozen=True, slots=True, kw_only=True)
class VirtualConfig:
    """Settings of :class:`virtual_sensor.node.VirtualSensor`.

    Sensor lags, dead times and noise defaults equal the plant's instrumentation defaults
    (``plant.sensors.SensorConfig``), so virtual values compare with measurements.
    """

    frame_rate_hz: float = 100.0
    """Frame rate [Hz]; the RTM steps once per frame."""
    lag_s: dict[str, float] = field(default_factory=lambda: dict(
        ngg=0.02, npt=0.02, p3=0.04, t3=0.7, texh=0.7, wf=0.05))
    """First-order sensor lag per signal [s] applied to the virtual values (seed 1, eq. 30)."""
    dead_s: dict[str, float] = field(default_factory=lambda: dict(
        ngg=0.01, npt=0.01, p3=0.0, t3=0.0, texh=0.0, wf=0.0))
    """Sensor dead time per signal [s], quantised to whole frames."""
    p3_temp_coeff_per_k: float = 5e-6
    """CDP transducer temperature coupling k of seed 1 eq. 32, ``P_m = P (1 + k (T3 - T_ref))``
    with the lagged T3 (a datasheet characteristic, unlike the unknown calibration bias)."""
    p3_temp_ref_k: float = 600.0
    """Temperature at which the CDP coupling is zero [K]."""
    pe_lag_s: float = 0.02
    """Lag of the electrical-power transducer [s]; the RTM inverts it (exact discrete
    inverse of the first-order lag) so a block load step reaches the RTM's shaft on time."""
    sigma: dict[str, float] = field(default_factory=lambda: dict(
        ngg=5.0, npt=3.0, p3=1500.0, t3=0.7, texh=0.6124, wf=0.001))
    """Per-channel measurement noise standard deviation [signal units]."""
    model_sigma: dict[str, float] = field(default_factory=lambda: dict(
        ngg=3.0, npt=2.0, p3=1000.0, t3=0.4, texh=0.5, wf=0.001))
    """Standard deviation of the RTM's own error (map and loss mismatch, linearisation) per
    signal [signal units]; added to the noise in the tuner's R."""
    tuner_divider: int = 10
    """The tuner updates every this many frames on the mean innovation of the block."""
    p0_std: dict[str, float] = field(default_factory=lambda: dict(
        comp_eff=0.03, comp_flow=0.03, ct_eff=0.03, ct_flow=0.03, comb_eff=0.001, pt_eff=0.03))
    """Prior standard deviation per health parameter [multiplier]. Combustion efficiency is
    held tight: its signature is the one direction the five measurements cannot separate
    (docs/virtual_sensor.md, observability), and it is the parameter that degrades least."""
    q_std: dict[str, float] = field(default_factory=lambda: dict(
        comp_eff=3e-5, comp_flow=3e-5, ct_eff=3e-5, ct_flow=3e-5, comb_eff=1.5e-6,
        pt_eff=3e-5))
    """Process noise per tuner update per health parameter [multiplier] (random walk) once
    tracking: slow enough that a drifting sensor shows in its residual before the tuner has
    explained it away (docs/virtual_sensor.md, "Tuning")."""
    acquire_s: float = 25.0
    """Acquisition phase after start-up [s]: the process noise is ``acquire_q_factor`` times
    larger, so an engine that is far from nominal is acquired quickly."""
    acquire_q_factor: float = 7.0
    """Process-noise standard-deviation multiplier during acquisition."""
    rollback_s: float = 15.0
    """When compensation starts for a parameter (its factor leaves 1), the parameter is reset
    to its value this long ago [s]: a soft fault is confirmed only after the tuner has begun
    to explain it away, and this undoes that ("initial PT efficiency underestimation is
    corrected once the sensor soft failure is detected", seed 1). 0 = no roll-back."""
    health_bounds: tuple[float, float] = (0.85, 1.10)
    """Tuned multipliers are clipped to this range."""
    gate: float = 15.0
    """Innovations beyond this many predicted standard deviations are rejected (counted)."""
    h_refresh_s: float = 30.0
    """The sensitivity matrix H is recomputed at least this often [s] ..."""
    h_refresh_load_frac: float = 0.05
    """... and whenever the load moved by more than this fraction of rated power."""
    fd_step: float = 0.002
    """Finite-difference step for H and the state correction [multiplier]."""
    transient_ngg_rpm_per_s: float = 50.0
    """Above this RTM gas-generator acceleration the tuner's R grows with its square (the
    quasi-steady H does not describe transients)."""
    informs: dict[str, tuple[str, ...]] | None = None
    """Which health parameters each signal informs (eqs. 20–27); None = generated from the
    model at the design point (:func:`virtual_sensor.observability.informs_table`)."""

    def __post_init__(self) -> None:
        _check(self.frame_rate_hz > 0.0 and math.isfinite(self.frame_rate_hz),
               "frame_rate_hz", "a positive frame rate [Hz]", self.frame_rate_hz)
        for name in ("lag_s", "dead_s", "sigma", "model_sigma"):
            table = getattr(self, name)
            missing = [s for s in SIGNALS if s not in table]
            _check(not missing, name, "a value for every signal " + ", ".join(SIGNALS),
                   f"missing {missing}")
            unknown = [s for s in table if s not in SIGNALS]
            _check(not unknown, name, "only signals " + ", ".join(SIGNALS),
                   f"unknown {unknown}")
            for s, v in table.items():
                _check(math.isfinite(v) and v >= 0.0, f"{name}.{s}", "a finite value >= 0", v)
        for s in SIGNALS:
            _check(self.sigma[s] > 0.0, f"sigma.{s}", "a standard deviation > 0",
                   self.sigma[s])
        for name in ("p0_std", "q_std"):
            table = getattr(self, name)
            missing = [p for p in HEALTH_PARAMS if p not in table]
            _check(not missing, name, "a value for every health parameter", f"missing {missing}")
            unknown = [p for p in table if p not in HEALTH_PARAMS]
            _check(not unknown, name, "only " + ", ".join(HEALTH_PARAMS), f"unknown {unknown}")
            for p, v in table.items():
                _check(math.isfinite(v) and 0.0 < v < 0.5, f"{name}.{p}",
                       "a standard deviation in (0, 0.5)", v)
        _check(math.isfinite(self.pe_lag_s) and self.pe_lag_s >= 0.0, "pe_lag_s",
               "a time constant >= 0 s", self.pe_lag_s)
        _check(self.tuner_divider >= 1, "tuner_divider", "an integer >= 1", self.tuner_divider)
        lo, hi = self.health_bounds
        _check(0.3 <= lo < 1.0 < hi <= 1.5, "health_bounds",
               "(low, high) with 0.3 <= low < 1 < high <= 1.5", self.health_bounds)
        _check(math.isfinite(self.acquire_s) and self.acquire_s >= 0.0, "acquire_s",
               "a duration >= 0 s", self.acquire_s)
        _check(math.isfinite(self.acquire_q_factor) and self.acquire_q_factor >= 1.0,
               "acquire_q_factor", "a factor >= 1", self.acquire_q_factor)
        _check(math.isfinite(self.rollback_s) and self.rollback_s >= 0.0, "rollback_s",
               "a duration >= 0 s", self.rollback_s)
        _check(self.gate > 0.0, "gate", "a positive number", self.gate)
        _check(self.h_refresh_s > 0.0, "h_refresh_s", "a positive time [s]", self.h_refresh_s)
        _check(self.h_refresh_load_frac > 0.0, "h_refresh_load_frac", "a positive fraction",
               self.h_refresh_load_frac)
        _check(0.0 < self.fd_step <= 0.05, "fd_step", "a step in (0, 0.05]", self.fd_step)
        _check(self.transient_ngg_rpm_per_s > 0.0, "transient_ngg_rpm_per_s",
               "a positive rate", self.transient_ngg_rpm_per_s)
        if self.informs is not None:
            for s, params in self.informs.items():
                _check(s in TUNED_SIGNALS, f"informs.{s}", "one of " + ", ".join(TUNED_SIGNALS),
                       s)
                bad = [p for p in params if p not in HEALTH_PARAMS]
                _check(not bad, f"informs.{s}", "health parameters " + ", ".join(HEALTH_PARAMS),
                       bad)

    @property
    def dt_s(self) -> float:
        return 1.0 / self.frame_rate_hz


def _check(ok: bool, name: str, expected: str, got: object) -> None:
    if not ok:
        raise ValueError(f"VirtualConfig.{name}: expected {expected}, got {got!r}")


def load_virtual_config(table: Mapping[str, Any], path: str,
                        prefix: str = "virtual_sensor") -> VirtualConfig:
    """Build a :class:`VirtualConfig` from a TOML table; per-signal and per-parameter tables
    override only the entries they name (``[virtual_sensor.sigma] texh = 0.8``)."""
    if not isinstance(table, Mapping):
        raise ConfigError(path, prefix, "a table of virtual-sensor settings", table)
    default = VirtualConfig()
    merged: dict[str, Any] = dict(table)
    for name in ("lag_s", "dead_s", "sigma", "model_sigma", "p0_std", "q_std"):
        if name in merged:
            if not isinstance(merged[name], Mapping):
                raise ConfigError(path, f"{prefix}.{name}", "a table", merged[name])
            merged[name] = {**getattr(default, name), **merged[name]}
    try:
        return load_dataclass(VirtualConfig, merged, path, prefix=prefix)
    except ValueError as exc:  # pragma: no cover - load_dataclass wraps these already
        raise ConfigError(path, prefix, str(exc)) from None
