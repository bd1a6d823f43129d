"""Supervisor restarts and lanes that come back: retained assignment, epochs, rejoin hold-off."""

from __future__ import annotations

import msgspec

from bus.messages import Actuator, Assignment
from bus.signals import SIGNALS
from supervisor.config import SupervisorConfig
from tests.supervisor.supervisor_synth import SynthRig

HOLDOFF = SupervisorConfig().lane.rejoin_holdoff_frames


def test_a_lane_that_comes_back_rejoins_as_standby_after_the_holdoff() -> None:
    rig = SynthRig(seed=7, lane_alive={"A": lambda k: not 300 <= k < 350})
    out = rig.run(350 + HOLDOFF + 50)
    assert [e.detail["lane"] for e in rig.events("lane_fault")] == ["A"]
    rejoined = rig.events("lane_rejoined")
    assert [(e.detail["lane"], e.detail["fault"], e.detail["role"]) for e in rejoined] == [
        ("A", "stopped", "standby")]
    assert rejoined[0].k == 350 + HOLDOFF
    assert out[-1].assignment.active_lane == "B"  # control does not move back by itself
    assert out[-1].diagnosis.extra["lane_fault"] == {"A": "", "B": ""}


def test_a_flapping_lane_does_not_rejoin() -> None:
    # down past the command deadline, up for half the hold-off, again and again
    down = SupervisorConfig().lane.command_deadline_frames + 5
    period = HOLDOFF // 2 + down
    rig = SynthRig(seed=7, lane_alive={"A": lambda k: k < 300 or (k - 300) % period >= down})
    out = rig.run(300 + 6 * period)
    assert rig.events("lane_rejoined") == []
    assert out[-1].diagnosis.extra["lane_fault"]["A"] == "stopped"
    assert len(rig.events("lane_switched")) == 1


def test_restarted_supervisor_resumes_the_retained_assignment_above_its_epoch() -> None:
    retained = Assignment(
        k=4999, t=49.99, src="supervisor", epoch=7, active_lane="B", mode="normal",
        sources={"A": dict.fromkeys(SIGNALS, "own"), "B": dict.fromkeys(SIGNALS, "own")},
        kappa=dict.fromkeys(SIGNALS, 1.0), channels={s: (1, 2) for s in SIGNALS})
    rig = SynthRig(seed=3)
    rig.k = 5000  # joins a running rig
    rig.last_epoch = 7  # what the lanes act on
    rig.sup.resume(retained)
    out = rig.run(200)
    assert out[0].assignment.epoch == 8
    assert all(o.assignment.active_lane == "B" for o in out)
    assert rig.events("lane_fault") == []  # start-up grace from its own first frame
    assert [e.kind for e in rig.events() if e.kind == "supervisor_started"] == [
        "supervisor_started"]


def test_restart_without_retained_assignment_goes_above_the_epoch_in_use() -> None:
    rig = SynthRig(seed=3)
    rig.k, rig.last_epoch = 800, 12
    inp = rig.frame_inputs(rig.k)
    act = Actuator(k=800, t=8.0, src="plant", wf_demand=1.1, wf_applied=1.1, lane="A",
                   epoch=12, source="assigned")
    o = rig.sup.step(msgspec.structs.replace(inp, actuator=act))
    assert o.assignment.epoch == 13


def test_a_hung_supervisor_does_not_outdate_the_lanes_epoch() -> None:
    """After SIGCONT the supervisor skips to the newest frame: the epoch grace counts frames
    it stepped, so the lanes' commands on the epoch issued just before the hang are valid."""
    rig = SynthRig(seed=5, virtual_alive=lambda k: k < 300)
    rig.run(301)  # frame 300: the estimate is gone, a new epoch (conservative mode)
    assert rig.events("mode_changed")[-1].k == 300
    rig.epoch_offset = {"A": -1, "B": -1}  # the lanes never saw it before the hang
    rig.k += 100  # hung for a second
    rig.run(3)
    assert rig.events("lane_fault") == []
