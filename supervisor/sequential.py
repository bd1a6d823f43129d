"""Sequential change detection on the two channels' difference, and placing the change.

The difference of two healthy hardware channels of one signal holds no model error: the
channels share the true value and the sensor lag (``plant.sensors``), so d = z1 - z2 is their
noises' difference, white and N(0, 2 sigma^2). A one-channel bias b moves its mean to +-b. A
threshold on single samples (r_cc > 4.5, seed 1 eq. 9) needs b of several sigma; a sequential
test accumulates the evidence of every frame, at a rate that grows with b^2, and finds a
2 sigma bias in a fraction of a second (Basseville & Nikiforov, *Detection of Abrupt Changes*,
1993, ch. 2.2).

- :class:`Cusum`: Page's two-sided CUSUM for a change of the mean of x = d / (sqrt(2) sigma)
  from 0 to +-nu (B&N eqs. 2.2.9-2.2.11), with the change time's estimate (the last frame the
  decision function was 0, B&N eq. 2.2.12).
- :class:`History`: the two channels' analytical residuals e_c = z_c - z_v over the last
  frames, with window means in O(1) (running sums).
- :func:`place_change`: which channel moved, from the change of each channel's residual
  against the model between a window before the estimated onset and the latest window. The
  model's error is common to both residuals and slow, so it changes little across the onset,
  and the channel that moved is the one whose residual changed by (nearly) the whole change
  of d. It is the rule of :func:`supervisor.isolation.place_soft` applied to the *changes* of
  the residuals rather than to the residuals themselves.
- :class:`SequentialTest`: the three in one object with :meth:`SequentialTest.step`, as the
  residual logic (``supervisor.logic.SignalDiagnoser``) uses it, and the hold
  (:attr:`SequentialTest.held`): from below the alarm on, the tuner's health estimate is held
  (``supervisor.node``), so the latest window compares the channels with a model the fault
  has stopped moving.

Pure computation, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

PlaceRule = Callable[[float, list[float], float], "int | None"]

ARL_CORRECTION = 1.166
"""Siegmund's overshoot correction of a Gaussian CUSUM's threshold (B&N eq. 5.2.44)."""


MODEL_MOVE = 3.0
"""The placing waits while the model's value moved by more than this many times the change
of the channels' difference between the windows (:func:`place_change`)."""


def arl(h: float, nu: float, mu: float = 0.0) -> float:
    """Average run length [frames] of a one-sided CUSUM of threshold ``h`` (log-likelihood
    units) designed for a mean change ``nu`` of unit-variance Gaussian samples, when their
    mean is ``mu`` (Siegmund's approximation, B&N eq. 5.2.44):

        ARL(mu) = (exp(-2 m b) + 2 m b - 1) / (2 m^2),   m = mu - nu/2,   b = h/nu + 1.166

    ``mu = 0`` gives the mean time between false alarms of one side, ``mu = nu`` the mean
    detection delay of the design change.
    """
    m, b = mu - 0.5 * nu, h / nu + ARL_CORRECTION
    if abs(m) < 1e-12:
        return b * b
    return (math.exp(-2.0 * m * b) + 2.0 * m * b - 1.0) / (2.0 * m * m)


def threshold_for_arl(arl0: float, nu: float) -> float:
    """The least threshold ``h`` whose one-sided false-alarm ARL (:func:`arl` at mu = 0) is
    at least ``arl0`` frames (bisection; ARL grows monotonically with h)."""
    lo, hi = 0.0, 1.0
    while arl(hi, nu) < arl0:
        hi *= 2.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if arl(mid, nu) < arl0 else (lo, mid)
    return hi


class Cusum:
    """Page's two-sided CUSUM for a change of mean 0 -> +-nu of unit-variance samples x_k.

    The log-likelihood ratio of one sample is s_k = nu (x_k - nu/2) for the rise, and
    -nu (x_k + nu/2) for the fall (B&N eq. 2.2.9); the decision functions are

        g+_k = max(0, g+_{k-1} + nu (x_k - nu/2))       g-_k = max(0, g-_{k-1} - nu (x_k + nu/2))

    (eq. 2.2.11), and an alarm is raised while either is at least ``h``. The change time is
    estimated as the frame after the last at which the alarming side was 0 (eq. 2.2.12).
    The functions are not reset at an alarm: while the change holds they keep rising, and a
    change that goes away takes them back to 0 (:attr:`alarm` falls).
    """

    __slots__ = ("_since_neg", "_since_pos", "g_neg", "g_pos", "h", "nu")

    def __init__(self, nu: float, h: float) -> None:
        if not (math.isfinite(nu) and nu > 0.0 and math.isfinite(h) and h > 0.0):
            raise ValueError(f"Cusum needs nu > 0 and h > 0, got nu={nu}, h={h}")
        self.nu, self.h = nu, h
        self.g_pos = self.g_neg = 0.0
        self._since_pos = self._since_neg = 0  # frames since that side was last 0

    def clear(self) -> None:
        self.g_pos = self.g_neg = 0.0
        self._since_pos = self._since_neg = 0

    def step(self, x: float) -> bool:
        """Add sample ``x``; whether the test is in alarm after it."""
        nu = self.nu
        half = 0.5 * nu * nu
        g = self.g_pos + nu * x - half
        if g > 0.0:
            self.g_pos, self._since_pos = g, self._since_pos + 1
        else:
            self.g_pos, self._since_pos = 0.0, 0
        g = self.g_neg - nu * x - half
        if g > 0.0:
            self.g_neg, self._since_neg = g, self._since_neg + 1
        else:
            self.g_neg, self._since_neg = 0.0, 0
        return self.g_pos >= self.h or self.g_neg >= self.h

    @property
    def alarm(self) -> bool:
        return self.g_pos >= self.h or self.g_neg >= self.h

    @property
    def statistic(self) -> float:
        """max(g+, g-): the decision function compared with ``h``."""
        return max(self.g_pos, self.g_neg)

    @property
    def onset_age(self) -> int:
        """Frames since the estimated change time of the larger side: the first frame of its
        current run above 0 (0 when that is this frame, or when both sides are at 0)."""
        since = self._since_pos if self.g_pos >= self.g_neg else self._since_neg
        return max(since - 1, 0)


class History:
    """The last ``frames`` frames of a few series (the residuals, the model's value), a frame
    without values allowed, and the mean of each over any window of them in O(1): running
    sums of the values and of the valid-frame count, kept in a ring."""

    __slots__ = ("_i", "_n", "_sums", "_zero", "frames", "width")

    def __init__(self, frames: int, width: int = 3) -> None:
        self.frames, self.width = max(2, int(frames)), width
        # Entry j holds the running sums (series..., valid count) up to and including a frame.
        self._zero = (0.0,) * width + (0,)
        self._sums: list[tuple[float, ...]] = [self._zero] * (self.frames + 1)
        self._i = 0  # ring index of the newest entry
        self._n = 0  # frames added since clear (capped at self.frames)

    def clear(self) -> None:
        self._sums = [self._zero] * (self.frames + 1)
        self._i = self._n = 0

    @property
    def length(self) -> int:
        return self._n

    def add(self, values: tuple[float, ...] | None) -> None:
        """One frame: a value per series, or None (no values this frame)."""
        last = self._sums[self._i]
        if values is not None:
            last = (*(a + b for a, b in zip(last, values, strict=False)), last[-1] + 1)
        self._i = (self._i + 1) % (self.frames + 1)
        self._sums[self._i] = last
        self._n = min(self._n + 1, self.frames)

    def means(self, start_age: int, end_age: int, least: int = 1) -> tuple[float, ...] | None:
        """The means of the series over the frames from ``start_age`` frames back
        (exclusive) to ``end_age`` frames back (inclusive; 0 = the newest frame), or None when
        fewer than ``least`` of them had values or the window is not held."""
        if not 0 <= end_age < start_age <= self._n:
            return None
        m = self.frames + 1
        a = self._sums[(self._i - start_age) % m]
        b = self._sums[(self._i - end_age) % m]
        n = b[-1] - a[-1]
        if n < max(1, least):
            return None
        return tuple((y - x) / n for x, y in zip(a[:-1], b[:-1], strict=True))


def place_change(before: tuple[float, ...], after: tuple[float, ...], near_frac: float,
                 rule: PlaceRule) -> int | None:
    """The channel (0 or 1) whose residual against the model changed across the onset, or
    None when it cannot be told.

    With D_c = mean_after(e_c) - mean_before(e_c), a change of channel c's own reading adds to
    D_c alone, while a change of the model's error m adds the same Dm to both: D_1 - D_2 is
    the change of d, free of the model. The healthy channel is the one that did not move:
    ``rule`` (``supervisor.isolation.place_soft``) is called with the change of d as the gap, the
    D_c as the residuals and ``near_frac`` x the gap as the bound of the healthy one, so a
    channel is named only when the model moved by less than ``near_frac`` of the change
    across the onset (it would have to move by about the whole change, the other way, to
    name the wrong one).

    A third value in each window, the model's own value z_v, guards it: when the model moved
    more than :data:`MODEL_MOVE` times the change of d between the windows, the engine was
    moving (a load step or ramp), and the model's error, which follows the engine's moves,
    may have changed by as much as the fault: nothing is placed then. (Not 1 x: a bias on
    the governed speed's active channel moves the true speed, and the model with it, by the
    bias itself.)
    """
    d = [after[0] - before[0], after[1] - before[1]]
    gap = abs(d[0] - d[1])
    if not gap > 0.0:
        return None
    if len(before) > 2 and abs(after[2] - before[2]) > MODEL_MOVE * gap:
        return None
    return rule(gap, d, near_frac * gap)


class SequentialTest:
    """One signal's sequential test on its channels' difference, and the placing.

    Every frame :meth:`step` takes the difference over its noise, x = (z1 - z2) / (sqrt(2)
    sigma), the two analytical residuals e_c = z_c - z_v and z_v (None without a virtual
    value). While the :class:`Cusum` is in alarm, once ``after`` frames have passed since the
    estimated onset, it compares the mean residuals of the latest ``after`` frames with
    those of the ``before`` frames that end ``guard`` frames before the onset
    (:func:`place_change`). The first channel named is kept (:attr:`placed`) while the alarm
    holds, unless a later window names the other one: the first window after the onset is
    the closest to it, so the model has had the least time to move (a governed speed's bias
    moves the engine, and the model with it, over the next seconds).

    The hold: from the frame the decision function first reaches ``hold_level`` (at most
    ``h``) until it has stayed at 0 for ``release`` frames, :attr:`held` is true, and the
    tuner's health estimate is held for it (``supervisor.node``): until then the tuner
    follows both channels' mean, so the model moves with the faulty channel by half its
    change. The latest window is taken only from frames at least ``settle`` after the hold
    began, so it compares the channels with a model that the fault no longer moves. What the
    model followed between the before-window and the hold, a (at most half the change of d
    over that time), adds -a to the healthy channel's change and to the faulty one's: it can
    leave the call open (a slow drift's onset lies seconds before the hold), never turn it
    round, because the change of d keeps growing after the hold while a does not.

    Two more guards: a change of d under ``min_gap`` is not placed (a slow drift's first
    seconds: the model's own wander over them is as large), nor one across which the model's
    value left :data:`MODEL_MOVE` x the change anywhere between the windows (a load ramp
    that turned round). When the window before the onset names nothing, a change that went
    on after the hold (a drift) is placed from the window that starts ``settle`` after the
    hold began, the model held across it (only with ``min_gap`` > 0: after the hold a step's
    change is over and the windows differ by their noise).
    """

    __slots__ = ("_held_age", "_streak", "_streak_ch", "_zero_run", "after", "before",
                 "cusum", "engine_model", "guard", "history", "hold_level", "min_gap",
                 "near_frac", "placed", "release", "rule", "settle", "steady",
                 "while_moving")

    def __init__(self, nu: float, h: float, before: int, after: int, guard: int,
                 near_frac: float, history: int, rule: PlaceRule,
                 hold_level: float | None = None, settle: int = 0,
                 min_gap: float = 0.0, release: int = 1, steady: int = 0,
                 engine_model: bool = True, while_moving: bool = True) -> None:
        self.cusum = Cusum(nu, h)
        self.before, self.after, self.guard = max(1, before), max(1, after), max(0, guard)
        self.near_frac = near_frac
        self.history = History(max(history, before + after + guard + 1))
        self.rule = rule
        self.hold_level = h if hold_level is None else min(hold_level, h)
        self.settle = max(0, settle)
        # The least change of d that is placed (the readings' unit); 0: any, and then only
        # the window before the onset is a reference (after the hold, a step's change is
        # over, and the windows' difference is their noise).
        self.min_gap = min_gap
        self._held_age = -1  # frames since the hold began (-1: not held)
        self._zero_run = 0  # frames in a row the decision function was 0, while held
        self.release = max(1, release)
        self.steady = max(0, steady)
        # Whether the model's value comes from the engine model, whose error follows the
        # engine's moves (the guards on the model's value); not so for a value the model
        # echoes (the fuel flow: the applied flow through the sensor's lag).
        self.engine_model = engine_model
        self.while_moving = while_moving  # False: nothing is placed while the engine moves
        self._streak, self._streak_ch = 0, None  # frames in a row the same channel was named
        self.placed: int | None = None

    def clear(self) -> None:
        self.cusum.clear()
        self.history.clear()
        self.placed = None
        self._held_age = -1
        self._zero_run = 0
        self._streak, self._streak_ch = 0, None

    @property
    def alarm(self) -> bool:
        return self.cusum.alarm

    @property
    def held(self) -> bool:
        """The decision function reached the hold level and has not stayed at 0 since for
        ``release`` frames."""
        return self._held_age >= 0

    def step(self, x: float, e1: float | None, e2: float | None,
             zv: float | None, late: bool = True) -> int | None:
        """Add one frame (``zv`` the model's value); the channel (0/1) the change is placed
        on, or None. ``late``: a change may be placed from the window after the hold, and
        while the engine moves (off when the difference is taken from a fitted reference,
        whose own error is a slow change that the engine's moves show: duplex)."""
        self.history.add(None if e1 is None or e2 is None or zv is None else (e1, e2, zv))
        alarm = self.cusum.step(x)
        g = self.cusum.statistic
        if self._held_age >= 0:
            # Released after ``release`` frames at 0 in a row: a slow drift's decision
            # function touches 0 now and then on its way up, and each new hold would roll
            # the tuner back again (``virtual_sensor``: the roll-back on compensation onset).
            self._zero_run = self._zero_run + 1 if g <= 0.0 else 0
            self._held_age = -1 if self._zero_run >= self.release else self._held_age + 1
        elif g >= self.hold_level:
            self._held_age, self._zero_run = 0, 0  # the hold's first frame
        if not alarm:
            self.placed = None
            return None
        age = self.cusum.onset_age  # the onset was ``age`` frames ago (0: this frame)
        if age < self.after or self._held_age < self.settle + self.after:
            return self.placed
        after = self.history.means(self.after, 0, least=self.after // 2)
        ch, moving = None, False
        if after is not None:
            # The window before the onset (a step's whole change), else, for a change that
            # went on after the hold (a drift), the window that starts ``settle`` after it.
            ch, moving = self._place(age + self.guard, after)
            if ch is None and late and self.min_gap > 0.0:
                ch, moving = self._place(self._held_age - self.settle - self.before, after)
        # While the engine moves, a channel is named only once every frame for ``steady``
        # frames in a row named it: a model error that follows the engine's move changes
        # from window to window, a channel's fault does not.
        self._streak = self._streak + 1 if ch is not None and ch == self._streak_ch else 0
        self._streak_ch = ch
        if moving and (self._streak < self.steady or not late or not self.while_moving):
            ch = None
        if self.placed is None:
            self.placed = ch
        elif ch is not None and ch != self.placed:
            self.placed = None  # contradicted: start again
        return self.placed

    def _place(self, end: int, after: tuple[float, ...]) -> tuple[int | None, bool]:
        """The channel named by the reference window of ``before`` frames that ends ``end``
        frames back and the latest window (:func:`place_change`), or None, and whether the
        engine moved between them (the model's value by more than :data:`MODEL_MOVE` x the
        change of d). None when the change of d is under ``min_gap``, or when the model's
        value went outside the span between the windows' values by more than that bound on
        the way (a load ramp that turned round leaves the model where it was, its error not:
        it follows the engine's rate, by as much as a small fault)."""
        h = self.history
        start = min(end + self.before, h.length)
        if end < self.after or start - end < max(1, self.before // 2):
            return None, False
        before = h.means(start, end, least=self.before // 2)
        if before is None:
            return None, False
        gap = abs((after[0] - before[0]) - (after[1] - before[1]))
        if not gap >= self.min_gap:
            return None, False
        ch = place_change(before[:2], after[:2], self.near_frac, self.rule)
        if ch is None:
            return None, False
        if not self.engine_model:
            return ch, False
        bound = MODEL_MOVE * gap
        lo, hi = min(before[2], after[2]), max(before[2], after[2])
        for age in range(end, self.after, -self.after):
            w = h.means(age, max(age - self.after, 0), least=1)
            if w is not None and (w[2] > hi + bound or w[2] < lo - bound):
                return None, False
        return ch, hi - lo > bound


@dataclass(frozen=True, slots=True)
class SequentialConfig:
    """The sequential test on the channels' difference (``supervisor.sequential``;
    docs/diagnosis.md "Small faults: the sequential test").

    - ``enabled``: run it at all (on by default; ``[supervisor.sequential] enabled = false``
      turns it off).
    - ``shift_sigma``: the one-channel bias the CUSUM is designed for, in multiples of the
      channel's noise sigma (the test's nu is ``shift_sigma`` / sqrt 2: the difference's noise
      is sqrt 2 sigma).
    - ``threshold``: the CUSUM threshold h, in log-likelihood units. The default, 27, gives a
      one-sided false-alarm run length (Siegmund) of 2.8e12 frames: 1.6e-6 false alarms per
      engine-hour over 6 signals x 2 sides at 100 Hz, a hundredth of the residual logic's
      budget; the largest decision function over the fault-free campaigns' difference
      sequences stays well under it (``python -m instruments.calibrate_sequential``,
      docs/diagnosis.md "Small faults: the sequential test").
    - ``before_s``, ``after_s``, ``guard_s``: the placing windows: the mean residuals of
      ``after_s`` of the latest frames against those of ``before_s`` ending ``guard_s`` before
      the estimated onset; nothing is placed before ``after_s`` has passed since it.
    - ``near_frac``: the healthy channel's residual may have changed by at most this fraction
      of the change of the channels' difference (the model's own change across the onset).
    - ``history_s``: how far back the residuals are kept (an onset older than this, a slow
      drift's, is placed from what is kept).
    - ``hold_level``: from the frame the decision function reaches this level (log-likelihood
      units, at most ``threshold``) until it is back at 0 for good, the tuner's health
      estimate is held (every signal's kappa 0), so the model stops following the faulty
      channel before the alarm; ``hold_settle_s``: the latest window of the placing starts
      at least this long after the hold began (the assignment's frame and the tuner's next
      update, which then leaves every parameter as it was);
      ``hold_release_s``: the hold ends after the decision function was 0 this long in a row.
    - ``min_gap_sigma``: the least change of the channels' difference between the windows
      that is placed, in multiples of sigma: under it the model's own wander over a few
      seconds (a thermocouple's engine noise, the tuner) is as large as the change.
    - ``moving_s``: while the engine moves (the model's value by more than 3 x the change of
      the difference between the windows), a channel is named only after every window named
      it for this long; a model value that went round (up and back) names nothing.
    - ``duplex``: also in duplex, the hard channel (still in range) as the witness.
    """

    enabled: bool = False
    shift_sigma: float = 2.0
    threshold: float = 27.0
    before_s: float = 1.0
    after_s: float = 0.5
    guard_s: float = 0.1
    near_frac: float = 0.25
    history_s: float = 20.0
    hold_level: float = 13.5
    hold_settle_s: float = 0.12
    hold_release_s: float = 1.0
    min_gap_sigma: float = 1.0
    moving_s: float = 1.0
    duplex: bool = True

    def __post_init__(self) -> None:
        for name in ("shift_sigma", "threshold", "before_s", "after_s", "history_s",
                     "hold_level"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"sequential.{name} must be a finite number > 0, got {v}")
        if not (math.isfinite(self.guard_s) and self.guard_s >= 0.0):
            raise ValueError(f"sequential.guard_s must be a finite number >= 0, got {self.guard_s}")
        if not (math.isfinite(self.min_gap_sigma) and self.min_gap_sigma >= 0.0):
            raise ValueError("sequential.min_gap_sigma must be a finite number >= 0, "
                             f"got {self.min_gap_sigma}")
        if not (math.isfinite(self.moving_s) and self.moving_s >= 0.0):
            raise ValueError("sequential.moving_s must be a finite number >= 0, "
                             f"got {self.moving_s}")
        if not (math.isfinite(self.hold_release_s) and self.hold_release_s >= 0.0):
            raise ValueError("sequential.hold_release_s must be a finite number >= 0, "
                             f"got {self.hold_release_s}")
        if not (math.isfinite(self.hold_settle_s) and self.hold_settle_s >= 0.0):
            raise ValueError("sequential.hold_settle_s must be a finite number >= 0, "
                             f"got {self.hold_settle_s}")
        if self.hold_level > self.threshold:
            raise ValueError(f"sequential.hold_level must be <= threshold ({self.threshold}), "
                             f"got {self.hold_level}")
        if not 0.0 < self.near_frac < 0.5:
            raise ValueError(f"sequential.near_frac must be in (0, 0.5), got {self.near_frac}")
        if self.history_s < self.before_s + self.after_s + self.guard_s:
            raise ValueError("sequential.history_s must be >= before_s + after_s + guard_s, "
                             f"got {self.history_s}")
