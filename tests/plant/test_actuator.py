"""The fuel actuator loop (plant/actuator.py): the valve, its LVDTs and coils, each fault."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from bus.errors import ConfigError
from bus.messages import FaultRequest, LaneCommand
from plant.actuator import ActuatorConfig, FuelValve, ServoValve, parse_actuator_fault
from plant.node import Plant, PlantInputs
from plant.scenario import scenario_from_table

WF_FULL = 1.2
DT = 0.01


def servo(*faults: dict[str, Any], **cfg: Any) -> ServoValve:
    s = ServoValve(ActuatorConfig(**cfg), WF_FULL, DT, seed=3)
    s.faults = [parse_actuator_fault(f, "t.toml", f"actuator_faults[{i}]")
                for i, f in enumerate(faults)]
    return s


def run(s: ServoValve, demand: float, n: int, x0: float = 0.6, drive: str = "A",
        feedback: int = 1, t0: float = 0.0) -> list[float]:
    xs, x = [], x0
    for i in range(n):
        x = s.step(t0 + (i + 1) * DT, x, demand, drive, feedback)
        xs.append(x)
    return xs


def test_fault_free_loop_is_the_plain_valve_bit_for_bit() -> None:
    s = servo()
    v = FuelValve.build(ActuatorConfig(), WF_FULL, DT)
    x = y = 0.6
    rng = np.random.default_rng(0)
    for i in range(500):
        d = float(rng.uniform(0.0, 2.0))
        x = s.step(i * DT, x, d, "A", 1)
        y = v.step(y, d)
        assert x == y
        assert s.flow(i * DT, x) == x


def test_stuck_holds_the_position_until_it_ends() -> None:
    s = servo({"kind": "stuck", "start_s": 0.0, "end_s": 0.5})
    xs = run(s, 1.0, 100)
    assert set(xs[:49]) == {0.6}
    assert xs[-1] > 0.99


def test_sluggish_multiplies_the_time_constant() -> None:
    s, ref = servo({"kind": "sluggish", "start_s": 0.0, "factor": 4.0}), servo(tau_s=0.2)
    # a small step (inside the slew limit): the response of a servo of 4 tau
    assert run(s, 0.65, 50) == pytest.approx(run(ref, 0.65, 50), rel=1e-12)
    assert run(s, 0.65, 10)[-1] < run(servo(), 0.65, 10)[-1] - 0.01


def test_lvdt_bias_in_the_loop_moves_the_valve_and_only_its_reading() -> None:
    s = servo({"kind": "lvdt_bias", "start_s": 0.0, "channel": 1, "value_pct": 2.0})
    x = run(s, 0.9, 200, feedback=1)[-1]
    stroke = s.stroke_kgps
    assert x == pytest.approx(0.9 - 0.02 * stroke, abs=1e-9)  # the loop drives lvdt 1 to 0.9
    lvdt = np.array([s.readings(2.0, x)[0] for _ in range(400)])
    assert lvdt[:, 0].mean() == pytest.approx(0.9 / stroke, abs=2e-4)
    assert lvdt[:, 1].mean() == pytest.approx(x / stroke, abs=2e-4)
    assert lvdt[:, 0].std() == pytest.approx(0.0005, rel=0.15)  # the configured noise
    # closed on the other channel, the bias of channel 1 no longer moves the valve
    assert run(s, 0.9, 200, feedback=2)[-1] == pytest.approx(0.9, abs=1e-9)


def test_lvdt_drift_ramps_the_reading() -> None:
    s = servo({"kind": "lvdt_drift", "start_s": 1.0, "channel": 2, "value_pct": 0.5})
    assert s.lvdt_error(1.0, 2, s.acting(1.0)) == 0.0
    assert s.lvdt_error(3.0, 2, s.acting(3.0)) == pytest.approx(0.01)
    assert s.lvdt_error(3.0, 1, s.acting(3.0)) == 0.0


def test_driver_open_on_the_driving_coil_lets_the_valve_drift_closed() -> None:
    s = servo({"kind": "driver_open", "start_s": 0.0, "lane": "A"})
    xs = run(s, 0.6, 10, drive="A")
    assert xs[-1] == pytest.approx(0.6 - 0.5 * WF_FULL * DT * 10)
    coils = np.array([s.readings(0.1, xs[-1])[1] for _ in range(200)])
    assert abs(coils[:, 0].mean()) < 0.05  # the open coil carries nothing
    assert coils[:, 1].mean() == pytest.approx(5.0, abs=0.05)  # B's test current
    # lane B's coil drives: the valve follows as if nothing had happened
    assert run(s, 0.7, 100, drive="B") == run(servo(), 0.7, 100, drive="B")
    coils = np.array([s.readings(1.0, 0.7)[1] for _ in range(200)])
    assert abs(coils[:, 0].mean()) < 0.05 and coils[:, 1].mean() == pytest.approx(5.0, abs=0.05)


def test_driver_open_on_the_standby_coil_leaves_the_valve_alone() -> None:
    s = servo({"kind": "driver_open", "start_s": 0.0, "lane": "B"})
    assert run(s, 0.7, 50, drive="A") == run(servo(), 0.7, 50, drive="A")


def test_flow_loss_scales_the_flow_not_the_position() -> None:
    s = servo({"kind": "flow_loss", "start_s": 1.0, "factor": 0.9})
    assert s.flow(0.5, 0.8) == 0.8
    assert s.flow(1.5, 0.8) == pytest.approx(0.72)
    assert np.mean([s.readings(1.5, 0.8)[0][0] for _ in range(200)]) == pytest.approx(
        0.8 / s.stroke_kgps, abs=2e-4)


@pytest.mark.parametrize(("table", "field"), [
    ({"kind": "sluggish", "start_s": 1.0}, "actuator_faults[0].factor"),
    ({"kind": "sluggish", "start_s": 1.0, "factor": 0.5}, "actuator_faults[0].factor"),
    ({"kind": "flow_loss", "start_s": 1.0, "factor": 1.5}, "actuator_faults[0].factor"),
    ({"kind": "lvdt_bias", "start_s": 1.0, "channel": 3, "value_pct": 1.0},
     "actuator_faults[0].channel"),
    ({"kind": "lvdt_drift", "start_s": 1.0, "channel": 1}, "actuator_faults[0].value_pct"),
    ({"kind": "driver_open", "start_s": 1.0, "lane": "C"}, "actuator_faults[0].lane"),
    ({"kind": "driver_open", "start_s": 1.0}, "actuator_faults[0].lane"),
    ({"kind": "stuck", "start_s": 1.0, "factor": 2.0}, "actuator_faults[0].factor"),
    ({"kind": "stuck", "start_s": 2.0, "end_s": 1.0}, "actuator_faults[0].end_s"),
    ({"kind": "jammed", "start_s": 1.0}, "actuator_faults[0].kind"),
    ({"kind": "stuck", "start_s": 1.0, "colour": "red"}, "actuator_faults[0]"),
])
def test_scenario_actuator_faults_are_validated(table: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        scenario_from_table({"name": "t", "description": "", "duration_s": 5.0, "seed": 1,
                             "actuator_faults": [table]}, "t.toml")
    msg = str(exc.value)
    assert msg.startswith("t.toml: field ") and field in msg and "expected" in msg
    assert "\n" not in msg


def _cmd(k: int, wf: float) -> LaneCommand:
    return LaneCommand(k=k, t=k * DT, src="lane_A", lane="A", wf_demand=wf, mode="normal",
                       role="active", epoch=0, limiter="speed")


def test_plant_takes_actuator_faults_from_the_bus_and_lists_them_in_truth() -> None:
    p = Plant(scenario_from_table({"name": "t", "description": "", "duration_s": 5.0,
                                   "seed": 1}, "t.toml"))
    out = p.step(PlantInputs())
    wf0 = p.wf_kgps
    assert out.sensors[0].values["lvdt"] == pytest.approx(wf0 / p.servo.stroke_kgps, abs=3e-3)
    bad = [FaultRequest(k=0, t=0.0, src="tool", fault={"type": "actuator", "kind": "stuck",
                                                       "factor": 2.0}),
           FaultRequest(k=0, t=0.0, src="tool", fault={"type": "actuator",
                                                       "kind": "flow_loss"})]
    good = FaultRequest(k=0, t=0.0, src="tool", fault={"type": "actuator", "kind": "flow_loss",
                                                       "factor": 0.9})
    out = p.step(PlantInputs(commands={"A": _cmd(0, wf0)}, requests=[*bad, good]))
    assert [a.accepted for a in out.answers] == [False, False, True]
    assert "inject/fault: field 'fault.factor'" in out.answers[0].why
    assert "fault.factor" in out.answers[1].why and "flow_loss" in out.answers[1].why
    assert out.answers[2].event is not None and out.answers[2].event.kind == "fault_injected"
    assert out.truth.faults == [{"type": "actuator", "kind": "flow_loss", "start_s": out.truth.t,
                                 "end_s": None, "factor": 0.9}]
    for _ in range(20):
        out = p.step(PlantInputs(commands={"A": _cmd(p.k - 1, wf0)}))
    assert out.truth.values["wf"] == pytest.approx(0.9 * wf0, rel=1e-9)
    assert out.truth.values["valve_pos"] == pytest.approx(wf0 / p.servo.stroke_kgps, rel=1e-9)
