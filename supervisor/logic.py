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
from dataclasses import dataclass, field

from msgspec import Struct

from bus.signals import SIGNAL_SPECS
from supervisor.config import SignalThresholds, SupervisorConfig
from supervisor.isolation import (
    NOWHERE,
    NoiseSplit,
    Pattern,
    PatternView,
    Rules,
    Trend,
    candidates,
    place_at,
    place_noise,
    place_soft,
    quiet,
)
from supervisor.references import References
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
class SignalDiagnoser(References):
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
        self._witness_ref = Trend(max(2, round(self.config.witness_settle_s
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
        self._noise = NoiseSplit(lowpass_alpha(self.config.noise_filter_s, dt),
                                  2.0 * self.th.sigma * self.th.sigma)
        th = self.th
        self._confirm = Rules(th.cc_threshold, th.tau_min, th.tau_max, cfg.soft_cross_check,
                               cfg.noise_ratio)
        self._release = Rules(cc.hysteresis * th.cc_threshold, soft.hysteresis * th.tau_min,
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
                                    round(sq.history_s * fr), place_soft, sq.hold_level,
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
        if have_virtual and not quiet(self._release, live, r_cc_f, r_soft, r_hard, r_ccs):
            cand, hold = (candidates(rules, r_cc_f, r_soft, r_hard, live, r_ccs, e_soft,
                                      self._sigma_ratio, not model_unproven, witness,
                                      cfg.duplex_witness)
                          for rules in (self._confirm, self._release))
        if both and noisy:
            cand = place_noise(q, self._confirm.noise, cand)
            hold = place_noise(q, self._release.noise, hold)
        seq = self._sequential(z, valid, live, e_raw, z_virtual)
        if noisy:
            # A noise fault (a variance change, the noise rule's) also moves a test of the
            # mean: it neither confirms nor takes the signal out of the tuner then.
            self.sequential_alarm = self.sequential_hold = False
        if seq is not None:
            cand = place_at(cand, seq, "sequential")
            hold = place_at(hold, seq, "sequential")
        elif self._seq_last is not None:
            hold = place_at(hold, self._seq_last, "sequential")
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
            isolated_by = self._count(live, cand or NOWHERE, hold or NOWHERE, r_soft, r_hard,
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


