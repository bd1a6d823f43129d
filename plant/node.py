"""The plant node: engine, fuel valve, load, two sensor channels and fault injection.

``Plant(scenario).step(PlantInputs) -> PlantOutputs`` follows docs/architecture.md "One
frame". Frame 0 is the engine trimmed at the scenario's initial load and true health. Every
later frame k chooses the fuel demand from the frame-(k-1) lane commands and the latest
assignment -- the assigned lane's fresh, valid command, else the other lane's, else the last
good demand held (fail-fixed) for ``PlantConfig.hold_s``, else the safe minimum -- moves the
valve, advances the engine from t(k-1) to t(k) and samples both channels at t(k).

Two of its roles live in modules of their own, as mixins of :class:`Plant`: the faults and
loads it applies, scheduled or requested (:mod:`plant.injection`), and the protections it
watches itself with (:mod:`plant.protection`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import msgspec
from msgspec import Struct

from bus.codec import Invalid
from bus.errors import ConfigError
from bus.messages import (
    Actuator,
    Assignment,
    Event,
    FaultRequest,
    LaneCommand,
    LoadRequest,
    Measurements,
    SensorFrame,
    Truth,
)
from bus.requests import Answer
from bus.signals import SIGNALS
from bus.supervision import SupervisorWatch
from plant.actuator import ServoValve, feedback_channel
from plant.engine import Ambient, EngineCore, EngineModel, EngineParams, Health, TrimError
from plant.faults import (
    ComponentFault,
    Fault,
    SensorFault,
    health_at,
    resolve_sensor_fault,
    sensor_fault_effects,
)
from plant.injection import FaultInjection, safe_detail
from plant.protection import Protections
from plant.scenario import LoadChange, Scenario, ambient_at, load_at
from plant.sensors import MEASURED, SLOT, SensorBank

SRC = "plant"
if Measurements.__struct_fields__[:len(MEASURED)] != MEASURED:
    raise ImportError("plant.sensors.MEASURED must lead bus.messages.Measurements' fields")
HEALTH_LO, HEALTH_HI = 0.3, 1.5  # the engine model's accepted range of health multipliers
_LOAD_LAW = {"island_generator": 1.0, "mechanical_drive": 3.0, "grid": 0.0}
"""Exponent k of P_e = load_w (Npt / Npt_rated)^k per load kind."""


class PlantInputs(Struct, frozen=True, kw_only=True):
    """One frame's inputs (a struct: one is built every frame)."""

    # a frame whose command the edge rejected arrives as its verdict (bus.codec.Invalid)
    commands: Mapping[str, LaneCommand | Invalid | None] = msgspec.field(default_factory=dict)
    assignment: Assignment | None = None
    requests: Sequence[FaultRequest | LoadRequest] = ()
    alive: Mapping[str, bool] | None = None  # other nodes' liveliness (realtime over zenoh)


class PlantOutputs(Struct, frozen=True, kw_only=True):
    sensors: tuple[SensorFrame, SensorFrame]
    actuator: Actuator
    truth: Truth
    events: list[Event]
    answers: list[Answer] = msgspec.field(default_factory=list)  # one per request, in order


def check_health_params(scenario: Scenario, accepted: frozenset[str]) -> None:
    """A scenario that changes a health multiplier the engine does not take is refused (a
    ConfigError naming the field): an FMU plant takes those its map names."""
    where = scenario.path or scenario.name
    for name, value in scenario.health.as_dict().items():
        if name not in accepted and value != 1.0:
            raise ConfigError(where, f"health.{name}", "1.0: the engine takes only "
                              f"{', '.join(sorted(accepted)) or 'no health parameter'}", value)
    for i, cf in enumerate(scenario.component_faults):
        if cf.param not in accepted:
            raise ConfigError(where, f"component_faults[{i}].param", "a health parameter "
                              f"the engine takes ({', '.join(sorted(accepted)) or 'none'})",
                              cf.param)


def _other(lane: str) -> str:
    return "B" if lane == "A" else "A"


class Plant(Protections, FaultInjection):
    """The "real" engine and its instrumentation; see the module docstring.

    ``model``/``params`` default to ``EngineModel(EngineParams())``: ``model`` is any
    :class:`plant.engine.EngineCore` (e.g. :class:`plant.fmu.FmuEngine`), ``params`` gives
    the rating the fuel and load fractions refer to. ``clock`` gives ``t_wall`` (never used by
    the logic).
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        params: EngineParams | None = None,
        model: EngineCore | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.scenario = scenario
        self.params = params or EngineParams()
        load = scenario.load
        self.load_kind = load.kind
        if model is None:
            model = EngineModel(dataclasses.replace(
                self.params, load_speed_exponent=_LOAD_LAW[load.kind],
                grid_stiffness_pu=load.grid_stiffness_pu if load.kind == "grid" else 0.0))
        elif load.kind != "island_generator":
            raise ConfigError(scenario.path or scenario.name, "load.kind",
                              "island_generator with an outside engine (its load is its own)",
                              load.kind)
        self.model: EngineCore = model
        # Under-frequency protection (island): connected fraction of the scheduled load.
        self.connected_frac = 1.0
        self._shed_rpm = load.shed_speed_frac * self.params.npt_rated_rpm
        self._under_s = 0.0
        self.sheds = 0
        self._applied_limiter = ""
        self._limited_s = 0.0  # time the applied limiter has held the power under the demand
        self._free_s = 0.0
        self._limited = False
        check_health_params(scenario, self.model.health_params)
        self.clock = clock
        self.dt_s = scenario.dt_s
        self.ambient = Ambient(t0_k=scenario.ambient.t0_k, p0_pa=scenario.ambient.p0_pa)
        self.base_health = scenario.health.as_dict()
        cfg = scenario.plant
        wf_full = self.params.wf_full_load_kgps
        self.servo = ServoValve(scenario.actuator, wf_full, self.dt_s, scenario.seed)
        self.servo.faults = list(scenario.actuator_faults)
        self.valve = self.servo.valve
        self.wf_max_kgps = self.valve.wf_max_kgps
        self.wf_shed_kgps = cfg.shed_frac * wf_full
        self.shed_step_kgps = cfg.shed_rate_frac_per_s * wf_full * self.dt_s
        self.max_age_frames = cfg.max_age_frames
        self.watch = SupervisorWatch(SRC, scenario.frame_rate_hz, cfg.supervisor_deadline_frames)
        self.hold_frames = round(cfg.hold_s / self.dt_s)
        # Full-load values: the reference of faults given in percent.
        op_full = self.model.trim(self.params.rated_power_w, self.ambient, Health())
        self.full_load = {s: float(op_full.outputs[s]) for s in SIGNALS}
        self.full_load["wf"] = float(op_full.wf_kgps)
        self.sensors = SensorBank(scenario.sensors, self.dt_s, scenario.seed)
        self._n_slots = len(MEASURED)
        # Faults: scheduled ones are resolved now (percentages -> units) and wait for start.
        where = scenario.path or scenario.name
        self.sensor_faults: list[SensorFault] = [
            resolve_sensor_fault(f, self.full_load, where, f"sensor_faults[{i}]")
            for i, f in enumerate(scenario.sensor_faults)]
        self.component_faults: list[ComponentFault] = list(scenario.component_faults)
        self._announced: set[tuple[str, int]] = set()
        self._latched: dict[int, tuple[float, float]] = {}
        self.load_changes: list[LoadChange] = list(scenario.load.changes)
        self._announced_loads: set[int] = set()
        self.k = 0
        self.x: tuple[float, ...] = ()
        self.wf_kgps = 0.0  # the flow the valve delivers
        self.valve_kgps = 0.0  # the valve position, in flow units (plant/actuator.py)
        self.demand_kgps = 0.0
        self.last_good_kgps = 0.0
        self.last_good_k = 0
        self.last_epoch = 0
        self.source = ("trim", "")
        self.outputs: dict[str, float] = {}
        self._flameout_said = False
        self.surged = False  # latched at the first crossing of the surge line
        self.surges = 0  # surge episodes (events) in the run
        self._in_surge = False
        self._health_cache: tuple[dict[str, float], Health] = ({}, Health())
        self._load_frac = scenario.load.initial_frac
        self._fault_dicts: dict[Fault, dict[str, Any]] = {}
        self._truth_faults_of: tuple[tuple[Fault, ...],
                                     list[dict[str, Any]]] = ((), [])

    def stats(self) -> dict[str, Any]:
        """What the node report adds for the plant: the engine core's cost per step, when the
        core measures it (an FMU does)."""
        steps = getattr(self.model, "steps", 0)
        if not steps:
            return {}
        return {"engine": type(self.model).__name__, "engine_steps": steps,
                "engine_step_mean_us": round(getattr(self.model, "step_ns", 0) / steps / 1e3, 3)}

    # ----------------------------------------------------------------------- frame logic

    @property
    def t_s(self) -> float:
        # k / rate (not k * dt) so that scheduled times like 20.0 s fall exactly on a frame.
        return self.k / self.scenario.frame_rate_hz

    def load_frac(self, t_s: float) -> float:
        return load_at(t_s, self.scenario.load.initial_frac, self.load_changes)

    def health(self, t_s: float) -> dict[str, float]:
        """True health multipliers at ``t_s`` (clamped to the engine model's range)."""
        h = health_at(t_s, self.base_health, self.component_faults)
        return {p: min(max(v, HEALTH_LO), HEALTH_HI) for p, v in h.items()}

    def _health_now(self, t_s: float) -> tuple[dict[str, float], Health]:
        """Health at ``t_s`` as a dict and an engine ``Health``; cached while unchanged."""
        h = self.health(t_s) if self.component_faults else self.base_health
        if h != self._health_cache[0]:
            self._health_cache = (dict(h), Health.from_mapping(h))
        return self._health_cache

    def step(self, inputs: PlantInputs) -> PlantOutputs:
        """Frame ``self.k``: the trimmed state on the first call, one frame period later after."""
        events: list[Event] = []
        t_wall = self.clock()
        if not self.x:
            self._trim()
            t = 0.0
            answers = self._requests(inputs.requests, t, t_wall, events)
            self._scheduled(t, t_wall, events)
            readings = self._sample(t, advance=False)
            actuator = Actuator(k=0, t=0.0, src=SRC, t_wall=t_wall, wf_demand=self.demand_kgps,
                                wf_applied=self.wf_kgps, lane="", epoch=0, source="trim")
            return self._outputs(readings, actuator, t, t_wall, events, answers,
                                 self._health_now(t)[0])
        self.k += 1
        t = self.t_s
        answers = self._requests(inputs.requests, t, t_wall, events)
        self._scheduled(t, t_wall, events)
        # The last assignment is kept whatever the watch says: the plant holds it.
        events += self.watch.step(self.k, inputs.assignment, inputs.alive, t_wall)
        demand, lane, epoch, source, reason = self._choose(inputs)
        if (source, lane) != self.source:
            events.append(self._event(
                "fuel_source_changed", t, t_wall, source=source, lane=lane,
                previous_source=self.source[0], previous_lane=self.source[1], reason=reason,
                wf_demand=demand))
            self.source = (source, lane)
        self.demand_kgps = demand
        self._move_valve(inputs.assignment, lane, demand, t)
        self._load_frac = self.load_frac(t)
        load_w = self._load_frac * self.params.rated_power_w * self.connected_frac
        if self.scenario.ambient.changes:
            self._set_ambient(t)
        health_map, health = self._health_now(t)
        self.x, out = self.model.step(self.x, self.wf_kgps, load_w, self.ambient, health,
                                      self.dt_s)
        self.outputs = out  # a new map each step
        if out.get("flameout") and not self._flameout_said:
            events.append(self._event("flameout", t, t_wall, wf=self.wf_kgps))
            self._flameout_said = True
        sm = out.get("surge_margin_pct")
        if sm is not None:
            self._surge_check(sm, out, t, t_wall, events)
        if self.load_kind == "island_generator":
            self._under_frequency(out, load_w, t, t_wall, events)
        self._power_limit(out, load_w, lane, t, t_wall, events)
        readings = self._sample(t, advance=True)
        # The frame's messages carry the moment the readings were formed: the time the
        # emulation spends integrating the engine up to frame k is not part of a real loop's
        # sensor-to-command latency (events keep the frame's start).
        t_sample = self.clock()
        actuator = Actuator(k=self.k, t=t, src=SRC, t_wall=t_sample, wf_demand=demand,
                            wf_applied=self.wf_kgps, lane=lane, epoch=epoch, source=source)
        return self._outputs(readings, actuator, t, t_sample, events, answers, health_map)


    def _set_ambient(self, t: float) -> None:
        t0, p0 = ambient_at(t, self.scenario.ambient)
        if (t0, p0) != (self.ambient.t0_k, self.ambient.p0_pa):
            self.ambient = Ambient(t0_k=t0, p0_pa=p0)

    def _trim(self) -> None:
        self._set_ambient(0.0)
        self._load_frac = self.load_frac(0.0)
        load_w = self._load_frac * self.params.rated_power_w
        try:
            op = self.model.trim(load_w, self.ambient, self._health_now(0.0)[1])
        except TrimError as exc:
            raise ConfigError(self.scenario.path or self.scenario.name, "load.initial_frac",
                              "a load and health the engine can be trimmed at", str(exc)) from None
        self.x = tuple(op.x)
        self.wf_kgps = self.demand_kgps = self.last_good_kgps = float(op.wf_kgps)
        self.valve_kgps = self.servo.demand_kgps = self.wf_kgps
        self.outputs = dict(op.outputs)
        self.sensors.reset(self._true_vector())

    def _move_valve(self, assignment: Assignment | None, lane: str, demand: float,
                    t: float) -> None:
        """The actuator loop for frame ``t``: the coil of the lane whose command is applied
        drives (on a hold or shed, the assigned lane's), its loop closed on the LVDT the
        assignment names for it."""
        drive = lane or ("A" if assignment is None else assignment.active_lane)
        source = "own" if assignment is None else assignment.lvdt.get(drive, "own")
        self.valve_kgps = self.servo.step(t, self.valve_kgps, demand, drive,
                                          feedback_channel(drive, source))
        self.wf_kgps = self.servo.flow(t, self.valve_kgps)

    def _choose(self, inputs: PlantInputs) -> tuple[float, str, int, str, str]:
        """Fuel demand, lane, epoch, source and the reason for it (the fallback chain)."""
        assigned = "A" if inputs.assignment is None else inputs.assignment.active_lane
        reasons = []
        for lane, source in ((assigned, "assigned"), (_other(assigned), "other_lane")):
            cmd = inputs.commands.get(lane)
            why = self._reject_reason(cmd)
            if why is None:
                assert isinstance(cmd, LaneCommand)
                self.last_good_kgps = cmd.wf_demand
                self._applied_limiter = cmd.limiter
                self.last_good_k = self.k
                self.last_epoch = cmd.epoch
                why = "; ".join(reasons) or (f"assignment names lane {lane}"
                                             if source == "assigned" else "")
                return self.last_good_kgps, lane, self.last_epoch, source, why
            reasons.append(f"lane {lane}: {why}")
        why = "; ".join(reasons)
        if self.k - self.last_good_k <= self.hold_frames:
            return self.last_good_kgps, "", self.last_epoch, "hold", why
        # Shed: ramp down from the demand applied so far (never up) to the safe minimum.
        demand = max(min(self.demand_kgps, self.demand_kgps - self.shed_step_kgps),
                     min(self.wf_shed_kgps, self.demand_kgps))
        return demand, "", self.last_epoch, "shed", why

    def _reject_reason(self, cmd: LaneCommand | Invalid | None) -> str | None:
        """Why a lane's command cannot be applied now: its frame's age (this node's state);
        its shape and range were checked at the edge, which may have rejected it. A demand
        beyond the valve's travel is applied as far as the valve goes."""
        if cmd is None:
            return "no command"
        if cmd.k > self.k - 1:
            return f"frame {cmd.k} from the future"
        if self.k - 1 - cmd.k > self.max_age_frames:
            return f"stale (frame {cmd.k}, expected {self.k - 1})"
        if type(cmd) is Invalid:
            return f"rejected at the edge ({cmd.reason})"
        return None

    # ------------------------------------------------------------------- sensors, output

    def _true_vector(self) -> list[float]:
        """True values in sensor-slot order (``plant.sensors.MEASURED``)."""
        o = self.outputs
        vec = [o[s] for s in SIGNALS]
        vec[SLOT["wf"]] = self.wf_kgps
        vec += [self.ambient.t0_k, self.ambient.p0_pa, o.get("pe", 0.0)]
        return vec

    def _sample(self, t: float, advance: bool) -> list[list[float]]:
        effects = None
        if self.sensor_faults:
            effects = sensor_fault_effects(self.sensor_faults, t, SLOT, self._n_slots,
                                           self._latched)
        return self.sensors.sample(self._true_vector(), effects, advance=advance)

    def _outputs(self, rows: list[list[float]], actuator: Actuator, t: float, t_wall: float,
                 events: list[Event], answers: list[Answer],
                 health: dict[str, float]) -> PlantOutputs:
        """The frame's messages; ``health`` the true health map of the frame (as cached)."""
        k = self.k
        # The rows are in MEASURED order, the leading fields of Measurements; each channel
        # adds its own LVDT and coil readings (plant/actuator.py).
        (x1, x2), (i1, i2) = self.servo.readings(t, self.valve_kgps)
        frames = (SensorFrame(k=k, t=t, src=SRC, t_wall=t_wall, channel=1,
                              values=Measurements(*rows[0], lvdt=x1, coil=i1)),
                  SensorFrame(k=k, t=t, src=SRC, t_wall=t_wall, channel=2,
                              values=Measurements(*rows[1], lvdt=x2, coil=i2)))
        # The engine model's outputs (all floats) are a new map each step, kept by no one
        # else: completed in place.
        values = self.outputs
        values["wf"] = self.wf_kgps
        values["valve_pos"] = self.valve_kgps / self.servo.stroke_kgps
        values["t0"] = self.ambient.t0_k
        values["p0"] = self.ambient.p0_pa
        frac = self._load_frac
        values["load_frac"] = frac
        values["load_w"] = frac * self.params.rated_power_w * self.connected_frac
        sm = values.pop("surge_margin_pct", None)  # a field of its own (the contract names it)
        faults = (self._truth_faults(t) if self.sensor_faults or self.component_faults
                  or self.servo.faults else [])
        # The cached map itself: it is replaced when the health changes, never changed.
        truth = Truth(k=k, t=t, src=SRC, t_wall=t_wall, values=values,
                      health=health, faults=faults, surge_margin_pct=sm, surged=self.surged)
        return PlantOutputs(sensors=frames, actuator=actuator, truth=truth, events=events,
                            answers=answers)

    def _event(self, kind: str, t: float, t_wall: float, **detail: Any) -> Event:
        return Event(k=self.k, t=t, src=SRC, t_wall=t_wall, kind=kind, detail=safe_detail(detail))


__all__ = ["Plant", "PlantInputs", "PlantOutputs", "check_health_params"]
