"""Outside processes in a node's place: ``duallane run ... --external lane_B``.

The launcher starts the rig without the nodes named external and, before the run begins,
waits for an outside process that speaks the bus contract to declare the node's liveliness
token (``alive/<node>``): the plant waits for the launcher's recorder token before frame 0,
so the run starts only when every external node is there. No token within the timeout:
the rig is stopped, one line says what was missing, exit code 3
(:class:`deploy.exitcodes.RigUnreachable`). ``docs/examples/lane.py`` is such a lane.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from bus.errors import UserError
from bus.signals import NODES
from deploy.exitcodes import RigUnreachable

DEFAULT_TIMEOUT_S = 60.0
NOT_EXTERNAL = ("plant",)  # the launcher's run ends with the plant process


def add_external_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--external", action="append", default=[], metavar="NODE",
                        help="lockstep/realtime: leave NODE (e.g. lane_B; repeat or "
                             "comma-separate) to an outside process and wait for its token "
                             "alive/NODE before the run starts")
    parser.add_argument("--external-timeout", type=float, default=DEFAULT_TIMEOUT_S,
                        metavar="S", help="how long to wait for the external nodes "
                                          f"(default {DEFAULT_TIMEOUT_S:g} s)")


def parse_external(values: Sequence[str], nodes: Sequence[str]) -> tuple[str, ...]:
    """The external node ids from ``--external`` values (comma lists allowed): each must be a
    node of the run other than the plant."""
    names = [n.strip() for v in values for n in v.split(",") if n.strip()]
    for name in names:
        if name not in NODES:
            raise UserError(f"--external {name!r}: expected a node id ({', '.join(NODES)})")
        if name in NOT_EXTERNAL:
            raise UserError(f"--external {name}: the launcher runs the plant itself")
        if name not in nodes:
            raise UserError(f"--external {name}: not a node of this run ({', '.join(nodes)})")
    return tuple(dict.fromkeys(names))


def wait_for_external(session: Any, alive_key: Callable[[str], str], names: Sequence[str],
                      timeout_s: float, where: str,
                      say: Callable[[str], None] | None = None) -> float:
    """Wait until each of ``names`` has a liveliness token (``alive_key(name)``); return the
    seconds waited, or raise :class:`RigUnreachable` naming the missing ones. ``where`` (the
    endpoint and prefix) goes into the messages, which go to stderr unless ``say`` is given
    (a prompt to act, shown even when the run is quiet)."""
    say = say or (lambda text: print(text, file=sys.stderr, flush=True))
    t0 = time.monotonic()
    missing = list(names)
    say(f"waiting up to {timeout_s:g} s for {', '.join(names)} from outside ({where})")
    while True:
        for name in list(missing):
            replies = session.liveliness().get(alive_key(name), timeout=0.5)
            if any(r.ok is not None for r in replies):
                missing.remove(name)
                say(f"{name} joined from outside after {time.monotonic() - t0:.1f} s")
        if not missing:
            return time.monotonic() - t0
        if time.monotonic() - t0 >= timeout_s:
            raise RigUnreachable(
                f"--external: no process took the place of {', '.join(missing)} within "
                f"{timeout_s:g} s (no liveliness token {alive_key(missing[0])} at {where})")
        time.sleep(0.1)
