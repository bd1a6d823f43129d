"""Acceptance campaigns on the in-process rig (plant, lanes, virtual sensor, supervisor).

The hard-fault campaign forks two base manoeuvres at 10 random instants each (half inside
the load transients) and injects 10 random hard biases per fork (signal, channel, sign,
5-15 % of full load): 200 cases, 0.6 s simulated after each. Both campaigns use both cores.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from functools import cache

import msgspec
import pytest
from supervisor_campaign import (
    fork,
    fuel_step_summary,
    hard_campaign,
    make_rig,
    no_fault_run,
    run_file_scenario,
    scenario,
)

from bus.graph import NodeBinding
from bus.signals import SIGNALS
from supervisor.config import SupervisorConfig

pytestmark = pytest.mark.slow

FORKS, CASES_PER_FORK, HARD_SEEDS = 10, 10, (101, 102)
NO_FAULT_SEEDS = tuple(range(20))
FUEL_STEP_FRAC = 0.005
NPT_RATED = 7500.0


@cache
def _hard_results() -> tuple[list[dict], dict[str, float]]:
    with ProcessPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(hard_campaign, HARD_SEEDS, [FORKS] * 2, [CASES_PER_FORK] * 2))
    return [r for run in runs for r in run["results"]], runs[0]["full_load"]


def test_hard_faults_isolated_on_the_right_signal_and_channel() -> None:
    results, _ = _hard_results()
    assert len(results) >= 200
    assert {r["case"]["signal"] for r in results} == set(SIGNALS)
    assert {r["case"]["channel"] for r in results} == {1, 2}
    right = sum(r["right"] for r in results)
    wrong = [r for r in results if not r["right"]]
    assert right / len(results) >= 0.99, wrong[:5]


def test_hard_fault_on_active_channel_switches_inside_critical_time() -> None:
    results, _ = _hard_results()
    cfg = SupervisorConfig()
    active = [r for r in results if r["case"]["channel"] == {"A": 1, "B": 2}[r["active"]]]
    assert len(active) >= 50
    late = [r for r in active if r.get("switch_s") is None
            or r["switch_s"] > cfg.critical_time_s + 1e-9]
    assert not late, late[:3]
    # Power-turbine speed: the switch does not disturb it (against the same fork without
    # a fault) and it stays below the overspeed limit.
    for r in active:
        assert r["npt_dev"] <= 0.01 * NPT_RATED, r
        assert r["npt_max"] <= 1.1 * NPT_RATED


def test_fuel_step_at_the_switch_is_small() -> None:
    # The raw frame-to-frame change of the applied demand at the frame the plant first applies
    # the new lane's command: the standby offers the applied demand plus at most one frame of
    # its transfer ramp, whatever the faulty lane did in the frames before confirmation.
    results, full_load = _hard_results()
    summary = fuel_step_summary(results, full_load["wf"], FUEL_STEP_FRAC)
    assert summary["switches"] >= 50, summary
    # The summary also gives the new lane's first command against the fault-free fork
    # (``vs_ref``: the faulty lane's excursion, which the new lane's loops take out at their
    # own rate); it is reported (``pytest -s``), not bounded.
    print("fuel step at the switch:", summary)
    assert summary["raw_max"] <= FUEL_STEP_FRAC, summary


@cache
def _no_fault() -> list[dict]:
    with ProcessPoolExecutor(max_workers=2) as pool:
        return list(pool.map(no_fault_run, NO_FAULT_SEEDS))


def test_no_fault_campaign_declares_nothing() -> None:
    runs = _no_fault()
    assert len(runs) == 20
    assert max(r["deterioration"] for r in runs) > 0.01  # deteriorated engines included
    for r in runs:
        assert r["isolated"] == [] and r["switched"] == [] and r["lane_faults"] == [], r
        assert r["modes"] == ["normal"], r


def test_texh_drift_both_soft_then_hard() -> None:
    tape = run_file_scenario("texh_drift_both", duration_s=60.0)
    iso = [e for e in tape.kinds("fault_isolated") if e.detail["signal"] == "texh"]
    states = [e.detail["state"] for e in iso]
    assert states[:2] == ["soft", "soft"] and states[2:4] == ["hard", "hard"], states
    assert all(e.detail["reason"] == "common_mode" for e in iso)
    onset = next(e.k for e in tape.events if e.kind == "fault_injected")
    assert onset <= iso[0].k < iso[2].k
    cons = next(a for a in tape.assignment if a.k >= iso[0].k)
    assert cons.mode == "conservative"
    assert cons.sources["A"]["texh"] == "own"
    after = next(a for a in tape.assignment if a.k >= iso[3].k)
    assert after.sources["A"]["texh"] == after.sources["B"]["texh"] == "virtual"
    assert after.kappa["texh"] == 0.0
    kappa = [a.kappa["texh"] for a in tape.assignment if iso[0].k <= a.k < iso[2].k]
    assert min(kappa) < 1.0  # the tuner is told to trust the drifting sensor less
    assert not [e for e in tape.kinds("fault_isolated") if e.detail["signal"] != "texh"]


def test_cdp_texh_abrupt_both_replaced_in_order() -> None:
    tape = run_file_scenario("cdp_texh_abrupt", duration_s=40.0)
    iso = [(e.k, e.detail["signal"], e.detail["channel"], e.detail["state"])
           for e in tape.kinds("fault_isolated")]
    by = {(s, c): k for k, s, c, st in iso if st == "hard"}
    assert set(by) == {("p3", 1), ("p3", 2), ("texh", 1), ("texh", 2)}, iso
    assert max(by[("p3", 1)], by[("p3", 2)]) < min(by[("texh", 1)], by[("texh", 2)])
    onsets = {e.detail["fault"]["signal"]: e.k for e in tape.events
              if e.kind == "fault_injected"}
    assert by[("p3", 1)] - onsets["p3"] <= 10 and by[("texh", 1)] - onsets["texh"] <= 10
    final = tape.assignment[-1]
    for lane in ("A", "B"):
        assert final.sources[lane]["p3"] == final.sources[lane]["texh"] == "virtual"
    assert final.mode == "conservative"
    assert final.channels["p3"] == final.channels["texh"] == ()


def _lane_fault_run(kind: str) -> tuple[list, list, int, list]:
    sc = scenario(7, 8.0)
    rig, tape = make_rig(sc)
    k_fault = 500
    for _ in range(k_fault):
        rig.step()
    rig, tape = fork(rig)
    lane = rig.nodes["lane_A"]
    last: dict[str, object] = {}

    class Broken:
        def step(self, inputs):  # type: ignore[no-untyped-def]
            out = lane.node.step(inputs)
            if kind == "stop":  # keeps repeating its last command and heartbeat
                return last.setdefault("out", out)
            return msgspec.structs.replace(
                out, command=msgspec.structs.replace(out.command, wf_demand=math.nan))

    # a stand-in for a broken process: what it publishes goes through the edge
    rig.nodes["lane_A"] = NodeBinding(Broken(), lane.make_inputs, checked=True)
    for _ in range(200):
        rig.step()
    rejects = rig.scheduler.rejects.as_dict()["by_key"]
    assert rejects == ({} if kind == "stop" else {rig.keys.lane_command("A"): {"non_finite": 200}})
    return (tape.kinds("lane_fault"), tape.actuator, k_fault,
            tape.kinds("fuel_source_changed", src="plant"))


@pytest.mark.parametrize("kind", ["stop", "nan"])
def test_lane_that_stops_or_returns_nan_is_replaced(kind: str) -> None:
    faults, actuator, k_fault, fuel = _lane_fault_run(kind)
    assert [(e.detail["lane"], e.detail["fault"]) for e in faults] == [
        ("A", "stopped" if kind == "stop" else "invalid")]
    cfg = SupervisorConfig()
    limit = (cfg.lane.command_deadline_frames + 1 if kind == "stop"
             else cfg.lane.invalid_persistence)
    assert faults[0].k - k_fault <= limit
    switched = next(a for a in actuator if a.lane == "B" and a.source == "assigned")
    assert switched.k == faults[0].k + 1
    assert all(a.lane == "B" for a in actuator if a.k > switched.k)
    assert all(math.isfinite(a.wf_demand) for a in actuator)
    if kind == "nan":  # the plant falls back at once: the edge's verdict reached it
        first = next(a for a in actuator if a.k == k_fault + 1)
        assert (first.source, first.lane) == ("other_lane", "B")
        why = next(e for e in fuel if e.k == k_fault + 1).detail["reason"]
        assert why.startswith("lane A: rejected at the edge (non_finite)")
