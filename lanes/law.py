"""The lane's fuel law (docs/control.md): the Npt governor and the max-limiter loops as PIs
in velocity form sharing one state, the acceleration and deceleration schedules in corrected
quantities, the min/max selection and clamps, and the bumpless transfer of a lane that tracks
the applied demand. The settings in absolute units (``LawParams``) and the schedules a set gives
(:func:`accel_schedule`, :func:`decel_schedule`, :func:`decel_floor`) are here too. Steps of
:class:`lanes.lane.Lane`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from bus.corrected import T_STD_K
from bus.messages import Actuator
from bus.signals import SIGNAL_SPECS
from lanes.config import LaneConfig, LaneSettings
from lanes.schedule import Table

LIMIT_LOOPS = ("ngg_max", "p3_max", "texh_max")
"""Max-limiter loops, on CONTROL_SIGNALS[1:] in this order."""

LIMITERS = ("speed", "ngg_max", "p3_max", "texh_max", "accel", "surge_margin", "decel",
            "wf_min", "wf_max", "hold")
"""Values of ``LaneCommand.limiter``: the loop in charge ("hold" = no valid speed reading,
holding the last command). A standby lane names the loop its own law selects."""

_WF_TRACK_MAX = SIGNAL_SPECS["wf"].range_max


class LawParams:
    """One setting set turned into absolute units for the hot path."""

    __slots__ = ("acc", "dec", "gov_ki", "gov_kp", "lbo", "limits")

    def __init__(self, cfg: LaneConfig, s: LaneSettings) -> None:
        w = cfg.wf_full_load_kgps
        self.gov_kp, self.gov_ki = s.gov_kp * w, s.gov_ki * w
        # Max-limiter loops in LIMIT_LOOPS order: (1 / limit, band, kp, ki).
        self.limits = (
            (1.0 / s.ngg_max_rpm, s.ngg_band, s.ngg_kp * w, s.ngg_ki * w),
            (1.0 / s.p3_max_pa, s.p3_band, s.p3_kp * w, s.p3_ki * w),
            (1.0 / s.texh_max_k, s.texh_band, s.texh_kp * w, s.texh_ki * w),
        )
        # Schedules in kg/s per Pa so that limit = table(ngc) * p3 directly.
        x, y, lbo = cfg.op_line_ngc_rpm, cfg.op_line_wf_p3, cfg.lbo_wf_p3
        k_lbo = 1.0 + cfg.lbo_margin
        self.acc = Table(x, [v * (1.0 + s.accel_margin) * 1e-6 for v in y])
        self.dec = Table(x, [v * (1.0 - s.decel_margin) * 1e-6 for v in y])
        self.lbo = Table(x, [b * k_lbo * 1e-6 for b in lbo])

    def decel(self, ngc: float, root_theta: float) -> float:
        """Deceleration floor on Wf / P3 [kg/s per Pa] at corrected speed ``ngc``.

        The margin below the steady line is in corrected ratio units (times sqrt(theta),
        as the steady line itself). The blow-out floor is not: blow-out is a fixed fuel-air
        ratio, Wf = far_lbo W, and at a given corrected speed W / P3 goes as 1 / sqrt(theta)
        (W sqrt(theta) / delta and P3 / delta are fixed), so the ISO line is divided by
        sqrt(theta). In corrected units it is 1 / theta higher on a cold day: 20 % at 240 K,
        twice the margin kept above it, and cold-day load rejections blew the flame out.
        """
        return max(self.dec.at(ngc) * root_theta, self.lbo.at(ngc) / root_theta)


def accel_schedule(cfg: LaneConfig, mode: str = "normal") -> Table:
    """Acceleration schedule Wf/P3 [kg/s per MPa] versus corrected Ngg [rpm] of a set."""
    return LawParams(cfg, getattr(cfg, mode)).acc.scaled(1e6)


def decel_schedule(cfg: LaneConfig, mode: str = "normal") -> Callable[[float], float]:
    """Deceleration schedule Wf/P3 [kg/s per MPa] versus corrected Ngg [rpm] of a set, at ISO
    (elsewhere :func:`decel_floor`: its blow-out floor does not scale like the rest)."""
    floor = decel_floor(cfg, mode)
    return lambda ngc: floor(ngc, 1e6, T_STD_K)


def decel_floor(cfg: LaneConfig, mode: str = "normal") -> Callable[[float, float, float], float]:
    """The deceleration schedule of a set as the lane applies it: ``floor(ngg_rpm, p3_pa,
    t0_k)`` -> the fuel floor [kg/s] (``LawParams.decel``)."""
    p = LawParams(cfg, getattr(cfg, mode))

    def floor(ngg_rpm: float, p3_pa: float, t0_k: float) -> float:
        root_theta = math.sqrt(t0_k / T_STD_K)
        return p.decel(ngg_rpm / root_theta, root_theta) * p3_pa

    return floor


class FuelLaw:
    """The fuel law of :class:`lanes.lane.Lane` from its filtered inputs to the command (a mixin:
    the PI state ``u`` and the loops' errors are the lane's)."""

    def _tracking(self, act: Actuator | None) -> tuple[float | None, bool]:
        """The applied demand (None when unreadable) and whether the plant is applying this
        lane's command."""
        track: float | None = None
        controlling = True
        if act is not None:
            try:
                wd = act.wf_demand
                if 0.0 <= wd <= _WF_TRACK_MAX:
                    track = float(wd)
                controlling = act.lane == self.name
            except (AttributeError, TypeError):
                controlling = True
        return track, controlling

    def _law_state(self, track: float | None, controlling: bool, own_vals: Any) -> float:
        """The loops' shared state ``u`` for this frame."""
        u = self._u
        if not controlling and track is not None:
            # Back-calculation: the state of every loop is the applied demand, so this lane's
            # law continues from what the plant applies (bumpless take-over, even from a
            # faulty lane's excursion: the loops then bring the fuel back at their own rate).
            return min(max(track, self._wf_min), self._wf_max)
        if u is not None:
            return u
        # First frame: start from what the plant applies, else the fuel meter.
        u = track
        if u is None and own_vals is not None:
            try:
                x = own_vals.get("wf")
                if x is not None and 0.0 <= x <= _WF_TRACK_MAX:
                    u = float(x)
            except (AttributeError, TypeError, ValueError):
                pass
        if u is None:
            u = self._wf_min
        return min(max(u, self._wf_min), self._wf_max)

    def _governor(self, u: float, first: bool, dt: float) -> tuple[float, str]:
        """Speed governor on Npt; a held (unverifiable) speed holds the fuel: fail-fixed."""
        npt_h = self._was_held[0]
        npt = self._filt[0]
        p = self._p
        limiter = "speed"
        if npt is not None and not npt_h:
            restart = first or self._npt_was_held
            e = (self._npt_ref - npt) * self._npt_inv
            ep = e if restart else self._e_gov
            self._e_gov = e
            ei = e
            if self._droop:
                # Droop through the integral term only: fed through kp the command would
                # feed back on itself within the frame (unstable for kp * droop > ~1).
                ei -= self._droop * (u - self._wf_nl) * self._wf_span_inv
            cmd = u + p.gov_kp * (e - ep) + p.gov_ki * dt * ei
        else:
            cmd = u
            limiter = "hold"
        self._npt_was_held = npt_h
        return cmd, limiter

    def _limiter_loops(self, u: float, cmd: float, limiter: str,
                       dt: float) -> tuple[float, str]:
        """Max-limiter loops (velocity-form PI), the lowest wins.

        A loop competes within its band of the limit, and keeps competing while it is in
        charge, so it never drops out of the selection while the fuel rests on it (that would
        step the fuel to the next candidate). A loop that just started competing contributes
        no proportional step. On a held reading a loop near its limit only forbids more
        fuel."""
        prev = self._own_limiter
        filt, held = self._filt, self._was_held
        e_lim, on_lim = self._e_lim, self._on_lim
        for j, (inv, band, kp, ki) in enumerate(self._p.limits):
            x = filt[j + 1]
            if x is None:
                continue
            name = LIMIT_LOOPS[j]
            e = 1.0 - x * inv
            if e <= band or prev == name:
                if held[j + 1]:
                    c = u
                else:
                    c = u + ki * dt * e
                    if on_lim[j]:
                        c += kp * (e - e_lim[j])
                on_lim[j] = True
                if c < cmd:
                    cmd, limiter = c, name
            else:
                on_lim[j] = False
            e_lim[j] = e
        return cmd, limiter

    def _schedules(self, cmd: float, limiter: str, t0: float,
                   dt: float) -> tuple[float, str]:
        """Acceleration (and surge-margin) ceiling and deceleration floor, in corrected
        quantities: Wf / (delta sqrt(theta)) over P3 / delta = Wf / (P3 sqrt(theta)) versus
        Ngg / sqrt(theta), so the limit on Wf is table(Ngc) * sqrt(theta) * P3. A mode change
        blends the two sets' schedules over ``mode_blend_s``."""
        ngg_raw, p3_raw = self._good[1], self._good[2]
        if ngg_raw is None or p3_raw is None:
            return cmd, limiter
        p = self._p
        p3 = self._filt[2]
        root_theta = math.sqrt(t0 / T_STD_K)
        ngc = ngg_raw / root_theta
        acc = p.acc.at(ngc) * root_theta * p3  # filtered: lags a rising P3, errs low (safe)
        dec = p.decel(ngc, root_theta) * p3_raw  # unfiltered: a filtered fall errs high
        bf = self._blend_from
        if bf is not None:
            w = self._blend_w + self._blend_rate * dt
            if w >= 1.0:
                self._blend_from = None
                self._blend_w = 1.0
            else:
                self._blend_w = w
                acc = bf.acc.at(ngc) * root_theta * p3 * (1.0 - w) + acc * w
                dec = bf.decel(ngc, root_theta) * p3_raw * (1.0 - w) + dec * w
        if self._accel_on:
            # The ceiling that holds sm_min_pct; it lies above both sets' schedules on the
            # defaults, so it acts only on a schedule set beyond what the surge line allows.
            cap = self._surge.at(ngc) * root_theta * p3
            if cap * self._surge_floor < min(acc, cmd):  # else the wear cannot make it act
                cap *= self._wear_factor(ngc, t0)
            if cap < acc:
                if cap < cmd:
                    cmd, limiter = cap, "surge_margin"
            elif acc < cmd:
                cmd, limiter = acc, "accel"
        if dec > cmd:
            cmd, limiter = dec, "decel"
        return cmd, limiter

    def _wear_factor(self, ngc: float, t0: float) -> float:
        """The surge ceiling's factor for the estimated wear, exp(-sum_i s_i (1 - h_i)) in
        [floor, 1], s at this Ngc and T0; 1 without a fresh estimate
        (``LaneConfig.surge_health``)."""
        h = self._health
        if h is None or not self._surge_health_on:
            return 1.0
        i, w = 0, 0.0
        if self._surge_t0 is not None:  # between rows i and i + 1 of the T0 rows
            r = self._surge_t0.at(t0)
            i = min(int(r), self._surge_n_t0 - 2)
            w = r - i
        x = 0.0
        try:
            for name, rows in self._surge_sens:
                s = rows[i].at(ngc)
                if w:
                    s += w * (rows[i + 1].at(ngc) - s)
                x += s * (1.0 - float(h[name]))
        except (KeyError, TypeError, ValueError):
            return 1.0
        if not x > 0.0:  # better than new, or NaN: never above the new engine's ceiling
            return 1.0
        return max(self._surge_floor, math.exp(-x))

    def _clamp(self, u: float, cmd: float, limiter: str) -> tuple[float, str]:
        """The absolute clamps; the result is the law's new state."""
        if cmd < self._wf_min:
            cmd, limiter = self._wf_min, "wf_min"
        elif cmd > self._wf_max:
            cmd, limiter = self._wf_max, "wf_max"
        self._own_limiter = limiter
        if cmd != cmd:  # unreachable with validated inputs; never publish NaN
            cmd, limiter = u, "hold"
        self._u = cmd
        return cmd, limiter

    def _transfer(self, u: float, cmd: float, track: float | None, controlling: bool,
                  dt: float) -> float:
        """The published command: a standby offers its law's command limited to one frame's
        ramp from the applied demand, so a switch at any moment steps the fuel by at most that
        ramp (a fast transient, or a law far from a faulty lane's excursion, moves it by
        more). Once in charge, the part its law moved beyond the ramp is an offset that the
        ramp takes down frame by frame, while the law itself keeps its normal rate."""
        r = self._transfer_rate * dt
        out = cmd
        if not controlling and track is not None:
            out = min(max(cmd, u - r), u + r)
            self._offset = out - cmd
        elif controlling and self._offset != 0.0:
            d = self._offset
            d = d - r if d > r else (d + r if d < -r else 0.0)
            self._offset = d
            out = min(max(cmd + d, self._wf_min), self._wf_max)
        if out != cmd:
            self.transfer_frames += 1
        return out
