"""Names, units and ranges shared by every node.

Signals are SI except shaft speeds, which are in rpm. The sensor range is the span the
transducer is calibrated for; a reading outside it is an out-of-range fault, not a bus error.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal, get_args

# Each Literal is the type the bus messages use (bus/messages.py); the tuple next to it is
# the same set for code that iterates, so neither can drift from the other.
SignalName = Literal["ngg", "npt", "p3", "t3", "texh", "wf"]
SIGNALS: Final[tuple[str, ...]] = get_args(SignalName)
"""Measured signals, each on hardware channel 1 and channel 2."""

HealthParam = Literal["comp_eff", "comp_flow", "ct_eff", "ct_flow", "comb_eff", "pt_eff"]
HEALTH_PARAMS: Final[tuple[str, ...]] = get_args(HealthParam)
"""Health parameters (seed 1, eq. 12), multipliers on nominal, 1.0 = new engine."""

Lane = Literal["A", "B"]
LANES: Final[tuple[str, ...]] = get_args(Lane)
LANE_CHANNEL: Final = {"A": 1, "B": 2}
Channel = Literal[1, 2]
CHANNELS: Final[tuple[int, ...]] = get_args(Channel)

Source = Literal["own", "other", "virtual"]
SOURCES: Final[tuple[str, ...]] = get_args(Source)
Mode = Literal["normal", "conservative"]
MODES: Final[tuple[str, ...]] = get_args(Mode)
Role = Literal["active", "standby"]
SensorState = Literal["ok", "soft", "hard"]

NODES: Final = ("plant", "lane_A", "lane_B", "virtual_sensor", "supervisor")


@dataclass(frozen=True, slots=True)
class SignalSpec:
    name: str
    unit: str
    description: str
    range_min: float
    range_max: float


SIGNAL_SPECS: Final = {
    s.name: s
    for s in (
        SignalSpec("ngg", "rpm", "gas-generator shaft speed", 0.0, 14_000.0),
        SignalSpec("npt", "rpm", "power-turbine shaft speed", 0.0, 9_000.0),
        SignalSpec("p3", "Pa", "compressor delivery pressure (CDP), absolute", 0.0, 2.5e6),
        SignalSpec("t3", "K", "compressor delivery temperature", 200.0, 900.0),
        SignalSpec("texh", "K", "power-turbine exit temperature, thermocouple rake average",
                   200.0, 1100.0),
        SignalSpec("wf", "kg/s", "fuel mass flow (flow meter)", 0.0, 2.0),
    )
}
