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
value shows. The npt, fuel, signal and health plots mark injected faults (red, dotted), load
changes (green, dash-dot) and lane switches (blue, dashed).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from bus.errors import UserError
from bus.signals import HEALTH_PARAMS, SIGNAL_SPECS, SIGNALS
from deploy.outputs import load_events, load_timeseries

Series = Mapping[str, Mapping[str, np.ndarray]]

_LIMITER_COLOURS = {
    "speed": "#cfe8cf", "ngg_max": "#f6d5a8", "accel": "#f4b6b6", "decel": "#b6cdf4",
    "p3_max": "#e3c6f0", "texh_max": "#f4e7a1", "wf_min": "#d9d9d9", "wf_max": "#bfbfbf",
}


def _pyplot():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


FORMATS = ("png", "svg")
"""The file formats of the plots (``--format``)."""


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
    for name, draw in (("npt", _plot_npt), ("fuel", _plot_fuel), ("signals", _plot_signals),
                       ("health", _plot_health)):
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

_MARKS = {  # event kind -> line style and colour of its marker
    "fault_injected": (":", "tab:red"),
    "load_change": ("-.", "tab:green"),
    "lane_switched": ("--", "tab:blue"),
}


def _mark_label(e: Mapping[str, Any]) -> str:
    d = e.get("detail", {})
    if e["kind"] == "fault_injected":
        f = d.get("fault", {})
        what = f.get("signal") or f.get("param") or "?"
        ch = f" ch{f['channel']}" if f.get("channel") not in (None, "", "both") else ""
        return f"{f.get('kind', 'fault')} {what}{ch}"
    if e["kind"] == "load_change":
        return f"load {100.0 * float(d.get('frac') or 0.0):.0f} %"
    return f"lane {d.get('frm', '?')}→{d.get('to', '?')}"


def marked_events(events: list[Mapping[str, Any]],
                  signal: str | None = None) -> list[Mapping[str, Any]]:
    """The events a plot marks: faults (with ``signal``, only those on that signal and the
    component faults), load changes, lane switches."""
    out = []
    for e in events:
        if e.get("kind") not in _MARKS:
            continue
        if signal is not None and e["kind"] == "fault_injected":
            f = e.get("detail", {}).get("fault", {})
            if f.get("signal") not in (None, signal):
                continue
        out.append(e)
    return out


def mark_events(ax: Any, events: list[Mapping[str, Any]], *, signal: str | None = None,
                text: bool = True) -> None:
    """Vertical lines at the marked events (:func:`marked_events`), labelled at the top of
    the axes when ``text``; labels of events close in time are set side by side."""
    lo, hi = ax.get_xlim()
    near = 0.015 * (hi - lo)
    last_t, offset = -np.inf, 0.0
    for e in sorted(marked_events(events, signal), key=lambda e: float(e["t"])):
        style, colour = _MARKS[e["kind"]]
        t = float(e["t"])
        ax.axvline(t, color=colour, ls=style, lw=1.0, zorder=4)
        if text:
            offset = offset + 9.0 if t - last_t < near else 2.0
            last_t = t
            ax.annotate(_mark_label(e), (t, 0.98), xycoords=("data", "axes fraction"),
                        xytext=(offset, 0), textcoords="offset points", fontsize=7,
                        color=colour, rotation=90, va="top", ha="left", zorder=5,
                        bbox={"fc": "white", "ec": "none", "alpha": 0.7, "pad": 0.5})


def _plot_npt(plt, ts: Series, events):  # type: ignore[no-untyped-def]
    truth = ts.get("plant/truth", {})
    if "values.npt" not in truth:
        return None
    fig, ax = plt.subplots(figsize=(10, 4.5))
    t = truth["t"]
    ax.plot(t, truth["values.npt"], "k--", lw=0.8, zorder=1, label="true")
    for ch, style in ((1, "C0"), (2, "C1")):
        s = ts.get(f"plant/sensors/{ch}", {})
        if "values.npt" in s:
            ax.plot(s["t"], s["values.npt"], style, lw=_CHANNEL_LW[ch], zorder=1 + ch,
                    label=f"channel {ch}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("power-turbine speed Npt [rpm]")
    ax.grid(True, alpha=0.3)
    if "values.load_frac" in truth:
        ax2 = ax.twinx()
        ax2.plot(t, 100.0 * truth["values.load_frac"], color="C2", lw=0.8, alpha=0.6)
        ax2.set_ylabel("load [% rated]", color="C2")
        ax2.set_ylim(0, 130)
        ax.set_zorder(ax2.get_zorder() + 1)  # the speed traces above the load
        ax.patch.set_visible(False)
    mark_events(ax, events)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Power-turbine speed (markers: fault red, load green, lane switch blue)")
    fig.tight_layout()
    return fig


def _applied_limiter(ts: Series) -> tuple[np.ndarray, np.ndarray] | None:
    """Time and the limiter of the lane whose command the plant applied at each frame."""
    act = ts.get("plant/actuator", {})
    if "lane" not in act:
        return None
    t, lanes = act["t"], act["lane"]
    lim = np.array([""] * len(t), dtype=object)
    for name in ("A", "B"):
        cmd = ts.get(f"lane/{name}/command", {})
        if "limiter" not in cmd:
            continue
        # Actuator k applies the command of frame k-1.
        by_k = dict(zip(cmd["k"].tolist(), cmd["limiter"].tolist(), strict=True))
        for i, (k, ln) in enumerate(zip(act["k"].tolist(), lanes.tolist(), strict=True)):
            if ln == name:
                lim[i] = by_k.get(k - 1, "")
    return t, lim


def _plot_fuel(plt, ts: Series, events):  # type: ignore[no-untyped-def]
    act = ts.get("plant/actuator", {})
    if "wf_demand" not in act:
        return None
    fig, ax = plt.subplots(figsize=(10, 4.5))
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
    mark_events(ax, events)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("fuel flow [kg/s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, title="limiter in charge", title_fontsize=8)
    ax.set_title("Fuel demand and the limiter in charge")
    fig.tight_layout()
    return fig


def _plot_signals(plt, ts: Series, events):  # type: ignore[no-untyped-def]
    truth = ts.get("plant/truth", {})
    if "t" not in truth:
        return None
    fig, axes = plt.subplots(len(SIGNALS), 1, figsize=(10, 2.0 * len(SIGNALS)), sharex=True)
    for i, (ax, sig) in enumerate(zip(axes, SIGNALS, strict=True)):
        if f"values.{sig}" in truth:
            ax.plot(truth["t"], truth[f"values.{sig}"], "k--", lw=0.8, zorder=1, label="true")
        for ch, style in ((1, "C0"), (2, "C1")):
            s = ts.get(f"plant/sensors/{ch}", {})
            if f"values.{sig}" in s:
                ax.plot(s["t"], s[f"values.{sig}"], style, lw=_CHANNEL_LW[ch], zorder=1 + ch,
                        label=f"channel {ch}")
        mark_events(ax, events, signal=sig, text=i == 0 or _has_fault(events, sig))
        spec = SIGNAL_SPECS[sig]
        ax.set_ylabel(f"{sig} [{spec.unit}]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="lower left", fontsize=8, ncol=3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Measured signals: both channels over the true value (black, dashed)\n"
                 "markers: fault (red, dotted), load change (green, dash-dot), "
                 "lane switch (blue, dashed)", fontsize=10)
    fig.tight_layout()
    return fig


def _has_fault(events: list[Mapping[str, Any]], signal: str) -> bool:
    return any(e.get("kind") == "fault_injected"
               and e.get("detail", {}).get("fault", {}).get("signal") == signal for e in events)


def _plot_health(plt, ts: Series, events):  # type: ignore[no-untyped-def]
    """Seed 1 Figs. 7-8 for a run: the virtual sensor's health indices against the true ones
    (I = 100 (h - 1), eq. 33), and the correction factors κ it used (eq. 28)."""
    from virtual_sensor.plots import draw_health_indices, draw_kappa

    est, truth = ts.get("virtual/estimate", {}), ts.get("plant/truth", {})
    indices = {p: est[f"indices.{p}"] for p in HEALTH_PARAMS if f"indices.{p}" in est}
    if "t" not in est or not indices:
        return None
    true = {p: 100.0 * (truth[f"health.{p}"] - 1.0) for p in indices
            if f"health.{p}" in truth}
    kappa = {s: est[f"kappa.{s}"] for s in SIGNALS if f"kappa.{s}" in est}
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 7), sharex=True,
                                 gridspec_kw={"height_ratios": [3, 2]})
    draw_health_indices(a1, est["t"], indices, true, t_true=truth.get("t"))
    mark_events(a1, events)
    a1.set_xlabel("")
    a1.legend(loc="lower left", fontsize=8, ncol=3)
    a1.set_title("Estimated health indices (solid) against the true ones (dashed)")
    draw_kappa(a2, est["t"], kappa)
    mark_events(a2, events, text=False)
    a2.legend(loc="lower left", fontsize=8, ncol=6)
    a2.set_title("Tuner correction factor κ per signal")
    fig.tight_layout()
    return fig
