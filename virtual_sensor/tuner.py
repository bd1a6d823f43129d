"""Kalman tuner on the health vector (seed 1, eqs. 13–19, 26).

Tuner states are the tuned health multipliers ``psi`` (eq. 17) with a diagonal, identity
transition: between updates they are a random walk with process noise ``Q`` (eq. 16). The
measurement model is ``z = H psi + v`` (eq. 19): ``z`` the innovation (measurement minus
virtual value), ``H`` the sensitivity of the signals to the health parameters at the current
operating point, ``v`` noise with diagonal covariance ``R``.

Compensation (eq. 26): parameter ``i``'s transition and gain are scaled by ``lambda_i``. In
increment form the tuned health moves by ``lambda_i * (K nu)_i`` and its uncertainty grows
by ``lambda_i * Q_ii``; ``lambda_i = 0`` freezes the parameter (value and covariance). The
covariance update uses the Joseph form, which stays consistent for any (scaled) gain.
"""

from __future__ import annotations

import math

import numpy as np


class KalmanTuner:
    """Health-vector Kalman tuner. Plain numeric object: no I/O, no clock.

    ``p0_std`` prior standard deviation per parameter [multiplier units], ``q_std`` process
    noise per update, ``bounds`` (low, high) clip of every multiplier, ``gate`` the largest
    accepted normalised innovation ``|nu_j| / sqrt(S_jj)``.
    """

    def __init__(
        self,
        psi0: np.ndarray,
        p0_std: np.ndarray,
        q_std: np.ndarray,
        bounds: tuple[float, float],
        gate: float,
    ) -> None:
        self.psi = np.array(psi0, dtype=float)
        self._p0_diag = np.asarray(p0_std, dtype=float) ** 2
        self._p0_list = self._p0_diag.tolist()
        self.P = np.diag(self._p0_diag)
        self._q_diag = np.asarray(q_std, dtype=float) ** 2
        self._diag = np.diag_indices(len(self.psi))
        self._eye = np.eye(len(self.psi))
        self._low, self._high = bounds
        self._gate = gate
        self.updates = 0
        self.gated = 0

    def predict(self, lam: np.ndarray, q_scale: float = 1.0) -> None:
        """Time update: uncertainty grows by ``lambda * Q`` (eq. 26 on the transition);
        ``q_scale`` multiplies Q (acquisition phase)."""
        self.P[self._diag] += lam * self._q_diag * q_scale
        self._limit()

    def update(self, nu: np.ndarray, H: np.ndarray, R: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """Measurement update with innovation ``nu`` (m,), sensitivity ``H`` (m, n), noise
        variances ``R`` (m,), parameter factors ``lam`` (n,). Returns the accepted mask (m,).

        Non-finite innovations and those beyond the gate are dropped (and counted in
        ``gated``); the rest update the state.
        """
        nu = np.asarray(nu, dtype=float)
        ok = np.isfinite(nu) & np.all(np.isfinite(H), axis=1) & np.isfinite(R) & (R > 0)
        if ok.any():
            Hs = H[ok]
            S_diag = np.einsum("ij,jk,ik->i", Hs, self.P, Hs) + R[ok]
            inside = np.abs(nu[ok]) <= self._gate * np.sqrt(S_diag)
            idx = np.flatnonzero(ok)
            ok[idx[~inside]] = False
        self.gated += int(np.count_nonzero(~ok))
        if not ok.any():
            return ok
        Hs, Rs, nus = H[ok], R[ok], nu[ok]
        PHt = self.P @ Hs.T
        S = Hs @ PHt + np.diag(Rs)
        K = np.linalg.solve(S, PHt.T).T  # P H^T S^-1, (n, m)
        K *= lam[:, None]
        self.psi = self.psi + K @ nus
        A = self._eye - K @ Hs
        P = A @ self.P @ A.T + (K * Rs) @ K.T
        self.P = 0.5 * (P + P.T)
        self._limit()
        self.updates += 1
        return ok

    def _limit(self) -> None:
        """Clip the state to its bounds and cap the variances at the prior (keeps P PSD)."""
        # np.clip's own result, without its Python-level wrappers (a tenth of an update).
        np.minimum(np.maximum(self.psi, self._low, out=self.psi), self._high, out=self.psi)
        # The six variances in plain floats (numpy's per-call cost is most of it at this
        # size; the same IEEE operations, so the same bits); a negative or NaN one restarts
        # at a millionth of the prior.
        p0 = self._p0_list
        scale = [0.0 if not v > 0 else math.sqrt(p / v) if v > p else 1.0
                 for v, p in zip(self.P.diagonal().tolist(), p0, strict=True)]
        if any(c != 1.0 for c in scale):
            self.P = self.P * np.outer(scale, scale)
            for i, c in enumerate(scale):
                if c == 0.0:
                    self.P[i, i] = p0[i] * 1e-6
