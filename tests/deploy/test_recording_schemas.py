"""Recordings that viewers read: every channel carries its key's JSON Schema from the bus
contract, messages are JSON (default) or the bus's msgpack, and both read back as the run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from jsonschema import Draft202012Validator
from mcap.reader import make_reader

from bus.codec import encode
from bus.contract import json_schema
from bus.keys import Keys
from bus.messages import Event, SensorFrame
from bus.session import free_port
from deploy.cli import main as cli
from deploy.outputs.files import load_events, load_run, load_timeseries
from deploy.stream.mcap import ENCODINGS, McapWriter, RecordedMessage, read_recording

SCENARIO = """\
name = "schemas_short"
description = "recording test: a load step and a t3 bias on channel 2"
duration_s = 0.3
seed = 4
[load]
initial_frac = 1.0
changes = [{ t_s = 0.1, frac = 0.8 }]
[[sensor_faults]]
signal = "t3"
channel = 2
kind = "bias"
start_s = 0.15
value = 30.0
"""


def _no_nan(constant: str) -> Any:
    raise AssertionError(f"{constant} in a JSON message")


def _check_file(path: Path, encoding: str, prefix: str) -> dict[str, int]:
    """Read ``path`` with the mcap library: every channel carries its key's schema and
    ``encoding``, and every message validates against its channel's schema. Returns the
    number of messages per channel topic."""
    counts: dict[str, int] = {}
    validators: dict[int, Draft202012Validator] = {}
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.channels
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == encoding
            assert schema.encoding == "jsonschema"
            doc = json.loads(schema.data)
            assert doc == json_schema(channel.topic, prefix)
            Draft202012Validator.check_schema(doc)
            validators[channel.id] = Draft202012Validator(doc)
        for _schema, channel, message in reader.iter_messages():
            if encoding == "json":
                obj = json.loads(message.data, parse_constant=_no_nan)
            else:
                obj = msgpack.unpackb(message.data, raw=False)
            errors = [e.message for e in validators[channel.id].iter_errors(obj)]
            assert not errors, (channel.topic, errors[:3])
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def _frame(k: int) -> SensorFrame:
    return SensorFrame(k=k, t=k * 0.01, src="plant", t_wall=1.7e9 + k * 0.01, channel=1,
                       values={"ngg": 9000.0 + k, "p3": 1.2e6})


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_what_the_contract_rejects_is_left_out_of_json_and_kept_in_msgpack(
        tmp_path: Path, encoding: str) -> None:
    keys = Keys("lab/r1")
    good = [RecordedMessage(keys.sensors(1), encode(_frame(k)), 10 + k, 10 + k)
            for k in range(3)]
    event = encode(Event(k=0, t=0.0, src="plant", kind="tick", detail={"n": [1, 2.5]}))
    garbage = RecordedMessage(keys.sensors(1), b"\xc1garbage", 20, 20)
    wrong_src = RecordedMessage(keys.event, encode(_frame(0)), 21, 21)  # not an Event
    stray = RecordedMessage("lab/r1/nobody/knows", encode(_frame(0)), 22, 22)
    path = tmp_path / "r.mcap"
    with McapWriter(path, metadata={"prefix": keys.prefix}, encoding=encoding) as w:
        for rec in [*good, RecordedMessage(keys.event, event, 13, 13), garbage, wrong_src,
                    stray]:
            w.write(rec)
    got = list(read_recording(path))
    if encoding == "json":
        assert w.rejected == {keys.sensors(1): 1, keys.event: 1, stray.key: 1}
        assert w.count == 4
        assert [r.payload for r in got] == [*(g.payload for g in good), event]
        assert _check_file(path, "json", keys.prefix) == {keys.sensors(1): 3, keys.event: 1}
    else:
        assert w.rejected == {} and w.count == 7
        assert [r.payload for r in got] == [
            *(g.payload for g in good), event, garbage.payload, wrong_src.payload,
            stray.payload]
        with path.open("rb") as fh:
            summary = make_reader(fh).get_summary()
        assert summary is not None
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert by_topic[stray.key].schema_id == 0  # no schema outside the contract
        assert summary.schemas[by_topic[keys.sensors(1)].schema_id].name == \
            "duallane.SensorFrame"


RUNS = [("inprocess", "json"), ("inprocess", "msgpack"), ("lockstep", "json")]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, str], Path]:
    """One short recorded run per (mode, encoding) of :data:`RUNS`."""
    tmp = tmp_path_factory.mktemp("schemas")
    scenario = tmp / "schemas_short.toml"
    scenario.write_text(SCENARIO)
    out = {}
    for mode, encoding in RUNS:
        out[mode, encoding] = tmp / f"{mode}_{encoding}"
        argv = ["run", str(scenario), "--mode", mode, "--out", str(out[mode, encoding]),
                "--no-plots", "--quiet", "--encoding", encoding, "--prefix", "lab/s1"]
        if mode == "inprocess":
            assert cli([*argv, "--record"]) == 0
            continue
        argv += ["--endpoint", f"tcp/127.0.0.1:{free_port()}", "--priority", "normal"]
        res = subprocess.run([sys.executable, "-m", "deploy.cli", *argv], capture_output=True,
                             text=True, timeout=180)
        assert res.returncode == 0, res.stdout + res.stderr
    return out


@pytest.mark.parametrize(("mode", "encoding"), RUNS)
def test_a_run_recording_validates_and_reads_back_as_the_run(
        recorded: dict[tuple[str, str], Path], mode: str, encoding: str,
        tmp_path: Path) -> None:
    run_dir = recorded[mode, encoding]
    counts = _check_file(run_dir / "recording.mcap", encoding, "lab/s1")
    frames = json.loads((run_dir / "summary.json").read_text())["frames"]
    assert frames > 10 and counts["lab/s1/plant/truth"] == frames  # one per frame
    assert {"lab/s1/plant/sensors/1", "lab/s1/plant/sensors/2",
            "lab/s1/supervisor/assignment"} <= set(counts)
    # report and export rebuild the run's own time series from either encoding
    direct = load_timeseries(run_dir / "timeseries.npz")
    rebuilt = load_run(run_dir / "recording.mcap").ts
    assert set(rebuilt) == set(direct)
    for key, cols in direct.items():
        for col, arr in cols.items():
            np.testing.assert_array_equal(rebuilt[key][col], arr, err_msg=f"{key} {col}")
    assert [e["kind"] for e in load_run(run_dir / "recording.mcap").events] == [
        e["kind"] for e in load_events(run_dir / "events.jsonl")]
    assert cli(["report", str(run_dir), "--out", str(tmp_path / "plots")]) == 0
    assert load_timeseries(tmp_path / "plots" / "timeseries.npz").keys() == direct.keys()
    assert cli(["export", str(run_dir / "recording.mcap"), "--to", "csv",
                str(tmp_path / "csv")]) == 0
    assert {p.stem for p in (tmp_path / "csv").glob("*.csv")} >= {
        k.replace("/", "_") for k in direct}
