"""The compressor's surge line and margin, and the lanes' acceleration protection that holds
it (docs/engine.md "Surge line", docs/control.md "Surge protection")."""

from __future__ import annotations

import tomllib
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from deploy.outputs.files import ColumnSink, RunData
from deploy.outputs.summary import build_summary
from deploy.rig.inprocess import run_scenario
from lanes.config import LaneConfig
from plant.engine import Ambient, EngineModel, EngineParams, Health
from plant.engine.components import surge_margin_pct, surge_pressure_ratio
from plant.scenario import Scenario, scenario_from_table

ROOT = Path(__file__).resolve().parents[2]
SM_MIN = LaneConfig().sm_min_pct
BLOCK_STEPS = ((10.0, 45.0), (45.0, 60.0))  # 100 % -> 10 % at 10 s, 10 % -> 100 % at 45 s


def test_design_point_margin_is_the_documented_figure() -> None:
    p = EngineParams()
    op = EngineModel(p).trim(p.rated_power_w)
    assert p.surge_margin_design_pct == 22.0
    assert op.outputs["wc_rel"] == pytest.approx(1.0, abs=1e-9)
    assert op.outputs["surge_margin_pct"] == pytest.approx(22.0, abs=1e-6)
    assert op.outputs["pr_surge"] == pytest.approx(17.0 * 1.22, rel=1e-9)


def test_margin_is_t_mats_definition_on_a_power_law_line() -> None:
    assert surge_margin_pct(20.0, 16.0) == pytest.approx(25.0)
    assert surge_margin_pct(15.0, 16.0) < 0.0
    assert surge_pressure_ratio(1.0, 20.74, 1.3) == pytest.approx(20.74)
    assert surge_pressure_ratio(0.5, 20.74, 1.3) == pytest.approx(1.0 + 19.74 * 0.5 ** 1.3)
    assert surge_pressure_ratio(0.0, 20.74, 1.3) == 1.0


def test_compressor_fouling_and_hot_days_cost_margin() -> None:
    """A flow-capacity loss pushes the operating point up its speed line (less margin at the
    same load); the steady line keeps more than sm_min everywhere on the envelope corners."""
    m = EngineModel()
    new = m.trim(15e6).outputs["surge_margin_pct"]
    worn = m.trim(15e6, Ambient(), Health(comp_flow=0.96, comp_eff=0.96)).outputs
    assert worn["surge_margin_pct"] < new - 1.0
    for t0 in (240.0, 320.0):
        for frac in (0.1, 0.5, 1.0):
            sm = m.trim(frac * 12e6, Ambient(t0_k=t0), Health(comp_flow=0.96)).outputs
            assert sm["surge_margin_pct"] > SM_MIN


@cache
def _run(name: str, extra: str = "") -> tuple[dict[str, np.ndarray], list[dict], dict]:
    path = str(ROOT / "scenarios" / f"{name}.toml")
    table = tomllib.loads(Path(path).read_text() + extra)
    sc: Scenario = scenario_from_table(table, path)
    rec = ColumnSink()
    run_scenario(sc, rec, with_virtual=True, with_supervisor=True)
    ts = rec.timeseries()
    summary = build_summary(RunData(ts=ts, events=rec.events, meta={}))
    return ts, rec.events, summary


def _min_margin(ts: dict, t0: float, t1: float) -> float:
    tr = ts["plant/truth"]
    sel = (tr["t"] >= t0) & (tr["t"] < t1)
    return float(np.min(tr["surge_margin_pct"][sel]))


def test_demo_holds_sm_min_through_both_block_steps_in_normal_mode() -> None:
    ts, events, summary = _run("demo")
    assert set(ts["lane/A/command"]["mode"]) == {"normal"}
    for t0, t1 in BLOCK_STEPS:
        assert _min_margin(ts, t0, t1) >= SM_MIN
    assert not any(e["kind"] == "surge" for e in events)
    assert summary["outcome"] == "ok" and summary["surge_margin_min_pct"] >= SM_MIN
    # The schedule alone holds it: the ceiling never acts on the shipped manoeuvre.
    for lane in "AB":
        assert "surge_margin" not in set(ts[f"lane/{lane}/command"]["limiter"])
    # The virtual sensor's model gives its own estimate, close to the truth in steady state.
    est = ts["virtual/estimate"]
    k = np.searchsorted(est["t"], 8.0)
    assert est["surge_margin_pct"][k] == pytest.approx(
        ts["plant/truth"]["surge_margin_pct"][k], abs=1.0)


CONSERVATIVE = """
[[sensor_faults]]
signal = "texh"
channel = "both"
kind = "drift"
start_s = 0.0
value = 1.5
"""
"""A common-mode exhaust drift: soft on both channels from about 11 s, so the supervisor puts
the lanes in conservative mode before the 10 % -> 100 % block load at 45 s."""


def test_demo_holds_sm_min_in_conservative_mode() -> None:
    ts, events, _ = _run("demo", CONSERVATIVE)
    cmd = ts["lane/A/command"]
    assert np.all(cmd["mode"][cmd["t"] >= 40.0] == "conservative")
    assert _min_margin(ts, 45.0, 60.0) >= SM_MIN
    assert not any(e["kind"] == "surge" for e in events)


def test_without_the_protection_the_block_load_surges() -> None:
    ts, events, summary = _run("surge_unprotected")
    surges = [e for e in events if e["kind"] == "surge"]
    assert surges and surges[0]["src"] == "plant"
    assert 45.0 <= surges[0]["t"] < 47.0 and surges[0]["detail"]["surge_margin_pct"] <= 0.0
    tr = ts["plant/truth"]
    assert not tr["surged"][tr["t"] < surges[0]["t"]].any() and tr["surged"][-1]
    assert summary["outcome"] == "surged" and summary["surge_margin_min_pct"] <= 0.0
    # Nothing but the switch differs from the protected demo manoeuvre before 45 s.
    assert _min_margin(ts, 0.5, 10.0) == pytest.approx(_min_margin(_run("demo")[0], 0.5, 10.0))


def test_the_ceiling_holds_sm_min_on_a_schedule_too_aggressive_for_the_surge_line() -> None:
    """Acceleration schedules of 3 x the steady line: the ratio-unit ceiling takes over."""
    ts, events, _ = _run("demo", "\n[lanes.normal]\naccel_margin = 2.0\n")
    assert not any(e["kind"] == "surge" for e in events)
    for t0, t1 in BLOCK_STEPS:
        assert _min_margin(ts, t0, t1) >= SM_MIN
    assert "surge_margin" in set(ts["lane/A/command"]["limiter"])


WORN = """
[health]
comp_eff = 0.97
comp_flow = 0.97
ct_eff = 0.97
ct_flow = 0.97
pt_eff = 0.97
"""
"""An engine worn 3 % in five components: its surge line has moved, so the new engine's
ceiling lets a block load take the margin under sm_min_pct."""


@cache
def _worn(extra: str = "") -> tuple[dict[str, np.ndarray], list[dict], dict]:
    path = str(ROOT / "scenarios" / "demo.toml")
    text = (Path(path).read_text().replace("initial_frac = 1.0", "initial_frac = 0.9")
            .replace("frac = 1.0 }", "frac = 0.9 }"))
    sc = scenario_from_table(tomllib.loads(text + WORN + extra), path)
    rec = ColumnSink()
    run_scenario(sc, rec, with_virtual=True, with_supervisor=True)
    return rec.timeseries(), rec.events, {}


def test_on_a_worn_engine_the_ceiling_follows_the_estimated_wear_and_holds_sm_min() -> None:
    ts, events, _ = _worn()
    assert _min_margin(ts, 45.0, 60.0) >= SM_MIN
    assert not any(e["kind"] in ("surge", "fault_isolated") and e["t"] < 30.0 for e in events)
    assert "surge_margin" in set(ts["lane/B/command"]["limiter"])
    # The virtual sensor's tuned health is what the lanes scaled the ceiling by.
    est = ts["virtual/estimate"]
    assert est["health.ct_flow"][-1] == pytest.approx(0.97, abs=0.01)
    # The new engine's ceiling, whatever the wear: the same block load goes under sm_min.
    blind, _, _ = _worn("\n[lanes.surge_health]\nenabled = false\n")
    assert _min_margin(blind, 45.0, 60.0) < SM_MIN - 0.5
    assert "surge_margin" not in set(blind["lane/B/command"]["limiter"])
