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


def test_no_flow_verdict_from_a_flow_meter_known_bad() -> None:
    # acceptance_two_faults 00038: wf biased on channel 2, then on channel 1 by as much;
    # both isolated, the two bad channels agree again, and the flow check once compared the
    # valve with them (actuator_fault class flow at 22.2 s).
    events = _run({
        "name": "two_faults_00038", "description": "wf biased on both channels in turn",
        "duration_s": 24.0, "frame_rate_hz": 100.0, "seed": 2116226119,
        "ambient": {"t0_k": 306.05, "p0_pa": 104125.0},
        "health": {"comp_eff": 0.97253, "comp_flow": 0.97709, "ct_eff": 0.99207,
                   "ct_flow": 0.96128, "comb_eff": 0.99892, "pt_eff": 0.97235},
        "load": {"initial_frac": 0.378},
        "sensor_faults": [
            {"signal": "wf", "channel": 2, "kind": "bias", "start_s": 15.45, "value": 0.0394835},
            {"signal": "wf", "channel": 1, "kind": "bias", "start_s": 19.56,
             "value": 0.0399149}]})
    assert _isolated(events) == {("wf", 1), ("wf", 2)}
    assert not [e for e in events if e.kind == "actuator_fault"]
    checks = [(e.detail["state"], e.detail["wf_channels"]) for e in events
              if e.kind == "actuator_check"]
    assert checks == [("off", [1]), ("off", [])]


def test_a_compressor_efficiency_ramp_during_a_load_ramp_blames_no_sensor() -> None:
    # acceptance_component 00224: comp_eff loses 0.14 %/s from 15.9 s while the load ramps
    # up from 29.7 s. The tuner follows the loss into t3 alone; when t3 leaves the tuner,
    # its roll-back steps the model (ngg, npt, p3, t3, texh by 6-12 sigma_a in one frame),
    # which was once declared a common-mode t3 fault (35.43 s) and conservative mode.
    events = _run({
        "name": "component_00224", "description": "comp_eff ramp during a load ramp",
        "duration_s": 38.0, "frame_rate_hz": 100.0, "seed": 200694633,
        "ambient": {"t0_k": 268.87, "p0_pa": 103972.0},
        "health": {"comp_eff": 0.99036, "comp_flow": 0.99845, "ct_eff": 0.97727,
                   "ct_flow": 0.98841, "comb_eff": 0.99752, "pt_eff": 0.9749},
        "load": {"initial_frac": 0.152, "changes": [
            {"t_s": 18.28, "frac": 0.436, "ramp_s": 3.31},
            {"t_s": 29.69, "frac": 0.93, "ramp_s": 11.75}]},
        "component_faults": [{"param": "comp_eff", "kind": "deterioration", "start_s": 15.9,
                              "end_s": 43.62, "rate_per_s": -0.00135571}]})
    assert not [(e.t, e.kind) for e in events if e.kind in (
        "fault_confirmed", "fault_isolated", "lane_switched", "mode_changed")]


def test_a_real_overspeed_is_the_engine_not_two_failed_npt_sensors() -> None:
    # acceptance_actuator 00145: the valve sticks at 14.4 s, the load drops at 15.5 s, the
    # power turbine runs up through the npt span (9000 rpm) at 17.7 s. Both channels and
    # the model read it; npt was isolated on both channels and the lanes switched, which
    # cures nothing.
    events = _run({
        "name": "actuator_00145", "description": "stuck valve, load drop: overspeed",
        "duration_s": 19.0, "frame_rate_hz": 100.0, "seed": 585163099,
        "ambient": {"t0_k": 271.43, "p0_pa": 95733.0, "changes": [
            {"t_s": 1.41, "t0_k": 265.06, "p0_pa": 95733.0, "ramp_s": 12.19}]},
        "health": {"comp_eff": 0.99761, "comp_flow": 0.98949, "ct_eff": 0.98268,
                   "ct_flow": 0.97163, "comb_eff": 0.99098, "pt_eff": 0.97815},
        "load": {"initial_frac": 0.14, "changes": [{"t_s": 12.63, "frac": 0.494},
                                                   {"t_s": 15.46, "frac": 0.263}]},
        "actuator_faults": [{"kind": "stuck", "start_s": 14.42}]})
    assert [e.detail["class"] for e in events if e.kind == "actuator_fault"] == ["valve"]
    assert not [e for e in events if e.kind in ("fault_isolated", "lane_switched")]
    over = [e for e in events if e.kind == "overspeed"]
    assert [(e.detail["signal"], e.detail["state"]) for e in over] == [("npt", "begun")]
    assert 9000.0 < over[0].detail["value"] < 9100.0 and 17.0 < over[0].t < 18.5


def test_both_lvdts_failed_is_no_open_coil() -> None:
    # acceptance_actuator 00247: an LVDT drift on channel 1 during a load ramp; both LVDTs
    # end up failed and the loops close on the valve model, whose position is not the
    # valve's: the driving coil's current (4.4 mA) was then off the expected one (6.2 mA)
    # and taken for an open coil of lane A, then of lane B, and the lanes switched. An
    # open coil reads 0.
    events = _run({
        "name": "actuator_00247", "description": "LVDT drift on channel 1",
        "duration_s": 18.0, "frame_rate_hz": 100.0, "seed": 165816969,
        "ambient": {"t0_k": 241.76, "p0_pa": 98262.0},
        "health": {"comp_eff": 0.98734, "comp_flow": 0.97734, "ct_eff": 0.99692,
                   "ct_flow": 0.99464, "comb_eff": 0.99389, "pt_eff": 0.97634},
        "load": {"initial_frac": 0.622, "changes": [{"t_s": 15.32, "frac": 0.445,
                                                     "ramp_s": 4.95}]},
        "actuator_faults": [{"kind": "lvdt_drift", "start_s": 15.7, "channel": 1,
                             "value_pct": -0.4773}]})
    found = [e.detail["class"] for e in events if e.kind == "actuator_fault"]
    assert found and set(found) == {"lvdt"}
    assert not [e for e in events if e.kind == "lane_switched"]
