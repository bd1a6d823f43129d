"""The rig's topology, said once: its nodes, the one that drives a run, and the run modes.

The frame graph (:mod:`bus.graph`) says what each node reads and publishes; this module names
the roles the runner, the launcher and the in-process rig give nodes beyond that. Neither the
runner (:mod:`bus.runner`) nor the launcher spells a node's name: they ask here.
"""

from __future__ import annotations

from typing import Final

from bus.signals import LANES, NODES

__all__ = ["DISTRIBUTED_MODES", "DRIVER", "LANE_NODES", "NODES", "PLANT", "RESUMER", "RUN_MODES",
           "SUPERVISOR", "VIRTUAL_SENSOR", "lane_node"]

RUN_MODES: Final = ("inprocess", "lockstep", "realtime")
"""How a run executes (docs/running.md): one process, or one process per node stepping in
lockstep or in real time. Not the lanes' control mode (:data:`bus.signals.MODES`)."""

DISTRIBUTED_MODES: Final = RUN_MODES[1:]
"""The run modes with one process per node over zenoh."""

PLANT: Final = "plant"
SUPERVISOR: Final = "supervisor"
VIRTUAL_SENSOR: Final = "virtual_sensor"

DRIVER: Final = PLANT
"""The node that paces the frames and whose exit ends a run; it waits for every other node's
liveliness token before frame 0 and answers for the retained assignment."""

RESUMER: Final = SUPERVISOR
"""The node that owns the lane assignment: it resumes the retained one on a restart, and a
run without it uses a fixed assignment instead."""


def lane_node(lane: str) -> str:
    """The node name of lane ``lane`` (``"A"`` -> ``"lane_A"``)."""
    return f"lane_{lane}"


LANE_NODES: Final = tuple(lane_node(x) for x in LANES)
"""The controller lanes' node names, in lane order."""
