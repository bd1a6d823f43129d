"""Real-time scheduling of the rig's processes (Linux ``SCHED_FIFO``).

On a shared machine a realtime run's loop latency is set less by the code than by the
scheduler: with five Python processes woken by the same sensor burst, a lane waits for a
time slice behind the others (measured on 2 cores at 100 Hz, docs/performance.md: p99
16 ms at normal priority, 2 ms under ``SCHED_FIFO``). Fixed priorities put the critical path
first: the plant (which keeps the clock) above the lanes (sensors -> command), both above
the virtual sensor and supervisor, whose outputs are used one frame later by design.

``SCHED_FIFO`` needs ``CAP_SYS_NICE`` (root, or ``ulimit -r``); without it the node runs at
normal priority and its report says why. The kernel's real-time throttling
(``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) keeps a runaway node from
taking a whole core.

Threads inherit their creator's policy: set it on the main thread *before* the zenoh
session opens, so zenoh's own threads (which run the subscription callbacks) get it too.
"""

from __future__ import annotations

import argparse
import contextlib
import os
from typing import Final

NODE_PRIORITY: Final = {
    "plant": 40,
    "lane_A": 35,
    "lane_B": 35,
    "virtual_sensor": 20,
    "supervisor": 20,
}
"""``SCHED_FIFO`` priority of each node (1 lowest, 99 highest): critical path first."""
RECORDER_PRIORITY: Final = 30
"""The launcher's recorder: above the diagnosis nodes, below the loop. It records every key,
which at 500 Hz is a good part of a core; above the lanes it took 25 % of their frames
(docs/performance.md). The loop is timed by the plant itself (``bus.runner.LoopLatency``);
the recorder's stamps of a frame's sensors then wait behind the lanes' steps."""
POLICIES: Final = ("fifo", "normal")
"""``--priority`` choices: ``fifo`` the priorities above (the default of realtime runs),
``normal`` the time-sharing scheduler."""


def use_fifo(priority: int) -> str:
    """Run the calling thread, and threads it starts later, under ``SCHED_FIFO`` at
    ``priority`` (1-99). Returns what took effect: ``"SCHED_FIFO 35"``, or
    ``"normal (<why not>)"`` when the system refuses (never raises for that)."""
    if not 1 <= priority <= 99:
        raise ValueError(f"real-time priority must be in 1..99, got {priority}")
    if not hasattr(os, "sched_setscheduler"):
        return "normal (SCHED_FIFO not available on this platform)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return "normal (SCHED_FIFO not permitted: needs CAP_SYS_NICE or root)"
    except OSError as exc:
        return f"normal (SCHED_FIFO refused: {exc.strerror})"
    return f"SCHED_FIFO {priority}"


def use_normal() -> None:
    """Back to the normal time-sharing policy (for work after the measured part)."""
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))



def add_priority_argument(parser: argparse.ArgumentParser) -> None:
    """``--priority fifo|normal`` of the commands that launch a realtime rig."""
    parser.add_argument(
        "--priority", choices=POLICIES, default="fifo",
        help="realtime runs: fifo (default) runs the nodes under SCHED_FIFO, critical path "
        "first (needs root or CAP_SYS_NICE; refused -> normal, said in the node reports); "
        "normal: the time-sharing scheduler",
    )
