"""Frames the host made late are marked: no sensor or lane fault is confirmed on them, and
nothing of them is carried after (supervisor/rig_timing.py, wired in Supervisor.step)."""

from __future__ import annotations

from collections.abc import Callable

import msgspec
import pytest
from supervisor_synth import SIGMA_A, SynthRig, step_fault

from bus.errors import ConfigError
from supervisor.config import SupervisorConfig, load_supervisor_config
from supervisor.node import SupervisorOutputs
from supervisor.rig_timing import OVERLOADED, TIMING_OK, RigTimingConfig, RigTimingWatch

DT = 0.01
T0 = 1000.0  # the synthetic rig's wall clock at frame 0 (supervisor_synth)
LAG = 0.004  # a healthy realtime supervisor steps a frame a few ms after its sample


def on_time(k: int) -> float:
    return T0 + k * DT


def stalled(k0: int, stall_s: float, burst_s: float = 0.001) -> Callable[[int], float]:
    """Sample times of a plant stopped at frame ``k0`` for ``stall_s`` that then bursts
    (one frame per ``burst_s``) until it is back on its schedule."""
    return lambda k: on_time(k) if k < k0 else max(
        on_time(k), on_time(k0) + stall_s + (k - k0) * burst_s)


# -- the watch alone ----------------------------------------------------------------------

def test_without_a_step_time_no_frame_is_ever_marked() -> None:
    w = RigTimingWatch(100.0)
    sample = stalled(100, 0.5)
    assert all(w.step(k, sample(k), None) == [] and not w.marked for k in range(400))
    assert w.stats()["rig_marked_frames"] == 0


def test_on_time_frames_are_not_marked() -> None:
    w = RigTimingWatch(100.0)
    for k in range(1000):  # jitter below the bound: 2 frames of lag at most
        assert w.step(k, on_time(k) + (k % 3) * 1e-3, on_time(k) + LAG + (k % 7) * 2e-3) == []
        assert not w.marked
    assert w.stats() == {"rig_marked_frames": 0, "rig_late_frames": 0,
                         "rig_overloaded_episodes": 0, "rig_skipped_frames": 0}


def test_the_first_frames_are_a_start_up_not_an_overload() -> None:
    """A supervisor's first steps are slow by themselves (set-up): no episode for them."""
    w = RigTimingWatch(100.0)
    grace = RigTimingConfig().startup_frames
    for k in range(500, 700):  # a restarted supervisor's first frame is not 0
        lag = 0.065 if k < 500 + grace else LAG
        assert w.step(k, on_time(k), on_time(k) + lag) == []
    assert w.step(700, on_time(700), on_time(700) + 0.065)[0].kind == OVERLOADED


def test_a_plant_stall_is_one_episode_raised_then_cleared() -> None:
    cfg = RigTimingConfig()
    w = RigTimingWatch(100.0, cfg)
    sample = stalled(300, 0.5)
    events, marked = [], []
    for k in range(600):
        events += w.step(k, sample(k), sample(k) + LAG)
        if w.marked:
            marked.append(k)
    assert [e.kind for e in events] == [OVERLOADED, TIMING_OK]
    up, down = events
    assert up.k == 300 and up.detail["plant_late_ms"] == 500.0
    # late while more than 3 frames (30 ms) behind: the burst of 1 ms per frame catches up
    # 9 ms per frame, so frames 300..352 are late
    late = [k for k in range(300, 600) if sample(k) - on_time(k) > 3 * DT]
    assert late == list(range(300, 353))
    assert down.k == late[-1] + cfg.clear_frames and down.detail["late_frames"] == len(late)
    assert marked == list(range(300, down.k + 1))
    assert w.stats()["rig_marked_frames"] == len(marked)
    assert w.stats()["rig_overloaded_episodes"] == 1


def test_a_lagging_or_skipping_supervisor_marks_its_frames() -> None:
    w = RigTimingWatch(100.0)
    kinds = []
    for k in range(100):
        kinds += [e.kind for e in w.step(k, on_time(k), on_time(k) + (0.05 if k == 50 else LAG))]
    assert kinds == [OVERLOADED, TIMING_OK] and w.late_frames == 1
    w2 = RigTimingWatch(100.0)
    for k in [*range(50), *range(60, 120)]:  # frames 50..59 never seen
        w2.step(k, on_time(k), on_time(k) + LAG)
    assert w2.episodes == 1 and w2.late_frames == 1 and w2.skipped_frames == 10
    assert w2.marked_frames == 1 + RigTimingConfig().clear_frames


# -- in the supervisor --------------------------------------------------------------------

def _run(frames: int, sample: Callable[[int], float], *, lanes_silent: range = range(0),
         glitch: range = range(0), realtime: bool = True,
         rig: SynthRig | None = None, a_late: frozenset[int] = frozenset()) -> SynthRig:
    """SynthRig frames with the sample times ``sample(k)``, stepped ``LAG`` after them
    (``realtime``), lane commands missing over ``lanes_silent`` (both lanes behind the
    stall), lane A's command late at the frames ``a_late`` (a lossy link: its previous one
    is the newest) and a hard-sized glitch on p3/1 over ``glitch`` (readings of the stall)."""
    rig = rig or SynthRig(seed=21, faults={("p3", 1): lambda k: (
        15.0 * SIGMA_A["p3"] if k in glitch else 0.0)})
    prev: tuple[dict, dict] = ({}, {})
    for _ in range(frames):
        k = rig.k
        inp = rig.frame_inputs(k)
        sensors = tuple(msgspec.structs.replace(f, t_wall=sample(k)) for f in inp.sensors)
        cmds, status = dict(inp.lane_commands), dict(inp.lane_status)
        if k in lanes_silent:  # their newest is what they sent before the stall
            cmds, status = dict(prev[0]), dict(prev[1])
        else:
            if k in a_late:
                cmds["A"] = prev[0]["A"]
            prev = (cmds, status)
        inp = msgspec.structs.replace(inp, sensors=sensors, lane_commands=cmds,
                                      lane_status=status,
                                      now_wall=sample(k) + LAG if realtime else None)
        o: SupervisorOutputs = rig.sup.step(inp)
        rig.last_epoch = o.assignment.epoch
        rig.outputs.append(o)
        rig.k += 1
    return rig


def _kinds(rig: SynthRig) -> list[str]:
    skip = {"supervisor_started", "coefficient_monitor", "coefficient_point", "decision"}
    return [e.kind for e in rig.events() if e.kind not in skip]


def test_a_stall_of_the_whole_rig_is_no_lane_and_no_sensor_fault() -> None:
    stall = dict(sample=stalled(300, 0.5), lanes_silent=range(300, 320), glitch=range(300, 330))
    rig = _run(700, **stall)
    assert _kinds(rig) == [OVERLOADED, TIMING_OK]
    assert rig.outputs[-1].assignment.active_lane == "A"
    assert all(st == ("ok", "ok") for st in msgspec.structs.astuple(
        rig.outputs[-1].diagnosis.state))
    assert rig.sup.stats()["rig_marked_frames"] > 50
    # the same inputs without the host's timing (in process): both lanes stopped, p3 failed
    blind = _run(700, **stall, realtime=False)
    kinds = _kinds(blind)
    assert kinds.count("lane_fault") == 2 and "fault_isolated" in kinds
    assert OVERLOADED not in kinds and blind.sup.stats()["rig_marked_frames"] == 0


def test_diagnosis_resumes_after_an_episode_with_nothing_carried() -> None:
    """A fault-sized glitch during the episode leaves nothing: a real fault just after it
    is isolated at the same frame, the same way, as on the same stall without the glitch."""
    def stall_then_fault(glitch: range) -> SynthRig:
        rig = _run(400, stalled(300, 0.5), glitch=glitch)
        end = next(e.k for e in rig.events(TIMING_OK))
        assert end < 400 and not rig.events("fault_confirmed")
        rig.faults[("p3", 1)] = step_fault(end + 1, 15.0 * SIGMA_A["p3"])
        return _run(200, on_time, rig=rig)

    glitched, quiet = stall_then_fault(range(330, 370)), stall_then_fault(range(0))
    iso = [r.events("fault_isolated") for r in (glitched, quiet)]
    assert iso[0] and [(e.k, e.detail) for e in iso[0]] == [(e.k, e.detail) for e in iso[1]]
    # the glitch is fault-sized: without the host's timing it is isolated
    blind = _run(400, stalled(300, 0.5), glitch=range(330, 370), realtime=False)
    assert [e.k for e in blind.events("fault_isolated")][:1] < [370]
    assert blind.events("fault_isolated")


def test_a_lane_that_stays_silent_after_the_episode_is_a_fault() -> None:
    rig = _run(700, stalled(300, 0.5), lanes_silent=range(300, 700))
    end = next(e.k for e in rig.events(TIMING_OK))
    faults = rig.events("lane_fault")
    assert sorted(e.detail["lane"] for e in faults) == ["A", "B"]
    deadline = SupervisorConfig().lane.command_deadline_frames
    assert all(e.k == end + deadline + 1 for e in faults)


def test_late_commands_before_an_episode_still_count_after_it() -> None:
    """Only the marked frames' own counts go: a lossy lane late twice before an episode
    and once after it is flagged (3 in the window), the misses of the episode do not count."""
    late = frozenset({100, 110, 121, 122, 123, 124, 150})  # 121-124: inside the episode
    rig = _run(200, stalled(120, 0.1), a_late=late)
    ep = [(e.kind, e.k) for e in rig.events() if e.kind in (OVERLOADED, TIMING_OK)]
    assert ep[0] == (OVERLOADED, 120) and ep[1][0] == TIMING_OK and ep[1][1] < 150
    assert [(e.detail["lane"], e.k, e.detail["missed"]) for e in rig.events("lane_late")] == [
        ("A", 150, 3)]
    # with the episode's misses counted, the lane would have been flagged inside it
    blind = _run(200, stalled(120, 0.1), a_late=late, realtime=False)
    assert [e.k for e in blind.events("lane_late")] == [121]


def test_the_bounds_come_from_the_supervisor_table() -> None:
    """``[supervisor.rig_timing]`` reaches the supervisor's watch: a longer ``clear_frames``
    ends the same episode later; a bad value is a one-line error naming the field."""
    def cleared_at(table: dict[str, object]) -> int:
        cfg = load_supervisor_config({"rig_timing": table}, "scenario.toml")
        rig = _run(600, stalled(300, 0.5), rig=SynthRig(seed=21, config=cfg))
        return next(e.k for e in rig.events() if e.kind == TIMING_OK)

    assert load_supervisor_config({}, "s.toml").rig_timing == RigTimingConfig()
    assert cleared_at({"clear_frames": 60}) == cleared_at({}) + 40
    for table, field in (({"late_frames": 0.0}, "late_frames"),
                         ({"clear_frames": 0}, "clear_frames"),
                         ({"window_frames": 1}, "window_frames"),
                         ({"late_frame": 3.0}, "late_frame")):
        with pytest.raises(ConfigError, match=f"scenario.toml.*{field}") as info:
            load_supervisor_config({"rig_timing": table}, "scenario.toml")
        assert "\n" not in str(info.value)
