"""report: a recorded stream redraws the same time series and the plots."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pytest

from bus.codec import encode
from bus.errors import UserError
from deploy.outputs.files import ColumnSink, load_timeseries
from deploy.rig.inprocess import run_scenario
from deploy.stream.mcap import McapWriter, RecordedMessage
from deploy.tools import report
from plant.scenario import scenario_from_table


def test_report_rebuilds_the_run_time_series_and_plots(tmp_path: Path) -> None:
    sc = scenario_from_table({"name": "t", "description": "report test", "duration_s": 0.3,
                              "seed": 3}, "t.toml")
    direct = ColumnSink()
    run_dir = tmp_path / "run"
    with McapWriter(run_dir / "recording.mcap", metadata={"prefix": direct.keys.prefix}) as w:
        def sink(key: str, msg: object) -> None:
            direct(key, msg)  # type: ignore[arg-type]
            t = time.time_ns()
            w.write(RecordedMessage(key, encode(msg), t, t))  # type: ignore[arg-type]

        run_scenario(sc, sink)
    assert report.main(argparse.Namespace(source=run_dir, out=None, prefix=None,
                                          plot_format="png")) == 0
    ts = load_timeseries(run_dir / "timeseries.npz")
    want = direct.timeseries()
    for key in ("plant/truth", "plant/sensors/2", "lane/A/command"):
        for col, arr in want[key].items():
            np.testing.assert_array_equal(ts[key][col], arr, err_msg=f"{key}:{col}")
    assert sorted(p.name for p in run_dir.glob("*.png")) == ["fuel.png", "npt.png",
                                                             "signals.png", "surge.png"]


def test_report_without_a_recording_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="no recording"):
        report.main(argparse.Namespace(source=tmp_path, out=None, prefix=None,
                                          plot_format="png"))
