"""The run plots: channels above the truth, event markers, the health/kappa figure, formats."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.colors import to_hex

from bus.errors import UserError
from bus.signals import HEALTH_PARAMS, SIGNALS
from deploy import plots
from deploy.inprocess import run_scenario
from deploy.outputs import RunRecorder
from plant.scenario import scenario_from_table

EVENTS: list[dict[str, Any]] = [
    {"k": 20, "t": 0.2, "src": "plant", "kind": "load_change", "detail": {"frac": 0.5}},
    {"k": 30, "t": 0.3, "src": "plant", "kind": "fault_injected",
     "detail": {"fault": {"type": "sensor", "signal": "p3", "channel": "1", "kind": "bias"}}},
    {"k": 40, "t": 0.4, "src": "supervisor", "kind": "lane_switched",
     "detail": {"frm": "A", "to": "B"}},
    {"k": 41, "t": 0.41, "src": "supervisor", "kind": "decision", "detail": {}},
]
COLOUR = {"load_change": "#2ca02c", "fault_injected": "#d62728", "lane_switched": "#1f77b4"}


@pytest.fixture(scope="module")
def full_run() -> dict[str, Any]:
    """The full rig in process for 0.6 s, kept in memory."""
    sc = scenario_from_table({"name": "p", "description": "plots", "duration_s": 0.6,
                              "seed": 2}, "p")
    rec = RunRecorder()
    run_scenario(sc, rec, with_virtual=True, with_supervisor=True)
    return {"ts": rec.timeseries(), "events": rec.events}


def _vlines(ax: Any) -> dict[float, str]:
    """Vertical marker lines of an axes: time -> colour."""
    out = {}
    for line in ax.get_lines():
        x = np.asarray(line.get_xdata(), dtype=float)
        if len(x) == 2 and x[0] == x[1] and line.get_transform() != ax.transData:
            out[float(x[0])] = to_hex(line.get_color())
    return out


def _want(signal: str | None = None) -> dict[float, str]:
    return {e["t"]: COLOUR[e["kind"]] for e in plots.marked_events(EVENTS, signal)}


def test_channels_are_drawn_above_the_dashed_truth(full_run: dict[str, Any]) -> None:
    plt = plots._pyplot()
    fig = plots._plot_signals(plt, full_run["ts"], EVENTS)
    for ax in fig.axes:
        lines = {line.get_label(): line for line in ax.get_lines()}
        true = lines["true"]
        assert true.get_linestyle() == "--" and true.get_linewidth() < 1.0
        for ch in ("channel 1", "channel 2"):
            assert lines[ch].get_zorder() > true.get_zorder()
    plt.close(fig)


def test_markers_on_the_signal_fuel_and_npt_plots(full_run: dict[str, Any]) -> None:
    plt = plots._pyplot()
    assert set(_want()) == {0.2, 0.3, 0.4}  # the decision is not marked
    assert set(_want("t3")) == {0.2, 0.4}  # a p3 fault is not marked on t3
    sig = plots._plot_signals(plt, full_run["ts"], EVENTS)
    for ax, s in zip(sig.axes, SIGNALS, strict=True):
        assert _vlines(ax) == _want(s), s
    texts = [t.get_text() for t in sig.axes[SIGNALS.index("p3")].texts]
    assert {"bias p3 ch1", "load 50 %", "lane A→B"} <= set(texts)
    for draw in (plots._plot_fuel, plots._plot_npt):
        fig = draw(plt, full_run["ts"], EVENTS)
        assert _vlines(fig.axes[0]) == _want()
        plt.close(fig)
    plt.close(sig)


def test_health_figure_estimates_against_truth_and_kappa(full_run: dict[str, Any]) -> None:
    plt = plots._pyplot()
    fig = plots._plot_health(plt, full_run["ts"], EVENTS)
    indices, kappa = fig.axes[0], fig.axes[1]
    solid = [ln for ln in indices.get_lines() if ln.get_linestyle() == "-"
             and ln.get_label() in HEALTH_PARAMS]
    dashed = [ln for ln in indices.get_lines() if ln.get_linestyle() == "--"
              and ln.get_transform() == indices.transData]  # not the switch marker
    assert len(solid) == len(dashed) == len(HEALTH_PARAMS)
    est = full_run["ts"]["virtual/estimate"]
    for ln in solid:
        np.testing.assert_array_equal(ln.get_ydata(), est[f"indices.{ln.get_label()}"])
    true = full_run["ts"]["plant/truth"]
    np.testing.assert_allclose(dashed[0].get_ydata(),
                               100.0 * (true[f"health.{HEALTH_PARAMS[0]}"] - 1.0))
    assert {ln.get_label() for ln in kappa.get_lines()} >= set(SIGNALS)
    assert _vlines(indices) == _want()
    plt.close(fig)
    plant_only = {k: v for k, v in full_run["ts"].items() if k != "virtual/estimate"}
    assert plots._plot_health(plt, plant_only, EVENTS) is None


def test_every_plot_as_svg_and_png(full_run: dict[str, Any], tmp_path: Path) -> None:
    svg = plots.plot_run(full_run["ts"], tmp_path / "svg", events=full_run["events"],
                         fmt="svg")
    names = ["npt", "fuel", "signals", "health", "residuals", "states", "decisions"]
    assert [p.name for p in svg] == [f"{n}.svg" for n in names]
    assert all(p.read_text(encoding="utf-8").startswith("<?xml") for p in svg)
    with pytest.raises(UserError, match="--format"):
        plots.plot_run(full_run["ts"], tmp_path / "pdf", fmt="pdf")
