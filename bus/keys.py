"""Key expressions of the public bus contract (DESIGN.md "The bus"), under a prefix.

:data:`KEY_TABLE` lists every data key with its message type and the origin its envelope
must match (``src``, lane, channel); :meth:`Keys.catalog` gives the same under a prefix, and
``docs/interfaces.md`` and ``docs/interfaces.schema.json`` are generated from it
(``python -m bus.contract --write-docs``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from bus import messages as msg
from bus.codec import KeyOrigin
from bus.errors import UserError
from bus.messages import Envelope
from bus.signals import CHANNELS, LANES

DEFAULT_PREFIX = "duallane/rig0"


@dataclass(frozen=True, slots=True)
class Keys:
    """All keys of one rig. ``Keys("lab/rig3").sensors(1) == "lab/rig3/plant/sensors/1"``."""

    prefix: str = DEFAULT_PREFIX

    def _k(self, rest: str) -> str:
        return f"{self.prefix}/{rest}"

    def sensors(self, channel: int) -> str:
        return self._k(f"plant/sensors/{channel}")

    @property
    def actuator(self) -> str:
        return self._k("plant/actuator")

    @property
    def truth(self) -> str:
        return self._k("plant/truth")

    def lane_command(self, lane: str) -> str:
        return self._k(f"lane/{lane}/command")

    def lane_status(self, lane: str) -> str:
        return self._k(f"lane/{lane}/status")

    @property
    def virtual(self) -> str:
        return self._k("virtual/estimate")

    @property
    def diagnosis(self) -> str:
        return self._k("supervisor/diagnosis")

    @property
    def assignment(self) -> str:
        return self._k("supervisor/assignment")

    @property
    def event(self) -> str:
        return self._k("supervisor/event")

    @property
    def inject_fault(self) -> str:
        return self._k("inject/fault")

    @property
    def inject_load(self) -> str:
        return self._k("inject/load")

    @property
    def inject_reset(self) -> str:
        return self._k("inject/reset")

    def alive(self, node: str) -> str:
        return self._k(f"alive/{node}")

    @property
    def everything(self) -> str:
        return self._k("**")

    def catalog(self) -> tuple[KeySpec, ...]:
        """Every data key of the contract with its message type and expected origin."""
        return tuple(
            KeySpec(self._k(s.key), s.msg_type, s.origin, s.flow, s.what) for s in KEY_TABLE
        )

    def spec(self, key: str) -> KeySpec | None:
        """The :class:`KeySpec` of a full key, or ``None`` if it is not a data key."""
        for s in self.catalog():
            if s.key == key:
                return s
        return None


class RelativeKeys(Keys):
    """The same keys relative to the prefix, as a run's outputs and recordings name them once
    the prefix is stripped: ``REL.truth == "plant/truth"``."""

    __slots__ = ()

    def _k(self, rest: str) -> str:
        return rest


REL: Final = RelativeKeys("")
"""The keys relative to any prefix (``timeseries.npz`` names, a recording's stream)."""


@dataclass(frozen=True, slots=True)
class KeySpec:
    """One key of the contract. ``key`` is relative to the prefix in :data:`KEY_TABLE`."""

    key: str
    msg_type: type[Envelope]
    origin: KeyOrigin
    flow: str
    what: str


def _spec(rest: str, tp: type[Envelope], origin: KeyOrigin, flow: str, what: str) -> KeySpec:
    return KeySpec(rest, tp, origin, flow, what)


KEY_TABLE: Final = (
    *(
        _spec(
            f"plant/sensors/{c}",
            msg.SensorFrame,
            KeyOrigin(src="plant", channel=c),
            "plant → all",
            f"hardware channel {c}'s measured signals for frame k",
        )
        for c in CHANNELS
    ),
    _spec(
        "plant/actuator",
        msg.Actuator,
        KeyOrigin(src="plant"),
        "plant → all",
        "fuel flow applied during frame k, which lane and epoch it came from",
    ),
    _spec(
        "plant/truth",
        msg.Truth,
        KeyOrigin(src="plant"),
        "plant → tools",
        "true engine values, true health and active injected faults (never read by control)",
    ),
    *(
        _spec(
            f"lane/{lane}/command",
            msg.LaneCommand,
            KeyOrigin(src=f"lane_{lane}", lane=lane),
            f"lane {lane} → plant",
            f"lane {lane}'s fuel demand for frame k",
        )
        for lane in LANES
    ),
    *(
        _spec(
            f"lane/{lane}/status",
            msg.LaneStatus,
            KeyOrigin(src=f"lane_{lane}", lane=lane),
            f"lane {lane} → supervisor",
            f"lane {lane}'s heartbeat: role, mode, sources in use",
        )
        for lane in LANES
    ),
    _spec(
        "virtual/estimate",
        msg.VirtualEstimate,
        KeyOrigin(src="virtual_sensor"),
        "virtual_sensor → supervisor, lanes",
        "virtual signals, health estimate, correction factors in use",
    ),
    _spec(
        "supervisor/diagnosis",
        msg.Diagnosis,
        KeyOrigin(src="supervisor"),
        "supervisor → tools",
        "residuals and per-signal, per-channel state",
    ),
    _spec(
        "supervisor/assignment",
        msg.Assignment,
        KeyOrigin(src="supervisor"),
        "supervisor → plant, lanes, virtual_sensor",
        "epoch, active lane, control mode, signal sources, tuner corrections",
    ),
    _spec(
        "supervisor/event",
        msg.Event,
        KeyOrigin(),
        "supervisor, plant, lanes → tools",
        "discrete events with frame and both clocks",
    ),
    _spec(
        "inject/fault",
        msg.FaultRequest,
        KeyOrigin(),
        "tools → plant",
        "a fault to inject (scenario fault schema); a get is answered by its reply "
        "(RequestReply), a put on supervisor/event",
    ),
    _spec(
        "inject/load",
        msg.LoadRequest,
        KeyOrigin(),
        "tools → plant",
        "a load change request; a get is answered by its reply (RequestReply), a put on "
        "supervisor/event",
    ),
    _spec(
        "inject/reset",
        msg.ResetRequest,
        KeyOrigin(),
        "tools → supervisor",
        "clear latched faults whose residuals are back in band; a get is answered by its "
        "reply (RequestReply), a put on supervisor/event",
    ),
)
"""The data keys of the public contract, relative to the prefix (DESIGN.md "The bus")."""


def check_prefix(prefix: str) -> str:
    """``prefix``, if it is a valid rig prefix: chunks like ``duallane/rig0``, no wildcards
    (:class:`bus.errors.UserError` otherwise)."""
    chunks = prefix.split("/")
    if not prefix or any(not c or c in ("*", "**") or any(x in c for x in "*$?#") for c in chunks):
        raise UserError(f"prefix {prefix!r}: expected chunks like 'duallane/rig0', no wildcards")
    return prefix
