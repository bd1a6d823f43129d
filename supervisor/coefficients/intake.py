"""A simulated spark-ignition intake air path with a MAF sensor (seed 2, §2.3.2, eqs. 20–23).

Stations: ambient → air filter → MAF sensor → duct → throttle → manifold → cylinders.

- Throttle flow (eq. 20): ``ṁ_th = C_d(α, N) · P_u · A_th(α) / √(R T_a) · g(P_m / P_u)``.
- Discharge coefficient (eq. 21): ``C_d = (β0 + β1 N)(γ0 + γ1 α + γ2 α²)``: linear in engine
  speed, quadratic in throttle angle (the product gives the α, α², αN, α²N terms of eq. 24).
- Throttle area (eq. 22): ``A_th = A0 (1 - cos(α + α0))``.
- Compressible-orifice function (eq. 23): choked below the critical pressure ratio
  ``(2/(γ+1))^(γ/(γ-1))``, subsonic above.
- Manifold (continuity + ideal gas): ``dP_m/dt = R T_m / V_m (ṁ_th + ṁ_leak,after - ṁ_cyl)``
  with speed-density pumping ``ṁ_cyl = η_v V_d N / 120 · P_m / (R T_m)`` (N in rpm).

Faults:

- MAF sensor bias: the reading is ``(1 + bias)`` times the flow through the sensor.
- Leak after the throttle: an orifice of area ``leak_after_m2`` from ambient into the
  manifold (eq. 23 flow function); the MAF does not see that air.
- Leak before the throttle: a crack in the duct between MAF and throttle. The crack is long
  and narrow (laminar, flow ∝ Δp) while the filter is turbulent (Δp = k_f ṁ²), so the share of
  throttle air that bypasses the MAF grows with flow: ``ṁ_leak = c ṁ_MAF²`` and the MAF sees
  ``ṁ_MAF = (√(1 + 4 c ṁ_th) - 1) / (2c)``. (With an orifice-like hole the share would be a
  constant, indistinguishable from a MAF scale error in steady state.)

Inputs: throttle angle ``tps`` [rad] and engine speed ``rpm`` [krpm] (the dynamometer holds
speed, as in the paper's probing). Output: MAF reading [g/s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

R_AIR = 287.05  # J/(kg K)


@dataclass(frozen=True)
class IntakeParams:
    """A 4.6 L V-8 class intake air path (public textbook values, not the paper's engine).

    Areas in m², volumes in m³, pressures in Pa, temperatures in K.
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


@dataclass(frozen=True)
class IntakeFaults:
    """Active faults; zero means healthy.

    - ``maf_bias``: fractional MAF reading error (0.10 = +10 %).
    - ``leak_after_m2``: hole area into the manifold (half-inch hole ≈ 1.27e-4 m²).
    - ``leak_before_per_kg_s``: crack coefficient ``c`` [1/(kg/s)]: bypass flow = c ṁ_MAF².
    """

    maf_bias: float = 0.0
    leak_after_m2: float = 0.0
    leak_before_per_kg_s: float = 0.0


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


class IntakeAirPath:
    """The eq. 20–23 air path: steady maps and time simulation; no I/O."""

    def __init__(self, params: IntakeParams | None = None,
                 faults: IntakeFaults | None = None) -> None:
        self.p = params or IntakeParams()
        self.faults = faults or IntakeFaults()

    def discharge(self, alpha: ArrayLike, n_krpm: ArrayLike) -> NDArray[np.float64]:
        """C_d(α, N) of eq. 21."""
        p, a = self.p, np.asarray(alpha, dtype=float)
        return (p.beta0 + p.beta1_per_krpm * np.asarray(n_krpm)) * (
            p.gamma0 + p.gamma1_per_rad * a + p.gamma2_per_rad2 * a * a)

    def area_m2(self, alpha: ArrayLike) -> NDArray[np.float64]:
        """A_th(α) of eq. 22."""
        return self.p.a0_m2 * (1.0 - np.cos(np.asarray(alpha, dtype=float) + self.p.alpha0_rad))

    def throttle_kg_s(self, alpha: ArrayLike, n_krpm: ArrayLike, pm: ArrayLike) -> NDArray:
        """ṁ_th of eq. 20 [kg/s] (upstream at ambient: the filter drop is a few hundred Pa)."""
        p = self.p
        return (self.discharge(alpha, n_krpm) * p.p_atm_pa * self.area_m2(alpha)
                / math.sqrt(R_AIR * p.t_amb_k) * flow_function(np.asarray(pm) / p.p_atm_pa,
                                                               p.gamma))

    def leak_after_kg_s(self, pm: ArrayLike) -> NDArray[np.float64]:
        p, a = self.p, self.faults.leak_after_m2
        return (p.leak_cd * a * p.p_atm_pa / math.sqrt(R_AIR * p.t_amb_k)
                * flow_function(np.asarray(pm) / p.p_atm_pa, p.gamma))

    def cylinders_kg_s(self, n_krpm: ArrayLike, pm: ArrayLike) -> NDArray[np.float64]:
        """Speed-density pumping [kg/s]."""
        p = self.p
        return (p.eta_vol * p.v_disp_m3 * np.asarray(n_krpm) * 1000.0 / 120.0
                * np.asarray(pm) / (R_AIR * p.t_man_k))

    def maf_true_kg_s(self, throttle_kg_s: ArrayLike) -> NDArray[np.float64]:
        """Flow through the MAF for a given throttle flow (the leak before bypasses it)."""
        m = np.asarray(throttle_kg_s, dtype=float)
        c = self.faults.leak_before_per_kg_s
        if c <= 0.0:
            return m
        return (np.sqrt(1.0 + 4.0 * c * m) - 1.0) / (2.0 * c)

    def reading_g_s(self, throttle_kg_s: ArrayLike) -> NDArray[np.float64]:
        """MAF sensor reading [g/s]: true MAF flow times (1 + bias)."""
        return 1000.0 * (1.0 + self.faults.maf_bias) * self.maf_true_kg_s(throttle_kg_s)

    def steady_pm_pa(self, alpha: ArrayLike, n_krpm: ArrayLike) -> NDArray[np.float64]:
        """Manifold pressure where inflow equals pumping (bisection, vectorised)."""
        a, n = np.broadcast_arrays(np.asarray(alpha, float), np.asarray(n_krpm, float))
        lo = np.full(a.shape, 1.0)
        hi = np.full(a.shape, self.p.p_atm_pa)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            net = (self.throttle_kg_s(a, n, mid) + self.leak_after_kg_s(mid)
                   - self.cylinders_kg_s(n, mid))
            lo = np.where(net > 0, mid, lo)
            hi = np.where(net > 0, hi, mid)
        return 0.5 * (lo + hi)

    def steady_maf_g_s(self, u: ArrayLike) -> NDArray[np.float64]:
        """Steady MAF reading [g/s] for inputs ``u`` (n, 2) = (tps rad, rpm krpm)."""
        uu = np.atleast_2d(np.asarray(u, dtype=float))
        pm = self.steady_pm_pa(uu[:, 0], uu[:, 1])
        return self.reading_g_s(self.throttle_kg_s(uu[:, 0], uu[:, 1], pm))

    def simulate(self, t: NDArray[np.float64], u: NDArray[np.float64],
                 substeps: int = 4) -> NDArray[np.float64]:
        """MAF reading [g/s] at times ``t`` for input history ``u`` (n, 2), from steady start.

        The manifold ODE is integrated semi-implicitly (pumping is linear in P_m) with
        ``substeps`` steps per sample, inputs held over a sample. Scalar arithmetic: this loop
        is the cost of a probing run.
        """
        p, f = self.p, self.faults
        g = p.gamma
        c = R_AIR * p.t_man_k / p.v_man_m3
        k_pump = p.eta_vol * p.v_disp_m3 * 1000.0 / 120.0 / (R_AIR * p.t_man_k)
        crit = (2.0 / (g + 1.0)) ** (g / (g - 1.0))
        choked = math.sqrt(g * (2.0 / (g + 1.0)) ** ((g + 1.0) / (g - 1.0)))
        e1, e2, e3 = 1.0 / g, (g - 1.0) / g, 2.0 * g / (g - 1.0)
        k_flow = p.p_atm_pa / math.sqrt(R_AIR * p.t_amb_k)
        k_leak = p.leak_cd * f.leak_after_m2 * k_flow

        def gfun(pm: float) -> float:
            x = min(max(pm / p.p_atm_pa, 0.0), 1.0)
            if x <= crit:
                return choked
            return x ** e1 * math.sqrt(max(e3 * (1.0 - x ** e2), 0.0))

        pm = float(self.steady_pm_pa(u[0, 0], u[0, 1]))
        th = np.empty(len(t))
        dts = np.diff(t, prepend=t[0])
        for i in range(len(t)):
            a, n = float(u[i, 0]), float(u[i, 1])
            cd = (p.beta0 + p.beta1_per_krpm * n) * (
                p.gamma0 + p.gamma1_per_rad * a + p.gamma2_per_rad2 * a * a)
            k_th = cd * p.a0_m2 * (1.0 - math.cos(a + p.alpha0_rad)) * k_flow
            h = dts[i] / substeps
            if h > 0:
                for _ in range(substeps):
                    gm = gfun(pm)
                    pm = (pm + h * c * (k_th + k_leak) * gm) / (1.0 + h * c * k_pump * n)
            th[i] = k_th * gfun(pm)
        return self.reading_g_s(th)
