"""Rig runs that once made a wrong call: a healthy channel isolated, an actuator verdict
from a flow meter known bad, a common-mode declaration on a component fault, a real
overspeed read as a sensor fault. Each scenario is an acceptance campaign case, cut short."""

from __future__ import annotations

from typing import Any

from deploy.rig.inprocess import build_rig
from plant.scenario import scenario_from_table

HEALTH_WORN = {"comp_eff": 0.97791, "comp_flow": 0.99836, "ct_eff": 0.96077,
               "ct_flow": 0.97635, "comb_eff": 0.99916, "pt_eff": 0.98751}


def _run(table: dict[str, Any]) -> list:
    sc = scenario_from_table(table, table["name"])
    rig = build_rig(sc, with_virtual=True, with_supervisor=True)
    events = []
    for _ in range(sc.frames):
        events += rig.step().events
    return events


def _isolated(events: list) -> set[tuple[str, int]]:
    return {(e.detail["signal"], e.detail["channel"]) for e in events
            if e.kind == "fault_isolated"}


def test_the_healthy_wf_channel_is_not_isolated_when_the_tuner_reacquires() -> None:
    # acceptance_one_channel 00217: wf stuck on channel 1 right after a load step; a
    # component test at the new load closes into a re-acquisition with channel 1 isolated.
    # The anchored residuals once took the isolated channel's offset into the anchor and
    # isolated channel 2 (duplex, r 57) at 20.0 s.
    events = _run({
        "name": "one_channel_00217", "description": "wf stuck on channel 1",
        "duration_s": 22.0, "frame_rate_hz": 100.0, "seed": 1072755460,
        "ambient": {"t0_k": 279.54, "p0_pa": 91160.0},
        "health": HEALTH_WORN,
        "load": {"initial_frac": 0.102, "changes": [{"t_s": 13.45, "frac": 0.37},
                                                    {"t_s": 16.56, "frac": 0.136}]},
        "sensor_faults": [{"signal": "wf", "channel": 1, "kind": "stuck", "start_s": 14.57}]})
    assert _isolated(events) == {("wf", 1)}
    assert not [e for e in events if e.kind == "mode_changed"]
