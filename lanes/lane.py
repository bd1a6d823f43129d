"""The controller lane: Npt governor, min/max limiter selection, source selection, tracking.

One class, two instances: lane A reads hardware channel 1, lane B channel 2
(``bus.signals.LANE_CHANNEL``). ``Lane.step(LaneInputs) -> LaneOutputs`` has no I/O and no
clock: time comes from the frames, dt from the frame times (or the configured frame rate).

Control law (``docs/control.md`` has the block diagram in words and the numbers):

* every loop is a PI in velocity form sharing one state, the last command ``u``:
  ``c_j = u + kp_j (e_j - e_j_prev) + ki_j dt e_j``. This is a positional PI whose integrator
  is back-calculated every frame to ``u - kp_j e_j`` (full tracking): no loop winds up while
  another is in charge, and taking control back is bumpless;
* loops: speed governor on Npt (isochronous, droop optional), Ngg max, CDP (P3) max, exhaust
  temperature max; limiter loops compete only within a band of their limit, so a limiter far
  from its limit never slows the governor down;
* schedules: acceleration and deceleration Wf/(P3 sqrt(theta)) versus corrected speed
  Ngg/sqrt(theta), theta = T0/288.15 K, built from the steady operating line with margins;
* selection: ``u = min(gov, ngg_max, p3_max, texh_max, accel, surge_margin)``, then
  ``max(u, decel)`` (the decel schedule, which prevents flame-out, overrides the max
  limiters), then the absolute ``wf_min``/``wf_max`` clamps. ``LaneCommand.limiter`` names
  the winner;
* inputs: per signal the assignment's source (own channel, other channel, virtual), falling
  down own -> other -> virtual from there, then holding the last good value; readings are
  accepted only finite and inside the transducer range. The loops see them through a
  two-stage low-pass filter (probe noise would otherwise go straight into the fuel through
  the proportional terms); a held reading never drives an integrator.

A lane whose command is not the one the plant applies (``Actuator.lane`` names another lane,
or none) tracks the applied demand ``Actuator.wf_demand``: its state ``u`` is reset to it
every frame (the integrators back-calculated), so its law continues from what the plant
applies. Its command is that law's, limited to one frame of ``transfer_rate_per_s`` from the
applied demand: a switch at any moment steps the fuel by at most that ramp. After the switch
the new lane's loops act at their normal rate, from the applied demand (a faulty lane's
excursion included); only what its law moved beyond the ramp in the switching frame is kept
as an offset, taken out at the ramp rate.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from operator import attrgetter
from typing import Any

import msgspec
from msgspec import Struct

from bus.corrected import T_STD_K
from bus.messages import (
    Actuator,
    Assignment,
    Event,
    LaneCommand,
    LaneStatus,
    SensorFrame,
    SignalFallbacks,
    SignalSources,
    VirtualEstimate,
)
from bus.signals import HEALTH_PARAMS, LANE_CHANNEL, LANES, MODES, SIGNAL_SPECS, SIGNALS, SOURCES
from bus.supervision import SupervisorWatch
from lanes.config import LaneConfig, LaneSettings
from lanes.schedule import Table

CONTROL_SIGNALS = ("npt", "ngg", "p3", "texh")
"""Signals the control law uses; each is selected per the assignment with fallback."""

LIMIT_LOOPS = ("ngg_max", "p3_max", "texh_max")
"""Max-limiter loops, on CONTROL_SIGNALS[1:] in this order."""

LIMITERS = ("speed", "ngg_max", "p3_max", "texh_max", "accel", "surge_margin", "decel",
            "wf_min", "wf_max", "hold")
"""Values of ``LaneCommand.limiter``: the loop in charge ("hold" = no valid speed reading,
holding the last command). A standby lane names the loop its own law selects."""

_SRC_INDEX = {"own": 0, "other": 1, "virtual": 2}
_ROW = (*CONTROL_SIGNALS, "t0")
_T0_POS = len(CONTROL_SIGNALS)
_read_struct = attrgetter(*_ROW)


def _read_row(values: Any) -> tuple[Any, ...]:
    """The readings of ``_ROW`` in one source's values (UNSET or None where absent): one
    call for a per-signal struct; () when the values cannot be read (every reading fails)."""
    try:
        return _read_struct(values)  # type: ignore[no-any-return]
    except AttributeError:  # a plain map, or a struct without some of the fields
        pass
    try:
        return tuple(values.get(s) for s in _ROW)
    except (AttributeError, TypeError, ValueError):
        return ()


_T0_RANGE = (180.0, 340.0)  # K, plausible ambient for the correction; else hold
_WF_TRACK_MAX = SIGNAL_SPECS["wf"].range_max


class LaneInputs(Struct, frozen=True):
    """One frame's inputs (a struct: one is built every frame)."""

    own: SensorFrame
    other: SensorFrame | None = None
    virtual: VirtualEstimate | None = None
    assignment: Assignment | None = None
    actuator: Actuator | None = None
    alive: dict[str, bool] | None = None
    """Liveliness of the other nodes over zenoh (realtime); None in process and lockstep."""


class LaneOutputs(Struct, frozen=True):
    command: LaneCommand
    status: LaneStatus
    events: list[Event] = msgspec.field(default_factory=list)  # supervisor_lost / _back


class _Params:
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
    return _Params(cfg, getattr(cfg, mode)).acc.scaled(1e6)


def decel_schedule(cfg: LaneConfig, mode: str = "normal") -> Callable[[float], float]:
    """Deceleration schedule Wf/P3 [kg/s per MPa] versus corrected Ngg [rpm] of a set, at ISO
    (elsewhere :func:`decel_floor`: its blow-out floor does not scale like the rest)."""
    floor = decel_floor(cfg, mode)
    return lambda ngc: floor(ngc, 1e6, T_STD_K)


def decel_floor(cfg: LaneConfig, mode: str = "normal") -> Callable[[float, float, float], float]:
    """The deceleration schedule of a set as the lane applies it: ``floor(ngg_rpm, p3_pa,
    t0_k)`` -> the fuel floor [kg/s] (``_Params.decel``)."""
    p = _Params(cfg, getattr(cfg, mode))

    def floor(ngg_rpm: float, p3_pa: float, t0_k: float) -> float:
        root_theta = math.sqrt(t0_k / T_STD_K)
        return p.decel(ngg_rpm / root_theta, root_theta) * p3_pa

    return floor


class Lane:
    """One controller lane. ``Lane("A", LaneConfig())`` reads channel 1."""

    def __init__(self, name: str, config: LaneConfig | None = None) -> None:
        if name not in LANES:
            raise ValueError(f"lane name must be one of {LANES}, got {name!r}")
        self.name = name
        self.channel = LANE_CHANNEL[name]
        self.config = cfg = config if config is not None else LaneConfig()
        self._src = f"lane_{name}"
        self._params = {m: _Params(cfg, getattr(cfg, m)) for m in MODES}
        self._dt_nom = 1.0 / cfg.frame_rate_hz
        # Frame times decide dt; a gap (late or lost frames) integrates at most this much.
        self._dt_max = max(5.0 * self._dt_nom, 0.1)
        self._npt_ref = cfg.npt_ref_rpm
        self._npt_inv = 1.0 / cfg.npt_rated_rpm
        self._droop = cfg.droop
        self._taus = (cfg.npt_filter_s, cfg.ngg_filter_s, cfg.p3_filter_s, cfg.texh_filter_s)
        self._coefs: dict[float, tuple[float, ...]] = {}  # filter coefficients per dt
        self._wf_nl = cfg.wf_no_load_kgps
        self._wf_span_inv = 1.0 / (cfg.wf_full_load_kgps - cfg.wf_no_load_kgps)
        self._wf_min, self._wf_max = cfg.wf_min_kgps, cfg.wf_max_kgps
        self._transfer_rate = cfg.transfer_rate_per_s * cfg.wf_full_load_kgps
        self._offset = 0.0  # published command minus the law's, during a take-over
        self._accel_on = cfg.surge_protection
        # Surge-margin ceiling on the accel schedule, kg/s per Pa (one for both sets).
        self._surge = Table(cfg.op_line_ngc_rpm, [v * 1e-6 for v in cfg.surge_wf_p3])
        sh = cfg.surge_health
        self._surge_t0 = Table(sh.t0_k, tuple(range(len(sh.t0_k)))) if len(sh.t0_k) > 1 \
            else None  # T0 -> fractional row index
        self._surge_n_t0 = len(sh.t0_k)
        self._surge_sens = tuple(
            (name, tuple(Table(cfg.op_line_ngc_rpm, row) for row in getattr(sh, name)))
            for name in HEALTH_PARAMS if any(any(row) for row in getattr(sh, name)))
        self._surge_floor = sh.floor
        self._surge_health_on = sh.enabled
        self._health: Any = None  # the virtual sensor's estimated health, when fresh
        self._blend_rate = 1.0 / cfg.mode_blend_s if cfg.mode_blend_s > 0.0 else math.inf
        self._max_other_age = cfg.max_other_age_frames
        self._max_virtual_age = cfg.max_virtual_age_frames
        # Assignment state.
        self._assignment: Any = None
        self._mine: Any = None  # the sources of this lane in the latest assignment taken
        self._epoch = 0
        self._assign_version = 0
        self._active = cfg.default_active
        self._mode = "normal"
        self._assigned: dict[str, str] = dict.fromkeys(SIGNALS, "own")
        self._plan: tuple[tuple[int, str, float, float, tuple[int, ...]], ...] = ()
        self._set_chains()
        self.rejected_assignments = 0
        self.watch = SupervisorWatch(self._src, cfg.frame_rate_hz, cfg.supervisor_deadline_frames)
        # Control state.
        self._p = self._params["normal"]
        self._blend_from: _Params | None = None
        self._blend_w = 1.0
        self._u: float | None = None
        self._e_gov = 0.0
        self._e_lim = [0.0] * len(LIMIT_LOOPS)  # previous error of each max-limiter loop
        self._on_lim = [False] * len(LIMIT_LOOPS)  # loop competing in the previous frame
        self._own_limiter = "speed"
        self._good: list[float | None] = [None] * len(CONTROL_SIGNALS)
        self._good_src: list[str] = ["own"] * len(CONTROL_SIGNALS)
        self._t0_good = T_STD_K
        self._t_prev: float | None = None
        self._k = -1
        self._heartbeat = 0
        self._used: tuple[tuple[str, ...], int] = ((), -1)
        self._npt_was_held = False
        self._filt: list[float | None] = [None] * len(CONTROL_SIGNALS)
        self._stage: list[float] = [0.0] * len(CONTROL_SIGNALS)
        self._was_held = [False] * len(CONTROL_SIGNALS)
        self._sources = SignalSources()
        self._fallbacks = SignalFallbacks()
        self.rejected_readings = 0
        self.transfer_frames = 0  # frames whose command differed from the law's (ramp)

    # -- assignment ---------------------------------------------------------------------------

    def _set_chains(self) -> None:
        # Fallback goes down own -> other -> virtual from the assigned source, then hold: the
        # supervisor moved a signal down the chain because the earlier sources are bad.
        self._plan = tuple(
            (i, s, SIGNAL_SPECS[s].range_min, SIGNAL_SPECS[s].range_max,
             tuple(range(_SRC_INDEX[self._assigned[s]], 3)))
            for i, s in enumerate(CONTROL_SIGNALS)
        )

    def _take_assignment(self, a: Assignment) -> None:
        """Follow a newer assignment; its shape was checked when it was decoded."""
        self._assignment = a
        if a.epoch < self._epoch:
            self.rejected_assignments += 1
            return
        self._active = a.active_lane
        if a.mode != self._mode:
            self._switch_mode(a.mode)
        mine = a.sources.get(self.name)
        # The supervisor sends the same (immutable) sources while they hold: nothing new.
        if mine is not None and mine is not self._mine:
            self._mine = mine
            changed = False
            for s in SIGNALS:
                src = mine.get(s, "own")
                if src != self._assigned[s]:
                    self._assigned[s] = src
                    changed = True
            if changed:  # the chains and the published sources follow from them alone
                self._set_chains()
                self._assign_version += 1
        self._epoch = a.epoch

    def _switch_mode(self, mode: str) -> None:
        old = self._p
        new = self._params[mode]
        self._mode = mode
        self._p = new
        if self._blend_from is new:
            # Back before the blend finished: the same line between the two sets, walked
            # back from where it is (no step).
            self._blend_from, self._blend_w = old, 1.0 - self._blend_w
        else:
            self._blend_from, self._blend_w = old, 0.0
        # Re-express the limiter loops' previous errors against the new limits, so a lower
        # limit acts through the integral term only: no proportional kick.
        for j, (inv, _, _, _) in enumerate(new.limits):
            x = self._filt[j + 1]
            if x is not None:
                self._e_lim[j] = 1.0 - x * inv

    # -- one frame ----------------------------------------------------------------------------

    def step(self, inputs: LaneInputs) -> LaneOutputs:
        """One frame: time, supervisor watch, inputs, the law, the transfer ramp, the status."""
        a = inputs.assignment
        if a is not None and a is not self._assignment:
            self._take_assignment(a)
        k, t, t_wall, own_vals, dt = self._frame_time(inputs.own)
        events = self._watch_supervisor(k, a, inputs.alive, t_wall)
        tables = (own_vals, *self._cross_lane_sources(k, inputs.other, inputs.virtual))
        rows: list[tuple[Any, ...] | None] = [None, None, None]  # each source read once
        used = self._select_inputs(tables, rows, dt)
        t0 = self._ambient_t0(tables, rows)
        track, controlling = self._tracking(inputs.actuator)
        first = self._u is None
        u = self._law_state(track, controlling, own_vals)
        cmd, limiter = self._governor(u, first, dt)
        cmd, limiter = self._limiter_loops(u, cmd, limiter, dt)
        cmd, limiter = self._schedules(cmd, limiter, t0, dt)
        cmd, limiter = self._clamp(u, cmd, limiter)
        out = self._transfer(u, cmd, track, controlling, dt)
        command, status = self._publish(k, t, t_wall, used, out, limiter)
        return LaneOutputs(command, status, events)

    def _frame_time(self, own: Any) -> tuple[int, float, float, Any, float]:
        """Frame index, time, wall stamp and values of the own frame, and dt from the frame
        times: a repeated frame integrates nothing, a gap at most ``_dt_max``."""
        try:
            k, t, t_wall = own.k, own.t, own.t_wall
            own_vals = own.values
        except AttributeError:
            k, t, t_wall, own_vals = self._k + 1, math.nan, 0.0, None
        if t != t:  # NaN: continue the lane's own time line
            t = (self._t_prev if self._t_prev is not None else 0.0) + self._dt_nom
        t_prev = self._t_prev
        dt = self._dt_nom
        if t_prev is not None:
            d = t - t_prev
            if 0.0 < d <= self._dt_max:
                dt = d
            elif d > self._dt_max:
                dt = self._dt_max
            elif d == 0.0:
                dt = 0.0  # the same frame again: no integration
        self._t_prev = t
        self._k = k
        return k, t, t_wall, own_vals, dt

    def _watch_supervisor(self, k: int, a: Assignment | None, alive: dict[str, bool] | None,
                          t_wall: float) -> list[Event]:
        """Supervisor lost: hold its last assignment, on the conservative settings; its next
        assignment (taken at the top of the frame) sets the mode again."""
        events = self.watch.step(k, a if a is not None else self._assignment, alive, t_wall)
        if self.watch.lost and self._mode != "conservative":
            self._switch_mode("conservative")
        return events

    def _cross_lane_sources(self, k: int, o: SensorFrame | None,
                            v: VirtualEstimate | None) -> tuple[Any, Any]:
        """The other channel (cross-lane link) and the virtual estimate, when fresh enough."""
        other_vals = virt_vals = None
        if o is not None:
            try:
                if 0 <= k - o.k <= self._max_other_age:
                    other_vals = o.values
            except (AttributeError, TypeError):
                pass
        if v is not None:
            try:
                if 0 <= k - v.k <= self._max_virtual_age:
                    virt_vals = v.values
            except (AttributeError, TypeError):
                pass
        self._health = None if virt_vals is None else getattr(v, "health", None)
        return other_vals, virt_vals

    def _filter_coefficients(self, dt: float) -> tuple[float, ...]:
        """Each filter stage's gain for this dt. Frame times k / rate give a few distinct
        differences (last bits): their coefficients are kept, not formed again each frame."""
        coef = self._coefs.get(dt)
        if coef is None:
            if len(self._coefs) >= 64:
                self._coefs.clear()
            coef = self._coefs[dt] = tuple(
                dt / (0.5 * tau + dt) if tau > 0.0 and dt > 0.0 else
                (1.0 if tau <= 0.0 else 0.0) for tau in self._taus)
        return coef

    def _select_inputs(self, tables: tuple[Any, Any, Any], rows: list[tuple[Any, ...] | None],
                       dt: float) -> list[str]:
        """Per-signal selection with fallback; validated readings only. Returns the source
        used per control signal ("hold" when none is valid).

        Each selected reading goes through a filter for the loops: two cascaded first-order
        stages of tau/2, about the lag of one stage of tau but half the noise on
        frame-to-frame increments, which keeps probe noise out of the proportional terms (out
        of the fuel, out of the lane-to-lane bump). A filter restarts on the first reading
        after a hold."""
        good = self._good
        good_src = self._good_src
        filt = self._filt
        stage = self._stage
        held = self._was_held  # updated in place: previous frame's on entry, this frame's after
        coef = self._filter_coefficients(dt)
        used: list[str] = []
        for i, _, lo, hi, chain in self._plan:
            for idx in chain:
                vals = tables[idx]
                if vals is None:
                    continue
                row = rows[idx]
                if row is None:
                    row = rows[idx] = _read_row(vals)
                try:
                    x = row[i]  # UNSET (absent) fails the comparison, as anything not a number
                    if x is not None and lo <= x <= hi:
                        break
                except (TypeError, ValueError, IndexError):
                    pass
                self.rejected_readings += 1
            else:
                used.append("hold")
                held[i] = True
                continue
            x = float(x)
            src = SOURCES[idx]
            good[i] = x
            good_src[i] = src
            used.append(src)
            f = filt[i]
            c = coef[i]
            if f is None or held[i] or c >= 1.0:
                filt[i] = stage[i] = x
            else:
                m = stage[i] + (x - stage[i]) * c
                stage[i] = m
                filt[i] = f + (m - f) * c
            held[i] = False
        return used

    def _ambient_t0(self, tables: tuple[Any, Any, Any],
                    rows: list[tuple[Any, ...] | None]) -> float:
        """Ambient temperature for the corrections: own channel, else the other, else the
        last plausible one."""
        t0 = None
        for idx in (0, 1):
            vals = tables[idx]
            if vals is not None:
                row = rows[idx]
                if row is None:
                    row = rows[idx] = _read_row(vals)
                try:
                    x = row[_T0_POS]
                    if x is not None and _T0_RANGE[0] <= x <= _T0_RANGE[1]:
                        t0 = float(x)
                        break
                except (TypeError, ValueError, IndexError):
                    pass
        if t0 is None:
            return self._t0_good
        self._t0_good = t0
        return t0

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

    def _publish(self, k: int, t: float, t_wall: float, used: list[str], out: float,
                 limiter: str) -> tuple[LaneCommand, LaneStatus]:
        """The command and the heartbeat status; the sources in use are published as structs
        made once per change (not by every status message)."""
        self._heartbeat += 1
        key = (tuple(used), self._assign_version)
        if key != self._used:
            self._used = key
            used_t = key[0]
            srcs = dict(self._assigned)
            fb: dict[str, str] = {}
            for i, s in enumerate(CONTROL_SIGNALS):
                srcs[s] = self._good_src[i] if used_t[i] == "hold" else used_t[i]
                if used_t[i] != self._assigned[s]:
                    fb[s] = used_t[i]
            self._sources, self._fallbacks = SignalSources(**srcs), SignalFallbacks(**fb)
        role = "active" if self._active == self.name else "standby"
        src = self._src
        command = LaneCommand(
            k=k, t=t, src=src, t_wall=t_wall, lane=self.name, wf_demand=out, mode=self._mode,
            role=role, epoch=self._epoch, limiter=limiter,
        )
        status = LaneStatus(
            k=k, t=t, src=src, t_wall=t_wall, lane=self.name, role=role, mode=self._mode,
            epoch=self._epoch, sources=self._sources, heartbeat=self._heartbeat,
            limiter=limiter, fallbacks=self._fallbacks,
        )
        return command, status
