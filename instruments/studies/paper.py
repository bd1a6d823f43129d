"""The paper's own numbers (seed 2, §2.3): Table 1 coefficients, eq. 25–27 directions.

Only data lives here; the computation of E, ‖E‖ and the projections is the general code of
:mod:`supervisor.coefficients.diagnosis`. :func:`table2` rebuilds Table 2 from Table 1.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from supervisor.coefficients.diagnosis import BIAS, assess, unit
from supervisor.coefficients.model import Structure

#: eq. 17: V_MAF = C0 + C01 V_TPS + C02 V_TPS² + C03 V_TPS³ + C10 V_RPM + C11 V_TPS V_RPM
EQ17 = Structure.from_names(("tps", "rpm"), ("1", "tps", "tps^2", "tps^3", "rpm", "tps*rpm"))

#: Table 1: model coefficients, normal and faulty operation (same order as EQ17).
TABLE1_NORMAL = (-3.88, 7.62, -3.30, 0.429, -0.292, 0.422)
TABLE1_BIAS = (-3.48, 6.83, -2.96, 0.385, -0.264, 0.379)
TABLE1_LEAK = (-4.03, 7.55, -3.31, 0.448, -0.039, 0.318)

#: eq. 19: ‖σ(a)‖₂ = 0.06 from five calibrations, rounded up to τ = 0.1.
TAU = 0.1

#: Table 2 as printed: projections of E_bias and E_leak on each direction.
TABLE2 = {
    "Dir1": {"E_bias": 0.25, "E_leak": 0.5},
    "Dir2": {"E_bias": 0.21, "E_leak": 0.05},
    "Dir3": {"E_bias": 0.14, "E_leak": 0.79},
}
#: ‖E‖₂ as printed under eq. 27.
NORMS = {"E_bias": 0.25, "E_leak": 0.90}

#: Path names of eqs. 25–27.
MAF_BIAS, LEAK_BEFORE, LEAK_AFTER = BIAS, "leak_before_throttle", "leak_after_throttle"


def paper_directions() -> dict[str, NDArray[np.float64]]:
    """Dir1–Dir3 of eqs. 25–27.

    Note that eq. 26 does not follow the eq. 11 rule literally: Dir2 marks the constant and the
    TPS-only terms, not the TPS·RPM cross term (which is marked by Dir3, the engine-speed path).
    Eq. 11 applied to eq. 17 would give (0 1 1 1 0 1) for the throttle path.
    """
    return {
        MAF_BIAS: unit([1, 1, 1, 1, 1, 1]),
        LEAK_BEFORE: unit([1, 1, 1, 1, 0, 0]),
        LEAK_AFTER: unit([0, 0, 0, 0, 1, 1]),
    }


def table2() -> dict[str, dict[str, object]]:
    """E, ‖E‖, projections and isolation for the bias and leak rows of Table 1."""
    dirs = paper_directions()
    out: dict[str, dict[str, object]] = {}
    for name, f in (("E_bias", TABLE1_BIAS), ("E_leak", TABLE1_LEAK)):
        out[name] = assess(TABLE1_NORMAL, f, TAU, dirs).as_dict()
    return out
