"""Node runner over zenoh: lockstep equals the in-process frame order, realtime paces, and
garbage from a rogue session changes nothing but the reject counters."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import textwrap
import time
from collections import defaultdict
from pathlib import Path

import bus_toy as toy
import msgpack
import pytest
from bus_harness import RigResult, run_toy_rig
from bus_rogue import MARK, Rogue
from msgspec.structs import replace

from bus.codec import Invalid, encode
from bus.keys import Keys
from bus.messages import Envelope, Event, LaneCommand, SensorFrame
from bus.runner import RunnerConfig, _Runner, missing, scenario_timing
from bus.session import free_port
from bus.signals import NODES

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent


def _rig_stream(result: RigResult) -> dict[str, list[Envelope]]:
    """The rig's own messages per key (rogue and node reports left out), wall clock zeroed."""
    out: dict[str, list[Envelope]] = defaultdict(list)
    for key, msg in result.stream:
        if msg.t_wall == MARK or (isinstance(msg, Event) and msg.kind == "node_report"):
            continue
        out[key].append(toy.strip_wall(msg))
    return out


def _reference(frames: int, nodes: tuple[str, ...], keys: Keys) -> dict[str, list[Envelope]]:
    out: dict[str, list[Envelope]] = defaultdict(list)
    for key, msg in toy.reference_run(frames, nodes, keys):
        out[key].append(toy.strip_wall(msg))
    return out


@pytest.mark.parametrize(
    "nodes",
    [
        NODES,
        ("plant", "lane_A", "lane_B"),
        ("plant", "lane_A", "lane_B", "virtual_sensor"),
    ],
    ids=["all", "plant+lanes", "no-supervisor"],
)
def test_lockstep_equals_inprocess_frame_order(nodes: tuple[str, ...]) -> None:
    frames = 40
    keys = Keys(f"test/lockstep{free_port()}")
    result = run_toy_rig(frames, nodes, "lockstep", keys=keys)
    got, want = _rig_stream(result), _reference(frames, nodes, keys)
    assert set(got) == set(want)
    for key in want:
        # Same messages, in the same order per key: each input came from the right frame.
        assert got[key] == want[key], key
    for name, rep in result.reports.items():
        assert rep.frames_stepped == frames, name
        assert rep.timeouts == 0 and rep.step_errors == 0, name
        assert rep.stopped_by == "end", name
        assert rep.rejects["total"] == 0, name


def test_node_reports_are_published_as_events() -> None:
    keys = Keys(f"test/reports{free_port()}")
    result = run_toy_rig(10, ("plant", "lane_A", "lane_B"), "lockstep", keys=keys)
    reports = {
        m.src: m.detail
        for _, m in result.stream
        if isinstance(m, Event) and m.kind == "node_report"
    }
    assert set(reports) == {"plant", "lane_A", "lane_B"}
    assert reports["plant"]["frames_stepped"] == 10
    assert reports["lane_A"]["rejects"]["total"] == 0


def test_realtime_paces_frames_on_the_clock() -> None:
    frames, rate = 50, 100.0
    t0 = time.monotonic()
    result = run_toy_rig(frames, NODES, "realtime", rate_hz=rate)
    elapsed = time.monotonic() - t0
    plant = result.reports["plant"]
    assert plant.frames_stepped == frames and plant.stopped_by == "end"
    # Frame k is not started before t0 + k/rate: the run cannot be faster than the clock.
    assert elapsed >= (frames - 1) / rate
    for name in ("lane_A", "lane_B", "virtual_sensor", "supervisor"):
        rep = result.reports[name]
        assert rep.step_errors == 0 and rep.last_frame == frames - 1, name
        assert rep.frames_stepped + rep.skipped >= frames - 1, name
    # lateness is measured from each frame's start to its outputs, so it is never zero, and a
    # frame counts as late exactly when it took longer than the period
    assert plant.max_lateness_ms > 0.0
    assert (plant.late_frames > 0) == (plant.max_lateness_ms > 1e3 / rate)
    # Where the time goes: process CPU, the frame's puts, and (followers) decoding.
    for name, rep in result.reports.items():
        assert rep.cpu_s > 0.0, name
        assert set(rep.publish_us) == {"mean", "p50", "p99", "p99_9", "max"}, name
        assert rep.publish_us["p50"] > 0.0, name
        if name != "plant":
            assert rep.decode_us["p50"] > 0.0, name
    # The plant's view of the loop: each frame's applied command, stamped as it arrived.
    loop = plant.loop_latency_us
    assert loop["p50"] > 0.0
    assert loop["max"] < 1e6 / rate * 50  # arrivals are tied to their own frame's sample
    # every frame from 2 on (frame 1 applies the lanes' start-up) is measured or a miss
    assert loop["n"] + plant.loop_misses == frames - 2
    # a lane's own part of it: its trigger arrived -> its command put, inside the loop of the
    # same frame (medians: one stalled frame on a loaded machine is a miss for the plant,
    # not part of its loop figures, but it is in the lane's)
    for lane in ("lane_A", "lane_B"):
        react = result.reports[lane].react_us
        assert 0.0 < react["p50"] < loop["p50"] + 1e6 / rate, lane


def _runner(name: str, mode: str, config: RunnerConfig | None = None) -> _Runner:
    """A runner that is never opened (no session): its frame bookkeeping only."""
    import threading

    from bus.runner import NodeBinding

    runner = _Runner(name, mode, None, Keys("test/needs"), threading.Event(),  # type: ignore[arg-type]
                     NodeBinding(object(), dict), NODES, 100, 100.0, config or RunnerConfig(),
                     (), time.monotonic)
    runner.alive = set(NODES)
    return runner


@pytest.mark.parametrize("name", ["lane_A", "lane_B", "virtual_sensor", "supervisor"])
def test_realtime_never_waits_for_an_earlier_frame(name: str) -> None:
    """Realtime steps on the trigger with the newest of the rest: of what lockstep waits
    for, only frame k's own upstream outputs remain (the assignment and estimate of k-1,
    which a late supervisor or estimator would hold up, are not waited for)."""
    k = 7
    lock, rt = _runner(name, "lockstep")._needs(k), _runner(name, "realtime")._needs(k)
    assert set(rt) == {(key, f) for key, f in lock if f == k}
    assert all(f == k for _, f in rt)
    keys = Keys("test/needs")
    if name.startswith("lane"):
        assert (keys.assignment, k - 1) in lock and (keys.virtual, k - 1) in lock
        assert not any(key in (keys.assignment, keys.virtual) for key, _ in rt)


def test_realtime_checks_outputs_on_a_sample_of_frames() -> None:
    cfg = RunnerConfig(check_frames=10)
    rt, lock = _runner("lane_A", "realtime", cfg), _runner("lane_A", "lockstep", cfg)
    checked = []
    for n in range(100):
        rt.report.frames_stepped = lock.report.frames_stepped = n
        assert lock._checks_outputs()
        if rt._checks_outputs():
            checked.append(n)
    assert checked == [*range(10), 10, 20, 30, 40, 50, 60, 70, 80, 90]
    off = _runner("lane_A", "lockstep", RunnerConfig(check_outputs=False))
    assert not off._checks_outputs()


def test_garbage_from_a_rogue_changes_nothing_but_the_counters() -> None:
    frames = 60
    keys = Keys(f"test/rogue{free_port()}")
    rogues: list[Rogue] = []

    def attack(session, keys):  # type: ignore[no-untyped-def]
        rogue = Rogue(session, keys, after=20)
        rogues.append(rogue)
        rogue.attack(rounds=2, last_frame=frames - 1)

    result = run_toy_rig(frames, NODES, "lockstep", keys=keys, during=attack)
    got, want = _rig_stream(result), _reference(frames, NODES, keys)
    for key in want:
        assert got[key] == want[key], key
    reasons: set[str] = set()
    for name, rep in result.reports.items():
        assert rep.frames_stepped == frames and rep.step_errors == 0, name
        assert rep.rejects["total"] > 0, name
        reasons |= set(rep.rejects["by_reason"])
    # Every kind of garbage the rogue sent to a key some node reads was counted as such.
    assert {
        "malformed",
        "not_a_map",
        "wrong_version",
        "missing_field",
        "extra_field",
        "wrong_type",
        "non_finite",
        "out_of_range",
        "too_large",
        "unknown_signal",
        "wrong_lane",
        "wrong_src",
        "wrong_channel",
        "bad_value",
        "stale_frame",
        "stale_epoch",
    } <= reasons
    plant = result.reports["plant"].rejects["by_key"]
    assert keys.inject_fault in plant and keys.lane_command("A") in plant


def _command(k: int, wf: float, lane: str = "A") -> LaneCommand:
    return LaneCommand(k=k, t=k * 0.01, src=f"lane_{lane}", lane=lane, wf_demand=wf,
                       mode="normal", role="active", epoch=0, limiter="speed")


def test_a_rejected_command_with_a_readable_frame_leaves_its_verdict() -> None:
    """The plant's lane command inputs want verdicts: a rejected payload whose frame can be
    read (a map, an integer k of the run) stands for that frame, counted as before; garbage
    leaves nothing; a valid message of the frame wins; order state stays with the valid."""
    r = _runner("plant", "lockstep")
    key, now = r.keys.lane_command("A"), time.time()
    r._admit(key, encode(_command(3, 0.5)), now)
    r._admit(key, encode(_command(4, math.nan)), now)  # NaN: a verdict for frame 4
    r._admit(key, encode(_command(3, 9.0)), now)  # frame 3 is in: counted, changes nothing
    r._admit(key, b"\xc1garbage", now)
    r._admit(key, msgpack.packb([1, 2]), now)
    r._admit(key, msgpack.packb({"k": "seven", "wf_demand": 0.5}), now)
    r._admit(key, encode(_command(250, math.nan)), now)  # beyond the run's 100 frames
    assert r.rejects.as_dict()["by_key"] == {key: {
        "malformed": 1, "non_finite": 2, "not_a_map": 1, "out_of_range": 1, "wrong_type": 1}}
    v = r.store.at(key, 4)
    assert isinstance(v, Invalid) and (v.k, v.src, v.reason) == (4, "lane_A", "non_finite")
    assert r.store.frames(key) == [3, 4]
    assert r.store.at(key, 3) == _command(3, 0.5)
    # lockstep still waits for a valid frame 4; stepping without one, the plant's frame 5
    # is handed the verdict
    assert missing(r.store, [(key, 3), (key, 4)]) == [(key, 4)]
    assert r.spec.assemble(r.store, 5, True, [], {})["commands"]["A"] == v
    # a valid command of frame 4 takes the verdict's place, and is not stale
    r._admit(key, encode(_command(4, 0.6)), now)
    assert r.store.at(key, 4) == _command(4, 0.6) and missing(r.store, [(key, 4)]) == []
    r._admit(key, encode(_command(9, math.inf)), now)
    r._admit(key, encode(_command(6, 0.7)), now)  # the verdict of 9 did not advance order
    assert r.store.at(key, 6) == _command(6, 0.7) and isinstance(r.store.at(key, 9), Invalid)
    assert "stale_frame" not in r.rejects.by_reason()


def test_inputs_without_verdicts_get_only_valid_messages() -> None:
    r = _runner("supervisor", "lockstep")
    key = r.keys.sensors(1)
    assert key not in r.verdict_keys and r.keys.lane_command("B") in r.verdict_keys
    frame = SensorFrame(k=2, t=0.02, src="plant", channel=1, values={"ngg": math.nan})
    r._admit(key, encode(frame), time.time())
    assert r.rejects.as_dict()["by_key"] == {key: {"non_finite": 1}}
    assert r.store.frames(key) == []


def test_scenario_timing_reads_frames_and_rate(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text('name = "x"\nduration_s = 2.5\nframe_rate_hz = 50\n')
    assert scenario_timing(p) == (126, 50.0)
    p.write_text('name = "x"\nduration_s = -1\n')
    with pytest.raises(Exception, match="duration_s"):
        scenario_timing(p)


def test_runner_config_validates() -> None:
    with pytest.raises(ValueError):
        RunnerConfig(gather_frac=2.0)
    with pytest.raises(ValueError, match="check_frames"):
        RunnerConfig(check_frames=0)
    with pytest.raises(ValueError, match="catch_up_frames"):
        RunnerConfig(catch_up_frames=33)
    with pytest.raises(ValueError):
        RunnerConfig(lockstep_timeout_s=float("nan"))


SCRIPT = textwrap.dedent("""
    import sys, threading
    sys.path.insert(0, {here!r})
    from bus_harness import run_toy_rig
    from bus_rogue import Rogue
    from bus.keys import Keys
    keys = Keys("test/exit{port}")
    def attack(session, keys):
        Rogue(session, keys, after=5).attack(rounds=1)
    r = run_toy_rig(15, ("plant", "lane_A", "lane_B"), "lockstep", keys=keys,
                    endpoint="tcp/127.0.0.1:{port}", during=attack)
    assert all(rep.frames_stepped == 15 for rep in r.reports.values())
    extra = [t.name for t in threading.enumerate() if t is not threading.main_thread()]
    print("threads", extra)
""")


def test_interpreter_exits_and_nothing_is_left_behind() -> None:
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT.format(here=str(HERE), port=port)],
        capture_output=True,
        text=True,
        timeout=90,
        env=env,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "threads []" in proc.stdout
    with socket.socket() as s:  # nothing listens on the rendezvous port any more
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is fine
        s.bind(("127.0.0.1", port))
        s.listen()


class HangingLane(toy.ToyLane):
    """A lane whose step blocks once, like a process that hangs and comes back."""

    def __init__(self, name: str, at_frame: int, hang_s: float) -> None:
        super().__init__(name)
        self.at_frame, self.hang_s = at_frame, hang_s

    def step(self, i: toy.LaneIn) -> toy.LaneOut:
        if i.own.k == self.at_frame:
            time.sleep(self.hang_s)
        return super().step(i)


def test_a_hung_node_costs_one_timeout_not_one_per_frame() -> None:
    frames, timeout = 40, 0.3
    config = RunnerConfig(lockstep_timeout_s=timeout, startup_timeout_s=10.0, linger_s=0.1)
    hang = HangingLane("B", at_frame=10, hang_s=2.0)
    result = run_toy_rig(
        frames,
        ("plant", "lane_A", "lane_B"),
        "lockstep",
        config=config,
        overrides={"lane_B": (hang, toy.LaneIn)},
    )
    plant = result.reports["plant"]
    assert plant.frames_stepped == frames and plant.stopped_by == "end"
    # While lane B hangs (2 s, ~7 timeouts' worth) the plant waited for it once.
    assert 1 <= plant.timeouts <= 2
    assert result.reports["lane_B"].frames_stepped == frames


class BehindLane(toy.ToyLane):
    """A lane whose step blocks once until the plant is ``behind`` frames further (and at
    least ``hang_s``): however the host schedules the threads, it wakes that many frames
    behind, the frames it missed already sent."""

    def __init__(self, name: str, at_frame: int, behind: int, plant: toy.ToyPlant,
                 hang_s: float) -> None:
        super().__init__(name)
        self.at_frame, self.behind, self.plant, self.hang_s = at_frame, behind, plant, hang_s
        self.hung_at: int | None = None

    def step(self, i: toy.LaneIn) -> toy.LaneOut:
        if self.hung_at is None and i.own.k >= self.at_frame:  # once, at its first from there
            self.hung_at = i.own.k
            time.sleep(self.hang_s)
            end = time.monotonic() + 10.0
            while self.plant.k < self.hung_at + self.behind and time.monotonic() < end:
                time.sleep(0.005)
            time.sleep(0.02)  # the plant's last puts on their way to this lane
        return super().step(i)


@pytest.mark.parametrize("catch_up", [30, 1])
def test_a_realtime_follower_a_few_frames_behind_steps_each_of_them(catch_up: int) -> None:
    """Lane B stalls until it is 5 frames behind (at 100 Hz, 50 ms): it then steps every
    frame it missed, in order, so its logic loses no time; with ``catch_up_frames=1`` it
    skips to the newest. Counted from its first frame: on a loaded host the plant's first
    frames can come out before the lane looks, and one that skips starts at the newest."""
    frames = 40
    config = RunnerConfig(startup_timeout_s=10.0, linger_s=0.1, catch_up_frames=catch_up)
    plant = toy.ToyPlant()
    hang = BehindLane("B", at_frame=10, behind=5, plant=plant, hang_s=0.04)
    result = run_toy_rig(frames, ("plant", "lane_A", "lane_B"), "realtime", config=config,
                         overrides={"plant": (plant, toy.PlantIn),
                                    "lane_B": (hang, toy.LaneIn)})
    rep = result.reports["lane_B"]
    assert rep.step_errors == 0 and rep.last_frame == frames - 1
    assert hang.hung_at is not None and hang.hung_at < frames - 5
    assert rep.frames_stepped + rep.skipped == frames - rep.first_frame
    if catch_up > 1:
        assert rep.skipped == 0
    else:
        assert rep.skipped >= 2


class NaNLane(toy.ToyLane):
    """A lane with a bug: one frame's command is NaN."""

    def step(self, i: toy.LaneIn) -> toy.LaneOut:
        out = super().step(i)
        if i.own.k == 5:
            out = toy.LaneOut(replace(out.command, wf_demand=math.nan), out.status)
        return out


def test_a_bad_output_is_counted_by_sender_and_receiver() -> None:
    config = RunnerConfig(lockstep_timeout_s=0.3, startup_timeout_s=10.0, linger_s=0.1)
    keys = Keys(f"test/nan{free_port()}")
    result = run_toy_rig(
        12,
        ("plant", "lane_A", "lane_B"),
        "lockstep",
        keys=keys,
        config=config,
        overrides={"lane_B": (NaNLane("B"), toy.LaneIn)},
    )
    key = keys.lane_command("B")
    assert result.reports["lane_B"].output_rejects["by_key"] == {key: {"non_finite": 1}}
    assert result.reports["plant"].rejects["by_key"] == {key: {"non_finite": 1}}
    assert result.reports["lane_A"].output_rejects["total"] == 0
    assert result.reports["plant"].frames_stepped == 12


class SlowFailingLane(toy.ToyLane):
    """A lane whose step takes ``STEP_S`` and raises at frames 3 and 7."""

    STEP_S = 0.02

    def step(self, i: toy.LaneIn) -> toy.LaneOut:
        time.sleep(self.STEP_S)
        if i.own.k in (3, 7):
            raise RuntimeError(f"bug at {i.own.k}")
        return super().step(i)


def test_reports_time_step_and_publish_apart_and_count_a_failing_step() -> None:
    config = RunnerConfig(lockstep_timeout_s=0.3, startup_timeout_s=10.0, linger_s=0.1)
    keys = Keys(f"test/spans{free_port()}")
    result = run_toy_rig(12, ("plant", "lane_A", "lane_B"), "lockstep", keys=keys,
                         config=config, overrides={"lane_B": (SlowFailingLane("B"), toy.LaneIn)})
    spans = {"mean", "p50", "p99", "p99_9", "max"}
    for name, rep in result.reports.items():
        assert set(rep.step_us) == spans and set(rep.publish_us) == spans, name
        assert rep.publish_us["max"] > 0.0, name
    a, b = result.reports["lane_A"], result.reports["lane_B"]
    assert set(a.react_us) == spans and a.step_errors == 0
    assert b.step_errors == 2 and b.first_error == "frame 3: RuntimeError: bug at 3"
    assert b.frames_stepped == 10 and b.published[
        keys.lane_command("B").removeprefix(keys.prefix + "/")] == 10
    # the step span is node.step alone, the publish span the encodes and puts after it
    assert b.step_us["p50"] >= SlowFailingLane.STEP_S * 1e6 > b.publish_us["p50"]
    assert a.step_us["p50"] < SlowFailingLane.STEP_S * 1e6


def test_step_times_keep_exact_mean_and_max_and_bounded_memory() -> None:
    from bus.runner import StepTimes

    st = StepTimes(keep=10)
    for i in range(100):
        st.add(i * 1e-6)
    s = st.summary_us()
    assert s["mean"] == 49.5 and s["max"] == 99.0
    assert 90.0 <= s["p50"] <= 99.0  # percentiles over the latest 10 only
    assert StepTimes().summary_us() == {}
