"""The fuel actuator loop: a metering valve, its torque motor of two coils, two LVDTs.

A dual-lane FADEC drives the metering valve through a torque motor (electro-hydraulic servo
valve) with one coil per lane; only the active lane's coil drives, the other carries a small
continuity-test current. The valve's position comes back on two LVDT channels, one per lane
(channel 1 to lane A, channel 2 to lane B); the driving lane's servo loop closes on its own
LVDT (or on the one the assignment names, ``Assignment.lvdt``).

Position and flow. The position ``x`` is a fraction of the stroke, 0 closed to 1 fully open.
The flow law is linear at the regulated metering pressure drop (the bypass valve holds it):
``Wf = x * Wf_stroke`` with ``Wf_stroke = wf_max_frac * Wf_full_load``; a ``flow_loss`` fault
(a pump or metering loss) scales the flow delivered, not the position. The valve state is kept
in flow units (``x * Wf_stroke``), so a fault-free loop is the valve of earlier versions bit
for bit.

Servo dynamics (the closed position loop: torque motor, servo valve, metering valve): a
first-order lag of ``tau_s`` (bandwidth ``1 / (2 pi tau_s)`` = 3.2 Hz) from the demanded to the
measured position, an exact discrete lag, then the slew limit ``rate_frac_per_s``, then the
position limits:

============================  =======  ==================================================
field                         default  meaning
============================  =======  ==================================================
``tau_s``                     0.05     servo time constant [s]
``rate_frac_per_s``           4.0      slew limit, full-load flows per second (full stroke
                                       from zero to full-load flow in 0.25 s)
``wf_min_frac``               0.0      position limit, closed
``wf_max_frac``               1.6      position limit, fully open (a larger demand, up
                                       to the command limit of bus/messages.py, opens
                                       it fully); also the full-stroke flow
``lvdt_sigma``                0.0005   LVDT white noise, fraction of stroke (each channel)
``coil_gain_ma``              500.0    servo current per unit position error [mA]
``coil_null_ma``              5.0      null (holding) current of the driving coil [mA]
``coil_test_ma``              5.0      continuity-test current of the standby coil [mA]
``coil_max_ma``               50.0     rated coil current (the driver saturates) [mA]
``coil_sigma_ma``             0.1      coil-current monitor noise [mA]
``null_drift_frac_per_s``     -0.5     valve rate with no coil current (the servo valve's
                                       null bias, towards closed), full-load flows / s
============================  =======  ==================================================

The loop closes on the LVDT's demodulated position: its bias and drift are in the loop (the
valve goes where the faulty reading says the demand is), its white noise is above the servo
bandwidth and left out of it. Each channel also reports its coil's current as the lane's
driver monitors it (``coil``, mA): the driving coil's is ``coil_null_ma + coil_gain_ma * (x_demand
- x_feedback)``, saturated at ``coil_max_ma``; the standby coil's is the test current; an open
coil's is 0.

Actuator faults (``[[actuator_faults]]``, ``inject/fault``), each from ``start_s`` to an
optional ``end_s``:

===============  =================================  ==========================================
kind             field                              effect
===============  =================================  ==========================================
``stuck``                                           the valve holds its position
``sluggish``     ``factor`` > 1                     the servo time constant times ``factor``
``lvdt_bias``    ``channel``, ``value_pct``         LVDT reading offset, % of stroke
``lvdt_drift``   ``channel``, ``value_pct``         LVDT offset ramp, % of stroke per second
``driver_open``  ``lane``                           that lane's coil carries no current: when
                                                    it drives, the valve moves at its null drift
``flow_loss``    ``factor`` in (0, 1)               the delivered flow times ``factor``
===============  =================================  ==========================================
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from bus.config import load_dataclass
from bus.errors import ConfigError
from bus.signals import LANE_CHANNEL, LANES
from plant.engine.valve import FuelValve, ValveParams

ActuatorFaultKind = Literal["stuck", "sluggish", "lvdt_bias", "lvdt_drift", "driver_open",
                            "flow_loss"]
ACTUATOR_FAULT_KINDS: tuple[str, ...] = ("stuck", "sluggish", "lvdt_bias", "lvdt_drift",
                                         "driver_open", "flow_loss")
_NOISE_BLOCK = 256  # frames of LVDT and coil noise drawn at once


@dataclass(frozen=True, slots=True, kw_only=True)
class ActuatorConfig(ValveParams):
    """The plant's valve (``[actuator]``): the nominal valve, and how it moves with no coil
    current (``null_drift_frac_per_s``)."""

    null_drift_frac_per_s: float = -0.5


# ------------------------------------------------------------------------------------ faults


@dataclass(frozen=True, slots=True, kw_only=True)
class ActuatorFault:
    """One actuator fault as specified (``[[actuator_faults]]`` or ``inject/fault``)."""

    kind: ActuatorFaultKind
    start_s: float
    end_s: float | None = None
    factor: float | None = None
    value_pct: float | None = None
    channel: int | None = None
    lane: str | None = None

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s and (self.end_s is None or t_s < self.end_s)

    def as_dict(self) -> dict[str, Any]:
        return {"type": "actuator", **{k: v for k, v in dataclasses.asdict(self).items()
                                       if v is not None or k == "end_s"}}


_NEEDS = {"stuck": (), "sluggish": ("factor",), "lvdt_bias": ("channel", "value_pct"),
          "lvdt_drift": ("channel", "value_pct"), "driver_open": ("lane",),
          "flow_loss": ("factor",)}


def parse_actuator_fault(table: Mapping[str, Any], path: str, where: str) -> ActuatorFault:
    """Build and check an :class:`ActuatorFault`; errors name ``path`` and ``where.field``."""
    if not isinstance(table, Mapping):
        raise ConfigError(path, where, "a table (actuator fault)", table)
    data = dict(table)
    data.pop("type", None)
    kind = data.get("kind")
    if kind not in ACTUATOR_FAULT_KINDS:
        raise ConfigError(path, f"{where}.kind", "one of " + ", ".join(ACTUATOR_FAULT_KINDS),
                          kind if kind is not None else "missing")
    f = load_dataclass(ActuatorFault, data, path, prefix=where)
    if f.start_s < 0.0:
        raise ConfigError(path, f"{where}.start_s", "a time >= 0 s", f.start_s)
    if f.end_s is not None and f.end_s <= f.start_s:
        raise ConfigError(path, f"{where}.end_s", f"a time after start_s ({f.start_s} s)",
                          f.end_s)
    needs = _NEEDS[f.kind]
    for name in ("factor", "value_pct", "channel", "lane"):
        given = getattr(f, name) is not None
        if name in needs and not given:
            raise ConfigError(path, f"{where}.{name}", f"a value (required for {f.kind})",
                              "missing")
        if name not in needs and given:
            raise ConfigError(path, f"{where}.{name}", f"no {name} for {f.kind}",
                              getattr(f, name))
    if f.kind == "sluggish" and not 1.0 < f.factor <= 100.0:  # type: ignore[operator]
        raise ConfigError(path, f"{where}.factor", "a time-constant factor in (1, 100]",
                          f.factor)
    if f.kind == "flow_loss" and not 0.0 < f.factor < 1.0:  # type: ignore[operator]
        raise ConfigError(path, f"{where}.factor", "a flow factor in (0, 1)", f.factor)
    if f.channel is not None and f.channel not in (1, 2):
        raise ConfigError(path, f"{where}.channel", "1 or 2", f.channel)
    if f.lane is not None and f.lane not in LANES:
        raise ConfigError(path, f"{where}.lane", "A or B", f.lane)
    if f.value_pct is not None and not -100.0 <= f.value_pct <= 100.0:
        raise ConfigError(path, f"{where}.value_pct", "a percentage of stroke in [-100, 100]",
                          f.value_pct)
    return f


# ------------------------------------------------------------------------------------- loop


class ServoValve:
    """The actuator loop's state and per-frame step (the plant owns one).

    ``valve_kgps`` is the valve position in flow units (``x * Wf_stroke``); :meth:`flow` the
    flow it delivers; :meth:`readings` both channels' LVDT and coil-current readings.
    """

    def __init__(self, config: ActuatorConfig, wf_full_load_kgps: float, dt_s: float,
                 seed: int) -> None:
        self.config = config
        self.dt_s = dt_s
        self.valve = FuelValve.build(config, wf_full_load_kgps, dt_s)
        self.stroke_kgps = self.valve.wf_max_kgps
        self._inv_stroke = 1.0 / self.stroke_kgps
        self._null_step = config.null_drift_frac_per_s * wf_full_load_kgps * dt_s
        self.faults: list[ActuatorFault] = []
        # Its own noise stream: the sensor channels' streams are those of earlier versions.
        self._rng = np.random.default_rng([int(seed), 29])
        self._noise: list[list[float]] = []
        self._noise_i = _NOISE_BLOCK
        self._scale = (config.lvdt_sigma, config.lvdt_sigma, config.coil_sigma_ma,
                       config.coil_sigma_ma)
        self._a_slow: dict[float, float] = {}
        self.drive = ""  # the lane whose coil drove the last frame
        self.feedback = 1  # the LVDT channel its loop closed on (0: the model)
        self.demand_kgps = 0.0

    def acting(self, t: float) -> list[ActuatorFault]:
        return [f for f in self.faults if f.active(t)]

    def lvdt_error(self, t: float, channel: int, acting: Sequence[ActuatorFault]) -> float:
        """The LVDT fault offset of ``channel`` at ``t`` [fraction of stroke]."""
        e = 0.0
        for f in acting:
            if f.channel == channel:
                if f.kind == "lvdt_bias":
                    e += (f.value_pct or 0.0) / 100.0
                elif f.kind == "lvdt_drift":
                    e += (f.value_pct or 0.0) / 100.0 * (t - f.start_s)
        return e

    def step(self, t: float, valve_kgps: float, demand_kgps: float, drive: str,
             feedback: int) -> float:
        """The valve position [kg/s units] after frame ``t``, driven by lane ``drive``'s coil
        towards ``demand_kgps``, its loop closed on LVDT channel ``feedback`` (0: the
        model, which has no LVDT error)."""
        self.drive, self.feedback, self.demand_kgps = drive, feedback, demand_kgps
        if not self.faults:
            return self.valve.step(valve_kgps, demand_kgps)
        acting = self.acting(t)
        if not acting:
            return self.valve.step(valve_kgps, demand_kgps)
        a = None
        for f in acting:
            if f.kind == "stuck":
                return valve_kgps
            if f.kind == "driver_open" and f.lane == drive:
                v = self.valve
                return min(max(valve_kgps + self._null_step, v.wf_min_kgps), v.wf_max_kgps)
            if f.kind == "sluggish":
                a = self._slowed(f.factor or 1.0)
        if feedback:
            e = self.lvdt_error(t, feedback, acting)
            if e:
                demand_kgps = demand_kgps - e * self.stroke_kgps
        return self.valve.step(valve_kgps, demand_kgps, a)

    def _slowed(self, factor: float) -> float:
        a = self._a_slow.get(factor)
        if a is None:
            tau = self.config.tau_s * factor
            a = self._a_slow[factor] = math.exp(-self.dt_s / tau) if tau > 0.0 else 0.0
        return a

    def flow(self, t: float, valve_kgps: float) -> float:
        """The fuel flow the valve delivers [kg/s]: its position's, unless a flow loss acts."""
        if self.faults:
            for f in self.faults:
                if f.kind == "flow_loss" and f.active(t):
                    valve_kgps = valve_kgps * (f.factor or 1.0)
        return valve_kgps

    def _draw(self) -> list[float]:
        i = self._noise_i
        if i >= _NOISE_BLOCK:
            z = self._rng.standard_normal((_NOISE_BLOCK, 4)) * np.asarray(self._scale)
            self._noise = z.tolist()
            i = 0
        self._noise_i = i + 1
        return self._noise[i]

    def readings(self, t: float, valve_kgps: float) -> tuple[tuple[float, float],
                                                              tuple[float, float]]:
        """((lvdt 1, lvdt 2), (coil 1, coil 2)) at ``t``: LVDT position [fraction of stroke]
        and coil current [mA] as each lane's channel reads them."""
        cfg = self.config
        n1, n2, c1, c2 = self._draw()
        x = valve_kgps * self._inv_stroke
        acting = self.acting(t) if self.faults else []
        e1 = self.lvdt_error(t, 1, acting) if acting else 0.0
        e2 = self.lvdt_error(t, 2, acting) if acting else 0.0
        v = self.valve
        x_dem = min(max(self.demand_kgps, v.wf_min_kgps), v.wf_max_kgps) * self._inv_stroke
        x_fb = x + (e1, e2)[self.feedback - 1] if self.feedback else x
        i_drive = cfg.coil_null_ma + cfg.coil_gain_ma * (x_dem - x_fb)
        i_drive = min(max(i_drive, -cfg.coil_max_ma), cfg.coil_max_ma)
        open_lanes = {f.lane for f in acting if f.kind == "driver_open"}
        coils = []
        for lane, noise in (("A", c1), ("B", c2)):
            i = 0.0 if lane in open_lanes else (i_drive if lane == self.drive
                                                else cfg.coil_test_ma)
            coils.append(i + noise)
        return (x + e1 + n1, x + e2 + n2), (coils[0], coils[1])


def feedback_channel(drive: str, source: str) -> int:
    """The LVDT channel the driving lane's loop closes on for an assignment's ``lvdt``
    source of that lane: its own channel, the other lane's, or 0 (the model)."""
    own = LANE_CHANNEL.get(drive, 1)
    if source == "other":
        return 3 - own
    if source == "virtual":
        return 0
    return own


__all__ = ["ACTUATOR_FAULT_KINDS", "ActuatorConfig", "ActuatorFault", "FuelValve", "ServoValve",
           "feedback_channel", "parse_actuator_fault"]
