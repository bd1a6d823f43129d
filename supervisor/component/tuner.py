"""Component faults the tuner took up before the residuals departed: a step in its
acquisition (:meth:`TunerWatch.absorbed`) and a loss it follows over tens of seconds
(:meth:`TunerWatch.drift`), both read from the tuned health's moves (docs/diagnosis.md
"Component faults"). Mixed into :class:`supervisor.component.departure.ComponentTest`,
whose state they share."""

from __future__ import annotations

import itertools
import math
from collections.abc import Collection, Mapping
from typing import Any

from bus.signals import HEALTH_PARAMS
from supervisor.component.fit import BOUNDS, HealthFit, fit_health

STEP_SAMPLE_S = 0.5
STEP_LOAD_EXTRA_S = 1.0
"""The tuned health is sampled every ``STEP_SAMPLE_S`` for :meth:`ComponentTest.absorbed`;
the load is held steady over its window and ``STEP_LOAD_EXTRA_S`` before (the tuned health
answers a load change's transient model error a second or more later)."""


class TunerWatch:
    """The tuned health's moves read as component faults (a mixin of ComponentTest)."""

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
        acquired the engine as found), and the fit to name one of those parameters. A
        ``component_fault`` event detail, the module that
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
        moved = {p for p in c.drift_params if (dpsi[p] < -limit and BOUNDS[p][0] < 0.0)
                 or (dpsi[p] > limit and BOUNDS[p][1] > 0.0)}
        if not moved:
            return None
        rows = [i for i, y in enumerate(self.y) if y is not None and i not in self._skip_drift]
        J = self.jacobian.at(load, t0, p0, health, self.sigma_a)
        if J is None or len(rows) < 3:
            return None
        d = [dpsi[p] for p in HEALTH_PARAMS]
        r = [self.y[i] + sum(x * v for x, v in zip(J[i], d, strict=True))  # type: ignore[operator]
             for i in rows]
        fit = fit_health([J[i] for i in rows], r, [c.noise_sigma] * len(rows), c.rel_tol,
                         [self._sig[i] for i in rows], rows=rows, min_moved=c.drift_moved,
                         pair_penalty=c.pair_penalty,
                         pair_min=c.pair_min_pct / 100.0,
                         pair_min_several=c.pair_several_min_pct / 100.0,
                         pair_losses_only=c.pair_losses_only)
        self.last_fit = fit
        # The explanation names a parameter the tuner moved: a move of 1-2 % of PT
        # efficiency with the others' smaller moves, fitted as 0.3-0.7 % of ct_flow with
        # comb_eff, is the tuner still acquiring a worn engine (fault-free and sensor-fault
        # cases at 40 s), not a loss.
        if not (fit.explained and moved.intersection(fit.params) and self.plausible(k, fit)):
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
                 health: Mapping[str, float], single: Collection[int] = ()
                 ) -> dict[str, Any] | None:
        """A health step the tuner took up before the residuals departed (its acquisition's
        large Q follows a loss of 1-2 % within a second or two): the tuned health, sampled
        every ``STEP_SAMPLE_S``, moved over the last ``step_s`` by more than ``step_pct`` on
        a parameter of ``drift_params`` beyond the trend of the ``step_trend_s`` before it
        (the acquisition's own convergence, nearly linear over seconds), with the load
        steady (a load change moves the tuned health through the model's transient error).
        The change held against the trend, dpsi, is what the residuals would have shown had
        the tuner not moved: r = y + J dpsi (seed 1 eq. 13), fitted like a departure
        (:func:`fit_health`, at least two signals predicted over their level). A
        ``component_fault`` event detail with ``by`` = ``tuner_step`` when it is explained,
        and not by signals of ``single`` alone (the :data:`FIT_SIGNALS` indices left with one
        channel: a bias of the last channel, which nothing cross-checks, is taken up by the
        tuner as a health step, an ngg bias as a compressor flow-capacity loss)."""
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
                   or (dev[p] > limit and BOUNDS[p][1] > 0.0) for p in c.step_params):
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
                         [self._sig[i] for i in rows], rows=rows, min_moved=1,
                         pair_penalty=c.pair_penalty,
                         pair_min=c.pair_min_pct / 100.0,
                         pair_min_several=c.pair_several_min_pct / 100.0,
                         pair_losses_only=c.pair_losses_only)
        self.last_fit = fit
        if not (fit.explained and self.plausible(k, fit)):
            return None
        seen = {i for i in rows if abs(fit.predicted[i]) > self._sig[i]}
        if seen and seen <= set(single):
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
