"""Actuator faults on the full in-process rig: found, classed and accommodated
(supervisor/actuator.py)."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bus.session import free_port
from deploy.outputs.files import ColumnSink
from deploy.rig.inprocess import run_scenario
from plant.scenario import scenario_from_table

ONSET_S = 1.5
BASE = """
name = "actuator"
description = ""
duration_s = 3.5
seed = 5
[load]
initial_frac = 0.8
changes = [{ t_s = 2.2, frac = 0.6 }]
"""


def run(fault: str) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    sc = scenario_from_table(tomllib.loads(BASE + fault), "actuator.toml")
    rec = ColumnSink()
    run_scenario(sc, rec, with_virtual=True, with_supervisor=True)
    return rec.events, rec.timeseries()


def fault(kind: str, onset_s: float = ONSET_S, **fields: Any) -> str:
    rows = "".join(f"{k} = {v!r}\n".replace("'", '"') for k, v in fields.items())
    return f"[[actuator_faults]]\nkind = \"{kind}\"\nstart_s = {onset_s}\n{rows}"


def of(events: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [e for e in events if e["kind"] == kind]


def test_no_actuator_alarm_without_a_fault() -> None:
    events, ts = run("")
    assert of(events, "actuator_fault") == []
    d = ts["supervisor/diagnosis"]
    assert max(d["extra.actuator.r_cross"]) < 6.0  # the threshold, k_sigma


def test_driver_open_on_the_active_lane_switches_inside_the_critical_time() -> None:
    events, ts = run(fault("driver_open", lane="A"))
    found = of(events, "actuator_fault")
    assert [(f["detail"]["class"], f["detail"]["lane"]) for f in found] == [("driver", "A")]
    onset = of(events, "fault_injected")[0]["k"]
    switch = of(events, "lane_switched")
    assert len(switch) == 1 and switch[0]["detail"]["to"] == "B"
    act = ts["plant/actuator"]
    applied = next(k for k, lane in zip(act["k"], act["lane"], strict=True)
                   if k >= onset and lane == "B")
    assert applied - onset <= 10  # 100 ms at 100 Hz, onset to the new lane's command applied
    i = list(act["k"]).index(applied)
    step = abs(act["wf_demand"][i] - act["wf_demand"][i - 1]) / act["wf_demand"][i - 1]
    assert step <= 0.005  # bumpless
    assert set(ts["supervisor/assignment"]["mode"]) == {"normal"}


def test_driver_open_on_the_standby_lane_is_found_without_a_switch() -> None:
    events, _ = run(fault("driver_open", lane="B"))
    assert [(f["detail"]["class"], f["detail"]["lane"]) for f in
            of(events, "actuator_fault")] == [("driver", "B")]
    assert of(events, "lane_switched") == []


@pytest.mark.parametrize(("kind", "fields", "finding"), [
    ("stuck", {}, "stuck"), ("sluggish", {"factor": 5.0}, "slow")])
def test_a_valve_fault_raises_the_alarm_without_a_switch(kind: str, fields: dict[str, Any],
                                                         finding: str) -> None:
    events, ts = run(fault(kind, onset_s=2.15, **fields))  # just before the load step
    found = of(events, "actuator_fault")
    assert [(f["detail"]["class"], f["detail"]["finding"]) for f in found] == [
        ("valve", finding)]
    assert of(events, "lane_switched") == []
    assert set(ts["plant/actuator"]["lane"][1:]) == {"A"}
    modes = of(events, "mode_changed")
    assert modes and modes[-1]["detail"]["to"] == "conservative"  # the fail-fixed policy
    assert f"fuel valve {finding}" in modes[-1]["detail"]["reason"]


def test_a_flow_loss_raises_the_alarm_without_a_switch() -> None:
    events, _ = run(fault("flow_loss", factor=0.92))
    found = of(events, "actuator_fault")
    assert [f["detail"]["class"] for f in found] == ["flow"]
    assert of(events, "lane_switched") == []


@pytest.mark.parametrize("channel", [1, 2])
def test_an_lvdt_fault_is_isolated_and_the_loop_closes_on_the_other_channel(
        channel: int) -> None:
    events, ts = run(fault("lvdt_bias", channel=channel, value_pct=1.5))
    found = of(events, "actuator_fault")
    assert [(f["detail"]["class"], f["detail"]["channel"]) for f in found] == [
        ("lvdt", channel)]
    assert of(events, "lane_switched") == []
    # lane A's loop closes on channel 1: a bias there moves the valve off the demand by the
    # bias until the channel is isolated, then the loop closes on channel 2
    truth, act = ts["plant/truth"], ts["plant/actuator"]
    ks = list(truth["k"])
    offset = np.asarray(truth["values.valve_pos"]) * 1.6 * 0.875 - np.asarray(act["wf_demand"])
    k_found = found[0]["k"]
    before = offset[ks.index(k_found - 3):ks.index(k_found + 1)].mean()
    after = offset[ks.index(k_found + 20):ks.index(k_found + 60)].mean()
    bias_kgps = 0.015 * 1.6 * 0.875
    assert abs(after) < 0.1 * bias_kgps
    if channel == 1:
        assert before < -0.5 * bias_kgps
    else:
        assert abs(before) < 0.25 * bias_kgps
    assert ts["supervisor/assignment"]["lvdt.A" if channel == 1 else "lvdt.B"][-1] == "other"


def test_lockstep_gives_the_inprocess_actuator_events_at_the_same_frames(
        tmp_path: Path) -> None:
    """Five processes over zenoh, frame for frame as in process: the open coil found, the
    lanes switched (the new message fields go through the codec both ways)."""
    scenario = tmp_path / "act.toml"
    scenario.write_text(BASE.replace("duration_s = 3.5", "duration_s = 1.0")
                        + fault("driver_open", onset_s=0.5, lane="A"))

    def events(mode: str) -> list[tuple[int, str, str, str]]:
        out = tmp_path / mode
        argv = [sys.executable, "-m", "deploy.cli", "run", str(scenario), "--mode", mode,
                "--out", str(out), "--no-plots", "--quiet"]
        if mode != "inprocess":
            argv += ["--endpoint", f"tcp/127.0.0.1:{free_port()}",
                     "--prefix", f"test/act{free_port()}"]
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=180, check=False)
        assert proc.returncode == 0, proc.stderr
        rows = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
        return [(e["k"], e["src"], e["kind"], json.dumps(e["detail"], sort_keys=True))
                for e in rows if e["kind"] != "node_report"]

    ref = events("inprocess")
    assert [kind for _, src, kind, _ in ref if src == "supervisor"].count("actuator_fault") == 1
    assert any(kind == "lane_switched" for _, _, kind, _ in ref)
    assert events("lockstep") == ref
