"""The supervisor's plots draw from a recorded run (and nothing without a supervisor)."""

from __future__ import annotations

from supervisor_synth import SIGMA_A, SynthRig, bus_stream, step_fault

from deploy.outputs.files import ColumnSink
from supervisor.plots import plot_supervisor


def test_plots_from_a_run(tmp_path) -> None:
    rig = SynthRig(seed=31, faults={("t3", 1): step_fault(100, 20 * SIGMA_A["t3"])})
    rec = ColumnSink()
    for key, msg in bus_stream(rig, 200, {"signal": "t3", "channel": "1", "kind": "bias",
                                          "start_s": 1.0}, 100):
        rec(key, msg)
    ts = rec.timeseries()
    assert "extra.r_a_filtered.t3.0" in ts["supervisor/diagnosis"]
    paths = plot_supervisor(ts, rec.events, tmp_path)
    assert sorted(p.name for p in paths) == ["decisions.png", "residuals.png", "states.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)
    assert plot_supervisor({}, [], tmp_path / "none") == []
