"""``--csv`` in every mode, and ``duallane export`` to CSV, Parquet and MATLAB from the outputs of
in-process, lockstep and realtime runs and from recordings."""

from __future__ import annotations

import csv
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.io

from bus.session import free_port
from deploy.cli import main as cli
from deploy.exitcodes import ExitCode
from deploy.outputs.export import MATLAB_NAME_MAX, matlab_name
from deploy.outputs.files import load_events, load_run, load_timeseries

SCENARIO = """\
name = "export_short"
description = "export test: a load step and a t3 bias on channel 2"
duration_s = 1.0
frame_rate_hz = 50.0
seed = 3
[load]
initial_frac = 1.0
changes = [{ t_s = 0.3, frac = 0.7 }]
[[sensor_faults]]
signal = "t3"
channel = 2
kind = "bias"
start_s = 0.5
value = 30.0
[lanes]
frame_rate_hz = 50.0
"""
MATLAB_NAME = re.compile(rf"^[A-Za-z][A-Za-z0-9_]{{0,{MATLAB_NAME_MAX - 1}}}$")


def _run(scenario: Path, out: Path, mode: str) -> None:
    argv = ["run", str(scenario), "--mode", mode, "--out", str(out), "--no-plots", "--quiet",
            "--csv"]
    if mode == "inprocess":
        argv.append("--record")
        assert cli(argv) == 0
        return
    argv += ["--endpoint", f"tcp/127.0.0.1:{free_port()}", "--priority", "normal"]
    res = subprocess.run([sys.executable, "-m", "deploy.cli", *argv], capture_output=True,
                         text=True, timeout=180)
    # a realtime run on a busy host may be marked overloaded (exit 9): still complete
    assert res.returncode in (ExitCode.OK, ExitCode.RIG_OVERLOADED), res.stdout + res.stderr


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One short run in each mode, each with ``--csv``."""
    tmp = tmp_path_factory.mktemp("export")
    scenario = tmp / "export_short.toml"
    scenario.write_text(SCENARIO)
    out = {}
    for mode in ("inprocess", "lockstep", "realtime"):
        out[mode] = tmp / mode
        _run(scenario, out[mode], mode)
    return out


def _csv_columns(path: Path) -> dict[str, list[str]]:
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return {name: [r[name] for r in rows] for name in rows[0]}


@pytest.mark.parametrize("mode", ["inprocess", "lockstep", "realtime"])
def test_csv_in_every_mode_matches_the_timeseries(runs: dict[str, Path], mode: str) -> None:
    ts = load_timeseries(runs[mode] / "timeseries.npz")
    files = {p.stem for p in (runs[mode] / "csv").glob("*.csv")}
    assert files == {key.replace("/", "_") for key in ts}
    truth = _csv_columns(runs[mode] / "csv" / "plant_truth.csv")
    np.testing.assert_array_equal([float(v) for v in truth["values.npt"]],
                                  ts["plant/truth"]["values.npt"])
    assert [int(v) for v in truth["k"]] == list(range(51))


def _mat(path: Path) -> dict[str, Any]:
    return scipy.io.loadmat(path, simplify_cells=True)


@pytest.mark.parametrize("mode", ["inprocess", "lockstep", "realtime"])
def test_mat_round_trips_every_column(runs: dict[str, Path], mode: str,
                                      tmp_path: Path) -> None:
    out = tmp_path / "run.mat"
    assert cli(["export", str(runs[mode]), "--to", "mat", str(out)]) == 0
    mat = _mat(out)
    ts = load_timeseries(runs[mode] / "timeseries.npz")
    names = {orig: mat_name for mat_name, orig in mat["duallane"]["names"]}
    assert len(names) == sum(len(cols) for cols in ts.values())
    for key, cols in ts.items():
        for col, arr in cols.items():
            var, field = names[f"{key}:{col}"].split(".")
            assert MATLAB_NAME.match(var) and MATLAB_NAME.match(field)
            got = np.atleast_1d(mat[var][field])
            if arr.dtype.kind == "U":  # char matrix rows, padded with spaces
                assert [s.rstrip() for s in got] == arr.tolist(), (key, col)
            else:
                np.testing.assert_array_equal(got.astype(arr.dtype), arr, err_msg=f"{key}:{col}")
    assert mat["plant_truth"]["values_npt"].shape == (51,)
    events = load_events(runs[mode] / "events.jsonl")
    assert list(np.atleast_1d(mat["events"]["kind"])) == [e["kind"] for e in events]
    np.testing.assert_array_equal(np.atleast_1d(mat["events"]["k"]), [e["k"] for e in events])


@pytest.mark.parametrize("mode", ["inprocess", "lockstep", "realtime"])
def test_parquet_round_trips_every_column(runs: dict[str, Path], mode: str,
                                          tmp_path: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    assert cli(["export", str(runs[mode]), "--to", "parquet", str(tmp_path / "pq")]) == 0
    ts = load_timeseries(runs[mode] / "timeseries.npz")
    for key, cols in ts.items():
        table = pq.read_table(tmp_path / "pq" / f"{key.replace('/', '_')}.parquet")
        assert table.schema.metadata[b"duallane.key"] == key.encode()
        assert table.column_names == list(cols)
        for col, arr in cols.items():
            np.testing.assert_array_equal(table.column(col).to_numpy(), arr)
    events = pq.read_table(tmp_path / "pq" / "events.parquet").to_pylist()
    assert [(e["k"], e["kind"]) for e in events] == [
        (e["k"], e["kind"]) for e in load_events(runs[mode] / "events.jsonl")]


def test_a_recording_exports_as_its_run(runs: dict[str, Path], tmp_path: Path) -> None:
    """The time series rebuilt from recording.mcap equals the run's own, column by column."""
    for mode in ("inprocess", "lockstep"):
        from_rec = load_run(runs[mode] / "recording.mcap")
        ts = load_timeseries(runs[mode] / "timeseries.npz")
        assert set(from_rec.ts) == set(ts)
        for key, cols in ts.items():
            for col, arr in cols.items():
                np.testing.assert_array_equal(from_rec.ts[key][col], arr)
        assert [e["kind"] for e in from_rec.events] == [
            e["kind"] for e in load_events(runs[mode] / "events.jsonl")]
    out = tmp_path / "csv"
    assert cli(["export", str(runs["lockstep"] / "recording.mcap"), "--to", "csv",
                str(out)]) == 0
    events = _csv_columns(out / "events.csv")
    assert "fault_injected" in events["kind"]


def test_matlab_names_are_valid_and_distinct() -> None:
    taken: set[str] = set()
    long = "x" * 80
    got = [matlab_name(s, taken) for s in ("plant/sensors/1", "values.npt", "0.k", "_a",
                                           long, long, "plant/sensors/1")]
    assert got[:4] == ["plant_sensors_1", "values_npt", "x0_k", "x_a"]
    assert all(MATLAB_NAME.match(n) for n in got) and len(set(got)) == len(got)


def test_bad_sources_are_one_line_usage_errors(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "notes.txt").write_text("hello")
    for source in (tmp_path / "missing", tmp_path, tmp_path / "notes.txt"):
        assert cli(["export", str(source), "--to", "csv", str(tmp_path / "o")]) == \
            ExitCode.USAGE
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and str(source) in err, err
