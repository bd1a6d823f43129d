"""Gas properties of dry air and of its combustion products.

Specific heat at constant pressure from the polynomials of Walsh & Fletcher, *Gas Turbine
Performance* (2nd ed., section 3.5, formula F3.23): ``cp = sum A_i (T/1000)^i`` [kJ/(kg K)]
for dry air, plus ``far / (1 + far) * sum B_i (T/1000)^i`` for the products of a hydrocarbon
fuel burnt in air. The B polynomial is for kerosene-like fuel; for natural gas it
underestimates cp of the products by about 1 %, which we accept (documented in docs/engine.md).

Each process is evaluated with cp and gamma at its mean temperature (a documented
simplification of integrating enthalpy and entropy tables). The gas constant is that of dry air
for air and products alike. Valid 200-2000 K; inputs outside are clamped, so a model pushed
outside its envelope stays finite.
"""

from __future__ import annotations

from typing import Final

R_J_PER_KG_K: Final = 287.05
"""Gas constant of dry air and (approximately) of lean combustion products [J/(kg K)]."""

T_MIN_K: Final = 200.0
T_MAX_K: Final = 2000.0

# Walsh & Fletcher F3.23 [kJ/(kg K)]: dry air A0..A8, products correction B0..B7; the
# functions below spell them out for speed (tests check they agree).
AIR_CP_COEFFS: Final = (0.992313, 0.236688, -1.852148, 6.083152, -8.893933, 7.097112,
                        -3.234725, 0.794571, -0.081873)
PRODUCTS_CP_COEFFS: Final = (-0.718874, 8.747481, -15.863157, 17.254096, -10.233795, 3.081778,
                             -0.361112, -0.003919)


def cp_air_j_per_kg_k(t_k: float) -> float:
    """cp of dry air [J/(kg K)] at static temperature ``t_k`` [K] (W&F F3.23)."""
    # Coefficients written out (not looped) because this is on the per-frame hot path.
    tz = 0.2 if t_k < T_MIN_K else 2.0 if t_k > T_MAX_K else t_k * 1e-3
    return 1000.0 * (0.992313 + tz * (0.236688 + tz * (-1.852148 + tz * (6.083152 + tz * (
        -8.893933 + tz * (7.097112 + tz * (-3.234725 + tz * (0.794571 + tz * -0.081873))))))))


def cp_gas_j_per_kg_k(t_k: float, far: float) -> float:
    """cp of combustion products [J/(kg K)] at ``t_k`` [K], fuel-air ratio ``far`` [-]."""
    tz = 0.2 if t_k < T_MIN_K else 2.0 if t_k > T_MAX_K else t_k * 1e-3
    air = 0.992313 + tz * (0.236688 + tz * (-1.852148 + tz * (6.083152 + tz * (
        -8.893933 + tz * (7.097112 + tz * (-3.234725 + tz * (0.794571 + tz * -0.081873)))))))
    if far <= 0.0:
        return 1000.0 * air
    corr = -0.718874 + tz * (8.747481 + tz * (-15.863157 + tz * (17.254096 + tz * (
        -10.233795 + tz * (3.081778 + tz * (-0.361112 + tz * -0.003919))))))
    return 1000.0 * (air + far / (1.0 + far) * corr)


def gamma_from_cp(cp_j_per_kg_k: float) -> float:
    """Ratio of specific heats for an ideal gas with gas constant :data:`R_J_PER_KG_K`."""
    return cp_j_per_kg_k / (cp_j_per_kg_k - R_J_PER_KG_K)
