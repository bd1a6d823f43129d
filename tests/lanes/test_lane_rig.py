"""Acceptance through the Plant node and the in-process rig: sensor noise, dead time and bias,
the plant's valve, its command choice and frame order, both lanes on their own channels.

One run per setting set (module fixtures): trimmed at full load, block load rejection to 10 %
at 2 s, block load acceptance back to 100 % at 17 s. A third run switches the active lane at
several moments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import msgspec
import pytest

from bus import codec
from bus.messages import Actuator, LaneCommand, LaneStatus
from deploy.rig.inprocess import build_rig, fixed_assignment
from lanes import LaneConfig
from lanes.law import decel_schedule
from plant.engine import EngineParams
from plant.scenario import scenario_from_table

CFG = LaneConfig()
W_FULL = CFG.wf_full_load_kgps
N_RATED = EngineParams().npt_rated_rpm
RATE = 100.0
K_REJ, K_ACC, DURATION = 200, 1700, 40.0
BUMP_MAX = 0.005 * W_FULL
RAMP = CFG.transfer_rate_per_s * W_FULL / RATE  # standby offer, per frame


@dataclass
class RigRun:
    npt: list[float] = field(default_factory=list)  # true, pu of rated
    truth: list[dict[str, float]] = field(default_factory=list)
    actuator: list[Actuator] = field(default_factory=list)
    commands: list[dict[str, LaneCommand]] = field(default_factory=list)
    statuses: list[dict[str, LaneStatus]] = field(default_factory=list)
    active: list[str] = field(default_factory=list)  # lane whose command frame k decides


def run_rig(mode: str = "normal", switch_frames: tuple[int, ...] = (), seed: int = 1,
            duration_s: float = DURATION, sensor_faults: tuple[dict, ...] = ()) -> RigRun:
    table = {
        "name": "lane_acceptance", "description": "rejection then acceptance",
        "duration_s": duration_s, "seed": seed, "frame_rate_hz": RATE,
        "load": {"initial_frac": 1.0, "changes": [{"t_s": K_REJ / RATE, "frac": 0.1},
                                                  {"t_s": K_ACC / RATE, "frac": 1.0}]},
        "sensor_faults": list(sensor_faults),
    }
    scenario = scenario_from_table(table, "<lane acceptance>")
    rig = build_rig(scenario, sink=lambda key, msg: None)
    epoch, active = 0, "A"
    base = fixed_assignment()
    if mode != "normal":
        epoch += 1
        rig.assignment = msgspec.structs.replace(base, epoch=epoch, mode=mode)
    run = RigRun()
    for k in range(scenario.frames):
        fr = rig.step()
        run.truth.append(fr.truth.values)
        run.npt.append(fr.truth.values["npt"] / N_RATED)
        run.actuator.append(fr.actuator)
        run.commands.append(dict(fr.commands))
        run.statuses.append(dict(fr.statuses))
        if k in switch_frames:  # a supervisor stand-in: the decision of frame k
            epoch += 1
            active = "B" if active == "A" else "A"
            rig.assignment = msgspec.structs.replace(base, k=k, t=k / RATE, epoch=epoch,
                                                 active_lane=active, mode=mode)
        run.active.append(active)
    return run


@pytest.fixture(scope="module")
def normal() -> RigRun:
    return run_rig("normal")


@pytest.fixture(scope="module")
def conservative() -> RigRun:
    return run_rig("conservative")


def recovery_s(npt: list[float], k0: int, k1: int, tol: float = 0.01) -> float:
    out = [k for k in range(k0, k1) if abs(npt[k] - 1.0) > tol]
    return math.inf if not out or out[-1] == k1 - 1 else (out[-1] + 1 - k0) / RATE


def limiter_seconds(run: RigRun, k0: int, k1: int) -> dict[str, float]:
    secs: dict[str, float] = {}
    for k in range(k0, k1):
        name = run.commands[k]["A"].limiter
        secs[name] = secs.get(name, 0.0) + 1.0 / RATE
    return secs


def test_rejection_through_the_rig(normal: RigRun) -> None:
    peak = max(normal.npt[K_REJ:K_ACC])
    assert 1.02 < peak <= 1.10
    assert max(v["flameout"] for v in normal.truth) == 0.0
    assert recovery_s(normal.npt, K_REJ, K_ACC) < 10.0
    # Fuel never under the deceleration schedule (true Ngg and P3; the lane sees lagged,
    # noisy readings, hence a small tolerance).
    dec = decel_schedule(CFG)
    worst = min(
        normal.actuator[k].wf_applied - dec(normal.truth[k]["ngg"]) * normal.truth[k]["p3"] * 1e-6
        for k in range(K_REJ, K_ACC))
    assert worst > -0.005 * W_FULL
    assert limiter_seconds(normal, K_REJ, K_ACC).get("decel", 0.0) > 0.5


def test_acceptance_through_the_rig(normal: RigRun) -> None:
    n = len(normal.npt)
    dip = min(normal.npt[K_ACC:])
    assert 0.5 < dip < 0.98
    assert recovery_s(normal.npt, K_ACC, n) < 16.0
    assert max(v["flameout"] for v in normal.truth) == 0.0
    secs = limiter_seconds(normal, K_ACC, n)
    assert secs.get("accel", 0.0) >= 0.1
    assert max(secs.get(x, 0.0) for x in ("texh_max", "p3_max", "ngg_max")) >= 0.1


def test_conservative_through_the_rig(normal: RigRun, conservative: RigRun) -> None:
    assert all(c["A"].mode == "conservative" for c in conservative.commands[1:])
    n = len(normal.npt)
    assert min(conservative.npt[K_ACC:]) < min(normal.npt[K_ACC:])  # slower
    for sig, gap in (("p3", 0.02e6), ("ngg", 50.0), ("texh", 10.0)):  # more margin
        assert (max(v[sig] for v in conservative.truth[K_ACC:])
                < max(v[sig] for v in normal.truth[K_ACC:]) - gap)
    assert max(conservative.npt[K_REJ:K_ACC]) <= 1.10
    assert max(v["flameout"] for v in conservative.truth) == 0.0
    assert recovery_s(conservative.npt, K_ACC, n) > recovery_s(normal.npt, K_ACC, n)


SWITCHES = (150, K_REJ + 8, K_REJ + 60, K_ACC + 30, K_ACC + 300, K_ACC + 800)


def test_lane_switches_through_the_rig_are_bumpless() -> None:
    run = run_rig("normal", switch_frames=SWITCHES)
    seen = set()
    for ks in SWITCHES:
        old = run.active[ks - 1]
        new = run.active[ks]
        assert new != old
        # The plant applies the new lane's command of frame ks instead of the old lane's.
        assert run.actuator[ks + 1].lane == new
        # The applied demand steps by at most 0.5 % of full-load fuel; the new lane's command
        # is the old lane's but for the old lane's own motion in that frame beyond one ramp.
        step = abs(run.actuator[ks + 1].wf_demand - run.actuator[ks].wf_demand)
        assert step <= BUMP_MAX, (ks, step / W_FULL)
        bump = abs(run.commands[ks][new].wf_demand - run.commands[ks][old].wf_demand)
        own = abs(run.commands[ks][old].wf_demand - run.actuator[ks].wf_demand)
        assert bump <= BUMP_MAX + max(0.0, own - RAMP), (ks, bump / W_FULL)
        seen.add(run.commands[ks][old].limiter)
    # The moments covered steady control, the schedules and a limiter loop.
    assert {"speed", "decel", "accel"} <= seen
    assert seen & {"texh_max", "p3_max", "ngg_max"}
    assert max(run.npt[K_REJ:K_ACC]) <= 1.10


def test_own_speed_probe_out_of_range_falls_back_to_the_other_channel() -> None:
    # Lane A's Npt probe fails out of range at 1 s; the rejection at 2 s is still caught,
    # on channel 2's reading through the cross-lane link.
    fault = {"signal": "npt", "channel": 1, "kind": "out_of_range", "start_s": 1.0}
    run = run_rig("normal", duration_s=6.0, sensor_faults=(fault,))
    k_fault = round(1.0 * RATE)
    assert run.statuses[k_fault - 5]["A"].fallbacks == {}
    for k in range(k_fault + 5, len(run.npt)):
        assert run.statuses[k]["A"].fallbacks == {"npt": "other"}
        assert run.statuses[k]["A"].sources["npt"] == "other"
        assert run.statuses[k]["B"].fallbacks == {}
    assert max(run.npt[K_REJ:]) <= 1.10
    assert max(v["flameout"] for v in run.truth) == 0.0


def test_lane_outputs_are_valid_bus_messages(normal: RigRun) -> None:
    for k in range(0, len(normal.commands), 97):
        for lane in ("A", "B"):
            cmd, status = normal.commands[k][lane], normal.statuses[k][lane]
            assert codec.decode(codec.encode(cmd), LaneCommand) == cmd
            assert codec.decode(codec.encode(status), LaneStatus) == status
            assert status.heartbeat == k + 1
            assert status.fallbacks == {}


def summary(run: RigRun, mode: str) -> str:
    """The figures docs/control.md quotes for the rig (``python tests/lanes/test_lane_rig.py``)."""
    n = len(run.npt)
    far_lbo = EngineParams().far_lbo
    min_far = min(v["far"] for v in run.truth[K_REJ:K_ACC]) / far_lbo
    return (f"| {mode} | {100 * max(run.npt[K_REJ:K_ACC]):.1f} "
            f"| {recovery_s(run.npt, K_REJ, K_ACC):.1f} | {min_far:.2f} "
            f"| {100 * min(run.npt[K_ACC:]):.1f} | {recovery_s(run.npt, K_ACC, n):.1f} "
            f"| {max(v['p3'] for v in run.truth[K_ACC:]) / 1e6:.3f} "
            f"| {max(v['ngg'] for v in run.truth[K_ACC:]):.0f} "
            f"| {max(v['texh'] for v in run.truth[K_ACC:]):.0f} |")


if __name__ == "__main__":
    print("| set | rejection: Npt peak [%] | back within 1 % [s] | min FAR / FAR_lbo "
          "| acceptance: Npt dip [%] | back within 1 % [s] | max P3 [MPa] | max Ngg [rpm] "
          "| max Texh [K] |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for m in ("normal", "conservative"):
        print(summary(run_rig(m), m))
    sw = run_rig("normal", switch_frames=SWITCHES)
    for ks in SWITCHES:
        old, new = sw.active[ks - 1], sw.active[ks]
        bump = abs(sw.commands[ks][new].wf_demand - sw.commands[ks][old].wf_demand)
        print(f"switch {old}->{new} at t={ks / RATE:.2f} s ({sw.commands[ks][old].limiter} in "
              f"charge): bump {100 * bump / W_FULL:.3f} % of full-load fuel")
