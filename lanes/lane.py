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

:class:`Lane` holds the frame's order and the lane's state; two of its roles live in modules
of their own, as mixins: reading the inputs (:mod:`lanes.inputs`) and the fuel law
(:mod:`lanes.law`).
"""

from __future__ import annotations

import math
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
from bus.signals import HEALTH_PARAMS, LANE_CHANNEL, LANES, MODES, SIGNAL_SPECS, SIGNALS
from bus.supervision import SupervisorWatch
from lanes.config import LaneConfig
from lanes.inputs import CONTROL_SIGNALS, InputSelection
from lanes.law import LIMIT_LOOPS, FuelLaw, LawParams
from lanes.schedule import Table

_SRC_INDEX = {"own": 0, "other": 1, "virtual": 2}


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


class Lane(InputSelection, FuelLaw):
    """One controller lane. ``Lane("A", LaneConfig())`` reads channel 1."""

    def __init__(self, name: str, config: LaneConfig | None = None) -> None:
        if name not in LANES:
            raise ValueError(f"lane name must be one of {LANES}, got {name!r}")
        self.name = name
        self.channel = LANE_CHANNEL[name]
        self.config = cfg = config if config is not None else LaneConfig()
        self._src = f"lane_{name}"
        self._params = {m: LawParams(cfg, getattr(cfg, m)) for m in MODES}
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
        self._blend_from: LawParams | None = None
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
