"""What the supervisor checks besides the residuals, a part of
:class:`supervisor.node.Supervisor`: the operating envelope, the virtual estimate's
freshness, an engine beyond a transducer's span, a step of the model, and the word on each
wf channel for the actuator's flow check (docs/diagnosis.md)."""

from __future__ import annotations

from collections.abc import Sequence

from bus.messages import Event, SensorFrame, VirtualEstimate
from bus.signals import SIGNAL_SPECS, SIGNALS
from supervisor.frame import number
from supervisor.logic import SignalDiagnoser


class Plausibility:
    """The supervisor's input checks (a mixin of :class:`supervisor.node.Supervisor`)."""

    def _check_envelope(self, frames: tuple[SensorFrame | None, SensorFrame | None],
                        events: list[Event], t_wall: float) -> None:
        """Low-passed t0, p0, pe against the calibrated envelope: an event on leaving it.

        A reading is outside once its filtered value is beyond the range by more than
        ``envelope_margin`` of the range's width, and back inside once within the range.
        """
        env = self.thresholds.envelope
        if not env:
            return
        margin = self.config.envelope_margin
        for name, (lo, hi) in env.items():
            x = None
            for f in frames:  # non-redundant: both frames carry the same reading
                x = None if f is None else number(f.values.get(name), None)
                if x is not None:
                    break
            if x is None:
                continue
            y = self._env_y.get(name)
            y = x if y is None else y + self._env_alpha * (x - y)
            self._env_y[name] = y
            tol = margin * (hi - lo)
            if name not in self.outside and not lo - tol <= y <= hi + tol:
                self.outside[name] = y
                events.append(self._event(
                    "outside_envelope", t_wall, reading=name, value=y, low=lo, high=hi,
                    action="no common-mode declarations until back inside"))
            elif name in self.outside and lo <= y <= hi:
                del self.outside[name]
                events.append(self._event("inside_envelope", t_wall, reading=name, value=y,
                                          low=lo, high=hi))

    def _check_virtual(self, v: VirtualEstimate | None, events: list[Event],
                       t_wall: float) -> VirtualEstimate | None:
        cfg = self.config
        ok = (v is not None and self.k - v.k <= cfg.virtual_stale_frames
              and v.status in cfg.virtual_ready_status)
        if ok and not self.virtual_ok:
            # (Re)start the settle time: after a dropout the estimate may have been
            # re-initialised from a nominal engine.
            self.virtual_ready_k = self.k
            self.virtual_seen = True
            if self.k > cfg.lane.startup_grace_frames or self.epoch_history:
                events.append(self._event("virtual_restored", t_wall,
                                          status=v.status))  # type: ignore[union-attr]
        elif not ok and self.virtual_ok:
            why = ("no estimate" if v is None else
                   f"stale (frame {v.k})" if self.k - v.k > cfg.virtual_stale_frames else
                   f"status {v.status}")
            events.append(self._event("virtual_lost", t_wall, reason=why,
                                      fallback="cross-check only, conservative mode"))
        self.virtual_ok = ok
        return v if ok else None

    def _beyond_range(self, s: str, d: SignalDiagnoser, z1: float | None, z2: float | None,
                      zv: float | None, events: list[Event], t_wall: float) -> None:
        """An engine beyond a transducer's span, both channels and the model agreeing
        (:meth:`SignalDiagnoser._engine_beyond_range`): ``overspeed`` for a speed above its
        span, ``engine_out_of_range`` otherwise, when it begins and (``state`` ``ended``)
        once every reading has been back inside for ``beyond_range_end_s``."""
        spec = SIGNAL_SPECS[s]
        if d.beyond_range:
            zs = [z for c, z in ((1, z1), (2, z2)) if c in d.beyond_range and z is not None]
            value = sum(zs) / len(zs)
            held = self._beyond.get(s)
            if held is None:
                above = value > spec.range_max
                kind = "overspeed" if above and s in ("ngg", "npt") else "engine_out_of_range"
                events.append(self._event(
                    kind, t_wall, signal=s, state="begun", value=value,
                    limit=spec.range_max if above else spec.range_min,
                    channels=list(d.beyond_range), virtual=zv,
                    action="no sensor isolated, no lane switched: both channels and the "
                           "model agree"))
                held = [kind, value, 0]
            held[1] = max(held[1], value) if value > spec.range_max else min(held[1], value)
            held[2] = 0
            self._beyond[s] = held
            return
        held = self._beyond[s]
        held[2] += 1
        if held[2] >= round(self.config.beyond_range_end_s * self.config.frame_rate_hz):
            del self._beyond[s]
            events.append(self._event(held[0], t_wall, signal=s, state="ended",
                                      extreme=held[1]))

    def _model_stepped(self, z1s: Sequence[float | None] | None,
                       z2s: Sequence[float | None] | None,
                       zvs: Sequence[float | None] | None) -> bool:
        """Whether the model stepped within ``model_step_hold_s``: the virtual values of at
        least ``model_step_signals`` fit signals moved in one frame by more than
        ``model_step_sigma`` x sigma_a, by as much beyond their live channels' mean, and
        away from it. A tuner roll-back moves the model at once
        (seed 1 eq. 13: 0.8 % of compressor and 1.1 % of compressor-turbine efficiency
        moved ngg, npt, p3, t3, texh by 6-12 sigma_a in one frame on
        ``acceptance_component`` 00224), and the engine's readings do not: that departure
        is the model's, not the sensors'. (The roll-back that undoes a common-mode sensor
        fault's absorption moved one signal that far: ``coefficients_common`` 00009,
        00010.)"""
        cfg = self.config
        prev, self._step_ref = self._step_ref, None
        if z1s is None or z2s is None or zvs is None:
            return self.k - self._k_model_step <= self._step_hold
        ref: list[tuple[float, float] | None] = []
        for j in self._fit_index:
            d = self.diag[SIGNALS[j]]
            zs = [z for z, st in ((z1s[j], d.state[0]), (z2s[j], d.state[1]))
                  if st != "hard" and z == z]
            v = zvs[j]
            ref.append(None if v is None or not zs else (v, sum(zs) / len(zs)))
        if prev is not None and prev[0] == self.k - 1:
            away = 0
            for n, j in enumerate(self._fit_index):
                a, b = prev[1][n], ref[n]
                if a is None or b is None:
                    continue
                # The model moved, not with the readings (a step of both channels'
                # readings is theirs: a common-mode sensor fault, never held here), and
                # away from them.
                dv, limit = b[0] - a[0], cfg.model_step_sigma * self.diag[SIGNALS[j]].th.sigma_a
                if (abs(dv) > limit and abs(dv - (b[1] - a[1])) > limit
                        and abs(b[1] - b[0]) > abs(a[1] - a[0])):
                    away += 1
            if away >= cfg.model_step_signals:
                self._k_model_step = self.k
        self._step_ref = (self.k, ref)
        return self.k - self._k_model_step <= self._step_hold

    def _wf_channels(self) -> tuple[str, str]:
        """The sensor logic's word on each wf channel for the actuator's flow check
        (:meth:`ActuatorCheck.step`): ``isolated`` (soft or hard), ``suspect`` (its
        analytical residual over tau_min, or the channels' disagreement not placed yet: the
        cross-check confirmed, the filtered difference over ``soft_cross_check``, the
        sequential test in alarm, unresolved) or ``use``."""
        d = self.diag["wf"]
        th = d.th
        both = d.state[0] == "ok" and d.state[1] == "ok"
        unplaced = d.unresolved or d.sequential_alarm or (both and (
            d.disagreeing or d.last_r_ccs > self.config.soft_cross_check))
        out = ["use", "use"]
        for i in range(2):
            if d.state[i] != "ok":
                out[i] = "isolated"
            elif unplaced or d.last_r_soft[i] > th.tau_min:
                out[i] = "suspect"
        return out[0], out[1]
