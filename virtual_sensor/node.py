"""The virtual-sensor node: RTM + Kalman tuner + compensation (seed 1, eqs. 13–28, 33).

``VirtualSensor(config).step(VirtualInputs) -> VirtualEstimate`` once per frame, after the
plant (docs/architecture.md, "One frame"). Per frame:

1. Validate the readings (non-finite or out-of-range values are rejected and counted) and
   average, per signal, the channels the assignment allows.
2. Step the RTM (:mod:`virtual_sensor.rtm`) from the previous frame with the applied fuel
   flow, ambient and load demand, under the tuned health; pass its outputs through the
   sensor lags: the virtual values.
3. Accumulate the innovations (measurement average minus virtual value) of the tuned signals.
   Every ``tuner_divider`` frames the Kalman tuner updates on the block mean, with its gains
   and transitions scaled by the correction factors (eqs. 20–27), and the RTM state and lag
   states are moved along the health change (the state correction of eq. 13).
4. Re-linearise H at the current state when the load moved or H is old.

It never reads ``plant/truth``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from operator import attrgetter

import numpy as np
from msgspec import UNSET, Struct

from bus.messages import (
    Actuator,
    Assignment,
    Measurements,
    PerSignal,
    SensorFrame,
    SignalKappa,
    VirtualEstimate,
)
from bus.signals import HEALTH_PARAMS, SIGNAL_SPECS, SIGNALS
from plant.engine import OUTPUT_INDEX, Ambient, EngineModel, EngineParams, Health, TrimError
from virtual_sensor.compensation import parameter_factors
from virtual_sensor.config import TUNED_SIGNALS, VirtualConfig
from virtual_sensor.observability import informs_table
from virtual_sensor.rtm import N_CORRECTED_STATES, Sensitivity, SensorLags, linear_sensitivity
from virtual_sensor.tuner import KalmanTuner

SRC = "virtual_sensor"
AUX_RANGES: Mapping[str, tuple[float, float]] = {
    "t0": (200.0, 350.0), "p0": (3.0e4, 1.2e5), "pe": (0.0, 1.0e9)}
"""Accepted ranges of the non-redundant readings the RTM uses (ambient, electrical power)."""
_BOTH = (1, 2)
# isinstance targets as tuples: a union written in the call is a new object each time, and
# the Mapping ABC is the slow test, so the per-signal struct comes first.
_NUMBER = (int, float)
_SEQUENCE = (tuple, list)
_MAPS = (PerSignal, Mapping)
_FRAME_REF = (SensorFrame, Actuator)
_TUNED_IDX = tuple(SIGNALS.index(s) for s in TUNED_SIGNALS)
_TUNED_POS = tuple(enumerate((s, SIGNALS.index(s)) for s in TUNED_SIGNALS))
"""(i, (signal, index in SIGNALS)) per tuned signal, for the per-frame accumulation."""
if Measurements.__struct_fields__[:len(SIGNALS)] != SIGNALS:
    raise ImportError("bus.signals.SIGNALS must lead bus.messages.Measurements' fields")
_OUT_SIGNALS = tuple(OUTPUT_INDEX[s] for s in SIGNALS)
_OUT_FLAMEOUT = OUTPUT_INDEX["flameout"]
_OUT_SM = OUTPUT_INDEX["surge_margin_pct"]
_WF = SIGNALS.index("wf")
_P3 = SIGNALS.index("p3")
_T3 = SIGNALS.index("t3")


class VirtualInputs(Struct, frozen=True, kw_only=True):
    """One frame's inputs. ``kappa`` (signal -> factor) overrides the assignment's factors.
    (A struct: one is built every frame.)"""

    sensors: tuple[SensorFrame | None, SensorFrame | None]
    actuator: Actuator | None = None
    assignment: Assignment | None = None
    kappa: Mapping[str, float] | None = None


def _finite_in(v: object, lo: float, hi: float) -> float | None:
    if isinstance(v, bool) or not isinstance(v, _NUMBER):
        return None
    v = float(v)
    return v if math.isfinite(v) and lo <= v <= hi else None


class VirtualSensor:
    """RTM with a Kalman health tuner; see the module docstring. No I/O, no clock."""

    def __init__(self, config: VirtualConfig | None = None, params: EngineParams | None = None,
                 model: EngineModel | None = None) -> None:
        self.config = config or VirtualConfig()
        cfg = self.config
        self.model = model if model is not None else EngineModel(params or EngineParams())
        self.dt_s = cfg.dt_s
        self.informs = dict(cfg.informs) if cfg.informs is not None else informs_table(
            self.model, cfg)
        p0 = np.array([cfg.p0_std[p] for p in HEALTH_PARAMS])
        q = np.array([cfg.q_std[p] for p in HEALTH_PARAMS])
        self.tuner = KalmanTuner(np.ones(len(HEALTH_PARAMS)), p0, q, cfg.health_bounds,
                                 cfg.gate)
        self.health = Health()
        self.lags = SensorLags(cfg.lag_s, cfg.dead_s, self.dt_s)
        self._sigma2 = [cfg.sigma[s] ** 2 for s in TUNED_SIGNALS]
        self._model2 = [cfg.model_sigma[s] ** 2 for s in TUNED_SIGNALS]
        design = self.model.outputs(self.model.design_state(),
                                    self.model.params.wf_full_load_kgps,
                                    self.model.params.rated_power_w)
        self._fallback = {s: float(design[s]) for s in SIGNALS}
        self.x: tuple[float, ...] = ()
        self.sens: Sensitivity | None = None
        self._sens_t = -math.inf
        self._t = 0.0
        self._t_start = math.nan
        self._k = -1
        self._ambient = Ambient()
        self._load_w = 0.0
        self._wf = 0.0
        self._pe_prev = math.nan
        self._pe_a = math.exp(-self.dt_s / cfg.pe_lag_s) if cfg.pe_lag_s > 0.0 else 0.0
        self._ngg_rate = 0.0
        self.surge_margin_pct: float | None = None  # the RTM's, at its latest step
        # Block sums per tuned signal, as float lists (added to every frame, read per block).
        self._acc = [0.0] * len(TUNED_SIGNALS)
        self._acc_n = [0.0] * len(TUNED_SIGNALS)
        self._acc_ch = [0.0] * len(TUNED_SIGNALS)
        self._acc_rate2 = 0.0
        self._frames_in_block = 0
        self.kappa: dict[str, float] = dict.fromkeys(SIGNALS, 1.0)
        # The source of the factors last seen (an immutable struct, else None), the factors
        # as a map and as published.
        self._kappa_from: tuple[object, dict[str, float], PerSignal] = (
            None, self.kappa, SignalKappa(**self.kappa))
        self.lam = np.ones(len(HEALTH_PARAMS))
        self._frozen = False  # no parameter left to tune (every lambda is 0)
        self._published: tuple[list[float], dict[str, float], dict[str, float]] = (
            [], {}, {})  # tuned health as a list, and the health and indices maps made of it
        # Tuned health after each update, for the roll-back on compensation onset.
        period_s = cfg.tuner_divider * self.dt_s
        self._history: deque[np.ndarray] = deque(
            maxlen=max(1, round(cfg.rollback_s / period_s)) + 1)
        self.rollbacks = 0
        self.values: Mapping[str, float] = {}
        self.status = "init"
        self._ranges: dict[str, tuple[float, float]] = {
            **{s: (SIGNAL_SPECS[s].range_min, SIGNAL_SPECS[s].range_max) for s in SIGNALS},
            **AUX_RANGES}
        self._checks = tuple((s, lo, hi, s in SIGNAL_SPECS, s in AUX_RANGES)
                             for s, (lo, hi) in self._ranges.items())
        self._read_checked = attrgetter(*self._ranges)
        self._absent = (UNSET,) * len(self._checks)  # the row of a channel without a frame
        # The assignment's channels object last seen, and the channels per check it gives.
        self._allowed: tuple[object, tuple[object, ...]] = (None, ())
        self.rejected: dict[str, int] = dict.fromkeys((*SIGNALS, *AUX_RANGES, "actuator"), 0)
        self.reinits = 0
        self.sens_failures = 0
        self._reacquire = False  # the latest assignment asks the tuner to re-acquire

    # ------------------------------------------------------------------ inputs
    def _measure(self, inputs: VirtualInputs) -> tuple[dict[str, float], dict[str, int]]:
        """Channel averages of the allowed, valid readings; and how many channels each used.

        A reading is valid when it is a real number within the signal's range (NaN and
        infinities fail the range test); anything else is rejected and counted.
        """
        frames = inputs.sensors if isinstance(inputs.sensors, _SEQUENCE) else ()
        # Per channel the checked readings in _checks order, UNSET where there is none.
        rows: list[tuple[object, ...] | None] = [None, None]
        for c, frame in enumerate(frames[:2]):
            if isinstance(frame, SensorFrame) and isinstance(frame.values, _MAPS):
                rows[c] = self._row(frame.values)
        avg: dict[str, float] = {}
        count: dict[str, int] = {}
        rejected = self.rejected
        absent = self._absent
        row1 = absent if rows[0] is None else rows[0]
        row2 = absent if rows[1] is None else rows[1]
        for (s, lo, hi, _, aux), chans, v1, v2 in zip(self._checks, self._channels_of(inputs),
                                                      row1, row2, strict=True):
            if (type(v1) is float and type(v2) is float and lo <= v1 <= hi and lo <= v2 <= hi
                    and chans == _BOTH):
                # The usual case, both channels valid and allowed: the loop below's sum.
                avg[s] = (0.0 + v1 + v2) / 2
                count[s] = 1 if aux else 2
                continue
            total, n = 0.0, 0
            for c, v in ((1, v1), (2, v2)):
                if v is UNSET or c not in chans:
                    continue
                if type(v) is not float and (isinstance(v, bool) or not isinstance(
                        v, _NUMBER)):
                    rejected[s] += 1
                    continue
                if not lo <= v <= hi:  # type: ignore[operator]
                    rejected[s] += 1
                    continue
                total += v  # type: ignore[operator]
                n += 1
            if n:
                avg[s] = total / n
                # Non-redundant instruments: both frames carry the same reading.
                count[s] = 1 if aux else n
        return avg, count

    def _row(self, values: Mapping[str, object]) -> tuple[object, ...]:
        """The readings of ``_checks`` in one frame's values, UNSET where absent (a
        per-signal struct in one call)."""
        if isinstance(values, PerSignal):
            try:
                return self._read_checked(values)  # type: ignore[no-any-return]
            except AttributeError:  # another struct, without some of the fields
                pass
        return tuple(values.get(s, UNSET) for s in self._ranges)

    def _channels_of(self, inputs: VirtualInputs) -> tuple[object, ...]:
        """Per reading of ``_checks`` the channels the assignment allows (both for the
        non-redundant ones, and where it names none or no sequence); worked out again only
        when the assignment's channels object changes."""
        allowed = inputs.assignment.channels if isinstance(inputs.assignment, Assignment) \
            else None
        seen, chans = self._allowed
        if allowed is seen and seen is not None:
            return chans
        if not isinstance(allowed, Mapping):
            allowed = {}
        if allowed is not seen or not chans:
            chans = tuple(_BOTH if not assignable else ch if isinstance(
                ch := allowed.get(s, _BOTH), _SEQUENCE) else _BOTH
                for s, _, _, assignable, _ in self._checks)
            # A dict may change in place: only an immutable per-signal struct is kept.
            self._allowed = (allowed if isinstance(allowed, PerSignal) else None, chans)
        return chans

    def _factors(self, inputs: VirtualInputs) -> tuple[dict[str, float], PerSignal]:
        """The correction factors in use, as a map and as published; worked out again only
        when their source changes (the assignment's immutable struct is kept while the same
        object comes: the result is then the same)."""
        source = inputs.kappa
        if source is None and inputs.assignment is not None:
            source = inputs.assignment.kappa
        seen, kappa, published = self._kappa_from
        if source is seen and seen is not None:
            return kappa, published
        kappa = dict.fromkeys(SIGNALS, 1.0)
        if isinstance(source, Mapping):
            for s, v in source.items():
                if s in kappa:
                    if type(v) is float and 0.0 < v <= 1.0:  # the usual case, as it is
                        kappa[s] = v
                        continue
                    f = _finite_in(v, -math.inf, math.inf)
                    kappa[s] = 0.0 if f is None else min(1.0, max(0.0, f))
        published = SignalKappa(**kappa)
        # A dict may change in place: only an immutable per-signal struct is kept.
        self._kappa_from = (source if isinstance(source, PerSignal) else None, kappa, published)
        return kappa, published

    def _fuel(self, inputs: VirtualInputs, avg: Mapping[str, float]) -> float:
        act = inputs.actuator
        if act is not None:
            wf = _finite_in(getattr(act, "wf_applied", None), 0.0, SIGNAL_SPECS["wf"].range_max)
            if wf is not None:
                return wf
            self.rejected["actuator"] += 1
        return avg.get("wf", self._wf)

    def _load(self, avg: Mapping[str, float]) -> float:
        """Island load demand from measured pe and PT speed through the model's load law."""
        p = self.model.params
        pe = avg.get("pe")
        if pe is None:
            return self._load_w
        pe_m, a = pe, self._pe_a
        if a > 0.0 and math.isfinite(self._pe_prev):
            pe = max((pe_m - a * self._pe_prev) / (1.0 - a), 0.0)
        self._pe_prev = pe_m
        npt = avg.get("npt")
        if npt is None or npt < 0.3 * p.npt_rated_rpm:
            npt = self.x[1] if self.x else p.npt_rated_rpm
        u = max(npt / p.npt_rated_rpm, 0.3)
        return pe / u ** p.load_speed_exponent

    # ------------------------------------------------------------------ RTM
    def _initialise(self, avg: Mapping[str, float]) -> bool:
        p = self.model.params
        npt = avg.get("npt", p.npt_rated_rpm)
        npt = min(max(npt, 0.31 * p.npt_rated_rpm), 1.29 * p.npt_rated_rpm)
        load = min(max(self._load_w, 0.0), 3.0 * p.rated_power_w)
        try:
            op = self.model.trim(load, self._ambient, self.health, npt_rpm=npt)
            sens = linear_sensitivity(self.model, op.x, op.wf_kgps, load, self._ambient,
                                      self.health, TUNED_SIGNALS)
        except TrimError:
            return False
        self.x = tuple(op.x)
        self.surge_margin_pct = float(op.outputs["surge_margin_pct"])
        self.sens = sens
        self._sens_t = self._t
        if not math.isfinite(self._t_start):
            self._t_start = self._t
        raw = [op.outputs[s] for s in SIGNALS]
        raw[_WF] = self._wf
        self.lags.reset(raw)
        self._clear_block()
        return True

    def _step_rtm(self) -> list[float] | None:
        try:
            x, out = self.model.advance(self.x, self._wf, self._load_w, self._ambient,
                                        self.health, self.dt_s)
        except (ValueError, ZeroDivisionError, OverflowError):
            return None
        raw = [out[i] for i in _OUT_SIGNALS]
        raw[_WF] = self._wf
        if out[_OUT_FLAMEOUT] > 0.5 or not all(map(math.isfinite, raw)) or not all(
                map(math.isfinite, x)):
            return None
        self._ngg_rate = (x[0] - self.x[0]) / self.dt_s
        self.x = x
        sm = out[_OUT_SM]
        self.surge_margin_pct = sm if math.isfinite(sm) else None
        return self._sensor_model(self.lags.step(raw))

    def _sensor_model(self, lagged: Sequence[float]) -> list[float]:
        """Known systematic sensor characteristics on top of the lags (eq. 32, CDP)."""
        v = list(lagged)
        cfg = self.config
        v[_P3] *= 1.0 + cfg.p3_temp_coeff_per_k * (v[_T3] - cfg.p3_temp_ref_k)
        return v

    def _refresh_sensitivity(self) -> None:
        """Re-linearise at the current state when the load moved or H is old (one frame)."""
        cfg, p = self.config, self.model.params
        assert self.sens is not None
        moved = abs(self._load_w - self.sens.load_w) > cfg.h_refresh_load_frac * \
            p.rated_power_w
        if not (moved or self._t - self._sens_t >= cfg.h_refresh_s):
            return
        self._sens_t = self._t
        try:
            self.sens = linear_sensitivity(self.model, self.x, self._wf, self._load_w,
                                           self._ambient, self.health, TUNED_SIGNALS)
        except TrimError:
            self.sens_failures += 1

    # ------------------------------------------------------------------ tuner
    def _clear_block(self) -> None:
        n = len(TUNED_SIGNALS)
        self._acc = [0.0] * n
        self._acc_n = [0.0] * n
        self._acc_ch = [0.0] * n
        self._acc_rate2 = 0.0
        self._frames_in_block = 0

    def _accumulate(self, v: Sequence[float], avg: Mapping[str, float],
                    count: Mapping[str, int]) -> None:
        acc, acc_n, acc_ch = self._acc, self._acc_n, self._acc_ch
        for i, (s, j) in _TUNED_POS:
            m = avg.get(s)
            if m is None:
                continue
            acc[i] += m - v[j]
            acc_n[i] += 1.0
            acc_ch[i] += count[s]
        self._acc_rate2 += self._ngg_rate * self._ngg_rate
        self._frames_in_block += 1

    def _tune(self) -> None:
        cfg = self.config
        assert self.sens is not None
        lam = parameter_factors(self.kappa, self.informs)
        # Per-element arithmetic on six values in plain floats (numpy's per-call cost is
        # most of it at this size; the same IEEE operations, so the same bits).
        lam_l = lam.tolist()
        onset = [a < 1.0 and b >= 1.0 for a, b in zip(lam_l, self.lam.tolist(), strict=True)]
        self.lam = lam
        self._frozen = not any(v > 0.0 for v in lam_l)
        if cfg.rollback_s > 0.0 and any(onset) and self._history:
            mask = np.array(onset)
            before = self.tuner.psi.copy()
            self.tuner.psi[mask] = self._history[0][mask]
            self.rollbacks += 1
            self._correct(self.tuner.psi - before)
        # Acquisition after start-up, and re-acquisition after a component fault (the
        # supervisor's assignment says so: docs/diagnosis.md "Component faults"): the
        # process noise Q is acquire_q_factor^2 larger, so the tuner follows the new engine.
        acquiring = self._t - self._t_start < cfg.acquire_s or self._reacquire
        self.tuner.predict(self.lam, cfg.acquire_q_factor ** 2 if acquiring else 1.0)
        kappa, acc_n = self.kappa, self._acc_n
        kap = [kappa[s] for s in TUNED_SIGNALS]
        use = [i for i, (n, k) in enumerate(zip(acc_n, kap, strict=True)) if n > 0 and k > 0.0]
        if use:
            rate2 = self._acc_rate2 / max(self._frames_in_block, 1)
            transient = 1.0 + rate2 / cfg.transient_ngg_rpm_per_s ** 2
            acc, acc_ch, sigma2, model2 = self._acc, self._acc_ch, self._sigma2, self._model2
            nu, R = [], []
            for i in use:
                n = acc_n[i]
                nu.append(acc[i] / n)
                r = (sigma2[i] / max(acc_ch[i] / n, 1.0) / n + model2[i]) * transient
                R.append(r / (kap[i] * kap[i]))
            before = self.tuner.psi.copy()
            self.tuner.update(np.array(nu), self.sens.H[use], np.array(R), self.lam)
            self._correct(self.tuner.psi - before)
        if self._t - self._t_start >= cfg.acquire_s:
            # No roll-back target from the acquisition: the tuner is then still moving from
            # the nominal start towards the engine, so an older estimate is a worse one, and
            # a roll-back to it jumps the model (state correction, eq. 13) by far more than
            # the error it undoes.
            self._history.append(self.tuner.psi.copy())
        self._clear_block()

    def _correct(self, dpsi: np.ndarray) -> None:
        """Move the RTM to the new health (eq. 13: correction of the state variables)."""
        if not np.any(dpsi):
            return
        assert self.sens is not None
        self.health = Health.from_tuple(tuple(self.tuner.psi.tolist()))
        dx = (self.sens.Sx @ dpsi).tolist()
        x = list(self.x)
        for i in range(N_CORRECTED_STATES):
            x[i] = max(x[i] + dx[i], 1.0)
        self.x = tuple(x)
        dy = [0.0] * len(SIGNALS)
        for j, d in zip(_TUNED_IDX, (self.sens.H @ dpsi).tolist(), strict=True):
            dy[j] = d
        self.lags.shift(dy)

    # ------------------------------------------------------------------ frame
    def step(self, inputs: VirtualInputs) -> VirtualEstimate:
        """One frame: see the module docstring."""
        sensors = inputs.sensors if isinstance(inputs.sensors, _SEQUENCE) else ()
        ref = next((f for f in (*sensors[:2], inputs.actuator)
                    if isinstance(f, _FRAME_REF)), None)
        k = int(ref.k) if ref is not None and isinstance(ref.k, int) else self._k + 1
        self._k = k
        self._t = float(ref.t) if ref is not None and isinstance(ref.t, _NUMBER) \
            else k * self.dt_s
        t_wall = float(getattr(ref, "t_wall", 0.0)) if ref is not None else 0.0
        avg, count = self._measure(inputs)
        self.kappa, kappa = self._factors(inputs)
        a = inputs.assignment
        self._reacquire = isinstance(a, Assignment) and a.reacquire is True
        if "t0" in avg and "p0" in avg:
            self._ambient = Ambient(t0_k=avg["t0"], p0_pa=avg["p0"])
        self._wf = self._fuel(inputs, avg)
        self._load_w = self._load(avg)
        if not self.x:
            # The first trim needs the load (electrical power) and PT speed readings.
            if "pe" in avg and "npt" in avg and self._initialise(avg):
                self.status = "tuning"
                v = self._sensor_model(self.lags.y)
            else:
                self.status = "init"
                # No model yet: echo the readings (design values where none), always finite.
                v = np.array([avg.get(s, self._fallback[s]) for s in SIGNALS])
        else:
            v = self._step_rtm()
            if v is None:
                self.reinits += 1
                self.x = ()
                v = self._sensor_model(self.lags.y)
                self.status = "init"
            else:
                self._accumulate(v, avg, count)
                if self._frames_in_block >= self.config.tuner_divider:
                    self._tune()
                self._refresh_sensitivity()
                self.status = self._status(avg)
        # SIGNALS lead the fields of Measurements: the values by position.
        self.values = Measurements(*map(float, v))
        health, indices = self._health_maps()
        return VirtualEstimate(
            k=k, t=self._t, src=SRC, t_wall=t_wall, values=self.values, health=health,
            indices=indices, kappa=kappa, status=self.status,
            surge_margin_pct=self.surge_margin_pct if self.x else None)

    def _health_maps(self) -> tuple[dict[str, float], dict[str, float]]:
        """The tuned health and its indices as published (rebuilt only when the health moved:
        it changes at tuner updates, a tenth of the frames or fewer). The same maps go out
        while it holds: they are never changed once made."""
        psi = self.tuner.psi.tolist()
        last, health, indices = self._published
        if psi != last:
            health = dict(zip(HEALTH_PARAMS, psi, strict=True))
            indices = {p: 100.0 * (h - 1.0) for p, h in health.items()}
            self._published = (psi, health, indices)
        return health, indices

    def _status(self, avg: Mapping[str, float]) -> str:
        if self._frozen:
            return "frozen"
        # kappa holds every signal, each a finite factor (_factors).
        if not all(map(avg.__contains__, TUNED_SIGNALS)) or min(self.kappa.values()) < 1.0:
            return "degraded"
        return "tuning"
