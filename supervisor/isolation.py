"""The isolation rules of :class:`supervisor.logic.SignalDiagnoser` as pure functions and small
state holders: each channel's noise with the model's error cancelled, the candidates of a
frame, the placing of a soft fault, and the duplex witness's reference line (DESIGN.md
"Diagnosis", docs/diagnosis.md)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field


@dataclass(frozen=True, slots=True)
class Rules:
    """One set of the isolation rules' thresholds (:func:`candidates`): the confirming ones,
    or the release ones (each times its class's hysteresis, so never higher)."""

    cc: float  # filtered cross-check residual
    tau_min: float
    tau_max: float
    soft_cc: float  # soft-filtered channel difference over sigma
    noise: float  # a channel's noise variance over sigma^2 (:func:`place_noise`)


Pattern = tuple[list[bool], list[bool], list[str]]
"""Where the isolation rules point this frame: (hard, soft, reason) per channel."""
PatternView = tuple[Sequence[bool], Sequence[bool], Sequence[str]]
NOWHERE: PatternView = ((False, False), (False, False), ("", ""))
NO_WITNESS = (None, None)


class NoiseSplit:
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


def place_noise(q: list[float], ratio: float, pattern: Pattern | None) -> Pattern | None:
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


def place_at(pattern: Pattern | None, channel: int, reason: str) -> Pattern:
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
class Trend:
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
    ``sigma``, ``sums`` their :func:`_window_sums` (see :class:`Trend`)."""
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


def quiet(rules: Rules, live: list[bool], r_cc: float, r_soft: list[float],
           r_hard: list[float], r_ccs: float) -> bool:
    """Whether the rules of :func:`candidates` point nowhere at ``rules`` (no candidate,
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


def candidates(
    rules: Rules, r_cc: float, r_soft: list[float], r_hard: list[float], live: list[bool],
    r_ccs: float, e_soft: list[float], sigma_ratio: float, duplex_soft: bool,
    witness: Sequence[float | None], witness_frac: float,
) -> Pattern:
    """Which channels the isolation rules point at this frame, with a virtual value:
    (hard, soft, reason) at the thresholds ``rules``.

    ``r_cc`` is the filtered cross-check residual, ``r_ccs`` the soft-filtered channel
    difference over sigma, ``e_soft`` the signed soft-filtered analytical residuals over
    sigma_a, ``sigma_ratio`` sigma / sigma_a (see :func:`place_soft`). ``duplex_soft``:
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
            i = place_soft(r_ccs * sigma_ratio, e_soft, tau_min)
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
    """Whether the witness allows a duplex declaration of channel ``i`` (see candidates)."""
    if w is None:
        return True
    if math.isnan(w) or math.isnan(e_soft[i]):
        return False
    return abs(w) >= least and w * e_soft[i] > 0.0


def place_soft(gap: float, e: list[float], tau_min: float) -> int | None:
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
