"""The supervisor node: diagnosis, lane health and the assignment (seed 1 "Dual lane control").

``Supervisor(config, thresholds).step(SupervisorInputs) -> SupervisorOutputs`` once per frame,
after the lanes and the virtual sensor (docs/architecture.md "One frame"). No I/O, no clock.

Decisions, published in :class:`bus.messages.Assignment` with an epoch that rises whenever the
active lane, the mode, a signal source or a tuner channel set changes (kappa varies
continuously and does not bump the epoch):

- active lane: a lane fault (stopped, hung, invalid command) or a hard fault in the active
  lane's channel moves control to the other lane if that lane has no lane fault and no hard
  fault in its own channel;
- per-signal source per lane: own channel unless it is hard, then the other channel unless
  that is hard too, then the virtual value;
- mode: conservative while a soft fault is latched, while the virtual estimate is missing
  (cross-check only), while a cross-check disagreement cannot be isolated, or (configurable)
  while the active lane controls on a virtual value;
- tuner: per signal the usable channels (not hard; the clean ones when there are any) and the
  correction factor kappa (seed 1 eq. 28) from their filtered analytical residuals.

Besides, the coefficient monitor (seed 2, ``supervisor/coefficients/online.py``): steady-state
models of p3, texh, wf and ngg against ``pe`` and ``t0``, fed each frame with the usable
channels' mean and adapted at steady points; its summary goes in
``Diagnosis.extra["coefficients"]`` and a change of its combined call is an event
``coefficient_call``.
"""

from __future__ import annotations

import math
from typing import Any

from bus.messages import (
    RESIDUAL_MAX,
    Assignment,
    Diagnosis,
    Event,
    SignalChannels,
    SignalKappa,
    SignalSources,
    SignalStates,
    VirtualEstimate,
)
from bus.signals import LANES, SIGNALS
from supervisor.actuator import ActuatorCheck
from supervisor.coefficients.online import OnlineCoefficients
from supervisor.component import FIT_SIGNALS, ComponentTest
from supervisor.config import SupervisorConfig, Thresholds
from supervisor.decisions import Decisions
from supervisor.engine_faults import EngineFaults
from supervisor.frame import SupervisorInputs, SupervisorOutputs, readings
from supervisor.lane_health import LaneHealth, LaneWatch
from supervisor.logic import SignalDiagnoser
from supervisor.plausibility import Plausibility
from supervisor.resets import ResetDesk
from supervisor.residuals import lowpass_alpha
from supervisor.rig_timing import RigTimingWatch, hold_diagnosers, hold_lanes, release_lanes

SRC = "supervisor"

__all__ = ["Supervisor", "SupervisorInputs", "SupervisorOutputs", "make_supervisor"]


_NO_READINGS = (None,) * len(SIGNALS)


class Supervisor(Plausibility, EngineFaults, LaneHealth, ResetDesk, Decisions):
    """Residuals, isolation, lane health and the assignment; see the module docstring."""

    def __init__(self, config: SupervisorConfig, thresholds: Thresholds) -> None:
        self.config = config
        self.thresholds = thresholds
        self.diag = {s: SignalDiagnoser(s, thresholds.signals[s], config) for s in SIGNALS}
        self.kappa: dict[str, float] = {}  # the correction factors last published
        self.lanes = {lane: LaneWatch() for lane in LANES}
        self.k = -1
        self.first_k = -1  # first frame stepped (a restarted supervisor's is not 0)
        self.epoch = 0
        self.epoch_history: list[tuple[int, int]] = []  # (frame issued, epoch)
        # (step issued, epoch): the epoch grace counts frames this supervisor stepped, so
        # frames it never saw (a hang, a skip to the newest) do not outdate the lanes' epoch
        self._epoch_steps: list[tuple[int, int]] = []
        self.steps = 0  # frames stepped
        self.active_lane = config.initial_lane
        self.mode = "normal"
        self.sources: dict[str, dict[str, str]] = {
            lane: dict.fromkeys(SIGNALS, "own") for lane in LANES}
        self.channels: dict[str, tuple[int, ...]] = dict.fromkeys(SIGNALS, (1, 2))
        self.virtual_ok = False
        self.virtual_seen = False
        self.virtual_ready_k: int | None = None  # frame the estimate last became usable
        self.settle_frames = round(thresholds.settle_s * config.frame_rate_hz)
        self.no_healthy_lane_reported = False
        self.model_disagreement: list[str] = []  # signals reported in the latest episode
        self.outside: dict[str, float] = {}  # envelope readings outside their range (value)
        self._env_alpha = lowpass_alpha(config.envelope_filter_s, 1.0 / config.frame_rate_hz)
        self._env_y: dict[str, float] = {}
        self.coef: OnlineCoefficients | None = None
        self.coef_status: dict[str, Any] = {}
        # This frame's readings per channel, in SIGNALS order (NaN: none), for the monitor.
        self._z: tuple[tuple[float | None, ...] | None, tuple[float | None, ...] | None] = (
            None, None)
        # The assignment's per-signal structs, kept while the maps they were made of hold.
        self._sources_msg: dict[str, tuple[dict[str, str], SignalSources]] = {}
        self._channels_msg: tuple[dict[str, tuple[int, ...]], SignalChannels] | None = None
        # Likewise the diagnosis's states, the lanes' faults, the monitor's summary and kappa.
        self._states_msg: tuple[list[list[str]], SignalStates] | None = None
        self._lane_fault_msg: tuple[list[str], dict[str, str]] | None = None
        self._coef_msg: dict[str, Any] | None = None
        self._kappa_msg: tuple[dict[str, float], SignalKappa] | None = None
        self._fed_index: tuple[int, ...] = ()  # per monitored signal its index in SIGNALS
        # frames the host made late ([supervisor.rig_timing])
        self.rig_timing = RigTimingWatch(config.frame_rate_hz, config.rig_timing)
        self._start_coefficients()
        # The component-fault test (supervisor/component/), and this frame's mean residual
        # of both channels per fit signal (None: not two agreeing readings and a model value).
        self.component: ComponentTest | None = None
        if config.component.enabled:
            th = thresholds.signals
            self.component = ComponentTest(
                [th[s].sigma_a for s in FIT_SIGNALS], [th[s].tau_min for s in FIT_SIGNALS],
                config.frame_rate_hz, config.component)
        self._fit_index = tuple(SIGNALS.index(s) for s in FIT_SIGNALS)
        self._e_mean: list[float | None] = [None] * len(FIT_SIGNALS)
        # The last frame's (virtual, live channels' mean) per fit signal, and the latest
        # frame the model stepped (Supervisor._model_stepped).
        self._step_ref: tuple[int, list[tuple[float, float] | None]] | None = None
        self._k_model_step = -(10 ** 9)
        self._step_hold = round(config.model_step_hold_s * config.frame_rate_hz)
        # Signals whose engine is beyond the transducer's span: [event kind, extreme value,
        # frames back inside] (Supervisor._beyond_range).
        self._beyond: dict[str, list[Any]] = {}
        self.actuator = ActuatorCheck(config.frame_rate_hz)  # supervisor/actuator.py

    def stats(self) -> dict[str, int]:
        """Counts for the node's report: the frames the host made late (rig_timing)."""
        return self.rig_timing.stats()

    # -- helpers -------------------------------------------------------------------------
    def _event(self, kind: str, t_wall: float, **detail: Any) -> Event:
        return Event(k=self.k, t=self.k / self.config.frame_rate_hz, src=SRC, t_wall=t_wall,
                     kind=kind, detail=detail)

    def _epoch_at(self, step: int) -> int:
        """Epoch in force after the supervisor's step number ``step`` (0 before any)."""
        e = 0
        for s_issued, epoch in self._epoch_steps:
            if s_issued > step:
                break
            e = epoch
        return e

    def _frame_index(self, inputs: SupervisorInputs) -> tuple[int, float]:
        k, wall = self.k + 1, None  # the newest of the frames, at least the next one
        for f in inputs.sensors:
            if f is not None:
                k = max(k, f.k)
                wall = f.t_wall if wall is None else max(wall, f.t_wall)
        return k, 0.0 if wall is None else wall

    # -- restart -----------------------------------------------------------------------------
    def resume(self, retained: Assignment) -> None:
        """Start from the rig's retained assignment (a restart into a running rig): its
        active lane, mode, sources and channels, and its epoch, so that the first decision
        goes out with an epoch above it (the lanes and the plant refuse lower ones)."""
        if self.first_k >= 0:
            return  # only before the first step
        self.epoch = max(self.epoch, retained.epoch)
        if retained.active_lane in LANES:
            self.active_lane = retained.active_lane
        self.mode = retained.mode
        for lane in LANES:
            mine = retained.sources.get(lane, {})
            self.sources[lane].update({s: v for s, v in mine.items() if s in SIGNALS})
        self.channels.update({s: tuple(c) for s, c in retained.channels.items() if s in SIGNALS})

    def _epoch_seen(self, inputs: SupervisorInputs) -> int:
        """Newest epoch the rig acts on (actuator, lane commands and status): 0 at a start."""
        epochs = [getattr(inputs.actuator, "epoch", 0)]
        for msgs in (inputs.lane_commands, inputs.lane_status):
            epochs += [getattr(m, "epoch", 0) for m in msgs.values() if m is not None]
        return max((e for e in epochs if isinstance(e, int) and not isinstance(e, bool)),
                   default=0)

    # -- one frame -------------------------------------------------------------------------
    def step(self, inputs: SupervisorInputs) -> SupervisorOutputs:
        self.k, t_wall = self._frame_index(inputs)
        cfg = self.config
        events: list[Event] = []
        self.steps += 1
        if self.first_k < 0:
            self.first_k = self.k
            # Joined a running rig without its retained assignment: at least go above the
            # epoch it acts on.
            self.epoch = max(self.epoch, self._epoch_seen(inputs))
        if self.k == 0 or not self.epoch_history:
            events.append(self._event("supervisor_started", t_wall, thresholds={
                s: {"sigma": th.sigma, "sigma_a": th.sigma_a, "tau_min": th.tau_min,
                    "tau_max": th.tau_max, "cc_threshold": th.cc_threshold}
                for s, th in self.thresholds.signals.items()},
                critical_time_s=cfg.critical_time_s, frame_rate_hz=cfg.frame_rate_hz))
            events.append(self._event("coefficient_monitor", t_wall, **self.coef_status))

        # A frame the host made late is marked: nothing of it is confirmed or kept.
        events += self.rig_timing.step(self.k, t_wall, inputs.now_wall)
        marked = self.rig_timing.marked
        self._check_envelope(inputs.sensors, events, t_wall)
        virtual = (self._check_virtual(inputs.virtual, events, t_wall) if not marked
                   else inputs.virtual if self.virtual_ok else None)
        settling = self.virtual_ready_k is None or (
            self.k < self.virtual_ready_k + self.settle_frames)
        held = (hold_diagnosers(self.diag, (self.config, self.thresholds))
                if marked else None)
        disagreement = self.model_disagreement
        r_cc, r_a, r_a_filtered = self._diagnose(inputs, None if settling else virtual,
                                                 [] if marked else events, t_wall)
        if held is not None:
            self.diag, self.model_disagreement = held, disagreement
        else:  # a component test neither opens nor advances on a frame the host made late
            self._test_component(inputs, None if settling else virtual, events, t_wall)
        lanes_held = hold_lanes(self.lanes, self.k) if marked else None
        self._check_lanes(inputs, events, t_wall)
        if lanes_held is not None:
            release_lanes(self.lanes, self.k, lanes_held)
        if not marked:
            act = self.actuator
            found = act.step(self.k, inputs.sensors, inputs.actuator, self.active_lane,
                             act.lvdt_sources(), self._wf_channels())
            if act.flow_notice is not None:
                events.append(self._event("actuator_check", t_wall, **act.flow_notice))
            events += [self._event("actuator_fault", t_wall, **d) for d in found]
        answers = self._handle_requests(inputs.requests, events, t_wall)
        self._decide(events, t_wall, virtual is not None)
        self.kappa = kappa = self._kappa(virtual is not None)
        if self.coef is not None and not marked:
            self._feed_coefficients(inputs.sensors, events, t_wall)

        t = self.k / cfg.frame_rate_hz
        unresolved = [s for s, d in self.diag.items() if d.unresolved]
        diagnosis = Diagnosis(
            k=self.k, t=t, src=SRC, t_wall=t_wall, r_cc=r_cc, r_a=r_a,
            state=self._states_struct(),
            extra={
                "virtual": virtual is not None,
                "settling": settling,
                "r_a_filtered": r_a_filtered,
                "lane_fault": self._lane_faults(),
                "unresolved": unresolved,
                "model_disagreement": list(self.model_disagreement),
                "outside_envelope": sorted(self.outside),
                "coefficients": self._coefficients_copy(),
                "actuator": self.actuator.summary(),
            },
        )
        assignment = Assignment(
            k=self.k, t=t, src=SRC, t_wall=t_wall, epoch=self.epoch,
            active_lane=self.active_lane, mode=self.mode,
            sources={lane: self._sources_struct(lane, src) for lane, src in self.sources.items()},
            kappa=self._kappa_struct(kappa), channels=self._channels_struct(),
            reacquire=self.component is not None and self.component.phase == "reacquiring",
            lvdt=self.actuator.lvdt_sources(),
        )
        return SupervisorOutputs(diagnosis, assignment, events, answers)

    def _sources_struct(self, lane: str, sources: dict[str, str]) -> SignalSources:
        """``sources`` as the assignment's struct: the previous frame's (immutable) while
        the map is unchanged, which is most frames."""
        held = self._sources_msg.get(lane)
        if held is None or held[0] != sources:
            held = self._sources_msg[lane] = (dict(sources), SignalSources(**sources))
        return held[1]

    def _states_struct(self) -> SignalStates:
        """Every signal's channel states as the diagnosis's struct, kept while they hold."""
        states = [d.state for d in self.diag.values()]
        held = self._states_msg
        if held is None or held[0] != states:
            held = self._states_msg = ([list(st) for st in states], SignalStates(**{
                s: (st[0], st[1]) for s, st in zip(self.diag, states, strict=True)}))
        return held[1]

    def _lane_faults(self) -> dict[str, str]:
        """Each lane's fault for the diagnosis, the same map while they hold (nothing
        changes a published map)."""
        faults = [w.fault for w in self.lanes.values()]
        held = self._lane_fault_msg
        if held is None or held[0] != faults:
            held = self._lane_fault_msg = (faults, dict(zip(self.lanes, faults, strict=True)))
        return held[1]

    def _coefficients_copy(self) -> dict[str, Any]:
        """The monitor's summary for the diagnosis: a copy, since the monitor updates its
        counters in it in place and a published message keeps the values of its frame; the
        previous frame's copy while the summary equals it."""
        summary = self.coef_status if self.coef is None else self.coef.summary
        held = self._coef_msg
        if held is None or held != summary:
            held = self._coef_msg = dict(summary)
        return held

    def _kappa_struct(self, kappa: dict[str, float]) -> SignalKappa:
        """The factors as the assignment's struct, the previous one while they are equal."""
        held = self._kappa_msg
        if held is None or held[0] != kappa:
            held = self._kappa_msg = (kappa, SignalKappa(**kappa))
        return held[1]

    def _channels_struct(self) -> SignalChannels:
        """The tuner channels as the assignment's struct, kept like :meth:`_sources_struct`."""
        held = self._channels_msg
        if held is None or held[0] != self.channels:
            held = self._channels_msg = (dict(self.channels), SignalChannels(**self.channels))
        return held[1]

    # -- sensor diagnosis ------------------------------------------------------------------
    def _diagnose(self, inputs: SupervisorInputs, virtual: VirtualEstimate | None,
                  events: list[Event], t_wall: float
                  ) -> tuple[dict[str, float], dict[str, tuple[float, float]],
                             dict[str, tuple[float, float]]]:
        """Step every signal's diagnoser; its events; the published residuals (r_cc, r_a and
        the soft-filtered r_a per signal)."""
        frames = inputs.sensors
        f1 = frames[0] if len(frames) > 0 else None
        f2 = frames[1] if len(frames) > 1 else None
        self._z = z1s, z2s = (readings(None if f1 is None else f1.values, math.nan),
                              readings(None if f2 is None else f2.values, math.nan))
        zvs = readings(virtual.values if virtual is not None else None, None)
        r_cc: dict[str, float] = {}
        r_a: dict[str, tuple[float, float]] = {}
        r_f: dict[str, tuple[float, float]] = {}
        disagreeing: list[str] = []
        # The model disagrees with more than one signal on both (agreeing) channels: that is
        # the model's error (an unsettled or rolled-back estimate, an operating point it does
        # not know), and no signal is declared common-mode on it (previous frame's patterns).
        diag = self.diag
        model_wide = sum([d.common_pattern for d in diag.values()]) >= 2
        unproven = model_wide or bool(self.outside) or self._model_stepped(z1s, z2s, zvs)
        # Signals with a channel soft or hard, or out of the tuner (previous frame): the
        # others' common-mode indications need an abrupt departure of their readings.
        kappa = self.kappa
        degraded = [s for s, d in diag.items()
                    if d.state[0] != "ok" or d.state[1] != "ok" or kappa.get(s, 1.0) < 1.0]
        ct = self.component
        hold = ct is not None and ct.phase != "idle"
        anchored = ct is not None and ct.phase == "reacquiring"
        for s, d, z1, z2, zv in zip(diag, diag.values(), z1s or _NO_READINGS,
                                    z2s or _NO_READINGS, zvs or _NO_READINGS, strict=True):
            st = d.step((z1, z2), zv, unproven,
                        bool(degraded) and (len(degraded) > 1 or s not in degraded),
                        hold, anchored)
            # As _pub publishes them; the inline test passes what it returns unchanged.
            x = st.r_cc
            r_cc[s] = x if 0.0 <= x <= RESIDUAL_MAX else _pub(x)
            x, y = st.r_a
            r_a[s] = (x if 0.0 <= x <= RESIDUAL_MAX else _pub(x),
                      y if 0.0 <= y <= RESIDUAL_MAX else _pub(y))
            x, y = st.r_a_soft
            r_f[s] = (x if 0.0 <= x <= RESIDUAL_MAX else _pub(x),
                      y if 0.0 <= y <= RESIDUAL_MAX else _pub(y))
            if st.confirmed:
                events.append(self._event("fault_confirmed", t_wall, signal=s,
                                          by=st.confirmed_by, r_cc=_pub(st.r_cc),
                                          r_a=[_pub(st.r_a[0]), _pub(st.r_a[1])]))
            for iso in st.isolated:
                events.append(self._event("fault_isolated", t_wall, signal=s,
                                          channel=iso.channel, state=iso.state,
                                          reason=iso.reason, r=_pub(iso.r_a)))
            if st.unresolved:
                note = ("the analytical residuals do not place it: conservative mode"
                        if zv is not None else "no virtual value: channel not isolated")
                events.append(self._event("crosscheck_unresolved", t_wall, signal=s,
                                          r_cc=_pub(st.r_cc), note=note))
            if d.common_pattern and (model_wide or d.model_disagreement):
                disagreeing.append(s)
            if d.beyond_range or s in self._beyond:
                self._beyond_range(s, d, z1, z2, zv, events, t_wall)
        disagreeing.sort()
        if disagreeing and any(s not in self.model_disagreement for s in disagreeing):
            events.append(self._event(
                "model_disagreement", t_wall, signals=disagreeing,
                reason=("several signals at once: the model, not the sensors"
                        if len(disagreeing) >= 2 else
                        "channels agree; a protected signal is not overruled by the model")))
        self.model_disagreement = disagreeing
        return r_cc, r_a, r_f

def _pub(x: float) -> float:
    """A residual as published: the codec wants finite, non-negative numbers (0 = not computed)."""
    if not math.isfinite(x):
        return 0.0
    return x if x <= RESIDUAL_MAX else RESIDUAL_MAX


def make_supervisor(table: dict[str, Any], path: str,
                    frame_rate_hz: float | None = None) -> Supervisor:
    """A Supervisor from a scenario's ``[supervisor]`` table.

    The table holds :class:`SupervisorConfig` fields plus an optional ``thresholds`` key: the
    thresholds file to load (default ``supervisor/thresholds.toml``, relative paths from the
    current directory). ``frame_rate_hz`` defaults to the scenario's.
    """
    from bus.errors import ConfigError
    from supervisor.config import DEFAULT_THRESHOLDS_PATH, load_supervisor_config, load_thresholds

    table = dict(table)
    th_path = table.pop("thresholds", str(DEFAULT_THRESHOLDS_PATH))
    if not isinstance(th_path, str):
        raise ConfigError(path, "supervisor.thresholds", "a file path (string)", th_path)
    if frame_rate_hz is not None:
        table.setdefault("frame_rate_hz", frame_rate_hz)
    config = load_supervisor_config(table, path)
    return Supervisor(config, load_thresholds(th_path))
