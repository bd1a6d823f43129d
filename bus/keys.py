"""Key expressions of the public bus contract (DESIGN.md "The bus"), under a prefix."""

from __future__ import annotations

from dataclasses import dataclass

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

    def alive(self, node: str) -> str:
        return self._k(f"alive/{node}")

    @property
    def everything(self) -> str:
        return self._k("**")
