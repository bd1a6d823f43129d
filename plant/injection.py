"""Faults and loads in the plant: the scenario's schedule announced as ``fault_injected``,
``fault_cleared`` and ``load_change`` events, and the fault and load requests of the bus
(``inject/fault``, ``inject/load``) checked, applied and answered, a bad one as
``request_rejected``; steps of :class:`plant.node.Plant`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

from bus.errors import ConfigError
from bus.keys import REL
from bus.messages import Event, FaultRequest, LoadRequest
from bus.requests import Answer
from plant.actuator import ActuatorFault
from plant.faults import Fault, SensorFault, parse_fault, resolve_sensor_fault
from plant.scenario import LOAD_FRAC_MAX, LoadChange
from plant.sensors import SLOT

_MAX_TEXT = 300
_MAX_ITEMS = 32


def safe_detail(value: Any, depth: int = 0) -> Any:
    """Event details fit any transport: finite numbers, short strings, small shallow maps.

    A rejected request's detail echoes untrusted input (NaN, huge strings, odd types), so it
    is reduced here rather than refused by the codec later."""
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, int):
        return value if abs(value) <= 2**53 else repr(value)[:_MAX_TEXT]
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    if isinstance(value, str):
        return value[:_MAX_TEXT]
    if depth >= 4:
        return repr(value)[:_MAX_TEXT]
    if isinstance(value, Mapping):
        return {str(k)[:_MAX_TEXT]: safe_detail(v, depth + 1)
                for k, v in list(value.items())[:_MAX_ITEMS]}
    if isinstance(value, list | tuple):
        return [safe_detail(v, depth + 1) for v in value[:_MAX_ITEMS]]
    return repr(value)[:_MAX_TEXT]


def _describe(req: Any) -> dict[str, Any]:
    """A JSON-friendly picture of a (possibly malformed) request for the rejection event."""
    if isinstance(req, FaultRequest):
        return {"type": "fault", "fault": req.fault if isinstance(req.fault, dict) else
                repr(req.fault)}
    if isinstance(req, LoadRequest):
        return {"type": "load", "load_frac": repr(req.load_frac), "ramp_s": repr(req.ramp_s)}
    return {"type": type(req).__name__, "repr": repr(req)[:200]}


class FaultInjection:
    """The faults and load changes of :class:`plant.node.Plant`: announced when they start
    or end, applied when requested (a mixin: they read and keep the plant's state)."""

    def _scheduled(self, t: float, t_wall: float, events: list[Event]) -> None:
        """Announce faults and load changes that start or end at this frame."""
        eps = 0.5 * self.dt_s
        for i, f in enumerate(self.sensor_faults):
            self._announce(("s", i), f, f.start_s, f.end_s, t, t_wall, events)
            # Stuck at the current value: hold the latest reading (from frame 1 on, frame 0
            # being the first reading there is).
            if (f.kind == "stuck" and f.value is None and f.active(t) and self.k > 0
                    and i not in self._latched):
                last = self.sensors.last
                j = SLOT[f.signal]
                self._latched[i] = (last[0][j], last[1][j])
        for i, cf in enumerate(self.component_faults):
            self._announce(("c", i), cf, cf.start_s, cf.end_s, t, t_wall, events)
        for i, af in enumerate(self.servo.faults):
            self._announce(("a", i), af, af.start_s, af.end_s, t, t_wall, events)
        for i, c in enumerate(self.load_changes):
            if i not in self._announced_loads and c.t_s <= t + eps:
                self._announced_loads.add(i)
                if c.t_s > 0.0 or self.k > 0:
                    events.append(self._event("load_change", t, t_wall, t_s=c.t_s, frac=c.frac,
                                              ramp_s=c.ramp_s))

    def _announce(self, key: tuple[str, int], f: Fault, start: float,
                  end: float | None, t: float, t_wall: float, events: list[Event]) -> None:
        if key not in self._announced and f.active(t):
            self._announced.add(key)
            events.append(self._event("fault_injected", t, t_wall, fault=f.as_dict()))
        elif key in self._announced and end is not None and t >= end:
            self._announced.discard(key)
            self._announced.add((key[0] + "_ended", key[1]))
            events.append(self._event("fault_cleared", t, t_wall, fault=f.as_dict()))

    def _requests(self, requests: Sequence[Any], t: float, t_wall: float,
                  events: list[Event]) -> list[Answer]:
        """Apply the frame's requests; one answer each, with the event it produced (a fault
        that starts later produces none yet)."""
        answers = []
        for req in requests:
            before = len(events)
            try:
                self._apply_request(req, t, t_wall, events)
            except (ConfigError, ValueError, TypeError, KeyError) as exc:
                events.append(self._event("request_rejected", t, t_wall, reason=str(exc),
                                          request=_describe(req)))
                answers.append(Answer(False, events[-1], str(exc)))
                continue
            answers.append(Answer(True, events[before] if len(events) > before else None))
        return answers

    def _apply_request(self, req: Any, t: float, t_wall: float, events: list[Event]) -> None:
        if isinstance(req, LoadRequest):
            frac, ramp = req.load_frac, req.ramp_s
            for name, v in (("load_frac", frac), ("ramp_s", ramp)):
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise ValueError(f"inject/load: field '{name}': expected a finite number, "
                                     f"got {v!r}")
            if not 0.0 <= frac <= LOAD_FRAC_MAX:
                raise ValueError(f"inject/load: field 'load_frac': expected a fraction in "
                                 f"[0, {LOAD_FRAC_MAX}], got {frac!r}")
            if ramp < 0.0:
                raise ValueError(f"inject/load: field 'ramp_s': expected >= 0 s, got {ramp!r}")
            # Insert after every change already started so the schedule stays sorted.
            change = LoadChange(t_s=t, frac=float(frac), ramp_s=float(ramp))
            later = [c for c in self.load_changes if c.t_s > t]
            self.load_changes = [c for c in self.load_changes if c.t_s <= t] + [change] + later
            self._announced_loads = set(range(len(self.load_changes) - len(later)))
            events.append(self._event("load_change", t, t_wall, t_s=t, frac=float(frac),
                                      ramp_s=float(ramp), requested=True))
            return
        if not isinstance(req, FaultRequest):
            raise TypeError(f"expected a FaultRequest or LoadRequest, got {type(req).__name__}")
        spec = req.fault
        if not isinstance(spec, Mapping):
            raise TypeError(f"inject/fault: 'fault' must be a table, got {type(spec).__name__}")
        spec = dict(spec)
        spec.setdefault("start_s", t)
        fault = parse_fault(spec, REL.inject_fault, "fault")
        if fault.start_s < t - 0.5 * self.dt_s:
            fault = dataclasses.replace(fault, start_s=t)
            if fault.end_s is not None and fault.end_s <= t:
                raise ValueError("inject/fault: field 'fault.end_s': expected a time after "
                                 f"the current time {t} s, got {fault.end_s!r}")
        if isinstance(fault, ActuatorFault):
            self.servo.faults.append(fault)
            i = len(self.servo.faults) - 1
            self._announce(("a", i), fault, fault.start_s, fault.end_s, t, t_wall, events)
        elif isinstance(fault, SensorFault):
            self.sensor_faults.append(resolve_sensor_fault(fault, self.full_load, REL.inject_fault))
            i = len(self.sensor_faults) - 1
            self._announce(("s", i), self.sensor_faults[i], fault.start_s, fault.end_s, t,
                           t_wall, events)
        else:
            if fault.param not in self.model.health_params:
                raise ValueError(f"inject/fault: field 'fault.param': expected a health "
                                 f"parameter the engine takes "
                                 f"({', '.join(sorted(self.model.health_params)) or 'none'}), "
                                 f"got {fault.param!r}")
            self.component_faults.append(fault)
            i = len(self.component_faults) - 1
            self._announce(("c", i), fault, fault.start_s, fault.end_s, t, t_wall, events)

    def active_faults(self, t: float) -> list[dict[str, Any]]:
        """The faults acting at ``t``, as specified (sensor faults in signal units)."""
        return [self._as_dict(f) for f in self._acting(t)]

    def _acting(self, t: float) -> tuple[Fault, ...]:
        return (*(f for f in self.sensor_faults if f.active(t)),
                *(f for f in self.component_faults if t >= f.start_s and (
                    f.kind == "deterioration" or f.end_s is None or t < f.end_s)),
                *(f for f in self.servo.faults if f.active(t)))

    def _truth_faults(self, t: float) -> list[dict[str, Any]]:
        """:meth:`active_faults` as the truth messages carry it: the same list while the same
        faults act (it is never changed once made)."""
        acting = self._acting(t)
        if acting != self._truth_faults_of[0]:
            self._truth_faults_of = (acting, [self._as_dict(f) for f in acting])
        return self._truth_faults_of[1]

    def _as_dict(self, f: Fault) -> dict[str, Any]:
        d = self._fault_dicts.get(f)
        if d is None:
            d = self._fault_dicts[f] = f.as_dict()
        return dict(d)
