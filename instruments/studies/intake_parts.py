"""The parts of the seed-2 study's intake air path (:mod:`instruments.studies.intake`): its
parameters, sensors, faults, a steady state, and the isentropic flow function."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Fn = Callable[[NDArray[np.float64]], NDArray[np.float64]]


R_AIR = 287.05  # J/(kg K)


@dataclass(frozen=True)
class IntakeParams:
    """A 4.6 L V-8 class engine on an eddy-current dynamometer (public textbook values, not
    the paper's engine). Areas in m², volumes in m³, pressures in Pa, temperatures in K.

    - ``filter_lin_pa_s_kg``, ``filter_quad_pa_s2_kg2``: filter + housing loss
      ``Δp = k_lin ṁ + k_quad ṁ²``; 1.0e4 and 1.25e4 give 2.0 + 0.5 = 2.5 kPa at 0.2 kg/s
      (a clean paper element at the rated flow of a 4.6 L engine: 2–3 kPa, four fifths of it
      the element's Darcy loss), 0.2 kPa at 0.02 kg/s, 1.5 kPa at 0.13 kg/s.
    - ``eta_ind``, ``q_lhv_j_kg``, ``afr_stoich``: gross indicated fuel conversion efficiency
      (0.36, part-load SI), gasoline heating value, stoichiometric air/fuel ratio.
    - ``p_exh_ratio``: exhaust back pressure / ambient (pumping loss).
    - ``fmep_kpa``: friction mean effective pressure ``a + b N + c N²`` (N in krpm), Heywood's
      SI correlation 97 + 15 N + 5 N² kPa.
    - ``trim_limit``: authority of the closed-loop fuel trim (±25 %, a usual long-term trim
      clamp).
    - ``lambda_gain_per_s``: integral gain of the lambda loop (settling simulation only).
    - ``inertia_kg_m2``: engine + dynamometer rotor (settling simulation only).
    - ``dyno_ref_krpm``: speed at which the load setting is the load torque.
    """

    p_atm_pa: float = 101_325.0
    t_amb_k: float = 298.0
    t_man_k: float = 310.0
    gamma: float = 1.4
    a0_m2: float = 3.85e-3  # 70 mm throttle bore
    alpha0_rad: float = 0.12  # closed-plate angle
    beta0: float = 1.0
    beta1_per_krpm: float = 0.03
    gamma0: float = 0.62
    gamma1_per_rad: float = 0.30
    gamma2_per_rad2: float = -0.12
    v_man_m3: float = 5.0e-3
    v_disp_m3: float = 4.6e-3
    eta_vol: float = 0.85
    leak_cd: float = 0.8
    filter_lin_pa_s_kg: float = 1.0e4
    filter_quad_pa_s2_kg2: float = 1.25e4
    eta_ind: float = 0.36
    q_lhv_j_kg: float = 44.0e6
    afr_stoich: float = 14.7
    p_exh_ratio: float = 1.05
    fmep_kpa: tuple[float, float, float] = (97.0, 15.0, 5.0)
    trim_limit: float = 0.25
    lambda_gain_per_s: float = 2.0
    inertia_kg_m2: float = 0.5
    dyno_ref_krpm: float = 2.5


@dataclass(frozen=True)
class Sensors:
    """Transfer functions of the three sensors of eq. 16 (typical automotive values, not the
    paper's calibration, which it does not give).

    - Throttle position: a potentiometer on a 5 V reference, ``tps_closed_v`` at the closed
      plate (α = 0) to ``tps_wot_v`` at wide open (plate along the bore, α + α0 = π/2):
      0.9 V and 4.5 V, the usual closed-throttle and wide-open readings.
    - Engine speed: ``rpm_v_per_krpm`` volts per 1000 rpm, no offset (a frequency-to-voltage
      converter); a pure scale, so it does not change E.
    - MAF: ``V = maf_zero_v + (maf_full_v - maf_zero_v) √(ṁ / maf_full_g_s)`` (King's law,
      ``n = 1/2``), 0.5 V at no flow to 4.5 V at 250 g/s, the full scale of a sensor for a
      4.6 L engine (about 1.0 V at a 4 g/s idle).
    """

    tps_closed_v: float = 0.9
    tps_wot_v: float = 4.5
    rpm_v_per_krpm: float = 1.0
    maf_zero_v: float = 0.5
    maf_full_v: float = 4.5
    maf_full_g_s: float = 250.0

    def tps_gain_v_per_rad(self, alpha0_rad: float) -> float:
        """Potentiometer gain: the closed-to-wide-open span over the plate's travel."""
        return (self.tps_wot_v - self.tps_closed_v) / (0.5 * math.pi - alpha0_rad)

    def maf_volts(self, flow_g_s: ArrayLike) -> NDArray[np.float64]:
        """V_MAF for a mass flow [g/s] (King's law, square root)."""
        q = np.maximum(np.asarray(flow_g_s, dtype=float), 0.0)
        return self.maf_zero_v + (self.maf_full_v - self.maf_zero_v) * np.sqrt(
            q / self.maf_full_g_s
        )

    def maf_flow_g_s(self, volts: ArrayLike) -> NDArray[np.float64]:
        """Inverse of :meth:`maf_volts`: the flow the engine computer reads from V_MAF."""
        x = np.maximum(np.asarray(volts, dtype=float) - self.maf_zero_v, 0.0)
        return self.maf_full_g_s * (x / (self.maf_full_v - self.maf_zero_v)) ** 2


@dataclass(frozen=True)
class IntakeFaults:
    """Active faults; zero means healthy.

    - ``maf_voltage_bias``: fractional error of the MAF *voltage* (0.10 = +10 %, the paper's
      bias "added to V_MAF"); the engine computer reads the flow through the transfer
      function, so the flow it reads is off by more (about twice as much, square-root law).
    - ``maf_bias``: fractional error of the flow reading (0.10 = +10 %).
    - ``leak_after_m2``: hole area into the manifold (half-inch hole ≈ 1.27e-4 m²).
    - ``leak_before_m2``: hole area into the duct between MAF and throttle.
    """

    maf_bias: float = 0.0
    maf_voltage_bias: float = 0.0
    leak_after_m2: float = 0.0
    leak_before_m2: float = 0.0


@dataclass(frozen=True)
class SteadyState:
    """A steady operating point (arrays, one entry per point). Flows in kg/s, pressures in
    Pa, speed in krpm, torque in N·m; ``trim`` is the closed-loop fuel trim (fraction);
    ``reading_g_s`` the flow the engine computer reads, ``reading_v`` the MAF voltage."""

    tps_rad: NDArray[np.float64]
    rpm_krpm: NDArray[np.float64]
    pm_pa: NDArray[np.float64]
    pu_pa: NDArray[np.float64]
    maf_kg_s: NDArray[np.float64]
    throttle_kg_s: NDArray[np.float64]
    leak_before_kg_s: NDArray[np.float64]
    leak_after_kg_s: NDArray[np.float64]
    cylinders_kg_s: NDArray[np.float64]
    reading_g_s: NDArray[np.float64]
    reading_v: NDArray[np.float64]
    trim: NDArray[np.float64]
    torque_nm: NDArray[np.float64]


def flow_function(pr: ArrayLike, gamma: float) -> NDArray[np.float64]:
    """Compressible orifice function g of eq. 23 for pressure ratio ``pr = p_down / p_up``."""
    x = np.clip(np.asarray(pr, dtype=float), 0.0, 1.0)
    crit = (2.0 / (gamma + 1.0)) ** (gamma / (gamma - 1.0))
    choked = math.sqrt(gamma * (2.0 / (gamma + 1.0)) ** ((gamma + 1.0) / (gamma - 1.0)))
    xs = np.maximum(x, crit)
    sub = xs ** (1.0 / gamma) * np.sqrt(
        np.maximum(2.0 * gamma / (gamma - 1.0) * (1.0 - xs ** ((gamma - 1.0) / gamma)), 0.0)
    )
    return np.where(x <= crit, choked, sub)


def _root(
    f: Fn, lo: NDArray[np.float64], hi: NDArray[np.float64], iters: int = 24
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Root of a function decreasing from ``lo`` to ``hi``, vectorised (Illinois regula falsi:
    bracketed like bisection, superlinear like the secant). Returns the root and whether the
    bracket held; where it did not, the end nearer to a root (``lo`` if ``f(lo) <= 0``).
    Stops early once no root moves by more than 1e-12 of the widest bracket."""
    a, b = lo.astype(float).copy(), hi.astype(float).copy()
    fa, fb = f(a), f(b)
    ok = (fa > 0) & (fb < 0)
    side = np.zeros(a.shape, dtype=int)
    c = np.where(fa <= 0, a, b)
    tol = 1e-12 * np.max(np.abs(hi - lo), initial=1.0)
    for _ in range(iters):
        den = np.where(ok, fb - fa, -1.0)
        prev = c
        c = np.clip(b - fb * (b - a) / den, a, b)
        if np.all(np.abs(c - prev) <= tol):
            break  # every root moved by less than 1e-12 of the bracket: converged
        fc = f(c)
        fc = np.where(ok, fc, 0.0)
        low = fc > 0  # c replaces a
        fb = np.where(low & (side == 1), 0.5 * fb, fb)  # same end twice: halve the other
        fa = np.where(~low & (side == -1), 0.5 * fa, fa)
        a, fa = np.where(low, c, a), np.where(low, fc, fa)
        b, fb = np.where(low, b, c), np.where(low, fb, fc)
        side = np.where(low, 1, -1)
    return np.where(ok, c, np.where(f(lo) <= 0, lo, hi)), ok
