"""The cross-model call: component deterioration, sensor bias, both, or healthy.

This is the project's addition to seed 2 (whose eqs. 12-13 isolate inside one model). The
vector of mean fault sizes over the models, δ̄ (eq. 15, one entry per modelled output), is
compared with what the engine's health parameters can produce:

- **Component subspace.** Each health parameter h_i (loss as a fraction of new; a flow
  capacity may move either way) changes the outputs by ``S(u) h`` to first order, with
  ``S`` the sensitivity matrix from the engine's steady map at the operating point (it depends
  mainly on the load). Any combination of losses within their bounds is a component
  deterioration: a worn engine, with several parameters a little down, is one point of that
  set, not a match to one fault signature.
- **Sensor bias.** A bias of sensor j adds ``b e_j`` (only its own model moves). It is called
  only when what is left of δ̄ after the best component combination is significant against
  the calibrated spread of δ̄ (``sigma``, measured on fault-free runs across the envelope)
  and a bias of one sensor takes it away.

Whitened by ``sigma`` (plus a relative error of the sensitivities, ``signature_error``, that
grows with the deterioration), the tests are: healthy when every |δ̄_j| / σ_j is at most
``detect_sigma``; else component when the residual norm after the bounded least-squares fit
of h is at most ``bias_sigma``; else the sensor j whose bias (free, on top of the best h)
leaves the smallest residual, called ``sensor_bias`` when the component part of that fit is
itself within the noise and ``both`` when it is not.

**Against the engine as found.** With six health parameters and four models, a worn engine
(several losses at once) lies inside the component set, and so does a small sensor bias on
top of it: against the new engine it cannot be seen. What can be seen is a *change*: wear
does not move within a run, a bias or a component fault appears. So the monitor also keeps
a baseline, δ̄ once it has ``baseline_points`` points (the engine as found) with its
sensitivity matrix, and fits both windows together: the same losses at each window's load
(the sensitivities change with load, so δ̄ of a worn engine does too) plus new losses only
after. A change that no new loss explains and one sensor's bias does is ``sensor_bias``
(the wear that was there is not a new fault), with a new loss too ``both``.

Directions in which a single bias cannot be told from a health loss (an ngg bias upwards
looks like a compressor flow loss, a fuel-flow bias upwards like a combustion efficiency
loss) are called component: the models cannot say more there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import lsq_linear

from bus.errors import UserError


@dataclass(frozen=True)
class Sensitivities:
    """δ of every modelled output per unit loss of each health parameter, against load.

    - ``params``: health parameter names; ``outputs``: modelled outputs, in monitor order.
    - ``input``, ``offset``, ``scale``: the load input the sensitivities depend on and its
      normalisation ``x = (u - offset) / scale``.
    - ``coefficients[i][j]``: polynomial coefficients in x (constant first) of ∂δ_j/∂h_i,
      h_i the loss of parameter i as a fraction of new (h = 0.01: 1 % worse).
    - ``bounds[i]``: (lowest, highest) loss considered (a negative low: may move both ways).
    - ``modules``: per parameter the engine module it belongs to (the name of a call).
    """

    params: tuple[str, ...]
    outputs: tuple[str, ...]
    input: str
    offset: float
    scale: float
    coefficients: tuple[tuple[tuple[float, ...], ...], ...]
    bounds: tuple[tuple[float, float], ...]
    modules: tuple[str, ...]

    def __post_init__(self) -> None:
        n, m = len(self.params), len(self.outputs)
        if n == 0 or m == 0:
            raise UserError("sensitivities need at least one parameter and one output")
        if len(self.coefficients) != n or any(len(r) != m for r in self.coefficients):
            raise UserError(f"sensitivity coefficients must be {n} x {m} polynomials")
        if len(self.bounds) != n or any(not lo < hi for lo, hi in self.bounds):
            raise UserError(f"sensitivity bounds must be {n} (low, high) pairs, low < high")
        if len(self.modules) != n:
            raise UserError(f"sensitivity modules must name {n} modules")
        if not self.scale > 0.0:
            raise UserError(f"sensitivity scale must be > 0, got {self.scale}")

    def matrix(self, u: float) -> NDArray[np.float64]:
        """S at load input ``u``: shape (outputs, params)."""
        x = (u - self.offset) / self.scale
        s = np.empty((len(self.outputs), len(self.params)))
        for i, row in enumerate(self.coefficients):
            for j, poly in enumerate(row):
                s[j, i] = sum(c * x ** k for k, c in enumerate(poly))
        return s

    def as_dict(self) -> dict[str, Any]:
        return {"params": list(self.params), "outputs": list(self.outputs),
                "input": self.input, "offset": self.offset, "scale": self.scale,
                "coefficients": {p: {o: list(c) for o, c in zip(self.outputs, row,
                                                                strict=True)}
                                 for p, row in zip(self.params, self.coefficients,
                                                   strict=True)},
                "bounds": {p: list(b) for p, b in zip(self.params, self.bounds, strict=True)},
                "modules": dict(zip(self.params, self.modules, strict=True))}


@dataclass(frozen=True)
class CallConfig:
    """Thresholds of :func:`component_call`, in units of the calibrated spread σ of δ̄.

    - ``detect_sigma``: healthy while every |δ̄_j| / σ_j is at most this.
    - ``bias_sigma``: a residual (norm, whitened) above this after the component fit is
      more than a deterioration can explain.
    - ``signature_error``: relative error of the sensitivities (first order, and their
      spread with ambient), added to σ in proportion to the fitted component effect.
    - ``ridge``: the loss (fraction) or bias that costs one unit of whitened residual in the
      fits: of fits that explain δ̄ equally well the smallest losses are taken.
    """

    detect_sigma: float = 6.0
    bias_sigma: float = 6.0
    signature_error: float = 0.03
    ridge: float = 0.1

    def __post_init__(self) -> None:
        for name in ("detect_sigma", "bias_sigma", "signature_error"):
            v = getattr(self, name)
            if not v >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {v}")
        if not self.ridge > 0.0:
            raise ValueError(f"ridge must be > 0, got {self.ridge}")


def _fit(s: NDArray[np.float64], d: NDArray[np.float64], sigma: NDArray[np.float64],
         lo: NDArray[np.float64], hi: NDArray[np.float64], err: float, ridge: float,
         uncertain: NDArray[np.float64] | None = None,
         ) -> tuple[NDArray[np.float64], float, float]:
    """Bounded weighted least squares of ``d ≈ s x``.

    The weights include ``err`` × the fitted effect of the uncertain part of the model
    (``uncertain @ x``, default ``s @ x``; two passes). ``ridge``: a loss (or bias) of this
    size costs one unit of whitened residual, so that of equally good fits the smallest is
    taken (a fuel-flow bias and a combustion loss cancel exactly). Returns x, the whitened
    residual norm (ridge rows excluded) and the cost (ridge rows included)."""
    n = s.shape[1]
    u = s if uncertain is None else uncertain
    w = 1.0 / sigma
    x = np.zeros(n)
    reg = np.eye(n) / ridge
    for _ in range(2):
        a = np.vstack([s * w[:, None], reg])
        x = lsq_linear(a, np.concatenate([d * w, np.zeros(n)]), bounds=(lo, hi)).x
        w = 1.0 / np.sqrt(sigma ** 2 + (err * (u @ x)) ** 2)
    r = float(np.linalg.norm((d - s @ x) * w))
    return x, r, float(np.hypot(r, np.linalg.norm(x / ridge)))


def component_call(
    deltas: Sequence[float], s: NDArray[np.float64], sens: Sensitivities,
    sigma: Sequence[float], cfg: CallConfig,
    baseline: tuple[Sequence[float], NDArray[np.float64]] | None = None,
) -> dict[str, Any]:
    """The call for mean fault sizes ``deltas`` (one per output, ``sens.outputs`` order) with
    sensitivity matrix ``s`` (mean over the points behind ``deltas``) and spreads ``sigma``;
    ``baseline``: δ̄ of the engine as found and its sensitivity matrix (None: not yet known).

    Returns ``call`` (``healthy``, ``component``, ``sensor_bias``, ``component+sensor_bias``),
    ``signal``/``delta`` (the bias), ``component`` (the module that alone explains the losses
    best, ``several`` when none does), ``health`` (fitted loss per parameter), ``z``
    (|δ̄|/σ per output), ``residual`` (whitened norm left after the component fit) and
    ``since`` (``new`` or ``baseline``: which test found the bias).
    """
    d = np.asarray(deltas, dtype=float)
    sg = np.asarray(sigma, dtype=float)
    outs = sens.outputs
    z = np.abs(d) / sg
    res: dict[str, Any] = {"call": "healthy", "signal": None, "delta": None,
                           "component": None, "size": None,
                           "z": {o: float(v) for o, v in zip(outs, z, strict=True)},
                           "health": None, "residual": None, "since": None,
                           "detected": [o for o, v in zip(outs, z, strict=True)
                                        if v > cfg.detect_sigma]}
    if not res["detected"]:
        return res
    lo = np.array([b[0] for b in sens.bounds])
    hi = np.array([b[1] for b in sens.bounds])
    h, r0, _ = _fit(s, d, sg, lo, hi, cfg.signature_error, cfg.ridge)
    res["residual"] = r0
    res.update(call="component", **_components(h, s, sg, sens, d, cfg, lo, hi))
    if r0 > cfg.bias_sigma:
        res.update(_bias(d, s, sg, lo, hi, cfg, sens), since="new")
    elif baseline is not None:
        change = _change(np.asarray(baseline[0], dtype=float), np.asarray(baseline[1]), d, s,
                         sg, lo, hi, cfg, sens, r0)
        if change is not None:
            res.update(change, since="baseline")
    return res


def _change(d0: NDArray[np.float64], s0: NDArray[np.float64], d: NDArray[np.float64],
            s: NDArray[np.float64], sg: NDArray[np.float64], lo: NDArray[np.float64],
            hi: NDArray[np.float64], cfg: CallConfig, sens: Sensitivities, r_now: float,
            ) -> dict[str, Any] | None:
    """A sensor bias since the baseline, or None. Both windows are fitted together: the same
    losses h at their own loads (S depends on the load), plus new losses only after
    (``[d0; d] ≈ [[S0, 0], [S, S]] [h; Δh]``, Δh ≥ 0). What counts is the excess of that
    fit's residual over the two windows' own fits (a misfit both windows share, such as a
    bias already there at the baseline, is no change). When the excess is more than
    ``bias_sigma``, the sensor whose bias in the later window takes it away: alone (same h,
    no new losses) ``sensor_bias``, with new losses beyond the noise ``both``."""
    m, n = s.shape
    _, r_base, _ = _fit(s0, d0, sg, lo, hi, cfg.signature_error, cfg.ridge)
    own = float(np.hypot(r_base, r_now))

    def excess(r: float) -> float:
        return float(np.sqrt(max(r * r - own * own, 0.0)))

    y = np.concatenate([d0, d])
    sig = np.concatenate([sg, sg])
    same = np.vstack([s0, s])
    new = np.block([[s0, np.zeros_like(s0)], [s, s]])
    # What is uncertain is what changed: the effect of the same losses at another load and
    # the new losses (an error common to both windows cancels).
    zero = np.zeros_like(s0)
    unc_same = np.vstack([zero, s - s0])
    unc_new = np.block([[zero, zero], [s - s0, s]])
    lo2, hi2 = np.concatenate([lo, np.zeros(n)]), np.concatenate([hi, hi])
    _, r, _ = _fit(new, y, sig, lo2, hi2, cfg.signature_error, cfg.ridge, unc_new)
    if excess(r) <= cfg.bias_sigma:
        return None
    fits = []
    for a, unc, low, high in ((same, unc_same, lo, hi), (new, unc_new, lo2, hi2)):
        best: tuple[float, float, int, NDArray[np.float64]] | None = None
        for j in range(m):
            e = np.zeros((2 * m, 1))
            e[m + j, 0] = 1.0
            x, rj, cost = _fit(np.hstack([a, e]), y, sig, np.append(low, -np.inf),
                               np.append(high, np.inf), cfg.signature_error, cfg.ridge,
                               np.hstack([unc, np.zeros((2 * m, 1))]))
            if best is None or cost < best[0]:
                best = (cost, rj, j, x)
        assert best is not None
        fits.append(best)
    _, r_same, j, x = fits[0]
    if excess(r_same) <= cfg.bias_sigma:
        return {"call": "sensor_bias", "signal": sens.outputs[j], "delta": float(x[-1]),
                "component": None, "size": None, "health": None}
    _, _, j, x = fits[1]
    dh = x[n:2 * n]
    out: dict[str, Any] = {"signal": sens.outputs[j], "delta": float(x[-1])}
    if float(np.max(np.abs(s @ dh) / sg, initial=0.0)) > cfg.detect_sigma:
        out.update(call="component+sensor_bias",
                   **_components(dh, s, sg, sens, s @ dh, cfg, np.zeros(n), hi))
    else:
        out.update(call="sensor_bias", component=None, size=None, health=None)
    return out


def _bias(d: NDArray[np.float64], s: NDArray[np.float64], sg: NDArray[np.float64],
          lo: NDArray[np.float64], hi: NDArray[np.float64], cfg: CallConfig,
          sens: Sensitivities) -> dict[str, Any]:
    """The sensor bias that explains ``d``: one sensor's alone when one does (the smallest
    residual), else the one that explains it at the least cost on top of losses (``both``
    when those losses are beyond the noise)."""
    outs = sens.outputs
    alone = [float(np.linalg.norm(np.delete(d / sg, j))) for j in range(len(outs))]
    j = int(np.argmin(alone))
    if alone[j] <= cfg.bias_sigma:
        return {"call": "sensor_bias", "signal": outs[j], "delta": float(d[j]),
                "component": None, "size": None, "health": None}
    best: tuple[float, int, NDArray[np.float64]] | None = None
    for j in range(len(outs)):
        e = np.zeros((len(outs), 1))
        e[j, 0] = 1.0
        x, _, cost = _fit(np.hstack([s, e]), d, sg, np.append(lo, -np.inf),
                          np.append(hi, np.inf), cfg.signature_error, cfg.ridge,
                          np.hstack([s, np.zeros((len(outs), 1))]))
        if best is None or cost < best[0]:
            best = (cost, j, x)
    assert best is not None
    _, j, x = best
    hj = x[:-1]
    out: dict[str, Any] = {"signal": outs[j], "delta": float(x[-1])}
    if float(np.max(np.abs(s @ hj) / sg, initial=0.0)) > cfg.detect_sigma:
        out.update(call="component+sensor_bias",
                   **_components(hj, s, sg, sens, d - x[-1] * np.eye(len(outs))[j], cfg, lo,
                                 hi))
    else:
        out.update(call="sensor_bias", component=None, size=None, health=None)
    return out


def _components(h: NDArray[np.float64], s: NDArray[np.float64], sigma: NDArray[np.float64],
                sens: Sensitivities, d: NDArray[np.float64], cfg: CallConfig,
                lo: NDArray[np.float64], hi: NDArray[np.float64]) -> dict[str, Any]:
    """The module whose parameters alone explain ``d`` best (``several`` when none does
    within ``bias_sigma``: wear of more than one module), its residual, and the losses ``h``
    of the fit over every parameter."""
    best, best_r = "several", math.inf
    for mod in dict.fromkeys(sens.modules):
        cols = [i for i, m in enumerate(sens.modules) if m == mod]
        _, r, _ = _fit(s[:, cols], d, sigma, lo[cols], hi[cols], cfg.signature_error,
                       cfg.ridge)
        if r < best_r:
            best, best_r = mod, r
    return {"component": best if best_r <= cfg.bias_sigma else "several",
            "size": best_r, "health": {p: float(v) for p, v in zip(sens.params, h,
                                                                 strict=True)}}


def sensitivities_from_dict(d: Any, where: str) -> Sensitivities:
    """Inverse of :meth:`Sensitivities.as_dict`; errors name the field (ConfigError)."""
    from bus.errors import ConfigError

    if not isinstance(d, dict):
        raise ConfigError(where, "sensitivities", "a table", type(d).__name__)
    try:
        params = [str(p) for p in d["params"]]
        outputs = [str(o) for o in d["outputs"]]
        coef = d["coefficients"]
        rows = tuple(tuple(tuple(float(c) for c in coef[p][o]) for o in outputs)
                     for p in params)
        bounds = tuple((float(d["bounds"][p][0]), float(d["bounds"][p][1])) for p in params)
        modules = tuple(str(d["modules"][p]) for p in params)
        return Sensitivities(tuple(params), tuple(outputs), str(d["input"]),
                             float(d["offset"]), float(d["scale"]), rows, bounds, modules)
    except KeyError as exc:
        raise ConfigError(where, f"sensitivities.{exc.args[0]}", "a value", "missing") from None
    except (TypeError, ValueError, IndexError, UserError) as exc:
        raise ConfigError(where, "sensitivities", "params, outputs, input, offset, scale, "
                          "coefficients, bounds and modules as written by duallane "
                          "coefficients --calibration", str(exc)) from None


def mean_matrix(sens: Sensitivities, loads: Sequence[float]) -> NDArray[np.float64]:
    """The mean of S over the load inputs of the points behind δ̄."""
    return np.mean([sens.matrix(u) for u in loads], axis=0)
