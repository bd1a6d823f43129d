"""Actuator checks: the fuel valve's coils, LVDTs, servo tracking and delivered flow.

The supervisor's side of the actuator loop of ``plant/actuator.py`` (docs/diagnosis.md
"Actuator faults"). Per frame, from both channels' ``lvdt``, ``coil`` and ``wf`` readings and
the plant's applied demand (``plant/actuator``):

- **coil check**, per lane: the coil current its driver monitors against the current the
  servo law gives (the driving coil: null current + gain x (demanded - fed-back position);
  the standby coil: the continuity-test current). An open coil reads 0.
- **servo tracking residual**, per lane (its LVDT channel): the LVDT against a model of the
  nominal valve driven by the applied demand (the same first-order lag, slew and limits).
- **LVDT cross-check**: channel 1 against channel 2.
- **analytical flow check**, per channel: the flow its LVDT position gives through the flow law
  (and the flow meter's lag) against the measured fuel flow, both flow channels agreeing (a
  flow channel off the other, a ``wf`` sensor fault, stops it for ``wf_disagree_hold_s``).
  It needs both ``wf`` channels sound by the sensor logic: a channel isolated stops it (one
  flow channel alone cannot tell its own bias from a flow loss), and a channel under
  suspicion (off the model, or the channels' disagreement not yet placed) holds it as a
  disagreement does.

Every residual is a difference over its noise sigma, the sigma formed from the instruments'
noise (``ActuatorCheckConfig``), low-passed over ``filter_frames``; a residual over
``k_sigma`` for ``persistence`` frames (``coil_persistence`` for the coils,
``flow_persistence`` for the flow) is confirmed. What
is found:

==============================================  ==========  ==================================
confirmed                                       class       accommodation
==============================================  ==========  ==================================
a coil's current off its expected value         ``driver``  driving lane: switch to the
                                                            other lane (its coil sound);
                                                            standby: alarm only
LVDT cross-check, the channel whose position    ``lvdt``    the lanes' loops close on the
disagrees with the measured flow                            other channel (``Assignment.
                                                            lvdt``), or the model
both tracking residuals, LVDTs agreeing         ``valve``   fail-fixed: no switch, the
                                                            conservative settings
both flow checks, LVDTs agreeing and tracking   ``flow``    the same (no switch)
==============================================  ==========  ==================================

Each finding is an event ``actuator_fault`` (``class``, ``lane`` or ``channel``, ``finding``,
the residuals) once; it stays latched for the run. A stuck valve or a flow loss is common to
both lanes: switching cures neither, so the lane stays (fail-fixed: the valve is where it
is, the lanes keep their law and the conservative limits).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from bus.signals import LANE_CHANNEL, LANES
from plant.engine import EngineParams
from plant.engine.valve import FuelValve, ValveParams


@dataclass(frozen=True, slots=True, kw_only=True)
class ActuatorCheckConfig(ValveParams):
    """The nominal actuator loop the checks assume (``plant.engine.valve.ValveParams``, the
    plant's own), the ``wf`` flow meter's noise and lag (plant/sensors.py) and the checks'
    own settings."""

    wf_sigma: float = 0.001
    wf_lag_s: float = 0.05
    k_sigma: float = 6.0
    filter_frames: float = 5.0
    persistence: int = 10
    coil_persistence: int = 3
    flow_persistence: int = 50  # a flow loss is no emergency: half a second of evidence
    wf_disagree_hold_s: float = 2.0  # the flow channels disagreed: no flow check this long
    resync_s: float = 0.5  # after a finding or a lane change the valve model follows the LVDT


def _alpha(frames: float) -> float:
    return 1.0 if frames <= 1.0 else 1.0 - math.exp(-1.0 / frames)


class ActuatorCheck:
    """The checks of the module docstring; :meth:`step` once per supervisor frame."""

    def __init__(self, frame_rate_hz: float, wf_full_load_kgps: float | None = None,
                 config: ActuatorCheckConfig | None = None) -> None:
        self.cfg = c = config or ActuatorCheckConfig()
        wf_full = wf_full_load_kgps or EngineParams().wf_full_load_kgps
        dt = 1.0 / frame_rate_hz
        self._valve_model = FuelValve.build(c, wf_full, dt)
        self._lo, self._hi = self._valve_model.wf_min_kgps, self._valve_model.wf_max_kgps
        self.stroke = self._hi
        self._meter_a = math.exp(-dt / c.wf_lag_s) if c.wf_lag_s > 0.0 else 0.0
        self._alpha = al = _alpha(c.filter_frames)
        g = math.sqrt(al / (2.0 - al))  # the filter's gain on white noise (sigma ratio)
        self._sig_track = c.lvdt_sigma * g
        self._sig_cross = math.sqrt(2.0) * c.lvdt_sigma * g
        ma = self._meter_a
        meter_g = math.sqrt((1.0 - ma) / (1.0 + ma))
        self._sig_flow = math.hypot(c.lvdt_sigma * self.stroke * meter_g,
                                    c.wf_sigma / math.sqrt(2.0)) * g
        self._sig_wf_cross = math.sqrt(2.0) * c.wf_sigma * g
        self._sig_coil_drive = math.hypot(c.coil_sigma_ma, c.coil_gain_ma * c.lvdt_sigma)
        self._resync_frames = round(c.resync_s * frame_rate_hz)
        self._wf_hold = round(c.wf_disagree_hold_s * frame_rate_hz)
        self._wf_ok_from = 0  # first frame the flow channels count as agreeing again
        self.x_model: float | None = None  # valve model position [kg/s units]
        self._meter: list[float | None] = [None, None]  # lagged LVDT flow per channel
        self._f: dict[str, list[float]] = {n: [0.0, 0.0] for n in ("track", "flow")}
        self._f_cross = 0.0
        self._f_wf = 0.0
        self._runs: dict[str, int] = {}
        self._k_prev: int | None = None
        self._drive = ""
        self._resync = 0
        self.driver_failed: dict[str, bool] = dict.fromkeys(LANES, False)
        self.lvdt_failed = [False, False]
        self.valve_failed = ""  # "" or the finding ("stuck" / "slow")
        self.flow_failed = False
        self.found: list[dict[str, Any]] = []  # every finding, in order
        self._lvdt_msg: dict[str, str] = {}
        self.residuals: dict[str, Any] = {}
        self._x_at_onset: tuple[float, float] | None = None
        self._wf_mean = 0.0
        self._coil_r = [0.0, 0.0]
        self.flow_wf: tuple[int, ...] = (1, 2)  # the wf channels the flow check may read
        self.flow_notice: dict[str, Any] | None = None  # this frame's change of flow_wf

    # -- what the decision reads ----------------------------------------------------------
    def drive_failed(self, lane: str) -> bool:
        return self.driver_failed.get(lane, False)

    def lvdt_sources(self) -> dict[str, str]:
        """Per lane the position its loop closes on, when not its own LVDT (the assignment's
        ``lvdt``): the same map while it holds."""
        want: dict[str, str] = {}
        for lane in LANES:
            own = LANE_CHANNEL[lane] - 1
            if self.lvdt_failed[own]:
                want[lane] = "virtual" if self.lvdt_failed[1 - own] else "other"
        if want != self._lvdt_msg:
            self._lvdt_msg = want
        return self._lvdt_msg

    def mode_reasons(self) -> list[str]:
        """Why the mode is conservative on the actuator's account (fail-fixed findings)."""
        why = []
        if self.valve_failed:
            why.append(f"fuel valve {self.valve_failed}")
        if self.flow_failed:
            why.append("fuel flow loss")
        return why

    # -- one frame ------------------------------------------------------------------------
    def step(self, k: int, frames: Sequence[Any], actuator: Any, active_lane: str,
             lvdt_source: Mapping[str, str],
             wf_channels: Sequence[str] = ("use", "use")) -> list[dict[str, Any]]:
        """The frame's checks; returns the details of new ``actuator_fault`` events.

        ``wf_channels``: per ``wf`` channel the sensor logic's word, ``use``, ``suspect``
        (off the model, or a disagreement not placed yet) or ``isolated``. The flow check
        reads the flow only with both channels in use; a change of the isolated ones is
        left in :attr:`flow_notice` (the detail of an ``actuator_check`` event)."""
        self._flow_channels(wf_channels)
        vals = [getattr(f, "values", None) if f is not None else None for f in frames]
        x = [_reading(v, "lvdt") for v in vals]
        coil = [_reading(v, "coil") for v in vals]
        wf = [_reading(v, "wf") for v in vals]
        demand = _number(getattr(actuator, "wf_demand", None))
        if demand is None or any(v is None for v in x):
            return []
        assert x[0] is not None and x[1] is not None
        c = self.cfg
        drive = getattr(actuator, "lane", "") or active_lane
        n = 1 if self._k_prev is None else max(1, min(k - self._k_prev, 10))
        if self._k_prev is not None and k <= self._k_prev:
            return []
        self._k_prev = k
        if drive != self._drive:
            self._drive = drive
            self._resync = self._resync_frames
        pos = [x[0] * self.stroke, x[1] * self.stroke]
        good = [p for i, p in enumerate(pos) if not self.lvdt_failed[i]] or pos
        measured = sum(good) / len(good)
        # The nominal valve driven by the applied demand (resynced to the LVDTs for a while
        # after a finding or a change of driving lane: what the valve did then is known).
        if self.x_model is None or self._resync > 0:
            self.x_model = measured
            for i in range(2):
                self._f["track"][i] = 0.0
        else:
            for _ in range(n):
                self.x_model = self._valve(self.x_model, demand)
        self._resync = max(0, self._resync - 1)
        events: list[dict[str, Any]] = []
        self._coil_check(k, drive, demand, x, coil, lvdt_source, events)
        r_track, r_cross, r_flow, wf_agree = self._residuals(x, pos, wf)
        # A flow channel off the other (a wf sensor fault), or one the sensor logic isolated
        # or suspects, stops the flow check for a while.
        if not (wf_agree and len(self.flow_wf) == 2
                and wf_channels[0] == wf_channels[1] == "use"):
            self._wf_ok_from = k + self._wf_hold
        wf_agree = k >= self._wf_ok_from
        self.residuals = {"track": r_track, "cross": r_cross, "flow": r_flow,
                          "coil": self._coil_r}
        # a coil going open moves the valve off the model: the coil check has the word
        pending_coil = any(self._runs.get(f"coil{i}", 0) and not self.driver_failed[lane]
                           for i, lane in enumerate(LANES))
        over = c.k_sigma
        # LVDT channel: the cross-check, the culprit from the flow (else the tracking).
        cross_over = r_cross > over
        if self._persist("cross", cross_over) and not all(self.lvdt_failed):
            score = r_flow if wf_agree else r_track
            ch = 0 if score[0] >= score[1] else 1
            if not self.lvdt_failed[ch]:
                self.lvdt_failed[ch] = True
                self._resync = self._resync_frames
                events.append(self._found("lvdt", k, channel=ch + 1,
                                          finding="position disagrees with the other LVDT "
                                          "and the flow" if wf_agree else
                                          "position disagrees with the other LVDT and the "
                                          "valve model"))
        lvdt_quiet = not cross_over and self._runs.get("cross", 0) == 0
        # Valve: both channels off the model, LVDTs agreeing, no coil fault in sight.
        track_over = all(r > over for r in r_track)
        if track_over and self._x_at_onset is None:
            self._x_at_onset = (measured, self.x_model)
        elif not track_over:
            self._x_at_onset = None
        if (self._persist("track", track_over and lvdt_quiet and not pending_coil)
                and not self.valve_failed):
            x0, m0 = self._x_at_onset or (measured, self.x_model)
            moved, model_moved = abs(measured - x0), abs(self.x_model - m0)
            # stuck: it moved less than a fifth of the model's move, beyond the LVDT noise
            # (4 sigma of the difference of two means of both channels)
            noise = 4.0 * c.lvdt_sigma * self.stroke
            self.valve_failed = "stuck" if moved < 0.2 * model_moved + noise else "slow"
            self._resync = 10**9  # the model follows the valve from now on
            events.append(self._found("valve", k, finding=self.valve_failed))
        # Flow: both positions' flow off the measured flow, the flow channels agreeing.
        flow_over = wf_agree and all(r > over for r in r_flow) and lvdt_quiet
        if self._persist("flow", flow_over, c.flow_persistence) and not self.flow_failed:
            self.flow_failed = True
            ratio = self._wf_mean / (measured * 1.0) if measured > 0.0 else math.nan
            events.append(self._found("flow", k, finding="measured flow "
                                      f"{ratio:.3f} of the valve position's"))
        return events

    # -- pieces ---------------------------------------------------------------------------
    def _flow_channels(self, wf_channels: Sequence[str]) -> None:
        """The wf channels not isolated, and the notice of a change of them."""
        sound = tuple(i + 1 for i, w in enumerate(wf_channels) if w != "isolated")
        self.flow_notice = None
        if sound == self.flow_wf:
            return
        was_on = len(self.flow_wf) == 2
        self.flow_wf = sound
        on = len(sound) == 2
        if on != was_on or not on:
            self.flow_notice = {
                "check": "flow", "state": "on" if on else "off", "wf_channels": list(sound),
                "reason": ("both wf channels sound again" if on else
                           "no wf channel left: no flow verdict" if not sound else
                           f"wf channel {3 - sound[0]} isolated: one flow channel cannot "
                           "tell its own bias from a flow loss")}

    def _valve(self, x: float, demand: float) -> float:
        return self._valve_model.step(x, demand)

    def _coil_check(self, k: int, drive: str, demand: float, x: list[float],
                    coil: list[float | None], lvdt_source: Mapping[str, str],
                    events: list[dict[str, Any]]) -> None:
        c = self.cfg
        self._coil_r = [0.0, 0.0]
        for i, lane in enumerate(LANES):
            i_meas = coil[i]
            if i_meas is None:
                continue
            if lane == drive:
                src = lvdt_source.get(lane, "own")
                own = LANE_CHANNEL[lane] - 1
                fb = (x[own] if src == "own" else x[1 - own] if src == "other"
                      else (self.x_model or 0.0) / self.stroke)
                x_dem = min(max(demand, self._lo), self._hi) / self.stroke
                i_exp = min(max(c.coil_null_ma + c.coil_gain_ma * (x_dem - fb),
                                -c.coil_max_ma), c.coil_max_ma)
                sig = self._sig_coil_drive
            else:
                i_exp, sig = c.coil_test_ma, c.coil_sigma_ma
            r = abs(i_meas - i_exp) / sig
            self._coil_r[i] = r
            # an open coil reads 0: only a current near 0 (within k_sigma of the monitor's
            # noise) where one is expected counts; a current off the expected one but not
            # near 0 is the expectation's error (both LVDTs failed: the loop closes on the
            # valve model)
            is_open = (r > c.k_sigma and abs(i_meas) < c.k_sigma * c.coil_sigma_ma
                       and abs(i_exp) > c.k_sigma * sig)
            if (self._persist(f"coil{i}", is_open, c.coil_persistence)
                    and not self.driver_failed[lane]):
                self.driver_failed[lane] = True
                self._resync = self._resync_frames
                events.append(self._found("driver", k, lane=lane, finding=(
                    f"coil current {i_meas:.2f} mA, expected {i_exp:.2f} mA"),
                    driving=lane == drive))

    def _residuals(self, x: list[float], pos: list[float], wf: list[float | None]
                   ) -> tuple[list[float], float, list[float], bool]:
        al = self._alpha
        ft, ff = self._f["track"], self._f["flow"]
        xm = (self.x_model or 0.0) / self.stroke
        r_track = [0.0, 0.0]
        for i in range(2):
            ft[i] += al * ((x[i] - xm) - ft[i])
            r_track[i] = abs(ft[i]) / self._sig_track
        self._f_cross += al * ((x[0] - x[1]) - self._f_cross)
        r_cross = abs(self._f_cross) / self._sig_cross
        r_flow = [0.0, 0.0]
        wf_agree = False
        ma = self._meter_a
        for i in range(2):
            m = self._meter[i]
            self._meter[i] = pos[i] if m is None else ma * m + (1.0 - ma) * pos[i]
        if wf[0] is not None and wf[1] is not None:
            self._f_wf += al * ((wf[0] - wf[1]) - self._f_wf)
            wf_agree = abs(self._f_wf) / self._sig_wf_cross < self.cfg.k_sigma * 0.75
            self._wf_mean = 0.5 * (wf[0] + wf[1])
            for i in range(2):
                m = self._meter[i]
                assert m is not None
                ff[i] += al * ((self._wf_mean - m) - ff[i])
                r_flow[i] = abs(ff[i]) / self._sig_flow
        return r_track, r_cross, r_flow, wf_agree

    def _persist(self, name: str, over: bool, frames: int | None = None) -> bool:
        run = self._runs.get(name, 0) + 1 if over else 0
        self._runs[name] = run
        return run >= (frames or self.cfg.persistence)

    def _found(self, cls: str, k: int, **detail: Any) -> dict[str, Any]:
        d = {"class": cls, **detail,
             "residuals": {n: _round(v) for n, v in self.residuals.items()}}
        self.found.append({"k": k, **d})
        return d

    def summary(self) -> dict[str, Any]:
        """What ``supervisor/diagnosis`` carries of the checks (``extra.actuator``)."""
        r = self.residuals
        track, flow, coil = (r.get(n, [0.0, 0.0]) for n in ("track", "flow", "coil"))
        return {"r_track_1": _round(track[0]), "r_track_2": _round(track[1]),
                "r_cross": _round(r.get("cross", 0.0)),
                "r_flow_1": _round(flow[0]), "r_flow_2": _round(flow[1]),
                "r_coil_A": _round(coil[0]), "r_coil_B": _round(coil[1]),
                "driver_A": self.driver_failed["A"], "driver_B": self.driver_failed["B"],
                "lvdt_1": self.lvdt_failed[0], "lvdt_2": self.lvdt_failed[1],
                "valve": self.valve_failed, "flow_loss": self.flow_failed}


def _number(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return None
    return float(v)


def _reading(values: Any, name: str) -> float | None:
    if values is None:
        return None
    try:
        return _number(values.get(name))
    except (AttributeError, TypeError):
        return None


def _round(v: Any) -> Any:
    if isinstance(v, list):
        return [_round(x) for x in v]
    return round(float(min(v, 1e9)), 3)


__all__ = ["ActuatorCheck", "ActuatorCheckConfig"]
