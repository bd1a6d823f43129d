"""Per-signal fault detection, isolation and classification (seed 1 "Sensor fault diagnosis").

:class:`SignalDiagnoser` holds one signal's filters, persistence counters and latched states.
Each frame it takes the two channels' readings and the virtual value and returns a
:class:`SignalStep`: residuals, the state of each channel (``ok``/``soft``/``hard``) and what
changed. Isolation follows DESIGN.md "Diagnosis":

- triplex (both channels live, virtual available): a channel is a candidate when the
  cross-check residual is over its threshold and that channel's analytical residual is over
  tau_min (soft) or tau_max (hard). If only one channel is over, it is the faulty one; if both
  are over, the classification decides: both hard -> both hard (the signal goes virtual), one
  hard -> that one, both soft -> the larger residual. When the channels agree (cross-check in
  band) but both are over the analytical threshold, the fault is common to both channels
  (the two-channel drift of seed 1 Fig. 6–8) and both become candidates.
- duplex (one channel left after the other was declared hard, virtual available): the
  analytical residual alone, low-passed with the soft filter for both classes.
- no virtual estimate: cross-check only; a confirmed disagreement is detected but cannot be
  isolated (``unresolved``).
- small faults, in triplex and (with the hard channel as witness) in duplex: a sequential
  test on the channels' difference (:mod:`supervisor.sequential`) detects them, and the
  change each channel shows against the model across the estimated onset places them; the
  channel is a soft candidate (reason ``sequential``) when no other rule points anywhere.

Out-of-range (or non-finite) readings are hard faults at once. States latch until
:meth:`SignalDiagnoser.reset`, which is refused while the residuals are out of band.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from msgspec import Struct

from bus.signals import SIGNAL_SPECS
from supervisor.config import SignalThresholds, SupervisorConfig
from supervisor.residuals import in_range, lowpass_alpha
from supervisor.sequential import SequentialTest

STATE_RANK = {"ok": 0, "soft": 1, "hard": 2}
_ECHOED = ("wf",)
"""Signals whose virtual value is not the engine model's but a measured input echoed through
the sensor's lag (the virtual fuel flow is the applied flow, ``virtual_sensor.node``): their
model error does not follow the engine's moves."""
_LOAD_LED = ("npt",)
"""Signals whose model follows the load the virtual sensor infers from the readings (the
governed power-turbine speed, ``virtual_sensor.node._load``): during a load move its error
changes by as much as a small fault, the same way in every window, so the sequential test
places nothing on them while the engine moves (``acceptance_small_00048``: a 5 sigma npt
bias 0.2 s before a load step had the healthy channel named)."""
NOT_AVAILABLE = math.nan  # a residual that cannot be computed (no reading, no virtual value)


@dataclass(frozen=True, slots=True)
class Isolation:
    """A channel newly declared faulty."""

    channel: int
    state: str  # "soft" | "hard"
    reason: str  # "triplex" | "common_mode" | "noise" | "sequential" | "duplex" | "out_of_range"
    r_a: float  # residual that was compared (filtered for its class)


class SignalStep(Struct, frozen=True):
    """What one frame of diagnosis found for one signal (a struct: six are built a frame)."""

    r_cc: float  # raw cross-check residual, NaN without both readings
    r_a: tuple[float, float]  # raw analytical residual per channel, NaN if not computable
    r_a_soft: tuple[float, float]  # residual after the soft-class filter (drives kappa)
    state: tuple[str, str]
    confirmed: bool = False  # a fault in this signal was confirmed this frame (first time)
    confirmed_by: str = ""  # "cross_check" | "sequential" | "soft" | "hard" | "out_of_range"
    isolated: tuple[Isolation, ...] = ()
    unresolved: bool = False  # cross-check confirmed without a virtual value (first time)


def _persist(count: int, candidate: bool, release: bool) -> int:
    """A consecutive-frame persistence count, with hysteresis on the release: one more while
    the indication holds, kept between the release and the indication's threshold."""
    if candidate:
        return count + 1
    return 0 if release else count


@dataclass(frozen=True, slots=True)
class _Rules:
    """One set of the isolation rules' thresholds (:func:`_candidates`): the confirming ones,
    or the release ones (each times its class's hysteresis, so never higher)."""

    cc: float  # filtered cross-check residual
    tau_min: float
    tau_max: float
    soft_cc: float  # soft-filtered channel difference over sigma
    noise: float  # a channel's noise variance over sigma^2 (:func:`_place_noise`)


Pattern = tuple[list[bool], list[bool], list[str]]
"""Where the isolation rules point this frame: (hard, soft, reason) per channel."""
PatternView = tuple[Sequence[bool], Sequence[bool], Sequence[str]]
_NOWHERE: PatternView = ((False, False), (False, False), ("", ""))
_NO_WITNESS = (None, None)


@dataclass(slots=True)
class _Filter:
    """First-order low-pass on a signed residual; starts at the first sample."""

    alpha: float
    y: float | None = None

    def update(self, x: float) -> float:
        y = self.y
        self.y = y = x if y is None else y + self.alpha * (x - y)
        return y

    def clear(self) -> None:
        self.y = None


@dataclass
class SignalDiagnoser:
    """Diagnosis state of one signal across both channels; call :meth:`step` every frame."""

    name: str
    th: SignalThresholds
    config: SupervisorConfig
    state: list[str] = field(default_factory=lambda: ["ok", "ok"])
    fault_confirmed: bool = False  # since the last reset
    unresolved: bool = False  # cross-check disagreement without a virtual value
    last_r_cc: float = NOT_AVAILABLE
    last_r_soft: list[float] = field(default_factory=lambda: [NOT_AVAILABLE, NOT_AVAILABLE])
    last_in_range: list[bool] = field(default_factory=lambda: [True, True])

    def __post_init__(self) -> None:
        dt = 1.0 / self.config.frame_rate_hz
        cfg = self.config
        cc, soft, hard = cfg.cross_check, cfg.soft, cfg.hard
        self._cc_filter = _Filter(lowpass_alpha(cc.filter_tau_s, dt))
        self._ccs_filter = _Filter(lowpass_alpha(soft.filter_tau_s, dt))
        self._unplaced = 0
        self._unplaced_frames = max(1, round(self.config.unplaced_s * self.config.frame_rate_hz))
        self.last_r_ccs = NOT_AVAILABLE  # soft-filtered channel difference over sigma
        self.common_pattern = False  # both channels agree and both disagree with the model
        self.model_disagreement = False  # ... and that was not counted as a fault
        self._soft_filter = [_Filter(lowpass_alpha(soft.filter_tau_s, dt)) for _ in range(2)]
        self._hard_filter = [_Filter(lowpass_alpha(hard.filter_tau_s, dt)) for _ in range(2)]
        self._cc_count = 0  # persistence counts (see _persist)
        self._soft_count = [0, 0]
        self._hard_count = [0, 0]
        self._hard_reason = ["", ""]  # isolation rule behind each running count
        self._soft_reason = ["", ""]
        self._spec = SIGNAL_SPECS[self.name]
        self._witness_ref = _Trend(max(2, round(self.config.witness_settle_s
                                                * self.config.frame_rate_hz)))
        self._ccs_lag = 1.0 / lowpass_alpha(soft.filter_tau_s, dt) - 1.0  # frames
        self._agreed = False  # both channels agreed with the model since it last came back
        # Duplex: how far the hard channel saw the live one move, over sigma (0 when no
        # witness), and whether that move is one the model sees too (same way, over a quarter
        # of tau_min) from a hard channel that is not stuck: the supervisor then keeps the
        # live channel out of the tuner.
        self.witness_gap = 0.0
        self.witness_moved = False
        # Frames the hard channel has read exactly the same value (stuck: it then "sees"
        # every move of the engine as a move of the live channel).
        self._hard_still = 0
        self._hard_last = math.nan
        self._witness_late = False  # duplex began with the hard channel out of range
        # The channels' mean and the model at the last frame both channels agreed with the
        # model, and the frames since (the cascade guard's abruptness test).
        self._inband: tuple[float, float] | None = None
        self._since_inband = 0
        self._abrupt_frames = round(self.config.common_mode_abrupt_s
                                    * self.config.frame_rate_hz)
        # Offset of the stale model while the tuner re-acquires (None: not anchored).
        self._anchor: float | None = None
        self._anchor_alpha = lowpass_alpha(cfg.component.anchor_s, dt)
        self._noise = _NoiseSplit(lowpass_alpha(self.config.noise_filter_s, dt),
                                  2.0 * self.th.sigma * self.th.sigma)
        th = self.th
        self._confirm = _Rules(th.cc_threshold, th.tau_min, th.tau_max, cfg.soft_cross_check,
                               cfg.noise_ratio)
        self._release = _Rules(cc.hysteresis * th.cc_threshold, soft.hysteresis * th.tau_min,
                               hard.hysteresis * th.tau_max,
                               soft.hysteresis * cfg.soft_cross_check,
                               soft.hysteresis * cfg.noise_ratio)
        self._sigma_ratio = th.sigma / th.sigma_a  # a difference over sigma -> over sigma_a
        # The sequential test on the channels' difference (docs/diagnosis.md "Small faults").
        sq = cfg.sequential
        fr = cfg.frame_rate_hz
        self._seq = (SequentialTest(sq.shift_sigma / math.sqrt(2.0), sq.threshold,
                                    round(sq.before_s * fr), round(sq.after_s * fr),
                                    round(sq.guard_s * fr), sq.near_frac,
                                    round(sq.history_s * fr), _place_soft, sq.hold_level,
                                    round(sq.hold_settle_s * fr), sq.min_gap_sigma * th.sigma,
                                    round(sq.hold_release_s * fr), round(sq.moving_s * fr),
                                    self.name not in _ECHOED, self.name not in _LOAD_LED)
                     if sq.enabled else None)
        self._seq_scale = 1.0 / (math.sqrt(2.0) * th.sigma)
        self._seq_mode = -1  # -1 off, 2 triplex, 0/1 duplex with that channel live
        self._seq_last: int | None = None  # the channel the test placed the change on last
        self.sequential_alarm = False  # the sequential test is in alarm
        self.sequential_hold = False  # triplex, in alarm or on its way: the tuner is held
        self.disagreeing = False  # the cross-check over its threshold for its persistence
        # Channels reading outside the span that the other channel and the model corroborate
        # (the engine beyond the transducer's range: not isolated), this frame.
        self.beyond_range: tuple[int, ...] = ()
        self._witness_now: float | None = None  # duplex: the witness's reference, this frame

    # -- one frame ---------------------------------------------------------------------------
    def step(self, z: tuple[float | None, float | None], z_virtual: float | None,
             model_unproven: bool = False, others_degraded: bool = False,
             hold_common: bool = False, anchored: bool = False) -> SignalStep:
        """Diagnose one frame. ``z`` per channel (None = no reading this frame).

        ``model_unproven``: a disagreement with the model is no evidence against two agreeing
        channels now (the model disagrees with other signals too, or the engine runs outside
        the envelope the thresholds were measured over): common-mode indications are not
        counted, and in duplex the model alone declares only hard faults.
        ``others_degraded``: another signal has a channel soft or hard or is out of the
        tuner; a common-mode indication then counts only when abrupt and carried by the
        readings (:attr:`SupervisorConfig.common_mode_abrupt_s`).
        ``hold_common``: a component-fault test is open, or the tuner re-acquires after one
        (:mod:`supervisor.component`): common-mode indications are not counted.
        ``anchored``: the tuner re-acquires after a component fault, so the model is stale:
        the analytical residuals are taken against the channels' own agreement (the model
        plus the offset both channels showed while they last agreed), and a one-channel fault
        is placed by which channel left it, never by the stale model.
        """
        th, cfg = self.th, self.config
        isolated: list[Isolation] = []
        confirmed_by = ""

        valid = [False, False]
        beyond: list[int] = []
        for i in range(2):
            zi = z[i]
            if zi is None:
                continue
            if not in_range(zi, self._spec.range_min, self._spec.range_max):
                self.last_in_range[i] = False
                if self._engine_beyond_range(i, z, z_virtual):
                    # The engine, not the sensor: the reading is judged as any other.
                    beyond.append(i + 1)
                    valid[i] = True
                    continue
                if self.state[i] != "hard":
                    self.state[i] = "hard"
                    isolated.append(Isolation(i + 1, "hard", "out_of_range", NOT_AVAILABLE))
                    confirmed_by = confirmed_by or "out_of_range"
                continue
            self.last_in_range[i] = True
            valid[i] = True
        self.beyond_range = tuple(beyond)

        # Residuals (raw for the record, filtered per class for the decisions).
        sigma, sigma_a = th.sigma, th.sigma_a
        r_cc = r_cc_f = NOT_AVAILABLE
        # The channel difference low-passed like the soft class too: a slow disagreement that
        # the per-sample cross-check threshold (set for raw noise) is too coarse to see.
        r_ccs = NOT_AVAILABLE
        if valid[0] and valid[1]:
            d = z[0] - z[1]  # type: ignore[operator]
            r_cc = abs(d) / sigma
            r_cc_f = abs(self._cc_filter.update(d)) / sigma
            r_ccs = abs(self._ccs_filter.update(d)) / sigma
        have_virtual = z_virtual is not None
        anchor = self._anchor_offset(anchored and have_virtual)
        if have_virtual and anchor:
            z_virtual = z_virtual + anchor  # type: ignore[operator]
        r_a = [NOT_AVAILABLE, NOT_AVAILABLE]
        r_soft = [NOT_AVAILABLE, NOT_AVAILABLE]
        r_hard = [NOT_AVAILABLE, NOT_AVAILABLE]
        e_soft = [NOT_AVAILABLE, NOT_AVAILABLE]  # signed soft-filtered, over sigma_a
        e_raw: list[float | None] = [None, None]
        if have_virtual:
            for i in range(2):
                if valid[i]:
                    e_raw[i] = e = z[i] - z_virtual  # type: ignore[operator]
                    r_a[i] = abs(e) / sigma_a
                    y = self._soft_filter[i].update(e)
                    r_soft[i] = abs(y) / sigma_a
                    e_soft[i] = y / sigma_a
                    r_hard[i] = abs(self._hard_filter[i].update(e)) / sigma_a
        if (self._anchor is not None and e_raw[0] is not None and e_raw[1] is not None
                and self.state[0] != "hard" and self.state[1] != "hard"
                and r_cc <= th.cc_threshold and r_ccs <= cfg.soft_cross_check):
            # The channels agree: the anchor follows their mean (the stale model's offset).
            # (Never with an isolated channel in it: its reading is not the engine's.)
            self._anchor += self._anchor_alpha * (0.5 * (e_raw[0] + e_raw[1]))
        self.last_r_ccs = r_ccs
        self.last_r_cc = r_cc_f
        self.last_r_soft = r_soft  # read only from here on
        carried = False
        if not have_virtual:
            self._agreed = False
            self._inband = None
        elif valid[0] and valid[1]:
            mean = 0.5 * (z[0] + z[1])  # type: ignore[operator]
            if r_soft[0] < th.tau_min and r_soft[1] < th.tau_min:
                self._agreed = True
            if r_hard[0] < th.tau_min and r_hard[1] < th.tau_min:
                # Agreeing with the model by the fast filter, that a step crosses first.
                self._inband = (mean, z_virtual)  # type: ignore[assignment]
                self._since_inband = 0
            elif self._inband is not None:
                self._since_inband += 1
                m0, v0 = self._inband
                carried = (self._since_inband <= self._abrupt_frames
                           and abs(mean - m0) > abs(z_virtual - v0))  # type: ignore[operator]
        q = self._noise.step(e_raw[0], e_raw[1])
        # The channels' difference is noisier than two healthy channels' (its variance, free
        # of the model's error, 2 sigma^2 when healthy): a noise fault in one or both.
        noisy = q[0] + q[1] > cfg.noise_ratio + 1.0

        state = self.state
        live = [valid[0] and state[0] != "hard", valid[1] and state[1] != "hard"]
        both = live[0] and live[1]
        witness = self._witness(z, valid, live, e_soft)
        # Two agreeing channels beat the model: a common-mode indication counts only for a
        # signal whose virtual replacement leaves the control law alone, only when the
        # model does not disagree with other signals at the same time, and only after both
        # channels were seen to agree with the model (a departure witnessed, not a model
        # that never fitted this signal; docs/diagnosis.md, "Common mode").
        # While another signal is degraded the model lacks part of its tuning (or was just
        # rolled back): only an abrupt departure of the readings themselves counts.
        common_ok = (not model_unproven and not hold_common and self._agreed
                     and self.name not in cfg.common_mode_protected
                     and (carried or not others_degraded))
        # The rules at the confirming thresholds, and the same pattern at the release ones:
        # while it holds, counts are kept. None: the rules point nowhere (their reasons
        # count only with a candidate).
        cand: Pattern | None = None
        hold: Pattern | None = None
        if have_virtual and not _quiet(self._release, live, r_cc_f, r_soft, r_hard, r_ccs):
            cand, hold = (_candidates(rules, r_cc_f, r_soft, r_hard, live, r_ccs, e_soft,
                                      self._sigma_ratio, not model_unproven, witness,
                                      cfg.duplex_witness)
                          for rules in (self._confirm, self._release))
        if both and noisy:
            cand = _place_noise(q, self._confirm.noise, cand)
            hold = _place_noise(q, self._release.noise, hold)
        seq = self._sequential(z, valid, live, e_raw, z_virtual)
        if noisy:
            # A noise fault (a variance change, the noise rule's) also moves a test of the
            # mean: it neither confirms nor takes the signal out of the tuner then.
            self.sequential_alarm = self.sequential_hold = False
        if seq is not None:
            cand = _place_at(cand, seq, "sequential")
            hold = _place_at(hold, seq, "sequential")
        elif self._seq_last is not None:
            hold = _place_at(hold, self._seq_last, "sequential")
        self.common_pattern = cand is not None and cand[2][0] == "common_mode"
        self.model_disagreement = self.common_pattern and not common_ok
        if not common_ok:
            for pattern in (cand, hold):
                if pattern is not None and pattern[2][0] == "common_mode":
                    pattern[0][:] = pattern[1][:] = [False, False]

        # Cross-check persistence: confirms that the signal has a fault (which channel is the
        # analytical residual's job, or impossible without a virtual value).
        unresolved_now = False
        if both:
            self._cc_count = n = _persist(self._cc_count, r_cc_f > th.cc_threshold,
                                          r_cc_f < self._release.cc)
            self.disagreeing = n >= cfg.cross_check.persistence
            if self.disagreeing:
                confirmed_by = confirmed_by or "cross_check"
                if not have_virtual and not self.unresolved:
                    self.unresolved = unresolved_now = True
        else:
            self._cc_count = 0
            self.disagreeing = False

        if cand is None and hold is None:
            # Nothing points anywhere (most frames): every count is released.
            self._hard_count = [0, 0]
            self._soft_count = [0, 0]
        else:
            isolated_by = self._count(live, cand or _NOWHERE, hold or _NOWHERE, r_soft, r_hard,
                                      isolated)
            confirmed_by = confirmed_by or isolated_by

        # A disagreement of the channels that isolation cannot place (both channels still
        # ok), slow (the filtered difference) or noisy: after ``unplaced_s`` it is reported,
        # never left silent.
        healthy = state[0] == "ok" and state[1] == "ok"
        unplaced = (have_virtual and both and healthy
                    and (r_ccs > cfg.soft_cross_check or noisy or self.sequential_alarm))
        self._unplaced = self._unplaced + 1 if unplaced else 0
        if self._unplaced >= self._unplaced_frames and not self.unresolved:
            self.unresolved = unresolved_now = True
            confirmed_by = confirmed_by or "cross_check"
        if self.unresolved and have_virtual and not healthy:
            self.unresolved = False  # placed after all: the isolation says where

        if self.sequential_alarm and not r_cc_f > th.cc_threshold:
            # A disagreement too small for the per-sample cross-check (a large one is the
            # cross-check's to confirm, a few frames later, as before).
            confirmed_by = confirmed_by or "sequential"
        confirmed_now = bool(confirmed_by) and not self.fault_confirmed
        if confirmed_now:
            self.fault_confirmed = True
        return SignalStep(
            r_cc=r_cc,
            r_a=(r_a[0], r_a[1]),
            r_a_soft=(r_soft[0], r_soft[1]),
            state=(state[0], state[1]),
            confirmed=confirmed_now,
            confirmed_by=confirmed_by if confirmed_now else "",
            isolated=tuple(isolated),
            unresolved=unresolved_now,
        )

    def _sequential(self, z: tuple[float | None, float | None], valid: list[bool],
                    live: list[bool], e_raw: list[float | None],
                    z_virtual: float | None) -> int | None:
        """One frame of the sequential test (:mod:`supervisor.sequential`): the channel it
        places a change of the channels' difference on this frame, or None.

        Triplex (both channels live and ok): either channel. Duplex (one channel hard but
        reading in range, not stuck, the other live and ok; ``sequential.duplex``): the hard
        channel is the witness, the difference is taken from the witness's reference
        (:class:`_Trend`, the line fitted after the first channel went hard, so a hard
        channel's bias or drift is not a change), and only the live one can be named; a
        change placed on the hard channel (it drifts, or reads a stuck value while the engine
        moves) restarts the test. The test restarts whenever the mode changes.
        """
        test = self._seq
        if test is None:
            return None
        st = self.state
        mode = -1
        if live[0] and live[1]:
            if st[0] == "ok" and st[1] == "ok":
                mode = 2
        elif (self.config.sequential.duplex and valid[0] and valid[1] and self._hard_still < 10
              and self._witness_now is not None and (st[0] == "hard") != (st[1] == "hard")):
            j = 0 if live[0] else 1
            if st[j] == "ok":
                mode = j
        if mode != self._seq_mode:
            self._seq_mode = mode
            self._seq_last = None
            test.clear()
        if mode < 0:
            self.sequential_alarm = self.sequential_hold = False
            return None
        d = z[0] - z[1]  # type: ignore[operator]
        if mode < 2:
            d -= self._witness_now  # type: ignore[operator]
        ch = test.step(d * self._seq_scale, e_raw[0], e_raw[1], z_virtual, mode == 2)
        if mode < 2 and ch is not None and ch != mode:
            ch = self._seq_last = None
            test.clear()  # the witness moved, not the live channel
        if ch is not None:
            self._seq_last = ch
        elif not test.alarm:
            self._seq_last = None
        self.sequential_alarm = test.alarm
        # Triplex only: in duplex the one live channel is what the tuner follows, and a
        # witness whose reference errs can hold for long (the signal is out of the tuner
        # while in alarm, as before).
        self.sequential_hold = test.held and mode == 2
        return ch

    def _count(self, live: list[bool], cand: PatternView, hold: PatternView,
               r_soft: list[float], r_hard: list[float], isolated: list[Isolation]) -> str:
        """Advance the per-channel persistence counts on this frame's patterns (at the
        confirming and at the release thresholds) and declare the channels whose count reached
        its persistence (appended to ``isolated``); the class of the first one, or ""."""
        cfg = self.config
        hard_cand, soft_cand, reason = cand
        hard_hold, soft_hold, hold_reason = hold
        hc, sc = self._hard_count, self._soft_count
        for i in range(2):
            if not live[i]:
                hc[i] = sc[i] = 0
                continue
            # A count is held only while the relaxed pattern points the same way (same rule):
            # otherwise isolated cross-check noise crossings during a common-mode drift
            # would add up to a one-channel fault.
            hard_i = hard_cand[i]
            soft_i = soft_cand[i] or hard_i
            hc[i] = _persist(hc[i], hard_i,
                             not (hard_hold[i] and hold_reason[i] == self._hard_reason[i]))
            if hard_i:
                self._hard_reason[i] = reason[i]
            sc[i] = _persist(sc[i], soft_i, not ((soft_hold[i] or hard_hold[i])
                                                 and hold_reason[i] == self._soft_reason[i]))
            if soft_i:
                self._soft_reason[i] = reason[i]
        if reason[0] == reason[1] == "common_mode":
            # One fault seen by both channels: confirm them together.
            hc[0] = hc[1] = max(hc)
            sc[0] = sc[1] = max(sc)
        by = ""
        for i in range(2):
            if not live[i]:
                continue
            if hc[i] >= cfg.hard.persistence:
                self.state[i] = "hard"
                isolated.append(Isolation(i + 1, "hard", reason[i], r_hard[i]))
                by = by or "hard"
            elif sc[i] >= cfg.soft.persistence and self.state[i] == "ok":
                self.state[i] = "soft"
                isolated.append(Isolation(i + 1, "soft", reason[i], r_soft[i]))
                by = by or "soft"
        return by

    def _witness(self, z: tuple[float | None, float | None], valid: list[bool],
                 live: list[bool], e_soft: list[float]) -> Sequence[float | None]:
        """Per live channel in duplex, how far the hard channel saw it move (signed, over
        sigma_a, the sign of its own change): None when there is no witness (not duplex, or
        the hard channel reads nothing in range), NaN while the reference settles."""
        self.witness_gap = 0.0
        self.witness_moved = False
        self._witness_now = None
        one_hard = (self.state[0] == "hard") != (self.state[1] == "hard")
        if not (one_hard and live[0] != live[1] and valid[0] and valid[1]):
            if not one_hard:
                if self._witness_ref.n:  # (n = 0: clear already)
                    self._witness_ref.clear()
                self._witness_late = False
            elif self._witness_ref.n == 0:
                self._witness_late = True  # duplex, the hard channel reads nothing in range
            return _NO_WITNESS
        out: list[float | None] = [None, None]
        j = 0 if live[0] else 1
        zh = z[1 - j]
        self._hard_still = self._hard_still + 1 if zh == self._hard_last else 0
        self._hard_last = zh  # type: ignore[assignment]
        ref = self._witness_ref
        if ref.n == 0 and self._witness_late and not abs(e_soft[j]) < self.th.tau_min:
            # The hard channel comes back into range while the live one is off the model
            # (during a second fault): a reference set now would take that fault in.
            return out
        expected = ref.step(z[0] - z[1], math.sqrt(2.0) * self.th.sigma,  # type: ignore[operator]
                            self._ccs_lag)
        if ref.line is not None:  # the reference at this frame (the sequential test's)
            self._witness_now = ref.line[0] + ref.line[1] * (ref.n - 1)
        if ref.n == ref.frames and expected is not None:
            # The reference is set: the filtered difference starts on it, so the filter's
            # own settling after the hard channel's step does not read as a move.
            self._ccs_filter.y = expected
        y = self._ccs_filter.y
        if expected is None or y is None or math.isnan(e_soft[j]):
            out[j] = math.nan
            return out
        moved = y - expected  # of z1 - z2: +z1, -z2
        if (abs(moved) < 0.25 * self.config.duplex_witness * self.th.tau_min * self.th.sigma_a
                and abs(e_soft[j]) < 0.5 * self.th.tau_min):
            ref.learn(z[0] - z[1])  # type: ignore[operator]
        # Only what the reference's own error cannot explain counts.
        moved = math.copysign(max(abs(moved) - ref.spread, 0.0), moved)
        self.witness_gap = abs(moved) / self.th.sigma
        e = e_soft[j] if j == 0 else -e_soft[j]  # as the sign of moved
        self.witness_moved = (self.witness_gap > self.config.soft_cross_check
                              and e * moved > 0.0 and abs(e) > 0.25 * self.th.tau_min
                              and self._hard_still < 10)
        out[j] = (moved if j == 0 else -moved) / self.th.sigma_a
        return out

    def _engine_beyond_range(self, i: int, z: tuple[float | None, float | None],
                             z_virtual: float | None) -> bool:
        """Whether channel ``i``'s reading outside the transducer's span is the engine's
        (a real overspeed, say) rather than a sensor fault: a finite reading that the other
        channel, when live, agrees with within ``beyond_range_cc`` x the cross-check
        threshold (sigma), and the model, when there is one, within tau_max (x sigma_a).
        A channel alone out of range, the other reading elsewhere or the model
        disagreeing, stays a sensor fault. (Never on a channel already hard.)"""
        zi = z[i]
        if self.state[i] == "hard" or zi is None or not math.isfinite(zi):
            return False
        th = self.th
        zj = z[1 - i]
        if zj is not None and math.isfinite(zj) and self.state[1 - i] != "hard":
            if abs(zi - zj) > self.config.beyond_range_cc * th.cc_threshold * th.sigma:
                return False
        elif z_virtual is None:
            return False  # nothing corroborates it
        return z_virtual is None or abs(zi - z_virtual) <= th.tau_max * th.sigma_a

    def _anchor_offset(self, on: bool) -> float:
        """The anchor in force this frame (0 when off). On its first frame it starts at the
        channels' soft-filtered mean residual and the filters are moved by it, so the
        anchored residuals start where the channels agree; when it ends the filters are
        moved back."""
        filters = (*self._soft_filter, *self._hard_filter)
        if on:
            if self._anchor is None:
                # The live channels' offset only: an isolated channel's residual (a stuck
                # or scaled reading, tens of sigma_a) would move the anchor half-way to it
                # and push the healthy channel's anchored residual over tau_max.
                ys = [f.y for f, st in zip(self._soft_filter, self.state, strict=True)
                      if f.y is not None and st != "hard"]
                self._anchor = a0 = sum(ys) / len(ys) if ys else 0.0
                for f in filters:
                    if f.y is not None:
                        f.y -= a0
            return self._anchor
        if self._anchor is not None:
            for f in filters:
                if f.y is not None:
                    f.y += self._anchor
            self._anchor = None
        return 0.0

    # -- reset ------------------------------------------------------------------------------
    def in_band(self, channel: int) -> tuple[bool, str]:
        """Whether a latched channel may be cleared now, and why not."""
        i = channel - 1
        if not self.last_in_range[i]:
            return False, "reading out of range"
        r = self.last_r_soft[i]
        if r > self.th.tau_min:
            return False, f"analytical residual {r:.2f} > tau_min {self.th.tau_min:.2f}"
        if self.last_r_cc > self.th.cc_threshold:
            return False, f"cross-check residual {self.last_r_cc:.2f} > {self.th.cc_threshold}"
        if math.isnan(r) and math.isnan(self.last_r_cc):
            return False, "no residual to check against"
        return True, ""

    def reset(self, channel: int) -> None:
        """Clear one channel's latched state, counters and filters (caller checked in_band)."""
        i = channel - 1
        self.state[i] = "ok"
        self._soft_count[i] = 0
        self._hard_count[i] = 0
        self._soft_filter[i].clear()
        self._hard_filter[i].clear()
        self._cc_count = 0
        self._ccs_filter.clear()
        self._noise.clear()
        self._unplaced = 0
        self._witness_ref.clear()
        self._inband = None
        if self._seq is not None:
            self._seq.clear()
        self._seq_last = None
        self.sequential_alarm = self.sequential_hold = False
        if self.state == ["ok", "ok"]:
            self.fault_confirmed = False
            self.unresolved = False


class _NoiseSplit:
    """Each channel's noise variance over sigma^2, with the model's error cancelled.

    With e_i = z_i - z_v = n_i + m (m the model's error, common to both channels) and
    frame-to-frame changes De_i, the difference Dd = De_1 - De_2 = Dn_1 - Dn_2 holds no m, and
    E[De_1 Dd] = 2 var(n_1), E[-De_2 Dd] = 2 var(n_2) for white noise: the part of m's change
    that enters is uncorrelated with the channels' noise and averages out. Frame changes
    rather than the deviation from a low-passed residual, because a model error that moves
    quickly (the estimate snapping back after a transient) then enters for one frame, not
    for the filter's time constant. Both estimates start at 1 (healthy).
    """

    __slots__ = ("_last", "alpha", "norm", "q")

    def __init__(self, alpha: float, norm: float) -> None:
        self.alpha, self.norm = alpha, norm  # norm = 2 sigma^2
        self.q = [1.0, 1.0]
        self._last: tuple[float, float] | None = None

    def clear(self) -> None:
        self.q = [1.0, 1.0]
        self._last = None

    def step(self, e1: float | None, e2: float | None) -> list[float]:
        """Add this frame's analytical residuals (None: not computable this frame)."""
        if e1 is None or e2 is None:
            self._last = None
            return self.q
        last, self._last = self._last, (e1, e2)
        if last is not None:
            d1, d2 = e1 - last[0], e2 - last[1]
            dd = d1 - d2
            a, q = self.alpha, self.q
            q[0] += a * (d1 * dd / self.norm - q[0])
            q[1] += a * (-d2 * dd / self.norm - q[1])
        return self.q


def _place_noise(q: list[float], ratio: float, pattern: Pattern | None) -> Pattern | None:
    """``pattern`` with a noisy channel as a soft candidate (reason ``noise``) when no other
    rule points at either channel: its variance over ``ratio`` sigma^2 and the other's under
    half of it (None: the rules point nowhere)."""
    if pattern is not None and (any(pattern[0]) or any(pattern[1])):
        return pattern
    for i in range(2):
        if q[i] > ratio and q[1 - i] < 0.5 * ratio:
            if pattern is None:
                pattern = [False, False], [False, False], ["", ""]
            pattern[1][i] = True
            pattern[2][i] = "noise"
    return pattern


def _place_at(pattern: Pattern | None, channel: int, reason: str) -> Pattern:
    """``pattern`` with ``channel`` a soft candidate for ``reason`` when no other rule points
    at either channel (None: the rules point nowhere)."""
    if pattern is not None and (any(pattern[0]) or any(pattern[1])):
        return pattern
    if pattern is None:
        pattern = [False, False], [False, False], ["", ""]
    pattern[1][channel] = True
    pattern[2][channel] = reason
    return pattern


@dataclass
class _Trend:
    """The duplex witness's reference: a straight line fitted to the raw channel difference
    over its first ``frames`` frames, so that a hard channel that keeps drifting does not
    read as a move of the live one. The slope is kept only when it is significant (3 x its
    standard error for white noise of ``sigma``); a bias or noise fault has none.

    A drifting hard channel's line keeps learning from the frames the caller vouches for
    (:meth:`learn`: no move seen, the live channel on the model), and :attr:`spread` is 3
    standard errors of its value now, which grows with the time since the frames fitted.

    When one step explains the window clearly better than the line, the live channel moved
    inside it (a second fault right after the first channel went hard): the reference is
    then the level before the step, so the witness still sees that move."""

    frames: int
    d: list[float] = field(default_factory=list)
    line: tuple[float, float] | None = None  # (d at m = 0, per frame)
    n: int = 0
    spread: float = 0.0
    sums: list[float] = field(default_factory=list)  # count, m, m^2, d, m d of a drift's fit

    def clear(self) -> None:
        self.d, self.line, self.n, self.spread, self.sums = [], None, 0, 0.0, []

    def step(self, d: float, sigma: float, lag: float) -> float | None:
        """Add frame ``d``; the line's value ``lag`` frames back, or None while fitting."""
        m = self.n
        self.n += 1
        if self.line is None:
            self.d.append(d)
            if self.n < self.frames:
                return None
            sums = _window_sums(self.d)
            self.line = _fit_reference(self.d, sums, sigma)
            if self.line[1]:
                self.sums = sums
            self.d = []
        a, b = self.line
        if self.sums:
            c, sm, sm2, _, _ = self.sums
            x = m - lag - sm / c
            self.spread = 3.0 * sigma * math.sqrt(1.0 / c + x * x / (sm2 - sm * sm / c))
        return a + b * (m - lag)

    def learn(self, d: float) -> None:
        """Fit the last frame's ``d`` into a drifting channel's line."""
        if not self.sums:
            return
        m = float(self.n - 1)
        s = self.sums
        s[0] += 1.0
        s[1] += m
        s[2] += m * m
        s[3] += d
        s[4] += m * d
        self.line = _line(s)


def _window_sums(d: list[float]) -> list[float]:
    """count, sum m, sum m^2, sum d, sum m d of the samples ``d`` at frames m = 0, 1, ..."""
    n = len(d)
    return [float(n), math.fsum(range(n)), math.fsum(m * m for m in range(n)), math.fsum(d),
            math.fsum(m * x for m, x in enumerate(d))]


def _line(sums: list[float]) -> tuple[float, float]:
    """The least-squares line (d at m = 0, slope per frame) of :func:`_window_sums`."""
    c, sm, sm2, sd, smd = sums
    slope = (smd - sm * sd / c) / (sm2 - sm * sm / c)
    return (sd - slope * sm) / c, slope


def _fit_reference(d: list[float], sums: list[float], sigma: float) -> tuple[float, float]:
    """The witness's reference line (offset, slope per frame) for the samples ``d`` of noise
    ``sigma``, ``sums`` their :func:`_window_sums` (see :class:`_Trend`)."""
    n = len(d)
    fn, sm, sm2, sd, _ = sums
    offset, slope = _line(sums)
    if abs(slope) < 3.0 * sigma / math.sqrt(sm2 - sm * sm / fn):
        offset, slope = sd / fn, 0.0
    line_rss = math.fsum((x - offset - slope * m) ** 2 for m, x in enumerate(d))
    # One step: the split with the least squares about the two levels.
    total2 = math.fsum(x * x for x in d)
    best, split, head = math.inf, 0, 0.0
    for j in range(1, n):
        head += d[j - 1]
        tail = sd - head
        rss = total2 - head * head / j - tail * tail / (n - j)
        if rss < best:
            best, split = rss, j
    # The step when it explains the window clearly better (by 25 sigma^2, far more than the
    # best split of pure noise gains) and leaves no more than 3 sigma rms.
    if best + 25.0 * sigma * sigma < line_rss and best <= 9.0 * sigma * sigma * fn:
        return math.fsum(d[:split]) / split, 0.0
    return offset, slope


def _quiet(rules: _Rules, live: list[bool], r_cc: float, r_soft: list[float],
           r_hard: list[float], r_ccs: float) -> bool:
    """Whether the rules of :func:`_candidates` point nowhere at ``rules`` (no candidate,
    whatever the reasons say). Triplex: the cross-check and the soft-filtered channel
    difference within their thresholds, and neither residual over its threshold on both
    channels; duplex: the live channel's soft-filtered residual within tau_min and tau_max.
    At the release thresholds this holds on most frames, and then the rules point nowhere at
    the confirming ones either (they are at least as high)."""
    if live[0] and live[1]:
        return (r_cc <= rules.cc and r_ccs <= rules.soft_cc
                and (r_hard[0] <= rules.tau_max or r_hard[1] <= rules.tau_max)
                and (r_soft[0] <= rules.tau_min or r_soft[1] <= rules.tau_min))
    return all(r_soft[i] <= rules.tau_min and r_soft[i] <= rules.tau_max
               for i in range(2) if live[i])


def _candidates(
    rules: _Rules, r_cc: float, r_soft: list[float], r_hard: list[float], live: list[bool],
    r_ccs: float, e_soft: list[float], sigma_ratio: float, duplex_soft: bool,
    witness: Sequence[float | None], witness_frac: float,
) -> Pattern:
    """Which channels the isolation rules point at this frame, with a virtual value:
    (hard, soft, reason) at the thresholds ``rules``.

    ``r_cc`` is the filtered cross-check residual, ``r_ccs`` the soft-filtered channel
    difference over sigma, ``e_soft`` the signed soft-filtered analytical residuals over
    sigma_a, ``sigma_ratio`` sigma / sigma_a (see :func:`_place_soft`). ``duplex_soft``:
    whether the model alone may declare a soft fault on the last channel (not while the model
    is unproven). ``witness``: per channel, how far the hard channel saw the live one move
    (over sigma_a; None: no witness, NaN: not settled); in duplex a threshold counts only when
    the witness saw at least ``witness_frac`` of it, the same way
    (:meth:`SignalDiagnoser._witness`).
    """
    hard = [False, False]
    soft = [False, False]
    reason = ["", ""]
    tau_min, tau_max = rules.tau_min, rules.tau_max
    if live[0] and live[1]:
        over_h = [r_hard[0] > tau_max, r_hard[1] > tau_max]
        over_s = [r_soft[0] > tau_min, r_soft[1] > tau_min]
        if r_cc > rules.cc:
            if over_h[0] or over_h[1]:
                hard = over_h
            elif over_s[0] and over_s[1]:
                soft[0 if r_soft[0] >= r_soft[1] else 1] = True
            else:
                soft = over_s
            reason = ["triplex", "triplex"]
        elif over_h[0] and over_h[1]:
            hard = [True, True]
            reason = ["common_mode", "common_mode"]
        elif over_s[0] and over_s[1]:
            soft = [True, True]
            reason = ["common_mode", "common_mode"]
        if not any(hard) and not any(soft) and r_ccs > rules.soft_cc:
            # A slow disagreement with no residual over tau_min: the channel further from
            # the model, when that is clear.
            i = _place_soft(r_ccs * sigma_ratio, e_soft, tau_min)
            if i is not None:
                soft[i] = True
                reason = ["triplex", "triplex"]
    else:
        # Duplex: only the model judges, and its error peaks for a few frames in fast
        # transients; both classes use the filtered residual (a real hard step is many
        # tau_max high and gets through the filter within a few frames). No lane switch
        # hangs on this: the other channel is already hard.
        for i in range(2):
            if live[i]:
                w = witness[i]
                hard[i] = r_soft[i] > tau_max and _witnessed(w, e_soft, i, witness_frac * tau_max)
                soft[i] = (r_soft[i] > tau_min and duplex_soft
                           and _witnessed(w, e_soft, i, witness_frac * tau_min))
                reason[i] = "duplex"
    return hard, soft, reason


def _witnessed(w: float | None, e_soft: list[float], i: int, least: float) -> bool:
    """Whether the witness allows a duplex declaration of channel ``i`` (see _candidates)."""
    if w is None:
        return True
    if math.isnan(w) or math.isnan(e_soft[i]):
        return False
    return abs(w) >= least and w * e_soft[i] > 0.0


def _place_soft(gap: float, e: list[float], tau_min: float) -> int | None:
    """The channel a slow two-channel disagreement belongs to, or None when it cannot be placed.

    ``gap`` is the filtered channel difference and ``e`` the signed filtered analytical
    residuals, all over sigma_a. The model error is common to both channels' residuals, so it
    does not change their difference: the healthy channel is the one that agrees with the
    model (within tau_min, the calibrated bound of the filtered model error) and the faulty
    one stands at least a quarter of the disagreement further off. A model displaced
    towards the faulty channel by more than 3/8 of the bias leaves the call open; it would
    take 5/8 to place it wrongly, more than a tuner that follows both channels' mean can
    move it (1/2).
    """
    if any(math.isnan(x) for x in e):
        return None
    i = 0 if abs(e[0]) >= abs(e[1]) else 1
    far, near = abs(e[i]), abs(e[1 - i])
    if near <= tau_min and far - near >= 0.25 * gap:
        return i
    return None
