"""Plots of a run (PNG or SVG), drawn from its time series and events (so they can be redrawn
any time, ``duallane report``).

- ``npt``: power-turbine speed, both channels over the true value, load on a second axis;
- ``fuel``: fuel demand and applied flow, with a band per limiter in charge of the lane
  whose command the plant applied;
- ``signals``: each measured signal, channel 1 and channel 2 over the true value;
- ``health`` (runs with the virtual sensor): the estimated health indices against the true
  ones, and the correction factor κ per signal (seed 1 Figs. 7-8);
- the supervisor's plots (``supervisor.plots``).

Channels are drawn above the truth (thin, dashed, black), so a channel that leaves the true
value shows. Every plot marks injected faults (red, dotted), load changes (green, dash-dot)
and lane switches (blue, dashed, wide) with a numbered tag above the axes and a key under
the figure (``bus.plotmarks``); legends stand beside the axes, not over the traces. Pressures
are drawn in kPa (:data:`DISPLAY`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from bus import plotmarks
from bus.errors import UserError
from bus.keys import REL
from bus.signals import HEALTH_PARAMS, SIGNAL_SPECS, SIGNALS
from deploy.outputs.files import load_events, load_timeseries

Series = Mapping[str, Mapping[str, np.ndarray]]

_LIMITER_COLOURS = {
    "speed": "#cfe8cf", "ngg_max": "#f6d5a8", "accel": "#f4b6b6", "decel": "#b6cdf4",
    "p3_max": "#e3c6f0", "texh_max": "#f4e7a1", "wf_min": "#d9d9d9", "wf_max": "#bfbfbf",
    "surge_margin": "#f08080",
}


def _pyplot():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


FORMATS = ("png", "svg")
"""The file formats of the plots (``--format``)."""

DISPLAY: dict[str, tuple[float, str]] = {"p3": (1e-3, "kPa")}
"""Signals drawn in another unit than the bus's (factor, unit): p3 in kPa, not Pa x 1e6."""


def display(signal: str, values: Any) -> Any:
    """``values`` of ``signal`` in the unit the plots use (:data:`DISPLAY`)."""
    factor = DISPLAY.get(signal, (1.0, ""))[0]
    return np.asarray(values, dtype=float) * factor if factor != 1.0 else values


def display_unit(signal: str) -> str:
    return DISPLAY.get(signal, (1.0, SIGNAL_SPECS[signal].unit))[1]


LEGEND_BESIDE = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 8,
                 "borderaxespad": 0.0}
"""A legend beside its axes (right), where it covers no trace."""


def plot_run(timeseries: str | Path | Series, out_dir: str | Path | None = None, *,
             events: list[Mapping[str, Any]] | None = None, fmt: str = "png") -> list[Path]:
    """Draw every plot of a run into ``out_dir``; returns the paths.

    ``timeseries`` is a ``timeseries.npz`` (``out_dir`` and ``events`` default to its folder
    and the ``events.jsonl`` there) or the series itself.
    """
    if fmt not in FORMATS:
        raise UserError(f"--format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    if isinstance(timeseries, Mapping):
        ts: Series = timeseries
        if out_dir is None:
            raise ValueError("out_dir is needed when the time series is given in memory")
        out = Path(out_dir)
    else:
        ts_path = Path(timeseries)
        out = Path(out_dir) if out_dir is not None else ts_path.parent
        ts = load_timeseries(ts_path)
        if events is None:
            events = load_events(ts_path.parent / "events.jsonl")
    events = list(events or [])
    out.mkdir(parents=True, exist_ok=True)
    plt = _pyplot()
    paths = []
    for name, draw in (("npt", _plot_npt), ("fuel", _plot_fuel), ("surge", _plot_surge),
                       ("signals", _plot_signals), ("health", _plot_health)):
        fig = draw(plt, ts, events)
        if fig is None:
            continue
        p = out / f"{name}.{fmt}"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    from supervisor.plots import plot_supervisor

    return paths + plot_supervisor(ts, events, out, fmt=fmt)


_CHANNEL_LW = {1: 1.6, 2: 0.8}
"""Channel 1 wide under channel 2, so where both agree both still show."""

def marked_events(events: list[Mapping[str, Any]],
                  signal: str | None = None) -> list[Mapping[str, Any]]:
    """The events a plot marks: faults (with ``signal``, only those on that signal and the
    component faults), load changes, lane switches."""
    out = []
    for e in events:
        if e.get("kind") not in plotmarks.RUN_KINDS:
            continue
        if signal is not None and e["kind"] == "fault_injected":
            f = e.get("detail", {}).get("fault", {})
            if f.get("signal") not in (None, signal):
                continue
        out.append(e)
    return out


def _plot_npt(plt, ts: Series, events):  # type: ignore[no-untyped-def]
    truth = ts.get(REL.truth, {})
    if "values.npt" not in truth:
        return None
    marks = plotmarks.markers(events)
    fig, ax = plt.subplots(figsize=(11, 5.0))
    t = truth["t"]
    ax.plot(t, truth["values.npt"], "k--", lw=0.8, zorder=1, label="true")
    for ch, style in ((1, "C0"), (2, "C1")):
        s = ts.get(REL.sensors(ch), {})
        if "values.npt" in s:
            ax.plot(s["t"], s["values.npt"], style, lw=_CHANNEL_LW[ch], zorder=1 + ch,
                    label=f"channel {ch}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("power-turbine speed Npt [rpm]")
    ax.grid(True, alpha=0.3)
    handles, _ = ax.get_legend_handles_labels()
    if "values.load_frac" in truth:
        ax2 = ax.twinx()
        handles += ax2.plot(t, 100.0 * truth["values.load_frac"], color="C2", lw=0.8,
                            alpha=0.6, label="load (right axis)")
        ax2.set_ylabel("load [% rated]", color="C2")
        ax2.set_ylim(0, 130)
        ax.set_zorder(ax2.get_zorder() + 1)  # the speed traces above the load
        ax.patch.set_visible(False)
    plotmarks.draw(ax, marks)
    ax.legend(handles=handles, **{**LEGEND_BESIDE, "bbox_to_anchor": (1.07, 1.0)})
    ax.set_title("Power-turbine speed")
    plotmarks.finish(fig, marks)
    return fig


def _applied_limiter(ts: Series) -> tuple[np.ndarray, np.ndarray] | None:
    """Time and the limiter of the lane whose command the plant applied at each frame."""
    act = ts.get(REL.actuator, {})
    if "lane" not in act:
        return None
    t, lanes = act["t"], act["lane"]
    lim = np.array([""] * len(t), dtype=object)
    for name in ("A", "B"):
        cmd = ts.get(REL.lane_command(name), {})
        if "limiter" not in cmd:
            continue
        # Actuator k applies the command of frame k-1.
        by_k = dict(zip(cmd["k"].tolist(), cmd["limiter"].tolist(), strict=True))
        for i, (k, ln) in enumerate(zip(act["k"].tolist(), lanes.tolist(), strict=True)):
            if ln == name:
                lim[i] = by_k.get(k - 1, "")
    return t, lim


def _plot_fuel(plt, ts: Series, events):  # type: ignore[no-untyped-def]
    act = ts.get(REL.actuator, {})
    if "wf_demand" not in act:
        return None
    marks = plotmarks.markers(events)
    fig, ax = plt.subplots(figsize=(11, 5.0))
    t = act["t"]
    lim = _applied_limiter(ts)
    if lim is not None and len(t) > 1:
        tl, names = lim
        # One filled band collection per limiter (not one patch per segment: limiters can
        # change every frame, and thousands of patches make the plot slow).
        for n in dict.fromkeys(names.tolist()):
            label = str(n) or "(none)"
            ax.fill_between(tl, 0.0, 1.0, where=names == n, step="mid", lw=0,
                            color=_LIMITER_COLOURS.get(label, "#eeeeee"), label=label,
                            transform=ax.get_xaxis_transform())
    ax.plot(t, act["wf_demand"], "k", lw=1.0, label="demand")
    ax.plot(t, act["wf_applied"], "C3", lw=0.8, label="applied (valve)")
    plotmarks.draw(ax, marks)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("fuel flow Wf [kg/s]")
    ax.grid(True, alpha=0.3)
    ax.legend(**LEGEND_BESIDE, title="bands: limiter in charge", title_fontsize=8)
    ax.set_title("Fuel demand and the limiter in charge")
    plotmarks.finish(fig, marks)
    return fig


def _plot_surge(plt, ts: Series, events):  # type: ignore[no-untyped-def]
    """The compressor's surge margin through the run (both block load steps of the seed-1
    manoeuvre): the truth, the real-time model's estimate, the lanes' minimum and the line."""
    from lanes.config import LaneConfig

    truth = ts.get(REL.truth, {})
    if "surge_margin_pct" not in truth or truth["surge_margin_pct"].dtype == object:
        return None
    marks = plotmarks.markers(events)
    fig, ax = plt.subplots(figsize=(11, 5.0))
    ax.plot(truth["t"], truth["surge_margin_pct"], "k", lw=1.4, zorder=3, label="true")
    est = ts.get(REL.virtual, {})
    sm_v = est.get("surge_margin_pct")
    if sm_v is not None and sm_v.dtype != object:
        ax.plot(est["t"], sm_v, "C0", lw=0.7, zorder=2, label="model (virtual sensor)")
    sm_min = LaneConfig().sm_min_pct
    ax.axhline(sm_min, color="C1", ls="--", lw=1.0, label=f"lanes' minimum {sm_min:g} %")
    ax.axhline(0.0, color="C3", ls="-", lw=1.0, label="surge line (0 %)")
    for e in events:
        if e.get("kind") == "surge":
            ax.plot([e["t"]], [e["detail"].get("surge_margin_pct", 0.0)], "rx", ms=8,
                    label="surge (plant event)")
    plotmarks.draw(ax, marks)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("surge margin (PR_surge - PR) / PR [%]")
    ax.grid(True, alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    ax.legend(unique.values(), unique.keys(), **LEGEND_BESIDE)
    ax.set_title("Compressor surge margin")
    plotmarks.finish(fig, marks)
    return fig


def _plot_signals(plt, ts: Series, events):  # type: ignore[no-untyped-def]
    truth = ts.get(REL.truth, {})
    if "t" not in truth:
        return None
    marks = plotmarks.markers(events)
    fig, axes = plt.subplots(len(SIGNALS), 1, figsize=(11, 2.1 * len(SIGNALS) + 1.0),
                             sharex=True)
    for ax, sig in zip(axes, SIGNALS, strict=True):
        if f"values.{sig}" in truth:
            ax.plot(truth["t"], display(sig, truth[f"values.{sig}"]), "k--", lw=0.8, zorder=1,
                    label="true")
        for ch, style in ((1, "C0"), (2, "C1")):
            s = ts.get(REL.sensors(ch), {})
            if f"values.{sig}" in s:
                ax.plot(s["t"], display(sig, s[f"values.{sig}"]), style, lw=_CHANNEL_LW[ch],
                        zorder=1 + ch, label=f"channel {ch}")
        plotmarks.draw(ax, plotmarks.for_signal(marks, sig))
        ax.set_ylabel(f"{sig} [{display_unit(sig)}]")
        ax.grid(True, alpha=0.3)
        ax.legend(**LEGEND_BESIDE)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Measured signals: both channels over the true value (black, dashed)",
                 fontsize=10)
    plotmarks.finish(fig, marks)
    return fig


def _plot_health(plt, ts: Series, events):  # type: ignore[no-untyped-def]
    """Seed 1 Figs. 7-8 for a run: the virtual sensor's health indices against the true ones
    (I = 100 (h - 1), eq. 33), and the correction factors κ it used (eq. 28)."""
    from virtual_sensor.plots import draw_health_indices, draw_kappa

    est, truth = ts.get(REL.virtual, {}), ts.get(REL.truth, {})
    indices = {p: est[f"indices.{p}"] for p in HEALTH_PARAMS if f"indices.{p}" in est}
    if "t" not in est or not indices:
        return None
    true = {p: 100.0 * (truth[f"health.{p}"] - 1.0) for p in indices
            if f"health.{p}" in truth}
    kappa = {s: est[f"kappa.{s}"] for s in SIGNALS if f"kappa.{s}" in est}
    marks = plotmarks.markers(events)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 8), sharex=True,
                                 gridspec_kw={"height_ratios": [3, 2]})
    draw_health_indices(a1, est["t"], indices, true, t_true=truth.get("t"))
    plotmarks.draw(a1, marks)
    a1.set_xlabel("")
    a1.legend(**LEGEND_BESIDE, title="solid: estimated\ndashed: true", title_fontsize=8)
    a1.set_title("Estimated health indices against the true ones")
    draw_kappa(a2, est["t"], kappa)
    plotmarks.draw(a2, marks)
    a2.legend(**LEGEND_BESIDE)
    a2.set_title("Tuner correction factor κ per signal")
    plotmarks.finish(fig, marks)
    return fig
