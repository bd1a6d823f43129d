"""Decisions, a part of :class:`supervisor.node.Supervisor`: the active lane, the sources per
lane, the tuner's channels, the mode, the epoch, and the correction factors kappa (seed 1
eq. 28); the rules are the node module's docstring's."""

from __future__ import annotations

import math

from bus.messages import Event
from bus.signals import LANE_CHANNEL, LANES, SIGNALS
from supervisor.component import FIT_SIGNALS
from supervisor.logic import STATE_RANK
from supervisor.residuals import correction_factor

_ALL_OWN = dict.fromkeys(SIGNALS, "own")
_BOTH_CHANNELS = dict.fromkeys(SIGNALS, (1, 2))
_INF = math.inf


class Decisions:
    """The supervisor's decision step (a mixin of :class:`supervisor.node.Supervisor`: the
    diagnosers, lane watches, sources and epochs are the supervisor's)."""

    def _decide(self, events: list[Event], t_wall: float, have_virtual: bool) -> None:
        cfg = self.config
        changed = False  # active lane, mode, a source or a tuner channel set
        any_hard, all_ok = False, True
        soft: list[str] = []
        unresolved: list[str] = []
        for s, d in self.diag.items():
            a, b = d.state
            if a != "ok" or b != "ok":
                all_ok = False
                if a == "hard" or b == "hard":
                    any_hard = True
                if a == "soft" or b == "soft":
                    soft.append(s)
            if d.unresolved:
                unresolved.append(s)

        # Active lane.
        active, other = self.active_lane, "B" if self.active_lane == "A" else "A"
        reason = ""
        if self.lanes[active].fault:
            reason = f"lane {active} {self.lanes[active].fault}"
        elif any_hard and not self._channel_clean(active):
            hard = [s for s, d in self.diag.items() if d.state[LANE_CHANNEL[active] - 1] == "hard"]
            reason = f"hard fault on channel {LANE_CHANNEL[active]}: " + ", ".join(hard)
        elif self.actuator.drive_failed(active):
            reason = f"lane {active}'s valve driver open (actuator_fault)"
        if reason:
            if (self._lane_usable(other) and self._channel_clean(other)
                    and not self.actuator.drive_failed(other)) or (
                    self.lanes[active].fault and self._lane_usable(other)):
                self.active_lane = other
                changed = True
                self.no_healthy_lane_reported = False
                events.append(self._event("lane_switched", t_wall, frm=active, to=other,
                                          reason=reason, epoch=self.epoch + 1))
            elif self.lanes[active].fault and not self.no_healthy_lane_reported:
                self.no_healthy_lane_reported = True
                events.append(self._event("no_healthy_lane", t_wall, active=active,
                                          reason=reason, other=self.lanes[other].fault or
                                          "hard faults on its channel"))

        # Per-signal sources and tuner channels (with no hard channel every source is "own",
        # and with every channel ok every signal tunes on both: nothing to look at signal by
        # signal when that is what they are).
        for lane in LANES:
            if not any_hard and self.sources[lane] == _ALL_OWN:
                continue
            own = LANE_CHANNEL[lane] - 1
            for s, d in self.diag.items():
                if d.state[own] != "hard":
                    src = "own"
                elif d.state[1 - own] != "hard":
                    src = "other"
                elif have_virtual:
                    src = "virtual"
                else:
                    src = self.sources[lane][s]  # nothing better: keep what it had
                if src != self.sources[lane][s]:
                    events.append(self._event("source_changed", t_wall, lane=lane, signal=s,
                                              frm=self.sources[lane][s], to=src))
                    self.sources[lane][s] = src
                    changed = True
        if not (all_ok and self.channels == _BOTH_CHANNELS):
            for s, d in self.diag.items():
                chans = _TUNER_CHANNELS[d.state[0], d.state[1]]
                if chans != self.channels[s]:
                    self.channels[s] = chans
                    changed = True

        # Mode.
        why: list[str] = [f"soft fault {s}" for s in soft]
        startup = self.k <= max(cfg.lane.startup_grace_frames, cfg.virtual_stale_frames)
        if not have_virtual and (self.virtual_seen or not startup):
            why.append("no virtual estimate")
        why += [f"cross-check {s} unresolved" for s in unresolved]
        why += self.actuator.mode_reasons()
        if cfg.conservative_on_virtual and any_hard:
            why += [f"{s} on virtual" for s, src in self.sources[self.active_lane].items()
                    if src == "virtual"]
        mode = "conservative" if why else "normal"
        if mode != self.mode:
            events.append(self._event("mode_changed", t_wall, frm=self.mode, to=mode,
                                      reason="; ".join(why) or "faults cleared"))
            self.mode = mode
            changed = True

        if changed or not self.epoch_history:
            self.epoch += 1
            self.epoch_history.append((self.k, self.epoch))
            self._epoch_steps.append((self.steps - 1, self.epoch))
            events.append(self._event("decision", t_wall, epoch=self.epoch,
                                      active_lane=self.active_lane, mode=self.mode))

    def _kappa(self, have_virtual: bool) -> dict[str, float]:
        """Correction factor per signal (seed 1 eq. 28) over the tuner's usable channels."""
        out: dict[str, float] = {}
        soft_cc = self.config.soft_cross_check
        held: set[str] = set()
        ct = self.component
        if ct is not None and ct.phase == "testing":
            held = {FIT_SIGNALS[i] for i in ct.departed()}
            held.update(s for s in FIT_SIGNALS if self.diag[s].common_pattern)
        if any(d.sequential_hold for d in self.diag.values()):
            # A sequential test holds (docs/diagnosis.md "Small faults"): the whole health
            # estimate is held, since the other signals' parameters move the held signal's
            # model value too, and its placing compares the channels with that value.
            return dict.fromkeys(self.diag, 0.0)
        for s, d in self.diag.items():
            chans = self.channels[s]
            if not chans:
                out[s] = 0.0
                continue
            if (len(chans) == 2 and d.last_r_ccs > soft_cc) or d.sequential_alarm:
                # The channels disagree and isolation has not placed it yet: the tuner would
                # follow their mean, move the model half-way to the bad one and leave both
                # equally far from it. Out of the tuner until placed (and while the
                # sequential test on the difference is in alarm, in duplex too).
                out[s] = 0.0
                continue
            if len(chans) == 1 and d.witness_moved:
                # Duplex, and the hard channel saw the last one move the way the model does:
                # the same disagreement with one channel left. Tuned on, the model would
                # follow the move and hide it from the only residual that can place it. (A
                # stuck or scaled hard channel "sees" every move of the engine; the model's
                # agreement keeps those in the tuner.)
                out[s] = 0.0
                continue
            if s in held:
                # A component-fault test is open on this departure: the tuner does not
                # learn it until it is decided (a component fault is then re-acquired with
                # the anchored residuals; a sensor fault keeps its residual intact).
                out[s] = 0.0
                continue
            if not have_virtual:
                out[s] = 1.0
                continue
            # The least factor over the channels with a residual (1 when none has one);
            # a residual within tau_min gives 1 without the call.
            tau_min, tau_max = d.th.tau_min, d.th.tau_max
            least = 1.0
            for c in chans:
                r = d.last_r_soft[c - 1]
                if r != r or -_INF < r <= tau_min:
                    continue
                f = correction_factor(r, tau_min, tau_max)
                if f < least:
                    least = f
            out[s] = least
        return out


def _tuner_channels(states: tuple[str, str]) -> tuple[int, ...]:
    """The channels the tuner may use for a signal: the clean ones, else the usable ones."""
    clean = tuple(c for c in (1, 2) if states[c - 1] == "ok")
    usable = tuple(c for c in (1, 2) if states[c - 1] != "hard")
    return clean or usable


_TUNER_CHANNELS = {(a, b): _tuner_channels((a, b)) for a in STATE_RANK for b in STATE_RANK}
""":func:`_tuner_channels` of every pair of channel states, looked up once per signal and
frame."""
