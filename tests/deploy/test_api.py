"""The notebook API: results in memory, no files unless asked, the same run as the CLI's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bus.errors import UserError
from bus.keys import DEFAULT_PREFIX, Keys
from deploy.api import run
from deploy.cli import main as cli
from deploy.outputs.files import load_events, load_timeseries

SCENARIO = """\
name = "api_short"
description = "api test: a load step and a p3 bias on channel 1"
duration_s = 0.8
seed = 4
[load]
initial_frac = 1.0
changes = [{ t_s = 0.2, frac = 0.6 }]
[[sensor_faults]]
signal = "p3"
channel = 1
kind = "bias"
start_s = 0.5
value_pct = -20.0
"""


@pytest.fixture()
def scenario(tmp_path: Path) -> Path:
    p = tmp_path / "api_short.toml"
    p.write_text(SCENARIO)
    return p


def _without_wall_clock(events: list[dict]) -> list[tuple]:
    return [(e["k"], e["src"], e["kind"], json.dumps(e["detail"], sort_keys=True))
            for e in events if e["kind"] != "node_report"]


def test_in_memory_run_writes_nothing_and_equals_the_cli_run(
        scenario: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    r = run(scenario)
    assert list(work.iterdir()) == [] and r.out is None
    assert r.summary["nodes"] == ["plant", "lane_A", "lane_B", "virtual_sensor", "supervisor"]
    assert r.summary["frames"] == 81 and r.summary["scenario"] == "api_short"
    assert {"load_change", "fault_injected"} <= {e["kind"] for e in r.events}
    assert r.events_of("load_change")[0]["t"] == pytest.approx(0.2)
    npt = r.series("plant/truth", "values.npt")
    assert npt.shape == (81,) and np.all(np.isfinite(npt))
    with pytest.raises(KeyError, match="no column 'nope'"):
        r.series("plant/truth", "nope")
    # the command line's run of the same scenario
    out = tmp_path / "cli"
    assert cli(["run", str(scenario), "--out", str(out), "--no-plots", "--quiet",
                "--with-virtual", "--with-supervisor"]) == 0
    ts = load_timeseries(out / "timeseries.npz")
    assert set(ts) == set(r.timeseries)
    for key, cols in ts.items():
        for col, arr in cols.items():
            if col != "t_wall":
                np.testing.assert_array_equal(r.timeseries[key][col], arr, err_msg=key + col)
    assert _without_wall_clock(r.events) == _without_wall_clock(load_events(out /
                                                                            "events.jsonl"))
    saved = json.loads((out / "summary.json").read_text())
    assert r.summary["fault_timing"] == saved["fault_timing"]


def test_out_writes_the_run_outputs(scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = run(scenario, nodes=["plant", "lane_A", "lane_B"], duration=0.3, seed=9, out=out,
            plots=True, csv=True)
    assert r.out == out
    assert {"timeseries.npz", "events.jsonl", "summary.json", "npt.png", "csv"} <= {
        p.name for p in out.iterdir()}
    assert "virtual/estimate" not in r.timeseries and not (out / "health.png").exists()
    assert r.summary["seed"] == 9 and r.summary["frames"] == 31
    np.testing.assert_array_equal(r.series("plant/truth", "values.npt"),
                                  load_timeseries(out / "timeseries.npz")["plant/truth"]
                                  ["values.npt"])


def test_lockstep_in_memory(scenario: Path, tmp_path: Path,
                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    before = set(tmp_path.iterdir())
    r = run(scenario, mode="lockstep", duration=0.3, nodes=["plant", "lane_A", "lane_B"])
    assert set(tmp_path.iterdir()) == before and r.out is None
    assert r.summary["distributed"]["completed"] and r.summary["frames"] == 31
    ref = run(scenario, duration=0.3, nodes=["plant", "lane_A", "lane_B"])
    assert _without_wall_clock(r.events) == _without_wall_clock(ref.events)


@pytest.mark.parametrize(("kw", "match"), [
    ({"nodes": ["plant", "lane_C"]}, "unknown lane_C"),
    ({"nodes": ["plant"]}, "at least one lane"),
    ({"nodes": ["lane_A", "lane_B"]}, "needs the plant"),
    ({"mode": "fast"}, "mode"),
    ({"duration": -1.0}, "duration"),
    ({"plots": True}, "out=DIR"),
    ({"mode": "lockstep", "seed": 3}, "seed"),
])
def test_bad_arguments_are_user_errors(scenario: Path, kw: dict, match: str) -> None:
    with pytest.raises(UserError, match=match):
        run(scenario, **kw)


def _comparable(summary: dict) -> dict:
    """A summary as summary.json holds it, without what the wall clock decides."""
    from deploy.outputs.files import _json_default

    out = json.loads(json.dumps(summary, default=_json_default))
    for key in ("wall_s", "realtime_factor"):
        out.pop(key, None)
    return out


def test_the_cli_and_the_api_give_the_same_summary(scenario: Path, tmp_path: Path) -> None:
    api = run(scenario, duration=0.4, nodes=["plant", "lane_A", "lane_B", "supervisor"])
    out = tmp_path / "cli"
    assert cli(["run", str(scenario), "--out", str(out), "--no-plots", "--quiet",
                "--duration", "0.4", "--nodes", "plant,lane_A,lane_B,supervisor"]) == 0
    saved = json.loads((out / "summary.json").read_text())
    assert saved["frames"] == 41 and saved["nodes"] == ["plant", "lane_A", "lane_B",
                                                        "supervisor"]
    assert _comparable(api.summary) == _comparable(saved)


def test_an_observer_sees_the_stream_the_outputs_keep(scenario: Path) -> None:
    from deploy import RunOptions
    from deploy import run as run_rig

    seen: dict[str, int] = {}

    def count(key: str, msg: object) -> None:
        seen[key] = seen.get(key, 0) + 1

    only = run_rig(scenario, RunOptions(duration_s=0.3, observer=count, collect=False))
    assert only.timeseries == {} and only.events == []  # nothing kept but the facts
    assert only.summary["scenario"] == "api_short" and not only.summary["interrupted"]
    kept = run_rig(scenario, RunOptions(duration_s=0.3))
    assert seen[Keys(DEFAULT_PREFIX).truth] == 31 == kept.summary["frames"]
    events = Keys(DEFAULT_PREFIX).event
    assert seen.pop(events) == len(kept.events) > 0  # the events are kept apart
    assert {k.removeprefix(DEFAULT_PREFIX + "/") for k in seen} == set(kept.timeseries)


@pytest.mark.parametrize(("kw", "match"), [
    ({"endpoint": "tcp/127.0.0.1:7447"}, "endpoint: only for mode lockstep or realtime"),
    ({"mode": "lockstep", "observer": print}, "observer: only for an inprocess run"),
    ({"collect": False, "out": Path("x")}, "collect=False"),
    ({"encoding": "xml"}, "encoding: expected one of json, msgpack"),
    ({"plant_fmu": Path("e.fmu")}, "expected both"),
])
def test_run_options_are_checked_where_they_are_made(kw: dict, match: str) -> None:
    from deploy.rig.options import RunOptions

    with pytest.raises(UserError, match=match):
        RunOptions(**kw)
