"""The component-fault test of a departure of the fast residuals: the state machine that
holds the common-mode declarations while the bounded health fit decides (docs/diagnosis.md
"Component faults")."""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from bus.signals import HEALTH_PARAMS
from supervisor.component.fit import (
    CHI2_999,
    FIT_SIGNALS,
    HealthFit,
    Jacobian,
    fit_health,
    module_of,
)
from supervisor.component.tuner import TunerWatch

ABRUPT_FRAMES = 5
ABRUPT_SHARE = 0.6
"""A reading stepped when one frame's change, within the last ``ABRUPT_FRAMES``, is at least
``ABRUPT_SHARE`` of its departure (:meth:`ComponentTest.abrupt`)."""


@dataclass
class ComponentTest(TunerWatch):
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
    held: HealthFit | None = None  # ... by a weak pair whose call is deferred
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
        self._skip_drift = {FIT_SIGNALS.index(x) for x in c.drift_fit_exclude
                            if x in FIT_SIGNALS}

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
                self.held = None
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
                                 [self._sig[i] for i in rows], rows=rows, min_moved=least,
                                 pair_penalty=c.pair_penalty,
                                 pair_min=c.pair_min_pct / 100.0,
                         pair_min_several=c.pair_several_min_pct / 100.0,
                         pair_losses_only=c.pair_losses_only)
                self.last_fit = fit
                late = age >= self._frames(c.decide_s + c.defer_s)
                if fit.explained and age >= self._frames(c.decide_s):
                    if self.plausible(k, fit):
                        if self._weak(fit) and not late:
                            # Two modules, one of them barely: the shafts and thermocouples
                            # are still moving and the fit may yet settle on one parameter.
                            self.held = fit
                        else:
                            return self._call(k, fit, health)
                    else:
                        self.small = True
                elif self.held is not None and late:
                    return self._call(k, self.held, health)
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
    def _call(self, k: int, fit: HealthFit, health: Mapping[str, float]) -> dict[str, Any]:
        self.fit, self.held = fit, None
        self._to("reacquiring", k)
        self.k_settled = -1
        return self._detail(k, fit, health)

    def _weak(self, fit: HealthFit) -> bool:
        """Whether a fit is a pair over two modules whose smaller change is under
        ``defer_pair_pct`` % (its call is deferred for up to ``defer_s``)."""
        return (len(fit.params) == 2 and module_of(fit.params) == "several"
                and 100.0 * min(abs(v) for v in fit.change) < self.config.defer_pair_pct)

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
