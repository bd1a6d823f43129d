"""Detection, isolation and estimation from coefficient changes (seed 2, §2.2, eqs. 5–15).

- :func:`error_vector`: ``E = S(H - F)``, ``S = diag(1/a_i)`` (eqs. 7–8).
- :func:`threshold_from_calibrations`: ``τ = κ‖σ(a)‖₂`` from repeated healthy calibrations
  (eq. 10).
- :func:`structure_directions`: one unit direction per input path, 1 where the regressor
  contains that input, 0 elsewhere (eq. 11), plus the all-ones sensor-bias direction.
- :func:`projections` / :func:`isolate`: ``ρ(j) = |E| · Dir_j`` and the largest (eqs. 12–13).
- :func:`fault_size`: ``δ = (y - y_ssᴴ) / y_ssᴴ`` (eqs. 14–15).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bus.errors import UserError
from supervisor.coefficients.model import Structure

BIAS = "sensor_bias"


def error_vector(healthy: ArrayLike, adapted: ArrayLike) -> NDArray[np.float64]:
    """Normalised coefficient change ``E = S(H - F)`` with ``S = diag(1/a_i)`` (eqs. 7–8)."""
    h = np.asarray(healthy, dtype=float)
    f = np.asarray(adapted, dtype=float)
    if h.shape != f.shape:
        raise UserError(f"H has {h.size} coefficients but F has {f.size}")
    if np.any(h == 0.0):
        raise UserError("a healthy coefficient is zero: E = S(H - F) is undefined (eq. 8)")
    return (h - f) / h


def threshold_from_calibrations(
    runs: ArrayLike, kappa: float = 1.0, normalised: bool = True
) -> tuple[NDArray[np.float64], float]:
    """Healthy coefficients and threshold from repeated calibrations (eq. 10).

    ``runs`` is (n_runs, X): each row the coefficients of one healthy calibration. Returns the
    mean (the healthy vector H of eq. 5) and ``τ = κ‖σ‖₂``. With ``normalised`` the spread is
    taken of ``a_i / mean(a_i)``, in the units of E (a design choice: eq. 10 takes σ of the raw
    coefficients, which only matches ‖E‖ when the coefficients are of order one, as in the
    paper's eq. 18).
    """
    a = np.atleast_2d(np.asarray(runs, dtype=float))
    if a.shape[0] < 2:
        raise UserError("the threshold needs at least two healthy calibrations")
    if kappa < 1.0:
        raise UserError(f"kappa must be >= 1 (eq. 10), got {kappa}")
    mean = a.mean(axis=0)
    sd = a.std(axis=0, ddof=1)
    if normalised:
        sd = sd / np.abs(mean)
    return mean, float(kappa * np.linalg.norm(sd))


def unit(v: ArrayLike) -> NDArray[np.float64]:
    """``Dir / ‖Dir‖₂`` (eq. 11)."""
    d = np.asarray(v, dtype=float)
    n = np.linalg.norm(d)
    if n == 0.0:
        raise UserError("a direction vector needs at least one non-zero entry")
    return d / n


def structure_directions(
    structure: Structure, paths: Mapping[str, Sequence[str]] | None = None
) -> dict[str, NDArray[np.float64]]:
    """Unit direction vectors from the regressor structure (eq. 11) plus the bias direction.

    ``paths`` maps a path name to the inputs whose regressors it marks; by default one path per
    input, named after it. A coefficient gets 1 in a path's direction when its regressor
    contains one of the path's inputs (power > 0). The sensor-bias direction (all ones) comes
    first: a multiplicative sensor error scales every coefficient alike.
    """
    if paths is None:
        paths = {name: (name,) for name in structure.inputs}
    dirs: dict[str, NDArray[np.float64]] = {BIAS: unit(np.ones(len(structure)))}
    for path, ins in paths.items():
        idx = []
        for name in ins:
            if name not in structure.inputs:
                raise UserError(f"path {path!r}: unknown input {name!r}")
            idx.append(structure.inputs.index(name))
        d = [1.0 if any(p[i] > 0 for i in idx) else 0.0 for p in structure.regressors]
        dirs[path] = unit(d)
    return dirs


def projections(
    e: ArrayLike, directions: Mapping[str, ArrayLike], signed: bool = False
) -> dict[str, float]:
    """``ρ(j) = |E| · Dir_j`` for every direction (eq. 12; ``signed`` uses E itself)."""
    ev = np.asarray(e, dtype=float)
    v = ev if signed else np.abs(ev)
    out = {}
    for name, d in directions.items():
        dv = np.asarray(d, dtype=float)
        if dv.shape != v.shape:
            raise UserError(f"direction {name!r} has {dv.size} entries, E has {v.size}")
        out[name] = float(v @ dv)
    return out


def isolate(proj: Mapping[str, float]) -> str:
    """Name of the largest projection (eq. 13)."""
    if not proj:
        raise UserError("no directions to isolate on")
    return max(proj, key=lambda k: proj[k])


def fault_size(y: ArrayLike, y_healthy: ArrayLike) -> NDArray[np.float64]:
    """``δ = (y - y_ssᴴ) / y_ssᴴ`` (eq. 15): the fractional error against the healthy model."""
    yy = np.asarray(y, dtype=float)
    yh = np.asarray(y_healthy, dtype=float)
    return (yy - yh) / yh


@dataclass(frozen=True)
class Assessment:
    """One evaluation of eqs. 7–13 for a healthy and an adapted coefficient vector."""

    e: tuple[float, ...]
    norm: float
    tau: float
    detected: bool
    projections: dict[str, float]
    isolated: str | None

    def as_dict(self) -> dict[str, object]:
        return {
            "E": list(self.e),
            "norm_E": self.norm,
            "tau": self.tau,
            "detected": self.detected,
            "projections": dict(self.projections),
            "isolated": self.isolated,
        }


def assess(
    healthy: ArrayLike, adapted: ArrayLike, tau: float, directions: Mapping[str, ArrayLike]
) -> Assessment:
    """E, ‖E‖₂ against τ (eq. 9), projections and, when detected, the isolated path."""
    e = error_vector(healthy, adapted)
    norm = float(np.linalg.norm(e))
    proj = projections(e, directions)
    detected = norm > tau
    return Assessment(
        tuple(float(x) for x in e), norm, float(tau), detected, proj,
        isolate(proj) if detected else None,
    )
