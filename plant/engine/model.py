"""The twin-shaft engine: component wiring, dynamics, integration and trim.

States ``x`` (a plain tuple, see :attr:`EngineModel.state_names`):

* ``ngg_rpm``, ``npt_rpm``: shaft speeds; J w dw/dt = sum of shaft powers / w.
* ``p3_pa``: pressure in the combustor volume (compressor delivery),
  dp3/dt = R T3 / V_comb (W2 + Wf - W4).
* ``p45_pa``: pressure in the inter-turbine duct, dp45/dt = R T45 / V_itd (W4 - W45).
* ``flame``: 1.0 while the flame burns, 0.0 after a lean blow-out (latched; no relight).

Temperatures are quasi-steady (no heat soak, no thermal storage in the volumes). ``step``
integrates the speeds with explicit Euler and the two pressures with linearly implicit Euler
(analytic 2x2 Jacobian of the volume flows), so a 10 ms sub-step is stable although the volume
time constants are a few milliseconds. Equilibria of ``derivatives`` are fixed points of
``step``, so an engine trimmed by :meth:`EngineModel.trim` stays put.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

from bus.errors import UserError
from bus.signals import HEALTH_PARAMS
from plant.engine.components import (
    P_REF_PA,
    T_REF_K,
    combustor_t_out_k,
    compression_t_out_k,
    compressor_map,
    stodola_flow_kgps,
    surge_margin_pct,
    surge_pressure_ratio,
    turbine_t_out_k,
)
from plant.engine.gas import R_J_PER_KG_K, T_MAX_K
from plant.engine.params import Ambient, EngineParams, Health, OperatingPoint

RPM_TO_RAD_S: Final = math.pi / 30.0
STATE_NAMES: Final = ("ngg_rpm", "npt_rpm", "p3_pa", "p45_pa", "flame")
OUTPUT_KEYS: Final = (
    "ngg", "npt", "p0", "p2", "p3", "p4", "p45", "p5", "t0", "t2", "t3", "t4", "t45", "texh",
    "wf", "w_air", "w4", "w45", "far", "pr", "nc_rel", "eta_comp", "eta_ct", "eta_pt",
    "pw_comp", "pw_ct", "pw_pt", "pw_loss", "pe", "load_w", "wc_rel", "pr_surge",
    "surge_margin_pct", "flameout",
)
"""Keys of :meth:`EngineModel.outputs` (SI; speeds in rpm; powers in W; 'pr' = p3/p2;
'wc_rel' the compressor's corrected flow over its design value, 'pr_surge' the surge
line's pressure ratio at that flow, 'surge_margin_pct' (pr_surge - pr) / pr x 100)."""
OUTPUT_INDEX: Final = {k: i for i, k in enumerate(OUTPUT_KEYS)}
"""Position of each output in the tuple of :meth:`EngineModel.advance`."""

_DESIGN_AMBIENT: Final = Ambient()
_NOMINAL: Final = Health()


class TrimError(UserError):
    """No steady state at the requested condition."""


@dataclass(frozen=True, slots=True)
class Sizing:
    """Constants derived from :class:`EngineParams` so that the model passes exactly through
    the design point (ISO ambient, new engine, rated load and PT speed)."""

    w_air_kgps: float
    wch_design: float  # corrected choke flow of the design speed line [kg/s]
    przero_design_m1: float  # zero-flow pressure ratio - 1 on the design speed line
    wc3_design: float  # combustor corrected flow W3 sqrt(T3)/p3 at design
    k_ct: float  # CT flow capacity [kg K^0.5 / (s Pa)]
    k_pt: float  # PT flow capacity
    dh_ct_design: float  # CT isentropic enthalpy drop at design [J/kg]
    dh_pt_design: float
    j_pt_kgm2: float  # PT train polar inertia referred to PT speed
    p3_pa: float
    p45_pa: float
    t4_k: float
    wc_design: float  # compressor corrected flow at design [kg/s]
    pr_surge_design: float  # surge line's pressure ratio at the design corrected flow


def _brentq(f, lo: float, hi: float) -> float:
    from scipy.optimize import brentq

    return float(brentq(f, lo, hi, xtol=1e-12, rtol=1e-13, maxiter=200))


def size_engine(p: EngineParams) -> Sizing:
    """Solve the design point: the air flow that gives ``rated_power_w`` at
    ``wf_full_load_kgps``, and the turbine flow capacities that pass it."""
    amb = _DESIGN_AMBIENT
    t2 = amb.t0_k
    p2 = amb.p0_pa * (1.0 - p.inlet_loss_frac)
    p3 = p.pr_design * p2
    p4 = p3 * (1.0 - p.comb_loss_design_frac)
    p5 = amb.p0_pa / (1.0 - p.exhaust_loss_frac)
    t3, cp_c = compression_t_out_k(t2, p.pr_design, p.eta_comp_design)
    wf = p.wf_full_load_kgps

    def cycle(w2: float) -> tuple[float, ...]:
        far = wf / w2
        heat = wf * p.fuel_lhv_j_per_kg * p.comb_eff_design
        t4, _ = combustor_t_out_k(t3, w2, wf, far, heat)
        w4 = w2 + wf
        pw_ct_needed = w2 * cp_c * (t3 - t2) / p.eta_mech_gg

        def ct_err(pr_ct: float) -> float:
            t45, _, _, cp = turbine_t_out_k(t4, pr_ct, far, 1.0, 0.0, p.eta_ct_design)
            return w4 * cp * (t4 - t45) - pw_ct_needed

        pr_ct = _brentq(ct_err, 1.0001, 40.0)
        t45, _, dh_ct, _ = turbine_t_out_k(t4, pr_ct, far, 1.0, 0.0, p.eta_ct_design)
        p45 = p4 / pr_ct
        t5, _, dh_pt, cp = turbine_t_out_k(t45, p45 / p5, far, 1.0, 0.0, p.eta_pt_design)
        pw_pt = w4 * cp * (t45 - t5)
        pe = (pw_pt - p.train_loss_rated_frac * p.rated_power_w) * p.eta_gearbox \
            * p.eta_generator
        return pe, t4, p45, t45, dh_ct, dh_pt

    try:
        w2 = _brentq(lambda w: cycle(w)[0] - p.rated_power_w, wf / 0.045, wf / 0.01)
    except ValueError:
        raise UserError(
            "EngineParams: no design point: rated_power_w cannot be reached with "
            "wf_full_load_kgps and these component efficiencies (check the fuel flow)") from None
    _, t4, p45, t45, dh_ct, dh_pt = cycle(w2)
    if p45 / p5 <= 1.05:
        raise UserError("EngineParams: no design point: nothing left for the power turbine")
    w4 = w2 + wf
    s_lin = p.stodola_linear_frac

    def capacity(w: float, p_in: float, p_out: float, t_in: float) -> float:
        w_unit, _, _ = stodola_flow_kgps(1.0, p_in, p_out, t_in, s_lin)
        return w / w_unit

    theta = t2 / T_REF_K
    delta = p2 / P_REF_PA
    w2c = w2 * math.sqrt(theta) / delta
    r_d = p.comp_r_design
    omega_pt = p.npt_rated_rpm * RPM_TO_RAD_S
    return Sizing(
        w_air_kgps=w2,
        wch_design=w2c / (1.0 - r_d ** p.comp_line_exponent),
        przero_design_m1=(p.pr_design - 1.0) / r_d,
        wc3_design=w2 * math.sqrt(t3) / p3,
        k_ct=capacity(w4, p4, p45, t4),
        k_pt=capacity(w4, p45, p5, t45),
        dh_ct_design=dh_ct,
        dh_pt_design=dh_pt,
        j_pt_kgm2=2.0 * p.h_pt_train_s * p.rated_power_w / (omega_pt * omega_pt),
        p3_pa=p3,
        p45_pa=p45,
        t4_k=t4,
        wc_design=w2c,
        pr_surge_design=p.pr_design * (1.0 + 0.01 * p.surge_margin_design_pct),
    )


class EngineModel:
    """Twin-shaft industrial gas turbine driving a load (an island generator by default).

    Pure: no method mutates the model or its arguments; every call with the same arguments
    returns the same result. ``derivatives``, ``outputs`` and ``step`` are scalar ``math``
    code (the per-frame hot path); ``trim`` uses scipy.
    """

    state_names: tuple[str, ...] = STATE_NAMES
    output_keys: tuple[str, ...] = OUTPUT_KEYS
    health_params: frozenset[str] = frozenset(HEALTH_PARAMS)  # plant.engine.EngineCore

    def __init__(self, params: EngineParams | None = None) -> None:
        self.params = params if params is not None else EngineParams()
        self.sizing = size_engine(self.params)
        p, s = self.params, self.sizing
        # Constants unpacked once for the hot path.
        self._c = (
            p.inlet_loss_frac, p.exhaust_loss_frac, 1.0 / p.ngg_design_rpm,
            1.0 / p.npt_rated_rpm, s.wch_design, s.przero_design_m1, p.comp_line_exponent,
            p.comp_flow_speed_exponent, p.comp_pr_speed_exponent, p.comp_r_design,
            p.comp_eff_speed_coeff, p.comp_eff_line_coeff, p.eta_comp_design,
            p.fuel_lhv_j_per_kg * p.comb_eff_design, p.far_lbo, p.far_stoich,
            p.comb_loss_design_frac,
            s.wc3_design, s.k_ct, s.k_pt, p.stodola_linear_frac, s.dh_ct_design,
            s.dh_pt_design, p.eta_ct_design, p.eta_pt_design, p.load_speed_exponent,
            p.train_loss_rated_frac * p.rated_power_w, 1.0 / (p.eta_gearbox * p.eta_generator),
            p.eta_mech_gg, p.j_gg_kgm2, s.j_pt_kgm2, R_J_PER_KG_K / p.v_comb_m3,
            R_J_PER_KG_K / p.v_itd_m3, 0.05 * p.ngg_design_rpm * RPM_TO_RAD_S,
            0.05 * p.npt_rated_rpm * RPM_TO_RAD_S,
        )
        self._surge = (1.0 / s.wc_design, s.pr_surge_design, p.surge_line_exponent)
        self._grid_w = p.grid_stiffness_pu * p.rated_power_w  # synchronising power per pu speed

    # ------------------------------------------------------------------ hot path
    def _eval(self, x: tuple[float, ...], wf: float, load_w: float, amb: Ambient,
              h: Health) -> tuple[float, ...]:
        """Everything at one state: derivatives, Jacobian terms, stations and powers."""
        (dp_in, dp_exh, inv_ngg_d, inv_npt_r, wch_d, prz_m1, m_line, kw, kp, r_d, ea, eb,
         eta_c_d, heat_per_wf, far_lbo, far_st, dp_comb_d, wc3_d, k_ct, k_pt, s_lin, dh_ct_d,
         dh_pt_d, eta_ct_d, eta_pt_d, k_load, loss_r, inv_eta_train, eta_m, j_gg, j_pt, rv3,
         rv45, om_gg_min, om_pt_min) = self._c
        ngg, npt, p3, p45, flame = x
        # Negative demands mean "none"; non-finite or absurd ones are a caller's bug.
        if not (0.0 <= wf < 1e3):
            if not -1e3 < wf < 0.0:
                raise ValueError(f"wf_kgps must be finite and below 1000 kg/s, got {wf!r}")
            wf = 0.0
        if not (0.0 <= load_w < 1e12):
            if not -1e12 < load_w < 0.0:
                raise ValueError(f"load_w must be finite and below 1e12 W, got {load_w!r}")
            load_w = 0.0
        if ngg < 0.0:
            ngg = 0.0
        if npt < 0.0:
            npt = 0.0
        if p3 < 1e3:
            p3 = 1e3
        if p45 < 1e3:
            p45 = 1e3
        t0 = amb.t0_k
        p0 = amb.p0_pa
        # Inlet and compressor.
        t2 = t0
        p2 = p0 * (1.0 - dp_in)
        sqrt_theta = math.sqrt(t2 / T_REF_K)
        delta = p2 / P_REF_PA
        n_rel = ngg * inv_ngg_d / sqrt_theta
        pr = p3 / p2
        wc, dwc_dpr, eta_rel = compressor_map(n_rel, pr, wch_d, prz_m1, m_line, kw, kp, r_d,
                                              ea, eb)
        flow = h.comp_flow * delta / sqrt_theta
        w2 = flow * wc
        dw2_dp3 = flow * dwc_dpr / p2
        eta_c = eta_c_d * eta_rel * h.comp_eff
        if eta_c < 0.2:
            eta_c = 0.2
        t3, cp_c = compression_t_out_k(t2, pr, eta_c)
        pw_comp = w2 * cp_c * (t3 - t2)
        # Combustor: loss ~ corrected flow squared, heat release, lean blow-out.
        w2_safe = w2 if w2 > 1e-3 else 1e-3
        far = wf / w2_safe
        lit = flame > 0.5 and far >= far_lbo and wf > 0.0
        # Fuel beyond stoichiometric finds no oxygen: caps T4 when a compressor near zero
        # flow is over-fuelled.
        burnt = wf if far <= far_st else far_st * w2_safe
        heat = heat_per_wf * h.comb_eff * burnt if lit else 0.0
        t4, _ = combustor_t_out_k(t3, w2, wf, far, heat)
        wc3 = w2 * math.sqrt(t3) / p3 / wc3_d
        loss = dp_comb_d * wc3 * wc3
        if loss > 0.3:
            loss = 0.3
        p4 = p3 * (1.0 - loss)
        # Compressor turbine.
        w4, dw4_dp4, dw4_dp45 = stodola_flow_kgps(k_ct * h.ct_flow, p4, p45, t4, s_lin)
        t45, eta_ct, _, cp_ct = turbine_t_out_k(t4, p4 / p45, far, ngg * inv_ngg_d, dh_ct_d,
                                                eta_ct_d * h.ct_eff)
        pw_ct = (w4 if w4 > 0.0 else 0.0) * cp_ct * (t4 - t45)
        # Power turbine and exhaust.
        p5 = p0 / (1.0 - dp_exh)
        w45, dw45_dp45, _ = stodola_flow_kgps(k_pt, p45, p5, t45, s_lin)
        u_pt = npt * inv_npt_r
        t5, eta_pt, _, cp_pt = turbine_t_out_k(t45, p45 / p5, far, u_pt, dh_pt_d,
                                               eta_pt_d * h.pt_eff)
        pw_pt = (w45 if w45 > 0.0 else 0.0) * cp_pt * (t45 - t5)
        # Island load and train losses.
        pe = load_w * u_pt if k_load == 1.0 else load_w * u_pt ** k_load
        if self._grid_w:  # on the grid: the bus's synchronising power holds the speed
            pe += self._grid_w * (u_pt - 1.0)
        pw_loss = loss_r * u_pt * u_pt
        # Shaft dynamics: J w dw/dt = net power.
        om_gg = ngg * RPM_TO_RAD_S
        om_pt = npt * RPM_TO_RAD_S
        dngg = (eta_m * pw_ct - pw_comp) / (j_gg * (om_gg if om_gg > om_gg_min else om_gg_min)
                                            * RPM_TO_RAD_S)
        dnpt = (pw_pt - pe * inv_eta_train - pw_loss) / (
            j_pt * (om_pt if om_pt > om_pt_min else om_pt_min) * RPM_TO_RAD_S)
        # Volumes (isothermal filling at the volume temperature).
        c3 = rv3 * t3
        c45 = rv45 * t45
        dp3 = c3 * (w2 + wf - w4)
        dp45 = c45 * (w4 - w45)
        dw4_dp3 = dw4_dp4 * (1.0 - loss)
        j33 = c3 * (dw2_dp3 - dw4_dp3)
        j34 = -c3 * dw4_dp45
        j43 = c45 * dw4_dp3
        j44 = c45 * (dw4_dp45 - dw45_dp45)
        flameout = 0.0 if lit else 1.0
        inv_wc_d, pr_s_d, b_surge = self._surge
        wc_rel = h.comp_flow * wc * inv_wc_d  # the flow through the machine, corrected
        pr_s = surge_pressure_ratio(wc_rel, pr_s_d, b_surge)
        # Derivatives, Jacobian terms, then the outputs in OUTPUT_KEYS order.
        return (dngg, dnpt, dp3, dp45, j33, j34, j43, j44,
                ngg, npt, p0, p2, p3, p4, p45, p5, t0, t2, t3, t4, t45, t5, wf, w2, w4, w45,
                far, pr, n_rel, eta_c, eta_ct, eta_pt, pw_comp, pw_ct, pw_pt, pw_loss, pe,
                load_w, wc_rel, pr_s, surge_margin_pct(pr_s, pr), flameout)

    def derivatives(self, x: tuple[float, ...], wf_kgps: float, load_w: float,
                    ambient: Ambient = _DESIGN_AMBIENT, health: Health = _NOMINAL
                    ) -> tuple[float, ...]:
        """dx/dt in :attr:`state_names` order (rpm/s, rpm/s, Pa/s, Pa/s, 0)."""
        e = self._eval(x, wf_kgps, load_w, ambient, health)
        return (e[0], e[1], e[2], e[3], 0.0)

    def outputs(self, x: tuple[float, ...], wf_kgps: float, load_w: float,
                ambient: Ambient = _DESIGN_AMBIENT, health: Health = _NOMINAL
                ) -> dict[str, float]:
        """Engine stations and powers at state ``x`` (keys :data:`OUTPUT_KEYS`)."""
        return self._outputs(self._eval(x, wf_kgps, load_w, ambient, health))

    @staticmethod
    def _outputs(e: tuple[float, ...]) -> dict[str, float]:
        return dict(zip(OUTPUT_KEYS, e[8:], strict=False))  # lengths fixed by _eval

    def step(self, x: tuple[float, ...], wf_kgps: float, load_w: float,
             ambient: Ambient = _DESIGN_AMBIENT, health: Health = _NOMINAL,
             dt_s: float = 0.01) -> tuple[tuple[float, ...], dict[str, float]]:
        """Advance ``dt_s`` seconds with constant inputs; return (x_next, outputs at x_next).

        Sub-steps of at most ``max_substep_s``: speeds by explicit Euler, pressures by
        linearly implicit Euler, (I - h J) dp = h f(p). The flame, once out (fuel-air ratio
        below ``far_lbo`` or no fuel), stays out.
        """
        x, out = self.advance(x, wf_kgps, load_w, ambient, health, dt_s)
        return x, dict(zip(OUTPUT_KEYS, out, strict=True))

    def advance(self, x: tuple[float, ...], wf_kgps: float, load_w: float,
                ambient: Ambient = _DESIGN_AMBIENT, health: Health = _NOMINAL,
                dt_s: float = 0.01) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """:meth:`step` with the outputs as a tuple in :data:`OUTPUT_KEYS` order (index
        them with :data:`OUTPUT_INDEX`), for a caller that reads a few of them."""
        if not (0.0 < dt_s <= 10.0):
            raise ValueError(f"dt_s must be in (0, 10] s, got {dt_s!r}")
        n_sub = max(1, math.ceil(dt_s / self.params.max_substep_s - 1e-9))
        h = dt_s / n_sub
        ev = self._eval
        ngg, npt, p3, p45, flame = x
        e = ev(x, wf_kgps, load_w, ambient, health)
        for _ in range(n_sub):
            if e[-1] > 0.5:
                flame = 0.0
            a11 = 1.0 - h * e[4]
            a12 = -h * e[5]
            a21 = -h * e[6]
            a22 = 1.0 - h * e[7]
            b1 = h * e[2]
            b2 = h * e[3]
            det = a11 * a22 - a12 * a21
            if det > 1e-12 or det < -1e-12:
                d3 = (b1 * a22 - a12 * b2) / det
                d45 = (a11 * b2 - a21 * b1) / det
            else:
                d3, d45 = b1, b2
            ngg = ngg + h * e[0]
            npt = npt + h * e[1]
            p3 = p3 + d3
            p45 = p45 + d45
            if ngg < 0.0:
                ngg = 0.0
            if npt < 0.0:
                npt = 0.0
            x = (ngg, npt, p3, p45, flame)
            e = ev(x, wf_kgps, load_w, ambient, health)
        return x, e[8:]

    def shaft_power_errors(self, out: dict[str, float]) -> tuple[float, float]:
        """Relative shaft power balance errors of ``outputs`` (gas generator, PT train):
        (eta_mech CT power - compressor power) / compressor power and
        (PT power - pe / (eta_gearbox eta_generator) - train losses) / PT power.
        Both are zero at a steady state."""
        p = self.params
        gg = (p.eta_mech_gg * out["pw_ct"] - out["pw_comp"]) / max(out["pw_comp"], 1.0)
        demand = out["pe"] / (p.eta_gearbox * p.eta_generator) + out["pw_loss"]
        pt = (out["pw_pt"] - demand) / max(out["pw_pt"], 1.0)
        return gg, pt

    # ------------------------------------------------------------------ steady state
    def design_state(self) -> tuple[float, ...]:
        """State at the design point (exact steady state at rated load, ISO, new engine)."""
        p, s = self.params, self.sizing
        return (p.ngg_design_rpm, p.npt_rated_rpm, s.p3_pa, s.p45_pa, 1.0)

    def trim(self, load_w: float, ambient: Ambient = _DESIGN_AMBIENT,
             health: Health = _NOMINAL, npt_rpm: float | None = None) -> OperatingPoint:
        """Steady state at electrical load ``load_w`` [W] and PT speed ``npt_rpm`` (rated if
        None): solves dNgg/dt = dNpt/dt = dp3/dt = dp45/dt = 0 for (Ngg, p3, p45, Wf).

        Raises :class:`TrimError` when there is no steady state (load beyond what the engine
        can give, flame-out, or the solver does not converge).
        """
        from scipy.optimize import root

        p, s = self.params, self.sizing
        npt = p.npt_rated_rpm if npt_rpm is None else float(npt_rpm)
        load = float(load_w)
        if not (math.isfinite(load) and 0.0 <= load <= 3.0 * p.rated_power_w):
            raise TrimError(f"trim: load_w must be in [0, {3.0 * p.rated_power_w:g}] W, "
                            f"got {load_w!r}")
        if not (math.isfinite(npt) and 0.3 * p.npt_rated_rpm <= npt <= 1.3 * p.npt_rated_rpm):
            raise TrimError(f"trim: npt_rpm must be within 30-130 % of rated "
                            f"({p.npt_rated_rpm:g} rpm), got {npt_rpm!r}")
        scale = (p.ngg_design_rpm, s.p3_pa, s.p45_pa, p.wf_full_load_kgps)

        def residual(z: list[float]) -> list[float]:
            x = (z[0] * scale[0], npt, z[1] * scale[1], z[2] * scale[2], 1.0)
            d = self.derivatives(x, z[3] * scale[3], load, ambient, health)
            return [d[0] / scale[0], d[1] / npt, d[2] / scale[1], d[3] / scale[2]]

        def solve(z0: list[float]) -> list[float] | None:
            try:
                sol = root(residual, z0, method="hybr", options={"xtol": 1e-12})
            except (ValueError, ZeroDivisionError, OverflowError):
                return None
            z = [float(v) for v in sol.x]
            if not all(math.isfinite(v) for v in z) or min(z) <= 0.0:
                return None
            if max(abs(r) for r in residual(z)) > 1e-9:
                return None
            return z

        frac = load / p.rated_power_w
        # Initial guess: the shape of the nominal operating line (relative to design).
        f = min(max(frac, 0.0), 1.5)
        z = solve([0.52 + 0.48 * f ** 0.5, 0.175 + 0.825 * f ** 0.7,
                   0.28 + 0.72 * f ** 0.8, 0.1 + 0.9 * f ** 0.85])
        if z is None:
            # Continuation in load from the design point.
            z = [1.0, 1.0, 1.0, 1.0]
            for k in range(1, 21):
                f = 1.0 + (frac - 1.0) * k / 20.0
                target = load
                load = f * p.rated_power_w
                z_new = solve(z)
                load = target
                if z_new is None:
                    z = None
                    break
                z = z_new
        if z is None:
            raise TrimError(f"trim: no steady state at load {load_w:g} W, Npt {npt:g} rpm, "
                            f"{ambient}, {health}")
        x = (z[0] * scale[0], npt, z[1] * scale[1], z[2] * scale[2], 1.0)
        wf = z[3] * scale[3]
        out = self.outputs(x, wf, load, ambient, health)
        if out["t4"] > T_MAX_K - 10.0:
            raise TrimError(f"trim: no steady state at load {load_w:g} W within the model's "
                            f"validity (turbine inlet {out['t4']:.0f} K)")
        if out["flameout"] > 0.5:
            raise TrimError(f"trim: no steady state at load {load_w:g} W: the fuel-air ratio "
                            f"{out['far']:.4f} is below the lean blow-out limit {p.far_lbo}")
        return OperatingPoint(x=x, wf_kgps=wf, load_w=load, outputs=out)
