"""The fault timing chain over a synthetic message stream."""

from __future__ import annotations

from supervisor_synth import SIGMA_A, SynthRig, bus_stream, step_fault

from deploy.outputs.files import ColumnSink
from supervisor.timing import fault_timing, fault_timing_from_run, summary_lines


def test_hard_fault_chain_in_order_and_within_critical_time() -> None:
    k0 = 300
    rig = SynthRig(seed=21, faults={("texh", 1): step_fault(k0, 20 * SIGMA_A["texh"])})
    fault = {"type": "sensor", "signal": "texh", "kind": "bias", "channel": "1",
             "start_s": 3.0, "value": 20 * SIGMA_A["texh"]}
    tm = fault_timing(bus_stream(rig, 400, fault, k0))
    (f,) = tm["faults"]
    assert f["onset_k"] == k0
    assert f["first_crossing_k"] == k0  # a step of 20 sigma_a crosses at once
    assert k0 <= f["first_crossing_k"] <= f["confirmed_k"] <= f["isolated_k"]
    assert f["isolated_k"] <= f["decision_k"] < f["applied_k"]
    assert f["applied_k"] == f["decision_k"] + 1
    assert (f["isolated_channel"], f["isolated_state"], f["switched_to"]) == (1, "hard", "B")
    assert f["fits_critical_time"] is True
    assert f["applied_s"] == (f["applied_k"] - k0) / 100
    assert "within 100 ms: yes" in summary_lines(tm)[0]


def test_same_chain_from_the_flattened_run() -> None:
    k0 = 200
    rig = SynthRig(seed=24, faults={("wf", 2): step_fault(k0, 20 * SIGMA_A["wf"])},
                   lane_alive={"A": lambda k: k < 300})
    fault = {"signal": "wf", "kind": "bias", "channel": "2", "start_s": 2.0}
    stream = bus_stream(rig, 400, fault, k0)
    rec = ColumnSink()
    for key, msg in stream:
        rec(key, msg)
    a, b = fault_timing(stream), fault_timing_from_run(rec.timeseries(), rec.events)
    assert a == b
    assert a["faults"][0]["isolated_channel"] == 2 and a["faults"][0]["switched_to"] == ""
    assert a["lane_faults"][0]["switched_to"] == "B"


def test_switch_applied_with_the_new_lanes_first_command() -> None:
    # The plant's actuator reports the epoch the command was computed under: one frame old.
    k0 = 300
    rig = SynthRig(seed=25, faults={("npt", 1): step_fault(k0, 20 * SIGMA_A["npt"])})
    fault = {"signal": "npt", "kind": "bias", "channel": "1", "start_s": 3.0}
    (f,) = fault_timing(bus_stream(rig, 400, fault, k0, epoch_lag=1))["faults"]
    assert f["switched_to"] == "B" and f["applied_k"] == f["decision_k"] + 1


def test_slow_actuation_misses_the_critical_time() -> None:
    k0 = 300
    rig = SynthRig(seed=22, faults={("ngg", 1): step_fault(k0, 20 * SIGMA_A["ngg"])})
    fault = {"signal": "ngg", "kind": "bias", "channel": 1, "start_s": 3.0}
    tm = fault_timing(bus_stream(rig, 400, fault, k0, actuator_delay=12))
    (f,) = tm["faults"]
    assert f["fits_critical_time"] is False
    assert f["applied_k"] - f["decision_k"] == 12


def test_lane_fault_chain_and_no_faults() -> None:
    rig = SynthRig(seed=23, lane_alive={"A": lambda k: k < 200})
    tm = fault_timing(bus_stream(rig, 300, {"param": "pt_eff"}, 10))
    assert tm["faults"] == []  # a component fault has no sensor chain
    (lf,) = tm["lane_faults"]
    assert lf["lane"] == "A" and lf["fault"] == "stopped" and lf["switched_to"] == "B"
    assert lf["applied_k"] == lf["decision_k"] + 1


def test_run_outputs_carry_the_timing_chain_and_plots(tmp_path) -> None:
    import json

    from bus.config import read_toml
    from deploy.cli.run import run_inprocess
    from plant.scenario import resolve_scenario_path, scenario_from_table

    table = dict(read_toml(resolve_scenario_path("single_channel_hard")))
    table.update(duration_s=12.0, load={"initial_frac": 1.0})
    table["sensor_faults"] = [{"signal": "p3", "channel": 1, "kind": "bias", "start_s": 11.0,
                               "value_pct": -10.0}]
    sc = scenario_from_table(table, "timing-test")
    run_inprocess(sc, tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    (f,) = summary["fault_timing"]["faults"]
    assert (f["signal"], f["isolated_channel"], f["isolated_state"]) == ("p3", 1, "hard")
    assert f["switched_to"] == "B" and f["fits_critical_time"] is True
    assert f["onset_k"] == 1100 and f["applied_s"] <= 0.1
    for name in ("residuals.png", "states.png", "decisions.png"):
        assert (tmp_path / name).stat().st_size > 10_000
