"""Component faults told from sensor faults: a bounded health fit of the fast residuals.

A change of the engine's health (a compressor fouled or hit by a foreign object, a turbine
eroded) moves several signals at once, both channels agreeing, in the pattern the engine
model predicts for that change; a sensor fault common to both channels moves one signal.
When several signals leave the model with both channels agreeing, :class:`ComponentTest`
holds the common-mode declarations for a short window and tests the departure against the
engine's own explanation: a bounded least-squares fit of the filtered analytical residuals
(both channels' mean) on the sensitivity of the measured signals to the health parameters
at the current operating point (docs/diagnosis.md "Component faults"):

    r = J dh + e,    J_ij = d y_i / d h_j / sigma_a,i   (fixed fuel flow and load)

with dh bounded to plausible changes (losses only; the compressor-turbine flow capacity may
also rise, erosion) and at most two parameters at once: every single parameter and every
pair is fitted, and the sparsest explanation within the noise wins (the misfit plus a
penalty of 2 per parameter). Five measurements (ngg, npt, p3, t3, texh; wf is the input)
cannot separate six parameters; one or two can be fitted, and the fit is accepted only when
at least two signals have departed and the fitted change predicts a departure of two
signals or more: a single signal's jump is what a sensor does.

A step the tuner took up before the residuals departed (in its acquisition) is fitted the
same way from the tuned health's move held against its trend, mapped back to the residuals
through J (:meth:`ComponentTest.absorbed`); a loss the tuner follows over tens of seconds
is called from the tuned health's drift (:meth:`ComponentTest.drift`).

J is the quasi-steady sensitivity of :func:`virtual_sensor.rtm.sensitivity` (the tuner's H,
seed 1 eq. 19), computed once per test by trimming the engine model at the measured ambient
and load under the virtual sensor's tuned health (8 trims, about 3 ms, only when a test
starts). The fit is the closed form of the bounded least-squares problem for one or two
unknowns (the optimum is inside the box or on one of its edges), the same answer as
``scipy.optimize.lsq_linear`` (tested), in microseconds.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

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

ABRUPT_FRAMES = 5
ABRUPT_SHARE = 0.6
"""A reading stepped when one frame's change, within the last ``ABRUPT_FRAMES``, is at least
``ABRUPT_SHARE`` of its departure (:meth:`ComponentTest.abrupt`)."""

STEP_SAMPLE_S = 0.5
STEP_LOAD_EXTRA_S = 1.0
"""The tuned health is sampled every ``STEP_SAMPLE_S`` for :meth:`ComponentTest.absorbed`;
the load is held steady over its window and ``STEP_LOAD_EXTRA_S`` before (the tuned health
answers a load change's transient model error a second or more later)."""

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
               rows: Sequence[int] | None = None, min_moved: int = 2) -> HealthFit:
    """Fit ``r`` (per signal, over sigma_a) with at most two health parameters.

    ``J[i][j]``: signal i per unit change of parameter j (over sigma_a). Each signal's
    misfit is normalised by ``sqrt(noise_i^2 + (rel_tol * p_i)^2)``, p_i the prediction: the
    filtered residual's spread when the engine is steady, plus a share of the predicted
    move for the dynamics a quasi-steady J does not describe (the shafts and the
    thermocouples follow a step over seconds). The fit itself weighs by the same spread with
    the observed residual in place of the prediction. Best: least ``chi2 + 2 k`` over the
    single parameters and the pairs. ``explained``: chi2 within the 0.999 chi-square
    quantile of n - k degrees of freedom (n signals) and at least ``min_moved`` predicted
    moves over ``significant``. ``rows``: the :data:`FIT_SIGNALS` index of each row (for the
    prediction published per signal; default all)."""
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
        x, _ = bounded_lsq([cols[j] for j in s], rw, [BOUNDS[params[j]] for j in s])
        pred = [sum(J[i][j] * v for j, v in zip(s, x, strict=True)) for i in range(n)]
        chi2 = sum((r[i] - pred[i]) ** 2 / (noise[i] ** 2 + (rel_tol * pred[i]) ** 2)
                   for i in range(n))
        score = chi2 + 2.0 * len(s)
        if best is None or score < best[0]:
            dof = n - len(s)
            moved = sum(abs(pred[i]) > significant[i] for i in range(n))
            full = [0.0] * len(FIT_SIGNALS)
            for i, v in zip(rows, pred, strict=True):
                full[i] = v
            # A change pinned at a bound of the box is not an explanation: the departure asks
            # for more than a plausible change of that parameter.
            inside = all(BOUNDS[params[j]][0] + BOUND_MARGIN < v
                         or BOUNDS[params[j]][0] == 0.0 for j, v in zip(s, x, strict=True)) \
                and all(v < BOUNDS[params[j]][1] - BOUND_MARGIN or BOUNDS[params[j]][1] == 0.0
                        for j, v in zip(s, x, strict=True))
            fit = HealthFit(tuple(params[j] for j in s), tuple(x), chi2, dof, tuple(full),
                            chi2 <= CHI2_999[dof] and moved >= min_moved and inside)
            best = (score, fit)
        if len(s) == 1:
            singles[s[0]] = _fit_of(params, s, x, chi2, n, J, rows, significant, min_moved)
    assert best is not None
    fit = best[1]
    if len(fit.params) == 2:
        # A pair whose smaller change is under PAIR_MIN is the larger one alone, when that
        # explains the departure too: with four signals the second parameter of a pair is
        # fitted to the dynamics the quasi-steady J leaves out as readily as to a loss.
        small = min(range(2), key=lambda m: abs(fit.change[m]))
        if abs(fit.change[small]) < PAIR_MIN:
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


@dataclass
class ComponentTest:
    """The supervisor's component-fault state machine; :meth:`step` once per frame.

    Phases: ``idle`` -> ``testing`` (a multi-signal departure with both channels agreeing, or
    a common-mode indication: common-mode declarations are held while the fit decides, for
    at most ``window_s``) -> ``reacquiring`` (a component fault: no common-mode declaration,
    the one-channel rules judge against the channels' agreement, the tuner re-acquires with
    a larger Q) -> ``idle`` once the residuals are back within half tau_min for
    ``settled_s``, or after ``reacquire_s``. A test that health cannot explain releases the
    hold (the sensor rules as before); so does a one-signal departure once ``single_s`` has
    passed with every other signal quiet and its readings stepped (:meth:`abrupt`), and
    that after a few frames already."""

    sigma_a: Sequence[float]  # per FIT_SIGNALS
    tau_min: Sequence[float]
    frame_rate_hz: float
    config: Any  # supervisor.config.ComponentConfig
    jacobian: Jacobian = field(default_factory=Jacobian)
    phase: str = "idle"
    k_start: int = -1  # the test's first frame
    k_onset: int = -1  # estimated onset: the last frame the residuals were quiet
    k_phase: int = -1
    k_settled: int = -1
    fit: HealthFit | None = None
    J: list[list[float]] | None = None
    health0: dict[str, float] = field(default_factory=dict)  # tuned health at the test start
    pending_confirm: dict[str, Any] | None = None  # the call the monitor is to confirm
    y: list[float | None] = field(default_factory=list)  # fast-filtered mean residual/sigma_a
    last_quiet_k: int = -1
    tests: int = 0
    rejected: int = 0
    last_fit: HealthFit | None = None  # the latest fit of an open test (for the record)
    declined: set[int] = field(default_factory=set)  # signals of the declined departure
    k_call: int = -1  # the frame of the latest call
    k_declined: int = -1  # the frame the latest test was declined
    single_ok: bool = False  # the open test is on one signal alone, which did not step
    multi: bool = False  # the open test has seen two signals departed at once
    small: bool = False  # ... has been explained, by a change too small at a new point
    quiet: int = 0  # tests closed by a re-acquisition without an event
    _hist: deque[tuple[int, dict[str, float], tuple[float, float, float], bool]] = field(
        default_factory=deque)
    _k_unsteady: int = -(10 ** 9)
    _seen: tuple[float, float] | None = None  # loads seen since the (re-)acquisition [W]
    k_new: int = -1  # the latest frame at a load outside the seen range
    _load_lp: float = 0.0
    _op_acc: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    _steps: deque[tuple[int, dict[str, float], float]] = field(default_factory=deque)

    def __post_init__(self) -> None:
        self._alpha = 1.0 - math.exp(-1.0 / (self.frame_rate_hz * self.config.filter_s))
        self.y = [None] * len(FIT_SIGNALS)
        self._raw: list[deque[float | None]] = [deque() for _ in FIT_SIGNALS]
        c = self.config
        self._sig = [max(c.significant_sigma, c.significant_tau * t) for t in self.tau_min]
        self._every = max(1, round(c.every_s * self.frame_rate_hz))
        self._skip = {FIT_SIGNALS.index(x) for x in c.fit_exclude if x in FIT_SIGNALS}

    def _frames(self, s: float) -> int:
        return round(s * self.frame_rate_hz)

    def filter(self, e: Sequence[float | None]) -> list[float | None]:
        """This frame's mean residual of both channels per FIT_SIGNALS (None: no two agreeing
        readings or no virtual value), low-passed; over sigma_a."""
        a = self._alpha
        for i, x in enumerate(e):
            raw = self._raw[i]
            raw.append(None if x is None else x / self.sigma_a[i])
            if len(raw) > ABRUPT_FRAMES + 1:
                raw.popleft()
            if x is None:
                self.y[i] = None
                continue
            v = x / self.sigma_a[i]
            y = self.y[i]
            self.y[i] = v if y is None else y + a * (v - y)
        return self.y

    def departed(self) -> list[int]:
        """Indices of the signals whose filtered residual is over its significance level."""
        return [i for i, y in enumerate(self.y) if y is not None and abs(y) > self._sig[i]]

    def step(self, k: int, common_indication: Sequence[int], judged: bool,
             operating: tuple[float, float, float] | None, health: Mapping[str, float]
             ) -> dict[str, Any] | None:
        """Advance one frame; a ``component_fault`` event detail when one is called.

        ``common_indication``: the fit signals (indices) that show the common-mode pattern
        this frame; ``judged``: the analytical residuals are judged this frame (a settled virtual
        estimate, inside the envelope); ``operating``: (load [W], t0 [K], p0 [Pa]) now."""
        c = self.config
        self.visit(k, operating)
        dep = self.departed()
        if not dep and not common_indication:
            self.last_quiet_k = k
            self.declined = set()
        if not judged:
            if self.phase == "testing":
                self._to("idle", k)
            return None
        if self.phase == "idle":
            # A departure the test has declined is not tested again until it is gone or
            # another signal leaves the model.
            new = [i for i in (*dep, *common_indication) if i not in self.declined]
            # One signal alone that has grown for longer than onset_s is a drift (a
            # sensor's on both channels); several that grow slowly are a loss the tuner
            # does not keep up with.
            fresh = (len(dep) >= 2 or k - self.last_quiet_k <= self._frames(c.onset_s))
            if (new and fresh and (common_indication or len(dep) >= 2)
                    and operating is not None):
                self.tests += 1
                self.J = self.jacobian.at(*operating, health, self.sigma_a)
                if self.J is None:
                    return None
                self._to("testing", k)
                self.multi = self.small = False
                self.k_start = k
                self.k_onset = max(self.last_quiet_k, 0)
                self.health0 = dict(health)
            return None
        if self.phase == "testing":
            age = k - self.k_start
            moved = sorted(set(dep) | set(common_indication))
            single = bool(moved) and self._single(dep, common_indication)
            # One signal alone whose readings stepped, every other quiet: a sensor's pattern,
            # left to the sensor rules after ABRUPT_FRAMES (a step on both channels is then
            # declared within 10 frames, as before the test). One that moves with the
            # engine's dynamics may be a health change that shows in one signal (a
            # compressor flow-capacity loss in ngg); the coefficient monitor's steady call
            # confirms or revises that later.
            stepped = single and self.abrupt(moved[0])
            if stepped and age >= ABRUPT_FRAMES - 2:
                self._decline(k, moved)
                return None
            self.single_ok = single and not stepped
            if age >= self._frames(c.single_s) and single and not self.single_ok:
                self._decline(k, moved)  # one signal alone: a sensor's pattern
                return None
            # A test that has seen two signals depart at once is an engine's pattern from
            # then on: a flow-capacity loss goes on showing in one signal (ngg) once the
            # lagged others have come back under their level, so the fit then needs one
            # predicted move (a sensor's step on one signal never has two departed).
            self.multi = self.multi or len(dep) >= 2
            rows = [i for i, y in enumerate(self.y) if y is not None and i not in self._skip]
            least = 1 if self.single_ok or self.multi else 2
            if (age % self._every == 0 and len(dep) >= 1 and len(rows) >= 3
                    and self.J is not None):
                # What the residuals would be had the tuner not moved since the test began:
                # its corrections moved the model by J dpsi (seed 1 eq. 13).
                J = self.J
                dpsi = [float(health.get(p, 1.0)) - float(self.health0.get(p, 1.0))
                        for p in HEALTH_PARAMS]
                r = [self.y[i] + sum(a * b for a, b in zip(J[i], dpsi, strict=True))  # type: ignore[operator]
                     for i in rows]
                fit = fit_health([J[i] for i in rows], r,
                                 [c.noise_sigma] * len(rows), c.rel_tol,
                                 [self._sig[i] for i in rows], rows=rows, min_moved=least)
                self.last_fit = fit
                if fit.explained and age >= self._frames(c.decide_s):
                    if self.plausible(k, fit):
                        self.fit = fit
                        self._to("reacquiring", k)
                        self.k_settled = -1
                        return self._detail(k, fit, health)
                    self.small = True
            if age >= self._frames(c.window_s):
                if self.small:
                    # Health explains it, but at a new operating point and too small to be
                    # told from what the tuner had not yet seen: the tuner re-acquires, no
                    # event, no sensor judged on it.
                    self._to("reacquiring", k)
                    self.k_settled = -1
                    self.k_call = k
                    self._seen = None
                    self.quiet += 1
                else:
                    self._decline(k, dep)
            return None
        # reacquiring
        settled = all(y is None or abs(y) <= 0.5 * t for y, t in zip(self.y, self.tau_min,
                                                                      strict=True))
        if not settled:
            self.k_settled = -1
        elif self.k_settled < 0:
            self.k_settled = k
        if ((self.k_settled >= 0 and k - self.k_settled >= self._frames(c.settled_s))
                or k - self.k_phase >= self._frames(c.reacquire_s)):
            self._to("idle", k)
        return None

    def drift(self, k: int, judged: bool, operating: tuple[float, float, float] | None,
              health: Mapping[str, float]) -> dict[str, Any] | None:
        """A slow loss the tuner follows (the residuals never depart: a ramp over tens of
        seconds), told from the tuner's own moves on a healthy engine.

        The tuned health is sampled every second. Its move is summed over the steady
        seconds of the last ``drift_window_s`` only: a second over which the load moved by
        more than ``drift_load_pct`` % of rated, the ambient temperature by more than
        ``drift_t0_k`` or its pressure by more than ``drift_p0_pct`` %, and the
        ``drift_settle_s`` after it, do not count (at a new operating point the tuner takes
        up the model's error along directions the last one did not observe: 1-4 % of the
        compressor-turbine flow capacity within 10 s on fault-free worn engines). The
        summed move dpsi is what the residuals would show had the tuner not followed,
        r = y + J dpsi (seed 1 eq. 13), fitted as a departure is (:func:`fit_health`, the
        same bounds and chi-square gate, at least ``drift_moved`` signals predicted over
        their level): a move of the tuned health the measurements do not see is not a
        change of the engine. A call needs a parameter of ``drift_params`` to have moved by
        more than ``drift_pct`` % in a plausible direction over at least
        ``drift_steady_s`` steady seconds (from ``drift_after_s`` on: the tuner has
        acquired the engine as found). A ``component_fault`` event detail, the module that
        of the fit; the window then restarts."""
        c = self.config
        every = self._frames(1.0)
        if not judged or self.phase != "idle" or not health or operating is None:
            self._hist.clear()
            self._op_acc = [0.0, 0.0, 0.0, 0.0]
            return None
        # The operating point averaged over the second (the readings' noise, 0.2 % of rated
        # load and 0.3 K, is over the steadiness limits per frame).
        acc = self._op_acc
        for i, v in enumerate(operating):
            acc[i] += float(v)
        acc[3] += 1.0
        if k % every:
            return None
        load, t0, p0 = (v / acc[3] for v in acc[:3])
        self._op_acc = [0.0, 0.0, 0.0, 0.0]
        if k < self._frames(c.drift_after_s) or (
                self.k_call >= 0 and k - self.k_call < self._frames(2.0 * c.drift_window_s)):
            # (After a call the tuner goes on settling on the new engine for a while.)
            self._hist.clear()
            return None
        h = {p: float(health.get(p, 1.0)) for p in HEALTH_PARAMS}
        steady = True
        if self._hist:
            _, _, (l1, t1, q1), _ = self._hist[-1]
            rated = self.jacobian.model.params.rated_power_w
            steady = (abs(load - l1) <= c.drift_load_pct / 100.0 * rated
                      and abs(t0 - t1) <= c.drift_t0_k
                      and abs(p0 - q1) <= c.drift_p0_pct / 100.0 * max(abs(q1), 1.0))
        if not steady:
            self._k_unsteady = k
        settled = steady and k - self._k_unsteady > self._frames(c.drift_settle_s)
        self._hist.append((k, h, (load, t0, p0), settled))
        n = round(c.drift_window_s) + 1
        while len(self._hist) > n:
            self._hist.popleft()
        # The move over the steady seconds: each second both ends of which are settled.
        dpsi = dict.fromkeys(HEALTH_PARAMS, 0.0)
        steady_s = 0
        for (_, a, _, sa), (_, b, _, sb) in itertools.pairwise(self._hist):
            if sa and sb:
                steady_s += 1
                for p in HEALTH_PARAMS:
                    dpsi[p] += b[p] - a[p]
        if steady_s < c.drift_steady_s:
            return None
        limit = c.drift_pct / 100.0
        if not any((dpsi[p] < -limit and BOUNDS[p][0] < 0.0)
                   or (dpsi[p] > limit and BOUNDS[p][1] > 0.0) for p in c.drift_params):
            return None
        rows = [i for i, y in enumerate(self.y) if y is not None and i not in self._skip]
        J = self.jacobian.at(load, t0, p0, health, self.sigma_a)
        if J is None or len(rows) < 3:
            return None
        d = [dpsi[p] for p in HEALTH_PARAMS]
        r = [self.y[i] + sum(x * v for x, v in zip(J[i], d, strict=True))  # type: ignore[operator]
             for i in rows]
        fit = fit_health([J[i] for i in rows], r, [c.noise_sigma] * len(rows), c.rel_tol,
                         [self._sig[i] for i in rows], rows=rows, min_moved=c.drift_moved)
        self.last_fit = fit
        if not (fit.explained and self.plausible(k, fit)):
            return None
        k0 = next(kk for kk, _, _, st in self._hist if st)
        self._hist.clear()
        detail = self._detail(k, fit, health)
        detail["by"] = "tuner_drift"
        detail["onset_t"] = round(k0 / self.frame_rate_hz, 3)
        detail["evidence"].pop("test_s", None)
        detail["evidence"]["tuner_drift_pct"] = {p: round(-100.0 * v, 3)
                                                 for p, v in dpsi.items()}
        detail["evidence"]["steady_s"] = steady_s
        return detail

    def absorbed(self, k: int, judged: bool, operating: tuple[float, float, float] | None,
                 health: Mapping[str, float]) -> dict[str, Any] | None:
        """A health step the tuner took up before the residuals departed (its acquisition's
        large Q follows a loss of 1-2 % within a second or two): the tuned health, sampled
        every ``STEP_SAMPLE_S``, moved over the last ``step_s`` by more than ``step_pct`` on
        a parameter of ``drift_params`` beyond the trend of the ``step_trend_s`` before it
        (the acquisition's own convergence, nearly linear over seconds), with the load
        steady (a load change moves the tuned health through the model's transient error).
        The change held against the trend, dpsi, is what the residuals would have shown had
        the tuner not moved: r = y + J dpsi (seed 1 eq. 13), fitted like a departure
        (:func:`fit_health`, at least two signals predicted over their level). A
        ``component_fault`` event detail with ``by`` = ``tuner_step`` when it is explained."""
        c = self.config
        every = self._frames(STEP_SAMPLE_S)
        if (not judged or self.phase != "idle" or not health or operating is None
                or k < self._frames(c.step_after_s)):
            self._steps.clear()
            return None
        if k % every:
            return None
        if ((self.k_call >= 0 and k - self.k_call < self._frames(c.reacquire_s))
                or (self.k_declined >= 0 and k - self.k_declined < self._frames(
                    c.step_s + c.step_trend_s + STEP_LOAD_EXTRA_S))):
            # (A test the residuals opened and declined: a sensor's pattern, which the
            # tuner may have taken up meanwhile.)
            self._steps.clear()
            return None
        self._steps.append((k, {p: float(health.get(p, 1.0)) for p in HEALTH_PARAMS},
                            float(operating[0])))
        s_n = max(1, round(c.step_s / STEP_SAMPLE_S))
        t_n = max(1, round(c.step_trend_s / STEP_SAMPLE_S))
        n = s_n + t_n + 1 + round(STEP_LOAD_EXTRA_S / STEP_SAMPLE_S)
        while len(self._steps) > n:
            self._steps.popleft()
        if len(self._steps) < n:
            return None
        loads = [x[2] for x in self._steps]
        if max(loads) - min(loads) > c.step_load_pct / 100.0 * max(abs(v) for v in loads):
            return None
        a = self._steps[-1 - s_n - t_n][1]
        kb, b = self._steps[-1 - s_n][:2]
        now = self._steps[-1][1]
        dpsi = [(now[p] - b[p]) - (b[p] - a[p]) * s_n / t_n for p in HEALTH_PARAMS]
        dev = dict(zip(HEALTH_PARAMS, dpsi, strict=True))
        limit = c.step_pct / 100.0
        if not any((dev[p] < -limit and BOUNDS[p][0] < 0.0)
                   or (dev[p] > limit and BOUNDS[p][1] > 0.0) for p in c.drift_params):
            return None
        # (Tried at every sample while the move is over the limit: the step grows over a
        # second or two, and the fit needs its full size to tell two signals moved.)
        rows = [i for i, y in enumerate(self.y) if y is not None and i not in self._skip]
        J = self.jacobian.at(*operating, health, self.sigma_a)
        if J is None or len(rows) < 3:
            return None
        r = [self.y[i] + sum(x * d for x, d in zip(J[i], dpsi, strict=True))  # type: ignore[operator]
             for i in rows]
        fit = fit_health([J[i] for i in rows], r, [c.noise_sigma] * len(rows), c.rel_tol,
                         [self._sig[i] for i in rows], rows=rows, min_moved=1)
        self.last_fit = fit
        if not (fit.explained and self.plausible(k, fit)):
            return None
        self._steps.clear()
        detail = self._detail(k, fit, health)
        detail["by"] = "tuner_step"
        detail["onset_t"] = round(kb / self.frame_rate_hz, 3)
        detail["evidence"]["tuner_step_pct"] = {p: round(-100.0 * v, 3) for p, v in dev.items()}
        detail["evidence"].pop("test_s", None)
        return detail

    def visit(self, k: int, operating: tuple[float, float, float] | None) -> None:
        """The loads the tuner has seen since it acquired the engine (or re-acquired it after
        a call): a load more than ``new_load_pct`` % of rated outside that range is a new
        operating point, for ``new_point_s`` after it was last reached."""
        if operating is None:
            return
        load = float(operating[0])
        m = self.config.new_load_pct / 100.0 * self.jacobian.model.params.rated_power_w
        if self._seen is None:
            self._seen = (load, load)
            self._load_lp = load
            return
        # The range grows with the load low-passed over half new_point_s (a ramp, however
        # slow, is a move to loads not seen), the load now is judged against it.
        a = 1.0 - math.exp(-2.0 / (self.frame_rate_hz * self.config.new_point_s))
        self._load_lp += a * (load - self._load_lp)
        lo, hi = self._seen
        if load < lo - m or load > hi + m:
            self.k_new = k
        self._seen = (min(lo, self._load_lp), max(hi, self._load_lp))

    def plausible(self, k: int, fit: HealthFit) -> bool:
        """Whether an explained fit is called: at a new operating point (:meth:`visit`) only
        with a change of at least ``new_point_loss_pct`` % and a PT-efficiency change, if
        any, of at least ``new_point_pt_pct`` %. Acquired at one load, the tuned health is
        uncertain along what that load does not observe; at a new load that error shows as
        a small health-like departure, and the tuner takes it up (on fault-free worn
        engines acquired at 10-40 % load: fits of 0.3-0.6 %, PT efficiency 1-2 %, within
        10 s of the first step to a higher load)."""
        c = self.config
        if self.k_new < 0 or k - self.k_new > self._frames(c.new_point_s):
            return True
        pct = {p: abs(v) * 100.0 for p, v in zip(fit.params, fit.change, strict=True)}
        return (max(pct.values(), default=0.0) >= c.new_point_loss_pct
                and pct.get("pt_eff", math.inf) >= c.new_point_pt_pct)

    def abrupt(self, i: int) -> bool:
        """Whether signal ``i``'s readings stepped: within the last :data:`ABRUPT_FRAMES`
        frames one frame's change of both channels' mean residual is at least
        :data:`ABRUPT_SHARE` of the departure now (over its level). An instrument's bias
        steps in one frame; the engine's response to a health step reaches a reading
        through the shafts, the volumes and the instrument's own lag (at most 22 % of a
        step in a frame through the 0.04 s pressure lag, 1.4 % through a 0.7 s
        thermocouple)."""
        raw = [x for x in self._raw[i] if x is not None]
        if len(raw) < 2 or abs(raw[-1]) <= self._sig[i]:
            return False
        step = max(abs(b - a) for a, b in itertools.pairwise(raw))
        return step >= ABRUPT_SHARE * abs(raw[-1])

    def _single(self, dep: Sequence[int], common: Sequence[int]) -> bool:
        """Whether one signal alone has left the model: at most one departed or showing the
        common-mode pattern, every other within half its level."""
        moved = set(dep) | set(common)
        if len(moved) != 1:
            return False
        return all(y is None or abs(y) <= 0.5 * self._sig[i] for i, y in enumerate(self.y)
                   if i not in moved)

    def _decline(self, k: int, dep: Sequence[int]) -> None:
        self.rejected += 1
        self.k_declined = k
        self.declined = set(dep) | self.declined
        self._to("idle", k)

    def _to(self, phase: str, k: int) -> None:
        self.phase, self.k_phase = phase, k

    def _detail(self, k: int, fit: HealthFit, health: Mapping[str, float]) -> dict[str, Any]:
        """The event's detail: module, losses (the fit of the departure since the test
        began, what the tuner took of it included), onset, evidence."""
        losses = {p: round(-100.0 * d, 3) for p, d in zip(fit.params, fit.change,
                                                             strict=True)}
        dt = 1.0 / self.frame_rate_hz
        detail = {
            "module": module_of(fit.params), "by": "residual_fit", "losses_pct": losses,
            "onset_t": round(self.k_onset * dt, 3), "revised": False,
            "evidence": {"chi2": round(fit.chi2, 3), "dof": fit.dof,
                         "gate": CHI2_999[fit.dof],
                         "residuals": {s: round(0.0 if y is None else y, 3)
                                       for s, y in zip(FIT_SIGNALS, self.y, strict=True)},
                         "predicted": {s: round(v, 3) for s, v in
                                       zip(FIT_SIGNALS, fit.predicted, strict=True)},
                         "test_s": round((k - self.k_start) * dt, 3)},
        }
        self.pending_confirm = {"module": detail["module"], "k": k}
        self.k_call = k
        self._seen = None  # the tuner re-acquires the engine here
        return detail
