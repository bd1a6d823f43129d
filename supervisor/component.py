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
            fit = HealthFit(tuple(params[j] for j in s), tuple(x), chi2, dof, tuple(full),
                            chi2 <= CHI2_999[dof] and moved >= min_moved)
            best = (score, fit)
    assert best is not None
    return best[1]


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
    _hist: deque[tuple[int, dict[str, float]]] = field(default_factory=deque)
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
            rows = [i for i, y in enumerate(self.y) if y is not None and i not in self._skip]
            least = 1 if self.single_ok else 2
            if (age % self._every == 0 and len(dep) >= least and len(rows) >= 3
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
                    self.fit = fit
                    self._to("reacquiring", k)
                    self.k_settled = -1
                    return self._detail(k, fit, health)
            if age >= self._frames(c.window_s):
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

    def drift(self, k: int, judged: bool, health: Mapping[str, float]) -> dict[str, Any] | None:
        """A slow loss the tuner follows (the residuals never depart: a ramp over tens of
        seconds): the tuned health, sampled every second, has lost more than ``drift_pct``
        on a parameter since the oldest sample of the last ``drift_window_s``, while no test
        was open (from ``drift_after_s`` on: the tuner has acquired the engine as found). A
        ``component_fault`` event detail, the module from the parameters that moved by at
        least half as much as the largest; the window then restarts."""
        c = self.config
        every = self._frames(1.0)
        if not judged or self.phase != "idle" or not health:
            self._hist.clear()
            return None
        if k % every:
            return None
        if k < self._frames(c.drift_after_s) or (
                self.k_call >= 0 and k - self.k_call < self._frames(2.0 * c.drift_window_s)):
            # (After a call the tuner goes on settling on the new engine for a while.)
            return None
        self._hist.append((k, {p: float(health.get(p, 1.0)) for p in c.drift_params}))
        n = round(c.drift_window_s) + 1
        while len(self._hist) > n:
            self._hist.popleft()
        if len(self._hist) < min(n, 11):
            return None
        k0, old = self._hist[0]
        now = self._hist[-1][1]
        moved = {p: now[p] - old[p] for p in c.drift_params}
        lo, hi = {p: BOUNDS[p][0] for p in moved}, {p: BOUNDS[p][1] for p in moved}
        limit = c.drift_pct / 100.0
        loss = {p: d for p, d in moved.items()
                if (d < -limit and lo[p] < 0.0) or (d > limit and hi[p] > 0.0)}
        if not loss:
            return None
        top = max(abs(d) for d in loss.values())
        part = [p for p, d in moved.items() if abs(d) >= 0.5 * top
                and ((d < 0.0 and lo[p] < 0.0) or (d > 0.0 and hi[p] > 0.0))]
        self._hist.clear()
        dt = 1.0 / self.frame_rate_hz
        detail = {"module": module_of(part), "by": "tuner_drift",
                  "losses_pct": {p: round(-100.0 * moved[p], 3) for p in part},
                  "onset_t": round(k0 * dt, 3), "revised": False,
                  "evidence": {"window_s": c.drift_window_s, "drift_pct": c.drift_pct}}
        self.pending_confirm = {"module": detail["module"], "k": k}
        self.k_call = k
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
        if not fit.explained:
            return None
        self._steps.clear()
        detail = self._detail(k, fit, health)
        detail["by"] = "tuner_step"
        detail["onset_t"] = round(kb / self.frame_rate_hz, 3)
        detail["evidence"]["tuner_step_pct"] = {p: round(-100.0 * v, 3) for p, v in dev.items()}
        detail["evidence"].pop("test_s", None)
        return detail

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
        return detail
