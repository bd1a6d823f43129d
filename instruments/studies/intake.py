"""A simulated spark-ignition engine intake air path with a MAF sensor (seed 2, eqs. 20–23).

Stations: ambient → air filter → MAF sensor → duct → throttle → manifold → cylinders, and the
engine's crankshaft coupled to a dynamometer.

- Air filter (with its housing): ``P_atm - P_u = k_lin ṁ_MAF + k_quad ṁ_MAF²``. A paper
  element is a porous medium in creeping flow (Darcy: drop proportional to flow); the housing,
  snorkel and MAF body add a smaller dynamic-head (quadratic) loss. The throttle inlet
  pressure ``P_u`` falls with flow.
- Throttle flow (eq. 20): ``ṁ_th = C_d(α, N) · P_u · A_th(α) / √(R T_a) · g(P_m / P_u)``.
- Discharge coefficient (eq. 21): ``C_d = (β0 + β1 N)(γ0 + γ1 α + γ2 α²)``.
- Throttle area (eq. 22): ``A_th = A0 (1 - cos(α + α0))``.
- Compressible-orifice function (eq. 23): choked below the critical pressure ratio
  ``(2/(γ+1))^(γ/(γ-1))``, subsonic above.
- Manifold (continuity + ideal gas): ``dP_m/dt = R T_m / V_m (ṁ_th + ṁ_leak,after - ṁ_cyl)``
  with speed-density pumping ``ṁ_cyl = η_v V_d N / 120 · P_m / (R T_m)`` (N in rpm).
- Duct between MAF and throttle: no volume (quasi-steady): ``ṁ_MAF + ṁ_leak,before = ṁ_th``.
- Torque: gross indicated torque from the fuel burnt, ``η_i Q_LHV ṁ_f,burnt / ω``, minus
  pumping ``(P_exh - P_m) V_d / 4π`` and friction ``fmep(N) V_d / 4π`` (Heywood's SI-engine
  correlation). The engine computer fuels from the MAF reading, ``ṁ_f = (1 + trim) ṁ_MAF,read
  / AFR_s``, and a closed-loop lambda (EGO) integrator sets the trim until the mixture is
  stoichiometric, within ``±trim_limit``; beyond it the mixture is lean and the torque follows
  the fuel. So at a steady point the fuel, and the torque, follow the *cylinder* air.
- Dynamometer in absorption mode: load torque ``T_load = s (N / N_ref)²`` (eddy-current
  "fan-law" curve; ``s`` is the load setting, the torque at ``N_ref``). Speed is the outcome
  of ``J dω/dt = T_e - T_load``; a steady point is a pair (throttle, load setting).
  For system probing the dynamometer holds speed instead (the paper perturbs speed at
  6 rad/s with it): :meth:`IntakeAirPath.simulate` takes speed as an input.

Sensor voltages (:class:`Sensors`): the paper's model (eq. 16) relates the *voltages* V_MAF,
V_TPS and V_RPM. The throttle potentiometer is affine in the plate angle, the speed signal
proportional to speed, and the hot-wire MAF follows King's law (heat loss, hence the bridge
voltage above its zero-flow value, grows as the square root of the mass flux).

Faults:

- MAF sensor bias: ``maf_voltage_bias``, the sensor voltage times ``(1 + bias)`` (the paper's
  10 % bias "added to V_MAF"); ``maf_bias``, the flow reading times ``(1 + bias)``.
- Leak after the throttle: an orifice of area ``leak_after_m2`` from ambient into the
  manifold (eq. 23 flow function); the MAF does not see that air, the cylinders do.
- Leak before the throttle: an orifice of area ``leak_before_m2`` from ambient into the duct
  between MAF and throttle (eq. 23 flow function, driven by the filter's pressure drop); the
  throttle takes air from both. The hole passes ``ṁ ∝ √Δp`` while the mostly laminar filter
  passes ``ṁ ≈ Δp / k_lin``, so the hole's share of the throttle flow is largest at low flow:
  the MAF error is not a pure gain.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from instruments.studies.intake_parts import (
    R_AIR,
    IntakeFaults,
    IntakeParams,
    Sensors,
    SteadyState,
    _root,
    flow_function,
)


class IntakeAirPath:
    """The eq. 20–23 air path on an engine and dynamometer: steady maps and time
    simulations; no I/O."""

    def __init__(
        self,
        params: IntakeParams | None = None,
        faults: IntakeFaults | None = None,
        sensors: Sensors | None = None,
    ) -> None:
        self.p = params or IntakeParams()
        self.faults = faults or IntakeFaults()
        self.sensors = sensors or Sensors()

    # -- component laws -------------------------------------------------------------------

    def discharge(self, alpha: ArrayLike, n_krpm: ArrayLike) -> NDArray[np.float64]:
        """C_d(α, N) of eq. 21."""
        p, a = self.p, np.asarray(alpha, dtype=float)
        return (p.beta0 + p.beta1_per_krpm * np.asarray(n_krpm)) * (
            p.gamma0 + p.gamma1_per_rad * a + p.gamma2_per_rad2 * a * a
        )

    def area_m2(self, alpha: ArrayLike) -> NDArray[np.float64]:
        """A_th(α) of eq. 22."""
        return self.p.a0_m2 * (1.0 - np.cos(np.asarray(alpha, dtype=float) + self.p.alpha0_rad))

    def throttle_kg_s(
        self, alpha: ArrayLike, n_krpm: ArrayLike, pm: ArrayLike, pu: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """ṁ_th of eq. 20 [kg/s] with inlet pressure ``pu`` (default ambient)."""
        p = self.p
        up = np.asarray(p.p_atm_pa if pu is None else pu, dtype=float)
        return (
            self.discharge(alpha, n_krpm)
            * up
            * self.area_m2(alpha)
            / math.sqrt(R_AIR * p.t_amb_k)
            * flow_function(np.asarray(pm) / up, p.gamma)
        )

    def _orifice_kg_s(self, area_m2: float, p_down: ArrayLike) -> NDArray[np.float64]:
        p = self.p
        if area_m2 == 0.0:  # no hole: skip the flow function (the solvers' inner loop)
            return np.zeros(np.shape(p_down))
        return (
            p.leak_cd
            * area_m2
            * p.p_atm_pa
            / math.sqrt(R_AIR * p.t_amb_k)
            * flow_function(np.asarray(p_down) / p.p_atm_pa, p.gamma)
        )

    def leak_after_kg_s(self, pm: ArrayLike) -> NDArray[np.float64]:
        """Flow from ambient through the manifold hole (eq. 23) [kg/s]."""
        return self._orifice_kg_s(self.faults.leak_after_m2, pm)

    def leak_before_kg_s(self, pu: ArrayLike) -> NDArray[np.float64]:
        """Flow from ambient through the duct hole (eq. 23), driven by the filter drop."""
        return self._orifice_kg_s(self.faults.leak_before_m2, pu)

    def filter_drop_pa(self, maf_kg_s: ArrayLike) -> NDArray[np.float64]:
        """Filter + housing drop ``k_lin ṁ + k_quad ṁ²`` [Pa] for the flow through the MAF."""
        m = np.maximum(np.asarray(maf_kg_s, dtype=float), 0.0)
        return m * (self.p.filter_lin_pa_s_kg + self.p.filter_quad_pa_s2_kg2 * m)

    def filter_kg_s(self, pu: ArrayLike) -> NDArray[np.float64]:
        """Flow through filter and MAF for a throttle inlet pressure ``pu`` [kg/s] (the
        positive root of ``k_quad ṁ² + k_lin ṁ = Δp``, in the form that has no cancellation)."""
        dp = np.maximum(self.p.p_atm_pa - np.asarray(pu, dtype=float), 0.0)
        k1, k2 = self.p.filter_lin_pa_s_kg, self.p.filter_quad_pa_s2_kg2
        return 2.0 * dp / (k1 + np.sqrt(k1 * k1 + 4.0 * k2 * dp))

    def cylinders_kg_s(self, n_krpm: ArrayLike, pm: ArrayLike) -> NDArray[np.float64]:
        """Speed-density pumping [kg/s]."""
        p = self.p
        return (
            p.eta_vol
            * p.v_disp_m3
            * np.asarray(n_krpm)
            * 1000.0
            / 120.0
            * np.asarray(pm)
            / (R_AIR * p.t_man_k)
        )

    def reading_g_s(self, maf_kg_s: ArrayLike) -> NDArray[np.float64]:
        """Flow reading [g/s]: true flow through the sensor times (1 + ``maf_bias``), seen
        through a voltage off by (1 + ``maf_voltage_bias``)."""
        q = 1000.0 * (1.0 + self.faults.maf_bias) * np.asarray(maf_kg_s, dtype=float)
        vb = self.faults.maf_voltage_bias
        if vb == 0.0:  # the transfer function and its inverse cancel
            return q
        return self.sensors.maf_flow_g_s((1.0 + vb) * self.sensors.maf_volts(q))

    def friction_nm(self, n_krpm: ArrayLike) -> NDArray[np.float64]:
        a, b, c = self.p.fmep_kpa
        n = np.asarray(n_krpm, dtype=float)
        return 1000.0 * (a + b * n + c * n * n) * self.p.v_disp_m3 / (4.0 * math.pi)

    def torque_nm(
        self,
        n_krpm: ArrayLike,
        pm: ArrayLike,
        cyl_kg_s: ArrayLike,
        reading_g_s: ArrayLike,
        trim: ArrayLike,
    ) -> NDArray[np.float64]:
        """Brake torque [N·m]: indicated from the fuel burnt, less pumping and friction.

        The fuel burnt is the fuel injected, ``(1 + trim) reading / AFR``, up to what the
        cylinder air can burn (a rich mixture makes no more torque than a stoichiometric one).
        """
        p = self.p
        n = np.asarray(n_krpm, dtype=float)
        fuel = (1.0 + np.asarray(trim)) * np.asarray(reading_g_s) / 1000.0 / p.afr_stoich
        burnt = np.minimum(fuel, np.asarray(cyl_kg_s) / p.afr_stoich)
        omega = np.maximum(n, 1e-6) * 1000.0 * 2.0 * math.pi / 60.0
        pump = (p.p_exh_ratio * p.p_atm_pa - np.asarray(pm)) * p.v_disp_m3 / (4.0 * math.pi)
        return p.eta_ind * p.q_lhv_j_kg * burnt / omega - pump - self.friction_nm(n)

    def load_nm(self, n_krpm: ArrayLike, setting_nm: ArrayLike) -> NDArray[np.float64]:
        """Dynamometer absorption torque ``s (N / N_ref)²`` [N·m]."""
        return np.asarray(setting_nm) * (np.asarray(n_krpm) / self.p.dyno_ref_krpm) ** 2

    def trim_for(self, cyl_kg_s: ArrayLike, reading_g_s: ArrayLike) -> NDArray[np.float64]:
        """Steady lambda-loop trim: stoichiometric if within authority, else clamped."""
        want = np.asarray(cyl_kg_s) * 1000.0 / np.maximum(np.asarray(reading_g_s), 1e-9) - 1.0
        return np.clip(want, -self.p.trim_limit, self.p.trim_limit)

    # -- steady states --------------------------------------------------------------------

    def _filter_x(self, q_kg_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """√(filter drop) [√Pa] at which filter + duct leak pass ``q`` (the throttle flow).

        Solves ``ṁ_f(x) + ṁ_leak,before(x) = q`` by Newton's method in ``x = √Δp``: the
        filter flow is convex in ``x`` (about ``x²/k_lin``) and the hole flow nearly linear
        (``c_b √(2/P_atm) x``, the drop being 1–2 % of P_atm), so from the all-through-the-
        filter drop, a point right of the root, the iterates fall monotonically onto it.
        """
        p = self.p
        k1, k2 = p.filter_lin_pa_s_kg, p.filter_quad_pa_s2_kg2
        q = np.maximum(q_kg_s, 0.0)
        x = np.sqrt(self.filter_drop_pa(q))
        if self.faults.leak_before_m2 == 0.0:
            return x
        cb = p.leak_cd * self.faults.leak_before_m2 * p.p_atm_pa / math.sqrt(R_AIR * p.t_amb_k)
        slope_leak = cb * math.sqrt(2.0 / p.p_atm_pa)
        for _ in range(8):
            dp = x * x
            got = self.filter_kg_s(p.p_atm_pa - dp) + self.leak_before_kg_s(p.p_atm_pa - dp)
            slope = 2.0 * x / np.sqrt(k1 * k1 + 4.0 * k2 * dp) + slope_leak
            x = np.maximum(x - (got - q) / np.maximum(slope, 1e-300), 0.0)
        return x

    def _inlet_pa(self, n: NDArray, pm: NDArray) -> NDArray[np.float64]:
        """Throttle inlet pressure at manifold equilibrium (throttle flow = pumping - leak)."""
        x = self._filter_x(self.cylinders_kg_s(n, pm) - self.leak_after_kg_s(pm))
        return self.p.p_atm_pa - x * x

    def _manifold_net(self, alpha: NDArray, n: NDArray, pm: NDArray) -> NDArray:
        pu = self._inlet_pa(n, pm)
        return (
            self.throttle_kg_s(alpha, n, pm, pu)
            + self.leak_after_kg_s(pm)
            - self.cylinders_kg_s(n, pm)
        )

    def steady_pm_pa(self, alpha: ArrayLike, n_krpm: ArrayLike) -> NDArray[np.float64]:
        """Manifold pressure where inflow equals pumping, speed held (decreasing residual:
        a higher P_m cuts throttle and leak flow and raises pumping)."""
        a, n = np.broadcast_arrays(np.asarray(alpha, float), np.asarray(n_krpm, float))
        pm, _ = _root(
            lambda pm: self._manifold_net(a, n, pm),
            np.full(a.shape, 100.0),
            np.full(a.shape, self.p.p_atm_pa * (1.0 - 1e-9)),
        )
        return pm

    def _state(
        self, a: NDArray, n: NDArray, pm: NDArray, trim: NDArray | None = None
    ) -> SteadyState:
        pu = self._inlet_pa(n, pm)
        maf = self.filter_kg_s(pu)
        cyl = self.cylinders_kg_s(n, pm)
        read = self.reading_g_s(maf)
        tr = self.trim_for(cyl, read) if trim is None else trim
        return SteadyState(
            a,
            n,
            pm,
            pu,
            maf,
            self.throttle_kg_s(a, n, pm, pu),
            self.leak_before_kg_s(pu),
            self.leak_after_kg_s(pm),
            cyl,
            read,
            self.sensors.maf_volts(read),
            tr,
            self.torque_nm(n, pm, cyl, read, tr),
        )

    def held_speed(self, u: ArrayLike) -> SteadyState:
        """Steady state with speed held by the dynamometer; ``u`` (n, 2) = (tps rad, krpm)."""
        uu = np.atleast_2d(np.asarray(u, dtype=float))
        a, n = uu[:, 0].copy(), uu[:, 1].copy()
        return self._state(a, n, self.steady_pm_pa(a, n))

    def steady_maf_g_s(self, u: ArrayLike) -> NDArray[np.float64]:
        """Steady MAF reading [g/s] with speed held; ``u`` (n, 2) = (tps rad, rpm krpm)."""
        return self.held_speed(u).reading_g_s

    def load_setting_nm(self, u: ArrayLike) -> NDArray[np.float64]:
        """Dynamometer setting that holds *this* engine at (tps, rpm) in absorption mode."""
        st = self.held_speed(u)
        return st.torque_nm / (st.rpm_krpm / self.p.dyno_ref_krpm) ** 2

    def _torque_pm_pa(self, n: NDArray, setting: NDArray) -> NDArray[np.float64]:
        """Manifold pressure at which brake torque meets the load at speed ``n`` (torque
        rises with P_m: more air per cycle, less pumping loss); air continuity is imposed by
        the caller, so the MAF flow here is the one continuity gives at that P_m."""
        load = self.load_nm(n, setting)

        def deficit(pm: NDArray) -> NDArray:  # decreasing in pm
            st = self._state(n, n, pm)
            return load - st.torque_nm

        pm, _ = _root(deficit, np.full(n.shape, 100.0), np.full(n.shape, self.p.p_atm_pa))
        return pm

    def free_speed(
        self,
        tps_rad: ArrayLike,
        setting_nm: ArrayLike,
        n_range_krpm: tuple[float, float] = (0.4, 8.0),
    ) -> SteadyState:
        """Steady state in absorption mode: the speed where brake torque meets the load curve.

        For a trial speed, the torque balance gives the manifold pressure (the cylinder air
        the load needs, fuelled from the MAF reading through the trim); the speed is then
        the root of air continuity (throttle + leak − pumping, decreasing with speed on a
        load curve rising with speed). Points with no root in ``n_range_krpm`` (the engine
        cannot carry the load, or overspeeds) get NaN.
        """
        a, s = np.broadcast_arrays(
            np.atleast_1d(np.asarray(tps_rad, float)), np.atleast_1d(np.asarray(setting_nm, float))
        )
        a, s = a.copy(), s.copy()

        def net(n: NDArray) -> NDArray:
            return self._manifold_net(a, n, self._torque_pm_pa(n, s))

        n, ok = _root(net, np.full(a.shape, n_range_krpm[0]), np.full(a.shape, n_range_krpm[1]))
        n = np.where(ok, n, np.nan)
        return self._state(a, n, self._torque_pm_pa(n, s))

    # -- time simulations -----------------------------------------------------------------

    def simulate(
        self, t: NDArray[np.float64], u: NDArray[np.float64], substeps: int = 4
    ) -> NDArray[np.float64]:
        """MAF reading [g/s] at times ``t`` for input history ``u`` (n, 2) = (tps rad, krpm),
        speed held by the dynamometer (system probing), from a steady start.

        The manifold ODE is integrated semi-implicitly (pumping is linear in P_m) with
        ``substeps`` steps per sample, inputs held over a sample; the throttle inlet pressure
        is quasi-steady (fixed-point in √Δp from the previous step's value: the map contracts,
        its slope being the filter drop's share of P_u plus the duct leak's share of flow).
        Scalar arithmetic: this loop is the cost of a probing run.
        """
        p, f = self.p, self.faults
        g = p.gamma
        c = R_AIR * p.t_man_k / p.v_man_m3
        k_pump = p.eta_vol * p.v_disp_m3 * 1000.0 / 120.0 / (R_AIR * p.t_man_k)
        crit = (2.0 / (g + 1.0)) ** (g / (g - 1.0))
        choked = math.sqrt(g * (2.0 / (g + 1.0)) ** ((g + 1.0) / (g - 1.0)))
        e1, e2, e3 = 1.0 / g, (g - 1.0) / g, 2.0 * g / (g - 1.0)
        sq_rt = math.sqrt(R_AIR * p.t_amb_k)
        k_leak_a = p.leak_cd * f.leak_after_m2 * p.p_atm_pa / sq_rt
        k_leak_b = p.leak_cd * f.leak_before_m2 * p.p_atm_pa / sq_rt
        k1, k2 = p.filter_lin_pa_s_kg, p.filter_quad_pa_s2_kg2

        def gfun(x: float) -> float:
            x = min(max(x, 0.0), 1.0)
            if x <= crit:
                return choked
            return x**e1 * math.sqrt(max(e3 * (1.0 - x**e2), 0.0))

        st0 = self.held_speed(u[:1])
        pm = float(st0.pm_pa[0])
        x = math.sqrt(max(p.p_atm_pa - float(st0.pu_pa[0]), 0.0))  # √(filter drop)
        maf = np.empty(len(t))
        dts = np.diff(t, prepend=t[0])
        for i in range(len(t)):
            a, n = float(u[i, 0]), float(u[i, 1])
            cd = (p.beta0 + p.beta1_per_krpm * n) * (
                p.gamma0 + p.gamma1_per_rad * a + p.gamma2_per_rad2 * a * a
            )
            k_th = cd * p.a0_m2 * (1.0 - math.cos(a + p.alpha0_rad)) / sq_rt
            h = dts[i] / substeps
            for _ in range(substeps if h > 0 else 1):
                for _ in range(3):
                    pu = p.p_atm_pa - x * x
                    th = k_th * pu * gfun(pm / pu)
                    lb = k_leak_b * gfun(pu / p.p_atm_pa)
                    m = max(th - lb, 0.0)
                    x = math.sqrt(m * (k1 + k2 * m))
                if h > 0:
                    gm = gfun(pm / p.p_atm_pa)
                    pm = (pm + h * c * (th + k_leak_a * gm)) / (1.0 + h * c * k_pump * n)
            maf[i] = m
        return self.reading_g_s(maf)

    def settle(
        self,
        tps_rad: ArrayLike,
        setting_nm: ArrayLike,
        duration_s: float = 12.0,
        dt_s: float = 2e-3,
        n0_krpm: float = 2.0,
    ) -> SteadyState:
        """Time simulation in absorption mode from ``n0_krpm`` with zero trim (vectorised
        over points): speed from ``J dω/dt = T_e - T_load``, the manifold ODE, the lambda
        integrator ``d trim/dt = k (λ - 1)`` clamped to ±``trim_limit``. Returns the state
        at the end: a check of :meth:`free_speed` by settling."""
        p = self.p
        a, s = np.broadcast_arrays(
            np.atleast_1d(np.asarray(tps_rad, float)), np.atleast_1d(np.asarray(setting_nm, float))
        )
        a, s = a.copy(), s.copy()
        n = np.full(a.shape, n0_krpm)
        pm = self.steady_pm_pa(a, n)
        x = np.sqrt(p.p_atm_pa - self._inlet_pa(n, pm))  # √(filter drop)
        trim = np.zeros(a.shape)
        c = R_AIR * p.t_man_k / p.v_man_m3
        k_pump = p.eta_vol * p.v_disp_m3 * 1000.0 / 120.0 / (R_AIR * p.t_man_k)
        krpm_per_rad_s = 60.0 / (2.0 * math.pi * 1000.0)
        for _ in range(round(duration_s / dt_s)):
            for _ in range(3):  # quasi-steady inlet pressure, as in simulate()
                pu = p.p_atm_pa - x * x
                th = self.throttle_kg_s(a, n, pm, pu)
                m = np.maximum(th - self.leak_before_kg_s(pu), 0.0)
                x = np.sqrt(self.filter_drop_pa(m))
            read = self.reading_g_s(m)
            cyl = self.cylinders_kg_s(n, pm)
            torque = self.torque_nm(n, pm, cyl, read, trim)
            lam = cyl / np.maximum((1.0 + trim) * read / 1000.0, 1e-9)
            trim = np.clip(
                trim + dt_s * p.lambda_gain_per_s * (lam - 1.0), -p.trim_limit, p.trim_limit
            )
            pm = (pm + dt_s * c * (th + self.leak_after_kg_s(pm))) / (1.0 + dt_s * c * k_pump * n)
            n = np.maximum(
                n + dt_s * (torque - self.load_nm(n, s)) / p.inertia_kg_m2 * krpm_per_rad_s, 0.2
            )
        return self._state(a, n, pm, trim)
