"""Real-time priorities: which nodes get them, and what a refusal looks like."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

from deploy.priority import NODE_PRIORITY, RECORDER_PRIORITY, use_fifo, use_normal
from deploy.rig.launcher import node_command
from deploy.rig.options import DistributedOptions

NODES = ("plant", "lane_A", "lane_B", "virtual_sensor", "supervisor")


def test_the_critical_path_outranks_the_nodes_read_a_frame_later() -> None:
    p = NODE_PRIORITY
    assert p["plant"] > p["lane_A"] == p["lane_B"] > p["virtual_sensor"]
    assert p["lane_A"] > p["supervisor"]
    # the recorder (every key, a good part of a core at high rates) gives way to the loop,
    # not to the diagnosis nodes
    assert p["virtual_sensor"] < RECORDER_PRIORITY < p["lane_A"]
    assert set(p) == set(NODES)


@pytest.mark.parametrize("mode, priority, expect", [
    ("realtime", "fifo", True), ("realtime", "normal", False), ("lockstep", "fifo", False)])
def test_nodes_are_asked_for_fifo_only_in_a_realtime_run(
        tmp_path: Path, mode: str, priority: str, expect: bool) -> None:
    opts = DistributedOptions(scenario=tmp_path / "s.toml", mode=mode, out=tmp_path,
                              priority=priority)
    for name in NODES:
        cmd = node_command(name, opts, NODES)
        assert ("--rt-priority" in cmd) is expect
        if expect:
            assert cmd[cmd.index("--rt-priority") + 1] == str(NODE_PRIORITY[name])


def test_use_fifo_takes_effect_or_says_why_not() -> None:
    with pytest.raises(ValueError, match=r"1\.\.99"):
        use_fifo(0)
    seen: list[tuple[str, int]] = []

    def worker() -> None:  # a thread of its own: the test runner's stays untouched
        said = use_fifo(7)
        seen.append((said, os.sched_getscheduler(0)))
        use_normal()
        seen.append(("after", os.sched_getscheduler(0)))

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    (said, policy), (_, after) = seen
    if said.startswith("SCHED_FIFO"):
        assert said == "SCHED_FIFO 7" and policy == os.SCHED_FIFO
    else:  # not permitted here: normal priority, and the reason
        assert said.startswith("normal (") and policy == os.SCHED_OTHER
    assert after == os.SCHED_OTHER
