"""The one place that builds a rig's node objects from a scenario.

Both the in-process rig (:mod:`deploy.rig.inprocess`) and a node process (:mod:`deploy.cli.node`)
call :func:`make_node`, so a node is configured the same way whatever the run mode::

    from deploy.rig.build import make_node
    binding = make_node("lane_A", scenario)      # NodeBinding(node, make_inputs)
    out = binding.node.step(binding.make_inputs(own=..., other=..., ...))

Node classes are imported on demand: a node whose package is not installed raises
``ModuleNotFoundError`` only when it is built.

A run is the full rig (:data:`bus.signals.NODES`) unless ``--nodes`` names a part of it
(:func:`add_nodes_argument`, :func:`parse_nodes`).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Iterable
from typing import Any

from bus.errors import UserError, did_you_mean
from bus.graph import NodeBinding
from bus.signals import NODES


def _plant(scenario: Any, clock: Callable[[], float], plant_fmu: Any = None) -> NodeBinding:
    from plant.node import Plant, PlantInputs

    if plant_fmu is None:
        return NodeBinding(Plant(scenario, clock=clock), PlantInputs)
    # the engine core from an FMU (plant/fmu/); the rest of the plant node stays
    return NodeBinding(Plant(scenario, params=plant_fmu.engine_params(),
                             model=plant_fmu.engine(), clock=clock), PlantInputs)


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


def make_node(name: str, scenario: Any, *, clock: Callable[[], float] = time.time,
              plant_fmu: Any = None) -> NodeBinding:
    """Node ``name`` (one of :data:`bus.signals.NODES`) built from a loaded scenario, with the
    constructor of its inputs dataclass. ``clock`` is the wall clock stamped into ``t_wall``
    (used by the plant); ``plant_fmu`` a checked :class:`plant.fmu.FmuPlant` whose FMU is
    the plant's engine (other nodes ignore it). Raises ``ValueError`` for an unknown name,
    ``ModuleNotFoundError`` when the node's package is not installed, ``ConfigError`` for a
    bad scenario table."""
    maker = _MAKERS.get(name)
    if maker is None:
        raise ValueError(f"unknown node {name!r}{did_you_mean(name, NODES)} (expected one of "
                         f"{', '.join(NODES)})")
    if name == "plant" and plant_fmu is not None:
        return _plant(scenario, clock, plant_fmu)
    return maker(scenario, clock)


def add_fmu_arguments(parser: argparse.ArgumentParser) -> None:
    """``--plant-fmu FILE --fmu-map FILE``: an FMU as the plant's engine (plant/fmu/)."""
    parser.add_argument("--plant-fmu", default=None, metavar="ENGINE.fmu",
                        help="an FMI 2.0 co-simulation FMU as the plant's engine (needs "
                        "duallane[fmi]; docs/running.md \"Your own engine\")")
    parser.add_argument("--fmu-map", default=None, metavar="MAP.toml",
                        help="with --plant-fmu: the map of the FMU's variables (TOML)")


def fmu_from_args(args: argparse.Namespace) -> Any:
    """The checked :class:`plant.fmu.FmuPlant` of ``--plant-fmu``/``--fmu-map``, or None;
    a bad FMU or map is a UserError (one line, exit 2) before anything starts."""
    fmu, fmap = getattr(args, "plant_fmu", None), getattr(args, "fmu_map", None)
    if fmu is None and fmap is None:
        return None
    if fmu is None or fmap is None:
        raise UserError("--plant-fmu and --fmu-map: expected both (the FMU and its map)")
    from plant.fmu import open_fmu_plant

    return open_fmu_plant(fmu, fmap)


def parse_nodes(text: str | Iterable[str], *, rig: bool = True) -> tuple[str, ...]:
    """``"plant,lane_A,lane_B"`` (or the names) -> the node ids in :data:`NODES` order.

    UserError for an unknown name, and with ``rig`` for a set that cannot run a scenario:
    the plant and at least one lane are needed.
    """
    names = [n.strip() for n in text.split(",")] if isinstance(text, str) else list(text)
    names = [n for n in names if n]
    unknown = [n for n in names if n not in NODES]
    if unknown:
        hint = did_you_mean(unknown[0], NODES) if len(unknown) == 1 else ""
        raise UserError(f"unknown {', '.join(unknown)}; known: {', '.join(NODES)}{hint}")
    if rig and ("plant" not in names or not {"lane_A", "lane_B"} & set(names)):
        raise UserError(f"{','.join(names) or 'no node'}: a rig needs the plant and at least "
                        "one lane (e.g. plant,lane_A,lane_B)")
    return tuple(n for n in NODES if n in names)


def add_nodes_argument(parser: argparse.ArgumentParser) -> None:
    """``--nodes a,b,...`` of the commands that run a rig: the full rig by default; a bad
    list is a usage error (exit 2)."""
    def nodes_type(text: str) -> tuple[str, ...]:
        try:
            return parse_nodes(text)
        except UserError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parser.add_argument(
        "--nodes", type=nodes_type, default=NODES, metavar="a,b,...",
        help=f"the nodes of the run (default: the full rig, {','.join(NODES)}); a partial rig, "
        "e.g. plant,lane_A,lane_B (without a supervisor: fixed assignment, lane A)",
    )


def nodes_from_args(args: argparse.Namespace) -> tuple[str, ...]:
    """The nodes of a ``duallane run``: ``--nodes`` (default the full rig), plus what
    ``--full``, ``--with-virtual`` and ``--with-supervisor`` add (older spellings, no-ops on
    the full rig)."""
    nodes = set(getattr(args, "nodes", NODES))
    if getattr(args, "full", False):
        nodes.update(NODES)
    for flag, name in (("with_virtual", "virtual_sensor"), ("with_supervisor", "supervisor")):
        if getattr(args, flag, False):
            nodes.add(name)
    return tuple(n for n in NODES if n in nodes)
