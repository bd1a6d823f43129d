"""What :class:`supervisor.logic.SignalDiagnoser` compares the channels with besides the
model, a mixin of it: the sequential test's frame (:mod:`supervisor.sequential`), the duplex
witness, the anchor after a quiet re-acquisition, and an engine beyond the transducer's span
(docs/diagnosis.md)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from supervisor.isolation import NO_WITNESS


class References:
    """The diagnoser's references (a mixin of :class:`supervisor.logic.SignalDiagnoser`)."""

    def _sequential(self, z: tuple[float | None, float | None], valid: list[bool],
                    live: list[bool], e_raw: list[float | None],
                    z_virtual: float | None) -> int | None:
        """One frame of the sequential test (:mod:`supervisor.sequential`): the channel it
        places a change of the channels' difference on this frame, or None.

        Triplex (both channels live and ok): either channel. Duplex (one channel hard but
        reading in range, not stuck, the other live and ok; ``sequential.duplex``): the hard
        channel is the witness, the difference is taken from the witness's reference
        (:class:`Trend`, the line fitted after the first channel went hard, so a hard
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
            return NO_WITNESS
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
