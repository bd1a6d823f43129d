"""The run plots: channels above the truth, event markers, the health/kappa figure, formats."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.colors import to_hex

from bus.errors import UserError
from bus.signals import HEALTH_PARAMS, SIGNALS
from deploy.outputs import plots
from deploy.outputs.files import ColumnSink
from deploy.rig.inprocess import run_scenario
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
    rec = ColumnSink()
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
    key = _key_texts(sig)
    assert [k.split("  ", 2)[2] for k in key] == ["load 50 %", "bias p3 ch1", "lane A→B"]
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
    names = ["npt", "fuel", "surge", "signals", "health", "residuals", "states", "decisions"]
    assert [p.name for p in svg] == [f"{n}.svg" for n in names]
    assert all(p.read_text(encoding="utf-8").startswith("<?xml") for p in svg)
    with pytest.raises(UserError, match="--format"):
        plots.plot_run(full_run["ts"], tmp_path / "pdf", fmt="pdf")


# ------------------------------------------------------------------ what a user reads off them

# Events close together (as around a load step with faults and a switch), and both lanes
# declared invalid within a frame.
PILE: list[dict[str, Any]] = [
    {"k": 20, "t": 0.20, "src": "plant", "kind": "load_change", "detail": {"frac": 0.5}},
    {"k": 20, "t": 0.203, "src": "plant", "kind": "fault_injected",
     "detail": {"fault": {"type": "sensor", "signal": "p3", "channel": "1", "kind": "bias"}}},
    {"k": 21, "t": 0.206, "src": "plant", "kind": "fault_injected",
     "detail": {"fault": {"type": "sensor", "signal": "t3", "channel": "2",
                          "kind": "out_of_range"}}},
    {"k": 21, "t": 0.209, "src": "supervisor", "kind": "lane_switched",
     "detail": {"frm": "A", "to": "B"}},
    {"k": 21, "t": 0.212, "src": "plant", "kind": "fault_injected",
     "detail": {"fault": {"type": "component", "param": "comp_eff", "kind": "step"}}},
    {"k": 30, "t": 0.30, "src": "supervisor", "kind": "lane_fault",
     "detail": {"lane": "A", "fault": "invalid"}},
    {"k": 30, "t": 0.301, "src": "supervisor", "kind": "lane_fault",
     "detail": {"lane": "B", "fault": "invalid"}},
    {"k": 40, "t": 0.40, "src": "plant", "kind": "load_change", "detail": {"frac": 0.8}},
]


def _figures(full_run: dict[str, Any], events: list[dict[str, Any]]) -> dict[str, Any]:
    """Every plot kind of a run, as figure objects."""
    from supervisor import plots as sup

    plt = plots._pyplot()
    ts = full_run["ts"]
    th = sup._thresholds(full_run["events"])
    figs = {"npt": plots._plot_npt(plt, ts, events), "fuel": plots._plot_fuel(plt, ts, events),
            "surge": plots._plot_surge(plt, ts, events),
            "signals": plots._plot_signals(plt, ts, events),
            "health": plots._plot_health(plt, ts, events),
            "residuals": sup._residuals(plt, ts, events, th),
            "states": sup._states(plt, ts, events, th),
            "decisions": sup._decisions(plt, ts, events, th)}
    assert all(f is not None for f in figs.values())
    return figs


def _key_texts(fig: Any) -> list[str]:
    from bus.plotmarks import KEY_GID

    (key,) = [lg for lg in fig.legends if lg.get_gid() == KEY_GID]
    return [t.get_text() for t in key.get_texts()]


def _tags(ax: Any) -> dict[str, float]:
    """The numbered marker tags of an axes: number -> time."""
    from bus.plotmarks import TAG_GID

    return {t.get_text(): float(t.xy[0]) for t in ax.texts if t.get_gid() == TAG_GID}


@pytest.fixture
def close_all():
    yield
    plots._pyplot().close("all")


@pytest.fixture(scope="module")
def pile(full_run: dict[str, Any]) -> Any:
    """Every plot kind of the run with the :data:`PILE` of events (read, not changed)."""
    figs = _figures(full_run, PILE)
    yield figs
    for fig in figs.values():
        plots._pyplot().close(fig)


def test_every_plot_numbers_its_markers_and_keys_them(pile: dict[str, Any]) -> None:
    for name, fig in pile.items():
        key = _key_texts(fig)
        kinds = ("fault_injected", "load_change", "lane_switched",
                 *(("lane_fault",) if name == "decisions" else ()))
        want = sorted((e for e in PILE if e["kind"] in kinds), key=lambda e: e["t"])
        assert [k.split("  ")[0] for k in key] == [str(i) for i in range(1, len(want) + 1)]
        assert [float(k.split("  ")[1].rstrip(" s")) for k in key] == \
            pytest.approx([e["t"] for e in want], abs=0.006), name
        tagged = {}
        for ax in fig.axes:
            tagged.update(_tags(ax))
        # every marker line of every kind carries its number, at its time
        assert {n: pytest.approx(t) for n, t in tagged.items()} == {
            str(i): e["t"] for i, e in enumerate(want, start=1)}, name
    dec = _key_texts(pile["decisions"])
    assert any(k.endswith("lane A invalid") for k in dec)
    assert any(k.endswith("lane B invalid") for k in dec)


def test_a_switch_is_drawn_unlike_a_fault(pile: dict[str, Any]) -> None:
    from bus.plotmarks import STYLES

    fault, switch = STYLES["fault_injected"], STYLES["lane_switched"]
    assert (fault.ls, fault.colour) != (switch.ls, switch.colour)
    assert switch.lw >= fault.lw + 0.4  # the switch wide, the fault thin
    fig = pile["decisions"]
    lines = {round(float(ln.get_xdata()[0]), 3): ln for ln in fig.axes[0].get_lines()
             if len(ln.get_xdata()) == 2 and ln.get_xdata()[0] == ln.get_xdata()[1]}
    assert lines[0.209].get_linestyle() == "--" and lines[0.203].get_linestyle() == ":"
    assert to_hex(lines[0.209].get_color()) != to_hex(lines[0.203].get_color())
    assert lines[0.209].get_linewidth() > lines[0.203].get_linewidth()


# A crowd: 30 load changes within 0.05 s besides the pile (more than the rows of tags hold).
CROWD = PILE + [{"k": 25, "t": round(0.25 + 0.0017 * i, 4), "src": "plant",
                 "kind": "load_change", "detail": {"frac": 0.5}} for i in range(30)]


def _box(t: Any, r: Any) -> Any:
    """A text's box as drawn: its rounded patch when it has one."""
    patch = t.get_bbox_patch()
    return patch.get_window_extent(r) if patch is not None else t.get_window_extent(r)


@pytest.mark.parametrize("crowd", [False, True], ids=["pile", "crowd"])
def test_labels_and_legends_do_not_overlap(full_run: dict[str, Any], pile: dict[str, Any],
                                           close_all: None, crowd: bool) -> None:
    for name, fig in (_figures(full_run, CROWD) if crowd else pile).items():
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        texts = [t for ax in fig.axes for t in ax.texts if t.get_visible() and t.get_text()]
        boxes = [_box(t, r) for t in texts]
        legends = [lg.get_window_extent(r) for lg in fig.legends] + [
            ax.get_legend().get_window_extent(r) for ax in fig.axes if ax.get_legend()]
        for i, a in enumerate(boxes):
            for j in range(i + 1, len(boxes)):
                assert not a.overlaps(boxes[j]), (name, texts[i].get_text(),
                                                  texts[j].get_text())
            for lg in legends:
                assert not a.overlaps(lg), (name, texts[i].get_text())
        # a legend stands beside or under the axes, over no trace
        for ax in fig.axes:
            for lg in legends:
                assert not ax.get_window_extent(r).overlaps(lg), name


def test_every_axis_names_its_quantity_and_unit(pile: dict[str, Any]) -> None:
    figs = pile
    for name in ("npt", "fuel", "surge", "signals", "health", "residuals"):
        for ax in figs[name].axes:
            assert "[" in ax.get_ylabel() and "]" in ax.get_ylabel(), (name, ax.get_ylabel())
            if ax.get_xlabel():
                assert ax.get_xlabel() == "time [s]"
    # a legend on every panel with more than one trace (the decision panels have one each),
    # beside it (test_labels_and_legends_do_not_overlap), in a readable size
    for name in ("npt", "fuel", "surge", "signals", "health", "residuals", "states"):
        panels = [ax for ax in figs[name].axes if ax.get_ylabel() != "load [% rated]"]
        for ax in panels:
            assert ax.get_legend() is not None, name
            assert min(t.get_fontsize() for t in ax.get_legend().get_texts()) >= 8, name
    res = figs["residuals"]
    assert [ax.get_ylabel().split("\n")[0] for ax in res.axes] == [
        f"{s} residual [σ]" for s in SIGNALS]
    for ax in res.axes:  # a non-linear scale says so
        assert (ax.get_yscale() == "symlog") == ("log above 10" in ax.get_ylabel())
        assert ax.get_yscale() in ("linear", "symlog")


def test_the_residual_plot_has_a_legend_on_every_panel(pile: dict[str, Any]) -> None:
    res = pile["residuals"]
    for ax in res.axes:
        legend = ax.get_legend()
        assert legend is not None
        labels = [t.get_text() for t in legend.get_texts()]
        assert any(x.startswith("r_a ch1") for x in labels) and "tau_max" in labels
        assert min(t.get_fontsize() for t in legend.get_texts()) >= 8


def test_a_residual_far_above_its_thresholds_gets_a_labelled_log_scale() -> None:
    from supervisor import plots as sup

    plt = plots._pyplot()
    t = np.arange(100) / 100.0
    diag = {"t": t}
    for s in SIGNALS:
        for c in (0, 1):
            diag[f"r_a.{s}.{c}"] = np.full(100, 0.5)
        diag[f"r_cc.{s}"] = np.full(100, 1.0)
    diag["r_a.p3.0"] = np.where(t > 0.5, 300.0, 0.5)  # a hard p3 fault on channel 1
    th = {s: {"tau_min": 3.0, "tau_max": 6.0, "cc_threshold": 4.5} for s in SIGNALS}
    fig = sup._residuals(plt, {"supervisor/diagnosis": diag}, [], th)
    scales = {s: ax.get_yscale() for s, ax in zip(SIGNALS, fig.axes, strict=True)}
    assert scales == {s: "symlog" if s == "p3" else "linear" for s in SIGNALS}
    assert fig.axes[SIGNALS.index("p3")].get_ylabel() == "p3 residual [σ]\nlog above 10"
    plt.close(fig)


def test_p3_is_drawn_in_kpa(full_run: dict[str, Any], close_all: None) -> None:
    fig = plots._plot_signals(plots._pyplot(), full_run["ts"], EVENTS)
    ax = fig.axes[SIGNALS.index("p3")]
    assert ax.get_ylabel() == "p3 [kPa]"
    ch1 = next(ln for ln in ax.get_lines() if ln.get_label() == "channel 1")
    pa = full_run["ts"]["plant/sensors/1"]["values.p3"]
    np.testing.assert_allclose(ch1.get_ydata(), pa / 1000.0)
    fig.canvas.draw()
    assert ax.yaxis.get_offset_text().get_text() == ""  # no "1e6" above the axis
