"""Table 2 of seed 2, computed from its Table 1 with the general diagnosis code."""

from __future__ import annotations

import numpy as np
import pytest

from instruments.studies.paper import (
    EQ17,
    LEAK_AFTER,
    LEAK_BEFORE,
    NORMS,
    TABLE1_BIAS,
    TABLE1_LEAK,
    TABLE1_NORMAL,
    TABLE2,
    paper_directions,
    table2,
)
from supervisor.coefficients.diagnosis import BIAS, error_vector, structure_directions

DIRS = {"Dir1": BIAS, "Dir2": LEAK_BEFORE, "Dir3": LEAK_AFTER}


def _tol(printed: float) -> float:
    """Half a unit of the printed last digit (0.5 is printed with one decimal)."""
    text = repr(printed)
    decimals = len(text.split(".")[1]) if "." in text else 0
    return 0.5 * 10.0**-decimals + 1e-9


@pytest.mark.parametrize("vector", ["E_bias", "E_leak"])
@pytest.mark.parametrize("direction", ["Dir1", "Dir2", "Dir3"])
def test_projections_match_table2(vector: str, direction: str) -> None:
    got = table2()[vector]["projections"][DIRS[direction]]
    want = TABLE2[direction][vector]
    assert abs(got - want) <= _tol(want), (vector, direction, got, want)


@pytest.mark.parametrize("vector", ["E_bias", "E_leak"])
def test_norms_match_paper(vector: str) -> None:
    got = table2()[vector]["norm_E"]
    assert abs(got - NORMS[vector]) <= _tol(NORMS[vector])


def test_isolation_names_the_right_path() -> None:
    t = table2()
    assert t["E_bias"]["isolated"] == BIAS
    assert t["E_leak"]["isolated"] == LEAK_AFTER
    assert t["E_bias"]["detected"] and t["E_leak"]["detected"]


def test_e_bias_entries_match_the_printed_vector() -> None:
    # The paper's E comes from unrounded coefficients; Table 1 prints three digits, so each
    # entry is known to within the rounding of a_i and b_i carried through (b - a)/a.
    printed = np.array([0.103, 0.104, 0.103, 0.103, 0.097, 0.103])
    a, b = np.array(TABLE1_NORMAL), np.array(TABLE1_BIAS)
    ra = np.array([0.005, 0.005, 0.005, 0.0005, 0.0005, 0.0005])  # half a printed digit
    rb = ra
    tol = rb / np.abs(a) + np.abs(b) * ra / a**2 + 0.0005
    e = error_vector(a, b)
    assert np.all(np.abs(e - printed) <= tol), (e, printed, tol)


def test_directions_are_unit_vectors_of_eqs_25_to_27() -> None:
    d = paper_directions()
    for v in d.values():
        assert np.linalg.norm(v) == pytest.approx(1.0)
    assert np.count_nonzero(d[BIAS]) == 6
    assert list(np.nonzero(d[LEAK_BEFORE])[0]) == [0, 1, 2, 3]
    assert list(np.nonzero(d[LEAK_AFTER])[0]) == [4, 5]


def test_eq11_on_eq17_gives_dir3_but_not_the_printed_dir2() -> None:
    # Eq. 11 (1 where the regressor contains the path's input) gives eq. 27's Dir3 for the
    # speed path exactly; for the throttle path it gives (0 1 1 1 0 1), not eq. 26's
    # (1 1 1 1 0 0), and Table 2's Dir2 column is only reproduced with eq. 26 as printed.
    d11 = structure_directions(EQ17)
    printed = paper_directions()
    assert np.allclose(d11["rpm"], printed[LEAK_AFTER])
    assert list(np.nonzero(d11["tps"])[0]) == [1, 2, 3, 5]
    e_leak = np.abs(error_vector(TABLE1_NORMAL, TABLE1_LEAK))
    assert abs(e_leak @ printed[LEAK_BEFORE] - TABLE2["Dir2"]["E_leak"]) <= 0.005
    assert abs(e_leak @ d11["tps"] - TABLE2["Dir2"]["E_leak"]) > 0.05
