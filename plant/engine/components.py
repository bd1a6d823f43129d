"""Component characteristics: pure scalar functions, SI units, no state.

Each function evaluates one component at one operating condition; :mod:`plant.engine.model`
wires them into the engine. Gas properties are taken at the mean temperature of each process
(:mod:`plant.engine.gas`), estimated with a fixed gamma: one cp evaluation per process.
"""

from __future__ import annotations

import math

from plant.engine.gas import R_J_PER_KG_K, cp_air_j_per_kg_k, cp_gas_j_per_kg_k

T_REF_K = 288.15
P_REF_PA = 101325.0


def compressor_map(n_rel: float, pr: float, wch_design: float, przero_design_m1: float,
                   line_exp: float, flow_speed_exp: float, pr_speed_exp: float,
                   r_design: float, eff_speed_coeff: float, eff_line_coeff: float
                   ) -> tuple[float, float, float]:
    """Analytic compressor map.

    ``n_rel`` is the corrected speed N / sqrt(T2 / 288.15 K) over its design value, ``pr`` the
    pressure ratio p3/p2. A speed line runs from choke (r = 0, flow ``w_choke``) to the zero-flow
    pressure ratio (r = 1):

        w_choke(n) = wch_design n^kw,   PR0(n) - 1 = (PR0_design - 1) n^kp,
        r = (PR - 1) / (PR0(n) - 1),    w = w_choke (1 - r^m)

    continued linearly (slope at r = 1) beyond r = 1 and clamped at zero flow: surge and
    reverse flow are outside the model. Efficiency relative to its peak (the design point):

        eta_rel = 1 / (1 + a (n - 1)^2 + b (r - r_design)^2)

    Returns (corrected flow [kg/s], d(corrected flow)/d(PR) [kg/s], eta_rel [-]).
    """
    n = n_rel if n_rel > 1e-3 else 1e-3
    wch = wch_design * n ** flow_speed_exp
    span = przero_design_m1 * n ** pr_speed_exp
    r = (pr - 1.0) / span
    if r <= 0.0:
        w, dw_dpr = wch, 0.0
    elif r < 1.0:
        rm1 = r ** (line_exp - 1.0)
        w = wch * (1.0 - rm1 * r)
        dw_dpr = -wch * line_exp * rm1 / span
    else:
        dw_dpr = -wch * line_exp / span
        w = wch * line_exp * (1.0 - r)  # negative: clamped below
        if w < 0.0:
            w = 0.0
    dn = n - 1.0
    dr = r - r_design
    eta_rel = 1.0 / (1.0 + eff_speed_coeff * dn * dn + eff_line_coeff * dr * dr)
    return w, dw_dpr, eta_rel


def surge_pressure_ratio(wc_rel: float, pr_surge_design: float, exponent: float) -> float:
    """Pressure ratio on the surge line at the corrected flow ``wc_rel`` = Wc / Wc_design of
    the compressor (its ``comp_flow`` health multiplier included: the line is fixed in corrected
    flow and pressure ratio, deterioration moves the speed lines, not the line; docs/engine.md
    "Surge line").

        PR_surge - 1 = (PR_surge,design - 1) wc_rel^b

    a power law in corrected flow through the design point's surge point
    PR_surge,design = PR_design (1 + SM_design / 100). At zero flow PR_surge = 1, so a
    compressor pushed past its zero-flow pressure ratio has a negative margin.
    """
    w = wc_rel if wc_rel > 0.0 else 0.0
    return 1.0 + (pr_surge_design - 1.0) * w ** exponent


def surge_margin_pct(pr_surge: float, pr: float) -> float:
    """Surge margin [%] at constant corrected flow, SM = (PR_surge - PR) / PR x 100 (the
    definition of T-MATS's compressor block). 0 or less: on or beyond the surge line."""
    return (pr_surge - pr) / (pr if pr > 1e-9 else 1e-9) * 100.0


def compression_t_out_k(t_in_k: float, pr: float, eta: float) -> tuple[float, float]:
    """Exit total temperature [K] and mean cp [J/(kg K)] of a compression of air.

    T_out = T_in (1 + (PR^((gamma-1)/gamma) - 1) / eta), with cp and gamma at the mean
    temperature of a first estimate made with gamma = 1.4.
    """
    if pr < 1.0:
        pr = 1.0
    t_guess = t_in_k * (1.0 + (pr ** 0.2857 - 1.0) / eta)
    cp = cp_air_j_per_kg_k(0.5 * (t_in_k + t_guess))
    t_out = t_in_k * (1.0 + (pr ** (R_J_PER_KG_K / cp) - 1.0) / eta)
    return t_out, cp


def combustor_t_out_k(t_in_k: float, w_air_kgps: float, wf_kgps: float, far: float,
                      heat_w: float) -> tuple[float, float]:
    """Combustor exit temperature [K] and mean cp of the products [J/(kg K)].

    Energy balance (W_air + Wf) cp_gas(T_mean, far) (T4 - T3) = heat release [W], T_mean
    from a first estimate with cp = 1150 J/(kg K).
    """
    w_out = w_air_kgps + wf_kgps
    if w_out < 1e-6:
        w_out = 1e-6
    cp = cp_gas_j_per_kg_k(t_in_k + 0.5 * heat_w / (w_out * 1150.0), far)
    return t_in_k + heat_w / (w_out * cp), cp


def turbine_t_out_k(t_in_k: float, pr: float, far: float, u_rel: float, dh_is_design: float,
                    eta_peak: float) -> tuple[float, float, float, float]:
    """Expansion through a turbine stage group.

    Isentropic enthalpy drop dh_is = cp T_in (1 - PR^(-(gamma-1)/gamma)) [J/kg]; velocity
    ratio relative to design nu = u_rel / sqrt(dh_is / dh_is_design), ``u_rel`` = N / N_design;
    efficiency eta = eta_peak 2 nu / (1 + nu^2) (peak at the design velocity ratio, smooth
    fall-off either side, positive everywhere). ``dh_is_design <= 0`` means "at design":
    eta = eta_peak. T_out = T_in - eta dh_is / cp. cp and gamma are taken at the mean
    temperature of a first estimate made with gamma = 1.333 and eta = eta_peak.

    Returns (T_out [K], eta [-], dh_is [J/kg], mean cp [J/(kg K)]).
    """
    if pr < 1.0:
        pr = 1.0
    t_guess = t_in_k * (1.0 - eta_peak * (1.0 - pr ** -0.25))
    cp = cp_gas_j_per_kg_k(0.5 * (t_in_k + t_guess), far)
    fac = 1.0 - pr ** (-R_J_PER_KG_K / cp)
    dh_is = cp * t_in_k * fac
    eta = eta_peak
    if dh_is_design > 0.0:
        q = dh_is / dh_is_design
        den = q + u_rel * u_rel
        eta = eta_peak * 2.0 * u_rel * math.sqrt(q) / den if den > 1e-12 else 0.0
    return t_in_k * (1.0 - eta * fac), eta, dh_is, cp


def stodola_flow_kgps(k_flow: float, p_in_pa: float, p_out_pa: float, t_in_k: float,
                      s_lin: float) -> tuple[float, float, float]:
    """Turbine flow capacity, Stodola's ellipse law [kg/s] and its pressure derivatives.

    W = K p_in / sqrt(T_in) sqrt(s), s = 1 - (p_out / p_in)^2; K [kg K^0.5/(s Pa)]. For
    s < ``s_lin`` sqrt(s) is replaced by the line through 0 and (s_lin, sqrt(s_lin)), so the
    slope is finite at zero expansion and reverse flow (s < 0) is defined.
    Returns (W, dW/dp_in, dW/dp_out) with T_in held constant.
    """
    c = k_flow / math.sqrt(t_in_k)
    p_in = p_in_pa if p_in_pa > 1.0 else 1.0
    ratio = p_out_pa / p_in
    s = 1.0 - ratio * ratio
    if s >= s_lin:
        root = math.sqrt(s)
        w = c * p_in * root
        # d(p_in sqrt(s))/dp_in = 1/sqrt(s), d/dp_out = -ratio/sqrt(s)
        return w, c / root, -c * ratio / root
    slope = 1.0 / math.sqrt(s_lin)
    w = c * p_in * s * slope
    # d(p_in s)/dp_in = 1 + ratio^2, d/dp_out = -2 ratio
    return w, c * slope * (1.0 + ratio * ratio), -2.0 * c * slope * ratio
