"""Lane configuration: gains, limits, schedules and frame rate, for both setting sets.

Defaults are consistent with the engine design point of ``plant.engine`` (``EngineParams()``);
``docs/control.md`` tabulates them with the reason for each number, and the lane tests check
them against the engine's steady operating line. Gains are per unit: fuel in fractions of
full-load fuel flow, speeds in fractions of their reference, so ``kp = 20`` means a 1 % speed
error asks for 20 % of full-load fuel.

Load from TOML with :func:`load_lane_config` (a ``[lane]`` table, or the whole file); every
field is optional and falls back to the default below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

from bus.config import load_dataclass, read_toml
from bus.signals import HEALTH_PARAMS, LANES, MODES


@dataclass(frozen=True, slots=True, kw_only=True)
class LaneSettings:
    """One setting set (normal or conservative): loop gains, limits, schedule margins.

    Loops are PI in velocity form; ``*_kp`` is per-unit fuel per per-unit error, ``*_ki`` the
    same per second. Limiter loops compete only within ``*_band`` (per unit) of their limit.
    """

    gov_kp: float = 40.0
    """Speed governor proportional gain [pu fuel / pu Npt]. With ``gov_ki`` and the Npt
    filter, chosen for damping at full load, where the loop gain is highest: after a 2 %
    load step a fuel swing decays to about 0.2 of itself per cycle (0.7 with 50 / 30 and a
    0.1 s filter, which rang for 15 s on probe noise)."""
    gov_ki: float = 20.0
    """Speed governor integral gain [pu fuel / (pu Npt s)]."""
    ngg_max_rpm: float = 11_650.0
    """Gas-generator speed limit [rpm]."""
    ngg_kp: float = 3.0
    ngg_ki: float = 4.0
    ngg_band: float = 0.02
    p3_max_pa: float = 1.85e6
    """Compressor delivery pressure (CDP) limit [Pa, absolute]."""
    p3_kp: float = 3.0
    p3_ki: float = 4.0
    p3_band: float = 0.03
    texh_max_k: float = 840.0
    """Exhaust temperature limit, on the measured (lagged) thermocouple rake [K]."""
    texh_kp: float = 2.0
    texh_ki: float = 3.0
    texh_band: float = 0.03
    accel_margin: float = 0.50
    """Acceleration schedule = (1 + margin) x steady-line Wf/P3 (surge/over-temperature side)."""
    decel_margin: float = 0.60
    """Deceleration schedule = (1 - margin) x steady-line Wf/P3, floored at the LBO line."""

    def __post_init__(self) -> None:
        for name in ("gov_kp", "ngg_kp", "p3_kp", "texh_kp", "gov_ki", "ngg_ki", "p3_ki",
                     "texh_ki"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        for name in ("ngg_ki", "p3_ki", "texh_ki"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0 (a limiter loop needs integral action)")
        for name in ("ngg_max_rpm", "p3_max_pa", "texh_max_k"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        for name in ("ngg_band", "p3_band", "texh_band"):
            v = getattr(self, name)
            if not (0.0 < v <= 1.0):
                raise ValueError(f"{name} must be in (0, 1], got {v!r}")
        if not (0.0 <= self.accel_margin <= 2.0):
            raise ValueError(f"accel_margin must be in [0, 2], got {self.accel_margin!r}")
        if not (0.0 <= self.decel_margin < 1.0):
            raise ValueError(f"decel_margin must be in [0, 1), got {self.decel_margin!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class ConservativeSettings(LaneSettings):
    """The conservative set (seed 1, Fig. 4-5): response traded for margin. Lower gains, lower
    limits, a reduced acceleration schedule; the same flame-out protection. A partial TOML
    table changes only the fields it names, the rest keep these defaults."""

    gov_kp: float = 35.0
    gov_ki: float = 15.0
    ngg_max_rpm: float = 11_450.0
    ngg_kp: float = 2.0
    ngg_ki: float = 3.0
    p3_max_pa: float = 1.76e6
    p3_kp: float = 2.0
    p3_ki: float = 3.0
    texh_max_k: float = 815.0
    texh_kp: float = 1.5
    texh_ki: float = 2.0
    accel_margin: float = 0.25
    decel_margin: float = 0.60


@dataclass(frozen=True, slots=True, kw_only=True)
class SurgeHealth:
    """How the surge-margin ceiling falls with the engine's wear: per health parameter
    s = -d ln(ceiling) / d(loss), one row per ambient ``t0_k`` and one value per
    ``op_line_ngc_rpm`` breakpoint (``lanes.evaluation.surge_health_sensitivity``: 2 % loss of
    one parameter; cold days cost more). The lane takes s at its Ngc and T0 (linear in both,
    held at the ends) and scales the ceiling by ``exp(-sum_i s_i (1 - h_i))`` with the
    virtual sensor's estimated health, clamped to [``floor``, 1] (docs/control.md "Surge
    protection")."""

    t0_k: tuple[float, ...] = (240.0, 288.15, 320.0)
    comp_eff: tuple[tuple[float, ...], ...] = (
        (1.23, 1.23, 1.51, 1.74, 2.02, 2.22, 2.49, 2.61,
         2.79, 2.98, 3.1, 3.22, 3.4, 3.52, 3.69),
        (1.04, 1.04, 1.25, 1.42, 1.67, 1.85, 1.95, 2.06,
         2.23, 2.33, 2.44, 2.49, 2.59, 2.65, 2.75),
        (1.03, 1.03, 1.16, 1.25, 1.53, 1.71, 1.76, 1.88,
         2.0, 2.06, 2.12, 2.18, 2.3, 2.31, 2.43),
    )
    comp_flow: tuple[tuple[float, ...], ...] = (
        (0.19, 0.19, 0.26, 0.33, 0.37, 0.34, 0.32, 0.36,
         0.35, 0.39, 0.38, 0.37, 0.35, 0.4, 0.39),
        (0.19, 0.19, 0.27, 0.25, 0.3, 0.28, 0.33, 0.32,
         0.36, 0.35, 0.34, 0.33, 0.38, 0.32, 0.31),
        (0.19, 0.19, 0.18, 0.25, 0.3, 0.35, 0.33, 0.32,
         0.31, 0.3, 0.29, 0.28, 0.33, 0.27, 0.32),
    )
    ct_eff: tuple[tuple[float, ...], ...] = (
        (1.13, 1.13, 1.33, 1.57, 2.02, 2.29, 2.49, 2.68,
         2.92, 3.15, 3.33, 3.45, 3.61, 3.83, 4.0),
        (0.85, 0.85, 1.07, 1.25, 1.6, 1.78, 1.95, 2.06,
         2.23, 2.39, 2.5, 2.61, 2.71, 2.81, 2.92),
        (0.84, 0.84, 0.98, 1.08, 1.37, 1.57, 1.7, 1.82,
         1.94, 2.06, 2.12, 2.24, 2.3, 2.36, 2.48),
    )
    ct_flow: tuple[tuple[float, ...], ...] = (
        (4.69, 4.69, 4.88, 5.14, 5.42, 5.6, 5.82, 5.98,
         6.14, 6.33, 6.46, 6.61, 6.75, 6.9, 7.06),
        (4.39, 4.39, 4.71, 4.84, 5.04, 5.14, 5.29, 5.39,
         5.49, 5.62, 5.7, 5.79, 5.87, 5.97, 6.08),
        (4.37, 4.37, 4.51, 4.66, 4.81, 4.94, 5.05, 5.1,
         5.23, 5.31, 5.29, 5.39, 5.5, 5.56, 5.62),
    )
    comb_eff: tuple[tuple[float, ...], ...] = (
        (-0.92, -0.92, -0.96, -0.97, -0.95, -0.94, -0.95, -0.96,
         -0.92, -0.94, -0.9, -0.93, -0.9, -0.93, -0.9),
        (-1.02, -1.02, -0.96, -0.98, -0.96, -0.97, -0.98, -1.0,
         -0.96, -0.93, -0.95, -0.93, -0.91, -0.94, -0.92),
        (-1.01, -1.01, -0.96, -0.98, -0.97, -0.9, -0.99, -0.95,
         -0.91, -0.94, -0.97, -0.95, -0.92, -0.9, -0.89),
    )
    pt_eff: tuple[tuple[float, ...], ...] = ((0.0,) * 15,) * 3
    floor: float = 0.6
    """Lowest factor on the ceiling, whatever the estimate says (a wrong estimate cannot take
    the acceleration away)."""
    enabled: bool = True
    """``False``: the new engine's ceiling whatever the wear (as without an estimate)."""

    def __post_init__(self) -> None:
        t = self.t0_k
        if len(t) < 1 or any(not (b > a) for a, b in pairwise(t)):
            raise ValueError("surge_health.t0_k must be one or more strictly increasing "
                             "temperatures [K]")
        for name in HEALTH_PARAMS:
            rows = getattr(self, name)
            if len(rows) != len(t):
                raise ValueError(f"surge_health.{name} needs one row per t0_k ({len(t)})")
            if any(not (math.isfinite(x) and abs(x) <= 50.0) for r in rows for x in r):
                raise ValueError(f"surge_health.{name}: values must be finite, |s| <= 50")
        if not (0.0 < self.floor <= 1.0):
            raise ValueError(f"surge_health.floor must be in (0, 1], got {self.floor!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class LaneConfig:
    """Everything a lane needs; ``normal`` and ``conservative`` are the two setting sets."""

    frame_rate_hz: float = 100.0
    """Nominal frame rate; dt comes from frame times when they are plausible, else 1/rate."""
    npt_ref_rpm: float = 7_500.0
    """Power-turbine speed reference [rpm] (rated speed)."""
    npt_rated_rpm: float = 7_500.0
    """Rated power-turbine speed: the per-unit base of the governor [rpm]."""
    ngg_design_rpm: float = 11_200.0
    """Design gas-generator speed: the per-unit base of the Ngg loop [rpm]."""
    npt_filter_s: float = 0.05
    """Filter on the selected Npt reading [s] (probe noise against governor lag); every
    filter is two cascaded first-order stages of half this time constant."""
    ngg_filter_s: float = 0.05
    """Filter on the selected Ngg reading [s]."""
    p3_filter_s: float = 0.05
    """Filter on the selected P3 reading [s] (the decel schedule uses the unfiltered one)."""
    texh_filter_s: float = 0.1
    """Filter on the selected exhaust temperature [s] (small beside the 0.7 s thermocouple
    lag)."""
    droop: float = 0.0
    """Speed droop [pu speed per pu fuel between no-load and full-load fuel]; 0 = isochronous."""
    wf_full_load_kgps: float = 0.875
    """Full-load fuel flow: the per-unit base of every loop [kg/s]."""
    wf_no_load_kgps: float = 0.088
    """Fuel flow at rated speed and no load, the zero of the droop line [kg/s]."""
    wf_min_kgps: float = 0.04
    """Absolute fuel-flow floor [kg/s] (the decel schedule normally stays above it)."""
    wf_max_kgps: float = 1.25
    """Absolute fuel-flow ceiling [kg/s]."""
    op_line_ngc_rpm: tuple[float, ...] = (
        5_780.0, 6_540.0, 7_130.0, 7_740.0, 8_500.0, 9_040.0, 9_470.0, 9_840.0, 10_170.0,
        10_460.0, 10_720.0, 10_970.0, 11_200.0, 11_420.0, 11_620.0)
    """Steady operating line: corrected gas-generator speed breakpoints [rpm]."""
    op_line_wf_p3: tuple[float, ...] = (
        0.293, 0.306, 0.321, 0.341, 0.371, 0.396, 0.417, 0.436, 0.454, 0.470, 0.485, 0.499,
        0.513, 0.526, 0.539)
    """Steady operating line: Wf/P3 at each breakpoint [kg/s per MPa]."""
    lbo_wf_p3: tuple[float, ...] = (
        0.177, 0.177, 0.176, 0.173, 0.168, 0.165, 0.162, 0.159, 0.157, 0.155, 0.152, 0.146,
        0.131, 0.131, 0.131)
    """Lean blow-out line Wf/P3 [kg/s per MPa] at the ``op_line_ngc_rpm`` breakpoints, along
    a deceleration (``lanes.evaluation.lbo_line``); the decel schedule never goes below it."""
    lbo_margin: float = 0.10
    """Margin kept above the lean blow-out line by the decel schedule (fraction)."""
    sm_min_pct: float = 11.0
    """Compressor surge margin the acceleration protection holds [%] (TTECTrA's 11 %,
    docs/control.md "Surge protection"); ``surge_wf_p3`` is derived for it."""
    surge_wf_p3: tuple[float, ...] = (
        0.513, 0.535, 0.567, 0.607, 0.668, 0.716, 0.757, 0.793, 0.827, 0.856, 0.882, 0.906,
        0.930, 0.950, 0.970)
    """Surge-margin ceiling of the acceleration schedule, Wf/P3 [kg/s per MPa, corrected
    units] at the ``op_line_ngc_rpm`` breakpoints: the ratio unit at which an acceleration
    holds ``sm_min_pct`` (``lanes.evaluation.surge_limit_line``, ISO, new engine); scaled
    for the estimated wear by ``surge_health``."""
    surge_health: SurgeHealth = field(default_factory=SurgeHealth)
    """Margin kept above the lean blow-out line by the decel schedule (fraction)."""
    normal: LaneSettings = field(default_factory=LaneSettings)
    conservative: ConservativeSettings = field(default_factory=ConservativeSettings)
    transfer_rate_per_s: float = 0.4
    """Standby offer and take-over ramp [fraction of full-load fuel per second; 0.4 %/frame
    at 100 Hz]: a standby's command is its law's, limited to one frame of this ramp from the
    applied demand, so a switch at any moment steps the fuel by at most that much (the limit is
    0.5 %); what the new lane's law moved beyond it is taken out at this rate after the
    switch."""
    surge_protection: bool = True
    """Apply the acceleration schedule and its surge-margin ceiling. ``False`` removes both
    (the schedule alone already holds the margin on the seed-1 manoeuvre), so a run shows what
    the acceleration protection prevents (docs/control.md "Surge protection")."""
    mode_blend_s: float = 2.0
    """Time over which the schedules move to the other set's after a mode change [s]."""
    default_active: str = "A"
    """Active lane before the first assignment arrives."""
    max_other_age_frames: int = 2
    """The other channel's frame is used only if at most this many frames older than own."""
    max_virtual_age_frames: int = 3
    """The virtual estimate is used only if at most this many frames older than own."""
    supervisor_deadline_frames: int = 10
    """The supervisor is lost when its newest assignment is older than this many frames (or
    its liveliness token is gone): the lane holds the last assignment in conservative mode
    (``bus.supervision``)."""

    def __post_init__(self) -> None:
        for name in ("frame_rate_hz", "npt_ref_rpm", "npt_rated_rpm", "ngg_design_rpm",
                     "wf_full_load_kgps", "wf_max_kgps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        for name in ("npt_filter_s", "ngg_filter_s", "p3_filter_s", "texh_filter_s"):
            v = getattr(self, name)
            if not (0.0 <= v <= 2.0):
                raise ValueError(f"{name} must be in [0, 2] s, got {v!r}")
        if not (0.0 <= self.droop <= 0.2):
            raise ValueError(f"droop must be in [0, 0.2], got {self.droop!r}")
        if not (0.0 <= self.wf_min_kgps < self.wf_max_kgps):
            raise ValueError("need 0 <= wf_min_kgps < wf_max_kgps")
        if not (0.0 <= self.wf_no_load_kgps < self.wf_full_load_kgps):
            raise ValueError("need 0 <= wf_no_load_kgps < wf_full_load_kgps")
        if not (0.0 <= self.lbo_margin <= 1.0):
            raise ValueError(f"lbo_margin must be in [0, 1], got {self.lbo_margin!r}")
        if not (0.0 < self.transfer_rate_per_s <= 100.0):
            raise ValueError("transfer_rate_per_s must be in (0, 100] per s, got "
                             f"{self.transfer_rate_per_s!r}")
        if self.mode_blend_s < 0.0 or not math.isfinite(self.mode_blend_s):
            raise ValueError(f"mode_blend_s must be >= 0, got {self.mode_blend_s!r}")
        if self.default_active not in LANES:
            raise ValueError(f"default_active must be one of {LANES}, got {self.default_active!r}")
        if self.max_other_age_frames < 0 or self.max_virtual_age_frames < 0:
            raise ValueError("max_*_age_frames must be >= 0")
        if self.supervisor_deadline_frames < 1:
            raise ValueError("supervisor_deadline_frames must be >= 1, got "
                             f"{self.supervisor_deadline_frames!r}")
        x, y = self.op_line_ngc_rpm, self.op_line_wf_p3
        if len(x) != len(y) or len(x) < 2:
            raise ValueError("op_line_ngc_rpm and op_line_wf_p3 need the same length, >= 2")
        if any(not (b > a) for a, b in pairwise(x)):
            raise ValueError("op_line_ngc_rpm must strictly increase")
        if any(not (math.isfinite(v) and v > 0.0) for v in y):
            raise ValueError("op_line_wf_p3 values must be finite and > 0")
        lbo = self.lbo_wf_p3
        if len(lbo) != len(x):
            raise ValueError("lbo_wf_p3 needs one value per op_line_ngc_rpm breakpoint")
        if any(not (math.isfinite(v) and v > 0.0) for v in lbo):
            raise ValueError("lbo_wf_p3 values must be finite and > 0")
        if any(b >= v for b, v in zip(lbo, y, strict=True)):
            raise ValueError("the lean blow-out line must lie below the steady operating line")
        if not (0.0 <= self.sm_min_pct < 50.0):
            raise ValueError(f"sm_min_pct must be in [0, 50) %, got {self.sm_min_pct!r}")
        if len(self.surge_wf_p3) != len(x):
            raise ValueError("surge_wf_p3 needs one value per op_line_ngc_rpm breakpoint")
        if any(not (math.isfinite(v) and v > w) for v, w in zip(self.surge_wf_p3, y,
                                                                   strict=True)):
            raise ValueError("surge_wf_p3 values must be finite and above the steady "
                             "operating line op_line_wf_p3")
        for name in HEALTH_PARAMS:
            if any(len(r) != len(x) for r in getattr(self.surge_health, name)):
                raise ValueError(f"surge_health.{name} needs one value per op_line_ngc_rpm "
                                 "breakpoint in each row")
        for mode in MODES:
            s: LaneSettings = getattr(self, mode)
            for v, b in zip(y, lbo, strict=True):
                if v * (1.0 + s.accel_margin) <= max(v * (1.0 - s.decel_margin),
                                                     b * (1.0 + self.lbo_margin)):
                    raise ValueError(f"{mode}: accel schedule must stay above the decel schedule")


def load_lane_config(path: str | Path, table: str = "lane") -> LaneConfig:
    """Read a ``LaneConfig`` from the ``[table]`` of a TOML file (the whole file if absent)."""
    data: dict[str, Any] = read_toml(path)
    section = data.get(table, data) if table else data
    return load_dataclass(LaneConfig, section, str(path), prefix=table if table in data else "")
