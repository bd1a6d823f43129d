"""Configuration of the engine model: ambient, health, design point, operating point.

All frozen dataclasses, loadable from TOML with :func:`bus.config.load_dataclass`. Defaults
describe a generic 15 MW twin-shaft industrial engine; docs/engine.md gives the sources.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from bus.signals import HEALTH_PARAMS

HEALTH_MIN = 0.3
HEALTH_MAX = 1.5


def _check_finite(owner: str, name: str, value: float, lo: float, hi: float) -> None:
    """A number within the finite bounds [lo, hi], or a ValueError naming it."""
    if type(value) is float and lo <= value <= hi:  # the usual case (NaN fails the range)
        return
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{owner}.{name}: expected a number, got {value!r}")
    if not math.isfinite(value) or not lo <= value <= hi:
        raise ValueError(f"{owner}.{name}: expected a finite number in [{lo}, {hi}], "
                         f"got {value!r}")


@dataclass(frozen=True, slots=True)
class Ambient:
    """Ambient (compressor inlet flange) conditions. Defaults: ISO 2314, sea level."""

    t0_k: float = 288.15
    p0_pa: float = 101325.0

    def __post_init__(self) -> None:
        _check_finite("Ambient", "t0_k", self.t0_k, 200.0, 350.0)
        _check_finite("Ambient", "p0_pa", self.p0_pa, 3.0e4, 1.2e5)


@dataclass(frozen=True, slots=True)
class Health:
    """Health parameters (seed 1, eq. 12): multipliers on the nominal component
    characteristics, 1.0 = new engine. Health index I = 100 (h - 1) [%]."""

    comp_eff: float = 1.0
    comp_flow: float = 1.0
    ct_eff: float = 1.0
    ct_flow: float = 1.0
    comb_eff: float = 1.0
    pt_eff: float = 1.0

    def __post_init__(self) -> None:
        for name in HEALTH_PARAMS:
            _check_finite("Health", name, getattr(self, name), HEALTH_MIN, HEALTH_MAX)

    def as_tuple(self) -> tuple[float, ...]:
        """Values in :data:`bus.signals.HEALTH_PARAMS` order."""
        return (self.comp_eff, self.comp_flow, self.ct_eff, self.ct_flow, self.comb_eff,
                self.pt_eff)

    def as_dict(self) -> dict[str, float]:
        return dict(zip(HEALTH_PARAMS, self.as_tuple(), strict=True))

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> Health:
        """Build from a mapping of some or all health parameters; unknown names are errors."""
        unknown = sorted(set(values) - set(HEALTH_PARAMS))
        if unknown:
            raise ValueError(f"Health: unknown parameter(s) {', '.join(map(repr, unknown))}; "
                             f"expected some of {', '.join(HEALTH_PARAMS)}")
        return cls(**{k: values[k] for k in HEALTH_PARAMS if k in values})

    @classmethod
    def from_tuple(cls, values: tuple[float, ...] | list[float]) -> Health:
        if len(values) != len(HEALTH_PARAMS):
            raise ValueError(f"Health: expected {len(HEALTH_PARAMS)} values, got {len(values)}")
        return cls(*values)

    def replace(self, **changes: float) -> Health:
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True, slots=True)
class EngineParams:
    """Design point (ISO ambient, full load, rated PT speed) and component characteristics.

    Air flow and turbine inlet temperature are not inputs: they follow from the rated
    electrical power, the full-load fuel flow and the component efficiencies (the sizing in
    :mod:`plant.engine.model`). Units are in the field names; ``frac`` is a fraction of 1.
    """

    # --- rating
    rated_power_w: float = 15.0e6
    """Electrical power at the generator terminals at the design point [W]."""
    wf_full_load_kgps: float = 0.875
    """Fuel flow at the design point [kg/s]."""
    fuel_lhv_j_per_kg: float = 48.0e6
    """Lower heating value of the natural gas [J/kg]."""
    ngg_design_rpm: float = 11_200.0
    """Gas-generator speed at the design point [rpm]."""
    npt_rated_rpm: float = 7_500.0
    """Rated power-turbine speed [rpm] (gearbox to a 4-pole 50 Hz generator at 1500 rpm)."""

    # --- compressor
    pr_design: float = 17.0
    """Compressor pressure ratio p3/p2 at the design point."""
    eta_comp_design: float = 0.86
    """Compressor isentropic efficiency at the design point (peak of the map)."""
    comp_r_design: float = 0.6
    """Position of the design point on its speed line, 0 = choke, 1 = zero-flow pressure."""
    comp_line_exponent: float = 4.0
    """Exponent m of the speed lines w = w_choke (1 - r^m)."""
    comp_flow_speed_exponent: float = 2.5
    """Choke flow ~ n^k (corrected relative speed n)."""
    comp_pr_speed_exponent: float = 2.2
    """Zero-flow pressure rise (PR - 1) ~ n^k."""
    comp_eff_speed_coeff: float = 0.6
    """Efficiency fall-off with speed: eta = eta_d / (1 + a (n-1)^2 + b (r-r_d)^2), this is a."""
    comp_eff_line_coeff: float = 0.8
    """... and this is b."""
    surge_margin_design_pct: float = 22.0
    """Surge margin (PR_surge - PR) / PR x 100 at the design point [%]; fixes the surge line's
    design point (docs/engine.md "Surge line": 20-25 % is typical of industrial compressors)."""
    surge_line_exponent: float = 1.3
    """Surge line PR_surge - 1 ~ (Wc / Wc_design)^b in corrected flow; this is b (the ISO
    operating line runs about ^1.37, so the steady margin grows slowly towards idle)."""

    # --- ducts and combustor
    inlet_loss_frac: float = 0.01
    """Inlet duct total-pressure loss, p2 = p0 (1 - loss)."""
    exhaust_loss_frac: float = 0.03
    """Exhaust duct and stack loss, p5 = p0 / (1 - loss)."""
    comb_loss_design_frac: float = 0.04
    """Combustor pressure loss at design, scaled with corrected flow squared."""
    comb_eff_design: float = 0.995
    """Combustion efficiency (multiplied by the comb_eff health parameter)."""
    far_lbo: float = 0.0045
    """Lean blow-out fuel-air ratio (overall, Wf / W3); below it the flame goes out."""
    far_stoich: float = 0.058
    """Stoichiometric fuel-air ratio of natural gas; fuel beyond it does not burn."""

    # --- turbines
    eta_ct_design: float = 0.88
    """Compressor-turbine isentropic efficiency at design (peak)."""
    eta_pt_design: float = 0.89
    """Power-turbine isentropic efficiency at design (peak)."""
    stodola_linear_frac: float = 0.02
    """Below 1 - (p_out/p_in)^2 = this, the ellipse law is continued linearly (no infinite
    slope at zero expansion, reverse flow well defined)."""

    # --- mechanical and electrical
    eta_mech_gg: float = 0.99
    """Gas-generator mechanical efficiency: compressor power = eta * CT power."""
    eta_gearbox: float = 0.985
    eta_generator: float = 0.975
    train_loss_rated_frac: float = 0.012
    """No-load losses of the PT train (windage, bearings, excitation) at rated speed, as a
    fraction of rated power, scaling with speed squared."""
    load_speed_exponent: float = 1.0
    """Load law P_e = load_w (Npt / Npt_rated)^k: 1 = a constant-torque island load (the
    ``island_generator``), 3 = torque ~ speed^2 (a ``mechanical_drive``), 0 on the grid."""
    grid_stiffness_pu: float = 0.0
    """Synchronising power of the grid [pu rated power per pu PT speed]: P_e gains
    K P_rated (Npt / Npt_rated - 1), so the grid holds the speed; 0 = no grid (island)."""

    # --- dynamics
    j_gg_kgm2: float = 14.0
    """Gas-generator spool polar inertia (compressor + CT) [kg m^2]."""
    h_pt_train_s: float = 2.5
    """Inertia constant of the PT + gearbox + generator train at rated speed [s]
    (kinetic energy / rated power)."""
    v_comb_m3: float = 0.6
    """Effective volume between compressor exit and CT nozzle [m^3] (at T3)."""
    v_itd_m3: float = 0.8
    """Inter-turbine duct volume between CT exit and PT nozzle [m^3] (at T45)."""
    max_substep_s: float = 0.01
    """Largest internal integration sub-step [s]."""

    def __post_init__(self) -> None:
        positive = {
            "rated_power_w": (1e5, 1e9), "wf_full_load_kgps": (1e-3, 100.0),
            "fuel_lhv_j_per_kg": (1e6, 1.5e8), "ngg_design_rpm": (100.0, 1e5),
            "npt_rated_rpm": (100.0, 1e5), "pr_design": (2.0, 60.0),
            "eta_comp_design": (0.5, 0.98), "comp_r_design": (0.05, 0.95),
            "comp_line_exponent": (1.5, 10.0), "comp_flow_speed_exponent": (0.5, 4.0),
            "comp_pr_speed_exponent": (1.0, 4.0), "comp_eff_speed_coeff": (0.0, 10.0),
            "comp_eff_line_coeff": (0.0, 10.0), "surge_margin_design_pct": (1.0, 100.0),
            "surge_line_exponent": (0.3, 4.0), "inlet_loss_frac": (0.0, 0.2),
            "exhaust_loss_frac": (0.0, 0.2), "comb_loss_design_frac": (0.0, 0.2),
            "comb_eff_design": (0.5, 1.0), "far_lbo": (0.0, 0.05),
            "far_stoich": (0.03, 0.1),
            "eta_ct_design": (0.5, 0.98), "eta_pt_design": (0.5, 0.98),
            "stodola_linear_frac": (1e-4, 0.5), "eta_mech_gg": (0.8, 1.0),
            "eta_gearbox": (0.8, 1.0), "eta_generator": (0.8, 1.0),
            "train_loss_rated_frac": (0.0, 0.1), "load_speed_exponent": (0.0, 3.0),
            "grid_stiffness_pu": (0.0, 1000.0),
            "j_gg_kgm2": (0.01, 1e4), "h_pt_train_s": (0.05, 30.0),
            "v_comb_m3": (1e-3, 100.0), "v_itd_m3": (1e-3, 100.0),
            "max_substep_s": (1e-4, 0.1),
        }
        for name, (lo, hi) in positive.items():
            _check_finite("EngineParams", name, getattr(self, name), lo, hi)


@dataclass(frozen=True, slots=True)
class OperatingPoint:
    """A steady state found by :meth:`EngineModel.trim`."""

    x: tuple[float, ...]
    wf_kgps: float
    load_w: float
    outputs: dict[str, float]
