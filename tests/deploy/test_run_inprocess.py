"""`duallane run --mode inprocess`: outputs from the message stream, determinism, the rig order."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bus.keys import Keys
from bus.messages import FaultRequest
from deploy.cli import main as cli
from deploy.outputs.files import ColumnSink, load_timeseries
from deploy.outputs.summary import load_step_recovery
from deploy.rig.inprocess import build_rig, run_scenario
from plant.scenario import load_scenario, scenario_from_table

SHORT = """\
name = "short"
description = "a short run with a load step and a fault"
duration_s = 1.5
seed = 5
[load]
initial_frac = 1.0
changes = [{ t_s = 0.5, frac = 0.8 }]
[[sensor_faults]]
signal = "t3"
channel = 2
kind = "bias"
start_s = 0.3
value = 25.0
"""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("run")
    sc = tmp / "short.toml"
    sc.write_text(SHORT)
    out = tmp / "out"
    assert cli(["run", str(sc), "--mode", "inprocess", "--out", str(out)]) == 0
    return out


def test_run_writes_its_files_and_plots(run_dir: Path) -> None:
    for name in ("timeseries.npz", "events.jsonl", "summary.json", "npt.png", "fuel.png",
                 "signals.png"):
        assert (run_dir / name).stat().st_size > 0, name
    assert (run_dir / "npt.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_summary_and_events_come_from_the_stream(run_dir: Path) -> None:
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["scenario"] == "short" and summary["frames"] == 151
    assert summary["npt_min_rpm"] <= summary["npt_peak_rpm"]
    assert [s["t_s"] for s in summary["load_steps"]] == [0.5]
    assert [f["signal"] for f in summary["faults"]] == ["t3"]
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    kinds = [e["kind"] for e in events]
    assert "fault_injected" in kinds and "load_change" in kinds
    fault = next(e for e in events if e["kind"] == "fault_injected")
    assert fault["k"] == 30 and fault["t"] == pytest.approx(0.3)


def test_timeseries_holds_every_key_and_frame(run_dir: Path) -> None:
    ts = load_timeseries(run_dir / "timeseries.npz")
    for key in ("plant/sensors/1", "plant/sensors/2", "plant/actuator", "plant/truth",
                "lane/A/command", "lane/B/command", "lane/A/status", "lane/B/status"):
        assert key in ts, key
        np.testing.assert_array_equal(ts[key]["k"], np.arange(151))
    s1, s2 = ts["plant/sensors/1"], ts["plant/sensors/2"]
    on = ts["plant/truth"]["t"] >= 0.3 - 1e-9
    # the channel-2 bias shows in the stream: ch2 - ch1 jumps by about 25 K
    d = s2["values.t3"] - s1["values.t3"]
    assert abs(np.mean(d[on]) - 25.0) < 1.0 and abs(np.mean(d[~on])) < 1.0
    assert ts["plant/actuator"]["source"].dtype.kind == "U"


def test_progress_lines_on_stderr(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = tmp_path / "short.toml"
    sc.write_text(SHORT)
    assert cli(["run", str(sc), "--out", str(tmp_path / "o"), "--no-plots",
                "--duration", "0.5"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 10 and err[-1].split(":")[1].strip().startswith("100.0 %")
    assert not (tmp_path / "o" / "npt.png").exists()


def test_csv_export_matches_the_timeseries(tmp_path: Path) -> None:
    import csv

    sc = tmp_path / "short.toml"
    sc.write_text(SHORT)
    out = tmp_path / "o"
    assert cli(["run", str(sc), "--out", str(out), "--no-plots", "--quiet", "--csv",
                "--duration", "0.2"]) == 0
    ts = load_timeseries(out / "timeseries.npz")
    with (out / "csv" / "plant_truth.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 21
    np.testing.assert_allclose([float(r["values.npt"]) for r in rows],
                               ts["plant/truth"]["values.npt"])
    with (out / "csv" / "plant_actuator.csv").open() as fh:
        assert {r["source"] for r in csv.DictReader(fh)} == {"trim", "assigned"}


def stream(seed: int, frames: int = 60) -> dict[str, dict[str, np.ndarray]]:
    sc = scenario_from_table({"name": "d", "description": "", "duration_s": 0.59,
                              "seed": seed}, "d")
    rec = ColumnSink()
    run_scenario(sc, rec, requests=[(20, FaultRequest(k=0, t=0.0, src="t", fault={
        "signal": "ngg", "kind": "noise", "value": 3.0}))])
    assert rec.counts["plant/truth"] == frames
    return rec.timeseries()


def test_same_seed_same_run_bit_for_bit_different_seed_differs() -> None:
    a, b, c = stream(9), stream(9), stream(10)
    assert a.keys() == b.keys()
    for key in a:
        for col, arr in a[key].items():
            if col != "t_wall":
                np.testing.assert_array_equal(arr, b[key][col], err_msg=f"{key}:{col}")
    assert not np.array_equal(a["plant/sensors/1"]["values.ngg"],
                              c["plant/sensors/1"]["values.ngg"])


def test_rig_frame_order_and_fixed_assignment() -> None:
    sc = scenario_from_table({"name": "o", "description": "", "duration_s": 0.1, "seed": 1},
                             "o")
    keys = Keys("lab/x")
    seen: list[tuple[str, object]] = []
    rig = build_rig(sc, sink=lambda key, msg: seen.append((key, msg)), keys=keys)
    rig.step()
    rig.step()
    frame1 = [key for key, msg in seen if msg.k == 1]
    assert frame1[:4] == [keys.sensors(1), keys.sensors(2), keys.actuator, keys.truth]
    assert frame1.index(keys.lane_command("A")) > frame1.index(keys.truth)
    assert keys.assignment not in [key for key, _ in seen]  # fixed, applied, not published
    # the plant applied lane A's frame-0 command at frame 1
    cmd0 = next(m for key, m in seen if key == keys.lane_command("A") and m.k == 0)
    act1 = next(m for key, m in seen if key == keys.actuator and m.k == 1)
    assert (act1.lane, act1.source) == ("A", "assigned")
    assert act1.wf_demand == cmd0.wf_demand


def test_recovery_measures_time_back_in_band() -> None:
    t = np.arange(0.0, 20.0, 0.01)
    npt = np.full_like(t, 7500.0)
    dip = (t >= 5.0) & (t < 8.0)
    npt[dip] = 7500.0 - 200.0 * np.sin(np.pi * (t[dip] - 5.0) / 3.0)
    res = load_step_recovery(t, npt, [{"kind": "load_change", "t": 5.0, "detail": {"frac": 1}}])
    band = 0.005 * 7500.0
    # back within the band when 200 sin(pi x / 3) < band near the end of the dip
    expected = 3.0 - 3.0 / np.pi * np.arcsin(band / 200.0)
    assert res[0]["recovery_s"] == pytest.approx(expected, abs=0.02)
    assert res[0]["peak_deviation_rpm"] == pytest.approx(-200.0, abs=0.1)


def test_shipped_scenario_runs_a_few_frames() -> None:
    sc = load_scenario("single_channel_hard").with_duration(0.05)
    rec = ColumnSink()
    run_scenario(sc, rec)
    assert rec.counts["plant/truth"] == 6


def test_recorder_packs_chunks_without_changing_the_columns(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import deploy.outputs.files as outputs
    from bus.messages import Actuator, SensorFrame

    def feed(rec: ColumnSink) -> dict[str, dict[str, np.ndarray]]:
        for k in range(25):
            values = {"ngg": float(k)} if k < 12 else {"ngg": float(k), "npt": 2.0 * k}
            rec("duallane/rig0/plant/sensors/1", SensorFrame(k=k, t=k / 100, src="plant",
                                                             channel=1, values=values))
            rec("duallane/rig0/plant/actuator", Actuator(
                k=k, t=k / 100, src="plant", wf_demand=0.5, wf_applied=0.5,
                lane="A" if k % 3 else "", epoch=k, source="assigned"))
        return rec.timeseries()

    whole = feed(ColumnSink())
    monkeypatch.setattr(outputs, "CHUNK_MESSAGES", 5)
    chunked = feed(ColumnSink())
    for key in whole:
        assert whole[key].keys() == chunked[key].keys()
        for col in whole[key]:
            a, b = whole[key][col], chunked[key][col]
            assert a.dtype.kind == b.dtype.kind, (key, col)
            np.testing.assert_array_equal(a, b)
    npt = whole["plant/sensors/1"]["values.npt"]
    assert np.isnan(npt[:12]).all() and npt[12] == 24.0


def test_interrupted_run_keeps_the_frames_so_far(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    from bus.graph import Scheduler

    real_step = Scheduler.step

    def step(self: Scheduler, requests: Any = None) -> dict[str, Any]:
        if self.k == 40:
            raise KeyboardInterrupt
        return real_step(self, requests)

    monkeypatch.setattr(Scheduler, "step", step)
    sc = tmp_path / "short.toml"
    sc.write_text(SHORT)
    out = tmp_path / "o"
    assert cli(["run", str(sc), "--out", str(out), "--quiet"]) == 130
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["frames"] == 40


def test_record_writes_the_stream_as_the_bus_carries_it(tmp_path: Path) -> None:
    from deploy.stream.mcap import decode_bus, read_metadata, read_recording

    sc = tmp_path / "short.toml"
    sc.write_text(SHORT)
    out = tmp_path / "o"
    assert cli(["run", str(sc), "--out", str(out), "--no-plots", "--quiet", "--record",
                "--duration", "0.2", "--prefix", "lab/r9"]) == 0
    assert read_metadata(out / "recording.mcap")["prefix"] == "lab/r9"
    msgs = list(read_recording(out / "recording.mcap"))
    keys = [m.key.removeprefix("lab/r9/") for m in msgs]
    assert keys.count("plant/truth") == 21 and keys[:2] == ["plant/sensors/1", "plant/sensors/2"]
    for m, key in zip(msgs, keys, strict=True):
        decode_bus(key, m.payload)  # every message valid under the bus contract
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 21
