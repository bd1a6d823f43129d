"""The bounded health fit of a departure (docs/diagnosis.md "Component faults"): the
sensitivity J of the measured signals to the health parameters at the operating point, and
the sparsest bounded least-squares explanation r = J dh + e of one or two parameters."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from bus.signals import HEALTH_PARAMS
from plant.engine import Ambient, EngineModel, EngineParams, Health, TrimError
from plant.engine.sensitivity import sensitivity

FIT_SIGNALS: tuple[str, ...] = ("ngg", "npt", "p3", "t3", "texh")
"""The measured outputs of the engine (wf is the input: both the plant and the model run on
the applied fuel flow)."""

MODULE_OF: Mapping[str, str] = {
    "comp_eff": "compressor", "comp_flow": "compressor", "comb_eff": "combustor",
    "ct_eff": "gas_generator_turbine", "ct_flow": "gas_generator_turbine",
    "pt_eff": "power_turbine"}

BOUNDS: Mapping[str, tuple[float, float]] = {
    "comp_eff": (-0.06, 0.0), "comp_flow": (-0.06, 0.0), "ct_eff": (-0.06, 0.0),
    "ct_flow": (-0.06, 0.04), "comb_eff": (-0.02, 0.0), "pt_eff": (-0.06, 0.0)}
"""Plausible health changes, multiplier units: losses only, up to 6 % (the campaigns draw
1-4 %); combustion efficiency degrades least (2 %); the compressor-turbine flow capacity
falls with fouling and rises with erosion."""

PAIR_MIN = 0.005
"""A pair's change under this (0.5 %) is not told from the fit's error: the single wins."""

BOUND_MARGIN = 1e-4
"""A fitted change within this of a bound other than zero is pinned there (not explained)."""

CHI2_999 = {1: 10.83, 2: 13.82, 3: 16.27, 4: 18.47, 5: 20.52}
"""Chi-square quantiles at 0.999 by degrees of freedom (measurements minus parameters)."""


def module_of(params: Sequence[str]) -> str:
    """The module a set of parameters belongs to, ``several`` when they span more than one."""
    mods = {MODULE_OF[p] for p in params}
    return mods.pop() if len(mods) == 1 else "several"


def _fit1(a: Sequence[float], r: Sequence[float], lo: float, hi: float) -> float:
    aa = sum(x * x for x in a)
    if not aa > 0.0:
        return 0.0
    x = sum(p * q for p, q in zip(a, r, strict=True)) / aa
    return min(hi, max(lo, x))


def _rss(cols: Sequence[Sequence[float]], x: Sequence[float], r: Sequence[float]) -> float:
    return sum((r[i] - sum(c[i] * v for c, v in zip(cols, x, strict=True))) ** 2
               for i in range(len(r)))


def bounded_lsq(cols: Sequence[Sequence[float]], r: Sequence[float],
                bounds: Sequence[tuple[float, float]]) -> tuple[list[float], float]:
    """min ||A x - r||^2 with lo <= x <= hi for one or two columns of A; (x, rss).

    Convex, so the optimum is the unconstrained one when inside the box, else on an edge:
    fix one unknown at a bound and fit the other, the best of the four edges."""
    if len(cols) == 1:
        x = [_fit1(cols[0], r, *bounds[0])]
        return x, _rss(cols, x, r)
    a, b = cols
    aa = sum(v * v for v in a)
    bb = sum(v * v for v in b)
    ab = sum(p * q for p, q in zip(a, b, strict=True))
    ar = sum(p * q for p, q in zip(a, r, strict=True))
    br = sum(p * q for p, q in zip(b, r, strict=True))
    det = aa * bb - ab * ab
    if det > 1e-12 * max(aa * bb, 1e-300):
        x = [(bb * ar - ab * br) / det, (aa * br - ab * ar) / det]
        if all(lo <= v <= hi for v, (lo, hi) in zip(x, bounds, strict=True)):
            return x, _rss(cols, x, r)
    best: tuple[list[float], float] | None = None
    for fixed in (0, 1):
        other = 1 - fixed
        for edge in bounds[fixed]:
            rr = [ri - cols[fixed][i] * edge for i, ri in enumerate(r)]
            y = _fit1(cols[other], rr, *bounds[other])
            x = [0.0, 0.0]
            x[fixed], x[other] = edge, y
            rss = _rss(cols, x, r)
            if best is None or rss < best[1]:
                best = (x, rss)
    assert best is not None
    return best


@dataclass(frozen=True, slots=True)
class HealthFit:
    """The best explanation of a departure by a change of health."""

    params: tuple[str, ...]
    change: tuple[float, ...]  # multiplier change per parameter (negative: a loss)
    chi2: float  # normalised misfit (see :func:`fit_health`)
    dof: int
    predicted: tuple[float, ...]  # J dh per fit signal, over sigma_a
    explained: bool  # chi2 within the 0.999 quantile, and the change moves two signals

    def losses_pct(self) -> dict[str, float]:
        return {p: round(-100.0 * d, 3) for p, d in zip(self.params, self.change, strict=True)}


def fit_health(J: Sequence[Sequence[float]], r: Sequence[float | None],
               noise: Sequence[float], rel_tol: float, significant: Sequence[float],
               params: Sequence[str] = HEALTH_PARAMS,
               rows: Sequence[int] | None = None, min_moved: int = 2,
               pair_penalty: float = 2.0, pair_min: float = PAIR_MIN,
               pair_min_several: float = PAIR_MIN, pair_losses_only: bool = False
               ) -> HealthFit:
    """Fit ``r`` (per signal, over sigma_a) with at most two health parameters.

    ``J[i][j]``: signal i per unit change of parameter j (over sigma_a). Each signal's
    misfit is normalised by ``sqrt(noise_i^2 + (rel_tol * p_i)^2)``, p_i the prediction: the
    filtered residual's spread when the engine is steady, plus a share of the predicted
    move for the dynamics a quasi-steady J does not describe (the shafts and the
    thermocouples follow a step over seconds). The fit itself weighs by the same spread with
    the observed residual in place of the prediction. Best: least ``chi2 + 2`` over the
    single parameters, ``chi2 + 2 + pair_penalty`` over the pairs (``pair_penalty`` = 2:
    Akaike's 2 per parameter); a pair whose smaller change is under ``pair_min`` (one
    module) or ``pair_min_several`` (two modules) is the larger one alone when that explains
    the departure too; with ``pair_losses_only`` a pair's changes are losses (the
    compressor-turbine flow capacity rises, erosion, alone). ``explained``: chi2 within the
    0.999 chi-square quantile of n - k degrees of freedom (n signals) and at least
    ``min_moved`` predicted moves over ``significant``. ``rows``: the :data:`FIT_SIGNALS`
    index of each row (for the prediction published per signal; default all)."""
    r = [0.0 if x is None else x for x in r]
    n = len(r)
    singles: dict[int, HealthFit] = {}
    rows = list(range(n)) if rows is None else list(rows)
    w = [1.0 / math.sqrt(noise[i] ** 2 + (rel_tol * r[i]) ** 2) for i in range(n)]
    rw = [r[i] * w[i] for i in range(n)]
    cols = [[J[i][j] * w[i] for i in range(n)] for j in range(len(params))]
    best: tuple[float, HealthFit] | None = None
    sets = [(j,) for j in range(len(params))] + list(itertools.combinations(range(len(params)),
                                                                            2))
    for s in sets:
        if n - len(s) < 1:
            continue
        box = [BOUNDS[params[j]] for j in s]
        if pair_losses_only and len(s) == 2:
            box = [(lo, min(hi, 0.0)) for lo, hi in box]
        x, _ = bounded_lsq([cols[j] for j in s], rw, box)
        pred = [sum(J[i][j] * v for j, v in zip(s, x, strict=True)) for i in range(n)]
        chi2 = sum((r[i] - pred[i]) ** 2 / (noise[i] ** 2 + (rel_tol * pred[i]) ** 2)
                   for i in range(n))
        score = chi2 + 2.0 + pair_penalty * (len(s) - 1)
        if best is None or score < best[0]:
            best = (score, _fit_of(params, s, x, chi2, n, J, rows, significant, min_moved))
        if len(s) == 1:
            singles[s[0]] = _fit_of(params, s, x, chi2, n, J, rows, significant, min_moved)
    assert best is not None
    fit = best[1]
    if len(fit.params) == 2:
        # A pair whose smaller change is under pair_min is the larger one alone, when that
        # explains the departure too: with four signals the second parameter of a pair is
        # fitted to the dynamics the quasi-steady J leaves out as readily as to a loss.
        small = min(range(2), key=lambda m: abs(fit.change[m]))
        least = pair_min if module_of(fit.params) != "several" else max(pair_min,
                                                                         pair_min_several)
        if abs(fit.change[small]) < least:
            one = singles.get(list(params).index(fit.params[1 - small]))
            if one is not None and one.explained:
                return one
    return fit


def _fit_of(params: Sequence[str], s: Sequence[int], x: Sequence[float], chi2: float,
            n: int, J: Sequence[Sequence[float]], rows: Sequence[int],
            significant: Sequence[float], min_moved: int) -> HealthFit:
    """The :class:`HealthFit` of one parameter set's solution (as in :func:`fit_health`)."""
    pred = [sum(J[i][j] * v for j, v in zip(s, x, strict=True)) for i in range(n)]
    moved = sum(abs(pred[i]) > significant[i] for i in range(n))
    full = [0.0] * len(FIT_SIGNALS)
    for i, v in zip(rows, pred, strict=True):
        full[i] = v
    inside = all((BOUNDS[params[j]][0] == 0.0 or BOUNDS[params[j]][0] + BOUND_MARGIN < v)
                 and (BOUNDS[params[j]][1] == 0.0 or v < BOUNDS[params[j]][1] - BOUND_MARGIN)
                 for j, v in zip(s, x, strict=True))
    dof = n - len(s)
    return HealthFit(tuple(params[j] for j in s), tuple(x), chi2, dof, tuple(full),
                     chi2 <= CHI2_999[dof] and moved >= min_moved and inside)


class Jacobian:
    """J of :func:`fit_health` at the current operating point, from the engine model."""

    def __init__(self, model: EngineModel | None = None) -> None:
        self.model = model or EngineModel(EngineParams())

    def at(self, load_w: float, t0_k: float, p0_pa: float, health: Mapping[str, float],
           sigma_a: Sequence[float]) -> list[list[float]] | None:
        """d signal / d health over sigma_a, at fixed fuel flow and load (None: no trim)."""
        p = self.model.params
        try:
            h = Health(**{k: float(health.get(k, 1.0)) for k in HEALTH_PARAMS})
            s = sensitivity(self.model, min(max(load_w, 0.05 * p.rated_power_w),
                                            1.2 * p.rated_power_w),
                            p.npt_rated_rpm, Ambient(t0_k=t0_k, p0_pa=p0_pa), h, FIT_SIGNALS)
        except (TrimError, ValueError, ZeroDivisionError, OverflowError):
            return None
        H = s.H.tolist()
        if not all(math.isfinite(v) for row in H for v in row):
            return None
        return [[v / sigma_a[i] for v in row] for i, row in enumerate(H)]

