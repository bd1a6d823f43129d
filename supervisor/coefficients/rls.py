"""Online adaptation of the steady-state model (seed 2, §2.3.3).

:class:`RecursiveLeastSquares` is the textbook RLS with exponential forgetting ``λ``
(0.9997 in the paper). :class:`SteadyPointAdapter` applies it the way §2.3.3 prescribes for
persistency of excitation: one update per steady operating point, and only when the error
between the adapted model and the (ensemble-averaged) measurement exceeds a tolerance; a new
update needs the operating point to have moved. :class:`SteadyDetector` turns a stream of
samples into ensemble-averaged steady points.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bus.errors import UserError
from supervisor.coefficients.model import PolynomialModel


class RecursiveLeastSquares:
    """``θ_k = θ_{k-1} + K_k (y_k - φ_kᵀ θ_{k-1})`` with forgetting factor λ.

    ``K = Pφ / (λ + φᵀPφ)``, ``P ← (P - K φᵀ P) / λ``. ``p0`` is the initial covariance: a
    scalar (times identity) or a matrix, e.g. the inverse information of a calibration.
    """

    def __init__(self, theta0: ArrayLike, p0: float | ArrayLike, forgetting: float = 0.9997):
        if not 0.0 < forgetting <= 1.0:
            raise UserError(f"forgetting factor must be in (0, 1], got {forgetting}")
        self.theta = np.array(theta0, dtype=float)
        n = self.theta.size
        p = np.asarray(p0, dtype=float)
        self.p = p * np.eye(n) if p.ndim == 0 else p.copy()
        if self.p.shape != (n, n):
            raise UserError(f"initial covariance must be {n}x{n}")
        self.forgetting = float(forgetting)

    def update(self, phi: ArrayLike, y: float) -> float:
        """One RLS step; returns the a-priori error ``y - φᵀθ``."""
        f = np.asarray(phi, dtype=float)
        err = float(y - f @ self.theta)
        pf = self.p @ f
        k = pf / (self.forgetting + f @ pf)
        self.theta = self.theta + k * err
        self.p = (self.p - np.outer(k, pf)) / self.forgetting
        self.p = 0.5 * (self.p + self.p.T)  # keep P symmetric against round-off
        return err


@dataclass(frozen=True)
class AdapterConfig:
    """How the adapted model follows the measurements (seed 2 §2.3.3).

    - ``forgetting``: RLS forgetting factor λ (paper: 0.9997).
    - ``tolerance``: adapt only when ``|y - ŷ_F| > tolerance · |ŷ_F|`` (fraction of output).
    - ``prior_points``: weight of the healthy coefficients as the RLS prior, in equivalent
      steady points (P0 = inverse of ``prior_points`` times the mean calibration information).
      Small: a fault is followed within a few tens of points.
    - ``min_move``: the operating point must move by this much (each input divided by its
      model scale, Euclidean) before the next update: "once per point".
    """

    forgetting: float = 0.9997
    tolerance: float = 0.01
    prior_points: float = 2.0
    min_move: float = 0.02

    def __post_init__(self) -> None:
        if not 0.0 < self.forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {self.forgetting}")
        if not self.tolerance >= 0.0:
            raise ValueError(f"tolerance must be >= 0, got {self.tolerance}")
        if not self.prior_points > 0.0:
            raise ValueError(f"prior_points must be > 0, got {self.prior_points}")
        if not self.min_move >= 0.0:
            raise ValueError(f"min_move must be >= 0, got {self.min_move}")


class SteadyPointAdapter:
    """RLS run once per steady point and only on model error (seed 2 §2.3.3)."""

    def __init__(
        self, healthy: PolynomialModel, information: ArrayLike, config: AdapterConfig
    ) -> None:
        info = np.asarray(information, dtype=float)
        n = len(healthy.structure)
        if info.shape != (n, n):
            raise UserError(f"information matrix must be {n}x{n}")
        self.healthy = healthy
        self.config = config
        p0 = np.linalg.pinv(config.prior_points * info)
        self.rls = RecursiveLeastSquares(healthy.vector, p0, config.forgetting)
        self._last: NDArray[np.float64] | None = None
        self.updates = 0

    @property
    def adapted(self) -> PolynomialModel:
        return self.healthy.with_coefficients(self.rls.theta)

    def offer(self, u: ArrayLike, y: float) -> bool:
        """Offer one ensemble-averaged steady point; True when it was used for an update."""
        s = self.healthy.structure
        z = s.normalise(u)[0]
        if self._last is not None and np.linalg.norm(z - self._last) < self.config.min_move:
            return False  # same operating point: adapted at most once there
        phi = s.matrix(u)[0]
        y_hat = float(phi @ self.rls.theta)
        if abs(y - y_hat) <= self.config.tolerance * abs(y_hat):
            return False  # the model already matches: no new information
        self.rls.update(phi, y)
        self._last = z
        self.updates += 1
        return True


class SteadyDetector:
    """Ensemble averages of a sample stream over a window in which every input is steady.

    A window of ``window`` samples is steady when each input's range in it stays within
    ``band[i]`` (absolute, in that input's units). Then :meth:`push` returns the mean of the
    inputs and of the outputs (a vector) over the window and starts a new window, so one steady
    stretch yields one point per window (the adapter's once-per-point rule does the rest). A
    non-finite sample restarts the window.
    """

    def __init__(self, window: int, band: ArrayLike) -> None:
        if window < 2:
            raise UserError(f"steady window must be >= 2 samples, got {window}")
        self.window = int(window)
        self.band = np.asarray(band, dtype=float)
        self._u: deque[NDArray[np.float64]] = deque(maxlen=self.window)
        self._y: deque[NDArray[np.float64]] = deque(maxlen=self.window)

    def push(
        self, u: ArrayLike, y: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        uu = np.asarray(u, dtype=float)
        yy = np.atleast_1d(np.asarray(y, dtype=float))
        if not (np.all(np.isfinite(uu)) and np.all(np.isfinite(yy))):
            self._u.clear()
            self._y.clear()
            return None
        self._u.append(uu)
        self._y.append(yy)
        if len(self._u) < self.window:
            return None
        arr = np.array(self._u)
        if np.all(arr.max(axis=0) - arr.min(axis=0) <= self.band):
            point = arr.mean(axis=0), np.mean(np.array(self._y), axis=0)
            self._u.clear()
            self._y.clear()
            return point
        return None
