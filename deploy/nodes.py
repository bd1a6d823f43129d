"""The one place that builds a rig's node objects from a scenario.

Both the in-process rig (:mod:`deploy.inprocess`) and a node process (:mod:`deploy.node`)
call :func:`make_node`, so a node is configured the same way whatever the run mode::

    from deploy.nodes import make_node
    binding = make_node("lane_A", scenario)      # NodeBinding(node, make_inputs)
    out = binding.node.step(binding.make_inputs(own=..., other=..., ...))

Node classes are imported on demand: a node whose package is not installed raises
``ModuleNotFoundError`` only when it is built.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from bus.runner import NodeBinding
from bus.signals import NODES


def _plant(scenario: Any, clock: Callable[[], float]) -> NodeBinding:
    from plant.node import Plant, PlantInputs

    return NodeBinding(Plant(scenario, clock=clock), PlantInputs)


def _lane(lane: str) -> Callable[[Any, Callable[[], float]], NodeBinding]:
    def make(scenario: Any, clock: Callable[[], float]) -> NodeBinding:
        from bus.config import load_dataclass
        from lanes.config import LaneConfig
        from lanes.lane import Lane, LaneInputs

        config = load_dataclass(
            LaneConfig, {"frame_rate_hz": scenario.frame_rate_hz, **scenario.lanes},
            scenario.path or scenario.name, prefix="lanes"
        )
        return NodeBinding(Lane(lane, config), LaneInputs)

    return make


def _virtual(scenario: Any, clock: Callable[[], float]) -> NodeBinding:
    from virtual_sensor.config import load_virtual_config
    from virtual_sensor.node import VirtualInputs, VirtualSensor

    # The estimator's sample time is the rig's frame period.
    table = {"frame_rate_hz": scenario.frame_rate_hz, **scenario.virtual_sensor}
    config = load_virtual_config(table, scenario.path or scenario.name)
    return NodeBinding(VirtualSensor(config), VirtualInputs)


def _supervisor(scenario: Any, clock: Callable[[], float]) -> NodeBinding:
    from supervisor.node import SupervisorInputs, make_supervisor

    sup = make_supervisor(
        dict(scenario.supervisor),
        scenario.path or scenario.name,
        frame_rate_hz=scenario.frame_rate_hz,
    )
    return NodeBinding(sup, SupervisorInputs)


_MAKERS: dict[str, Callable[[Any, Callable[[], float]], NodeBinding]] = {
    "plant": _plant,
    "lane_A": _lane("A"),
    "lane_B": _lane("B"),
    "virtual_sensor": _virtual,
    "supervisor": _supervisor,
}


def make_node(name: str, scenario: Any, *, clock: Callable[[], float] = time.time) -> NodeBinding:
    """Node ``name`` (one of :data:`bus.signals.NODES`) built from a loaded scenario, with the
    constructor of its inputs dataclass. ``clock`` is the wall clock stamped into ``t_wall``
    (used by the plant). Raises ``ValueError`` for an unknown name, ``ModuleNotFoundError``
    when the node's package is not installed, ``ConfigError`` for a bad scenario table."""
    maker = _MAKERS.get(name)
    if maker is None:
        raise ValueError(f"unknown node {name!r}; expected one of {', '.join(NODES)}")
    return maker(scenario, clock)
