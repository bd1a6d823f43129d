"""The campaign's actuator fault class: spec, cases, scores and the report's section."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import pytest

from bus.errors import ConfigError
from instruments.campaign.actuator import actuator_lines, actuator_score, actuator_summary
from instruments.campaign.generate import generate
from instruments.campaign.spec import spec_from_table
from plant.scenario import scenario_from_table

SPEC = """
name = "act"
description = "actuator test campaign"
n_cases = 60
seed = 5
duration_s = 20.0
[timing]
start_s = [12.0, 14.0]
[faults.actuator]
weight = 4
[faults.fault_free]
weight = 1
"""


def spec(extra: str = "", text: str = SPEC) -> Any:
    return spec_from_table(tomllib.loads(text.replace("weight = 4\n", "weight = 4\n" + extra)),
                           "act.toml")


@pytest.mark.parametrize(("extra", "field"), [
    ('actuator_kinds = ["jammed"]\n', "faults.actuator.actuator_kinds"),
    ("actuator_kinds = []\n", "faults.actuator.actuator_kinds"),
    ("sluggish_factor = [0.5, 2.0]\n", "faults.actuator.sluggish_factor"),
    ("flow_factor = [0.9, 1.2]\n", "faults.actuator.flow_factor"),
    ("size_pct = [1.0, 2.0]\n", "faults.actuator.size_pct"),
])
def test_a_bad_actuator_class_is_one_line_naming_the_field(extra: str, field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        spec(extra)
    msg = str(exc.value)
    assert msg.startswith("act.toml: field ") and field in msg and "expected" in msg
    assert "\n" not in msg


def test_cases_carry_one_valid_actuator_fault_and_its_expected_class(tmp_path: Path) -> None:
    cases = generate(spec())
    act = [c for c in cases if c.fault_class == "actuator"]
    assert len(act) > 30 and any(c.fault_class == "fault_free" for c in cases)
    kinds = set()
    for c in act:
        (f,) = c.table["actuator_faults"]
        truth = c.meta["actuator"]
        kinds.add(f["kind"])
        assert truth["kind"] == f["kind"] and 12.0 <= f["start_s"] <= 14.0
        expected = {"driver_open": f"driver_{f.get('lane')}", "stuck": "valve",
                    "sluggish": "valve", "flow_loss": "flow",
                    "lvdt_bias": f"lvdt_{f.get('channel')}",
                    "lvdt_drift": f"lvdt_{f.get('channel')}"}[f["kind"]]
        assert truth["expected"] == expected
        assert truth["switch_cures"] == (f["kind"] == "driver_open" and f["lane"] == "A")
        if f["kind"] in ("stuck", "sluggish"):  # a load move after it
            assert any(ch["t_s"] > f["start_s"] for ch in c.table["load"]["changes"])
        sc = scenario_from_table(tomllib.loads(c.toml()), c.name)  # a valid scenario
        assert sc.actuator_faults[0].kind == f["kind"]
    assert kinds == {"stuck", "sluggish", "lvdt_bias", "lvdt_drift", "driver_open", "flow_loss"}
    # the other classes' cases are what they were: no actuator table
    assert all("actuator_faults" not in c.table for c in cases if c.fault_class != "actuator")


def ev(kind: str, t: float, **detail: Any) -> dict[str, Any]:
    return {"kind": kind, "t": t, "k": round(t * 100), "src": "supervisor", "detail": detail}


INFO = {"name": "c0", "fault_class": "actuator", "faults": [],
        "actuator": {"kind": "driver_open", "expected": "driver_A", "start_s": 15.0,
                     "switch_cures": True}}


def test_scores_detection_class_switch_and_false_alarms() -> None:
    sup = [ev("supervisor_started", 0.0, critical_time_s=0.1),
           ev("actuator_fault", 15.02, **{"class": "driver", "lane": "A"}),
           ev("lane_switched", 15.02, frm="A", to="B")]
    r = actuator_score(sup, INFO)
    assert (r["actuator_detected"], r["actuator_ok"], r["actuator_call"]) == (
        True, True, "driver_A")
    assert r["actuator_switch_in_time"] and r["actuator_false_alarms"] == 0
    late = [sup[0], ev("actuator_fault", 15.2, **{"class": "lvdt", "channel": 1}),
            ev("lane_switched", 15.3, frm="A", to="B")]
    r = actuator_score(late, INFO)
    assert (r["actuator_ok"], r["actuator_call"], r["actuator_switch_in_time"]) == (
        False, "lvdt_1", False)
    stuck = {**INFO, "actuator": {"kind": "stuck", "expected": "valve", "start_s": 15.0,
                                  "switch_cures": False}}
    r = actuator_score([ev("actuator_fault", 3.0, **{"class": "flow"}),
                        ev("lane_switched", 16.0, frm="A", to="B")], stuck)
    assert r["actuator_false_alarms"] == 1 and not r["actuator_detected"]
    assert r["actuator_switches"] == 1 and r["actuator_switch_in_time"] is None


def test_summary_and_report_lines_count_what_matters() -> None:
    rows = [
        {"name": "a", "fault_class": "actuator", "false_alarms": 0,
         **actuator_score([ev("actuator_fault", 15.02, **{"class": "driver", "lane": "A"}),
                           ev("lane_switched", 15.02, frm="A", to="B")], INFO)},
        {"name": "b", "fault_class": "actuator", "false_alarms": 0,
         **actuator_score([ev("lane_switched", 16.0, frm="A", to="B")],
                          {**INFO, "actuator": {"kind": "stuck", "expected": "valve",
                                                "start_s": 15.0, "switch_cures": False}})},
        {"name": "c", "fault_class": "fault_free", "false_alarms": 1,
         **actuator_score([ev("actuator_fault", 5.0, **{"class": "valve"})],
                          {"faults": []})},
    ]
    s = actuator_summary(rows)
    assert s is not None
    assert (s["cases"], s["detected"], s["class_ok"]) == (2, 1, 1)
    assert (s["switch_needed"], s["switch_in_time"], s["switches_not_curable"]) == (1, 1, 1)
    assert s["missed"] == ["b"] and s["cases_switched_not_curable"] == ["b"]
    assert (s["fault_free_cases"], s["fault_free_alarms"], s["fault_free_actuator_alarms"]) == (
        1, 1, 1)
    assert s["confusion"]["valve"]["none"] == 1 and s["confusion"]["driver_A"]["driver_A"] == 1
    text = "\n".join(actuator_lines(s))
    assert "## Actuator faults" in text and "| 1 / 2 (50.0 %) |" in text
    assert actuator_summary([r for r in rows if r["fault_class"] == "fault_free"]) is None
