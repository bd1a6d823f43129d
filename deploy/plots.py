"""PNG plots of a run, drawn from its ``timeseries.npz`` (so they can be redrawn any time).

- ``npt.png``: power-turbine speed, true and both channels, load on a second axis;
- ``fuel.png``: fuel demand and applied flow, with a band per limiter in charge of the lane
  whose command the plant applied;
- ``signals.png``: each measured signal, channel 1 and channel 2 against the true value.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from bus.signals import SIGNAL_SPECS, SIGNALS
from deploy.outputs import load_timeseries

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


def plot_run(timeseries: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """Draw every plot of the run whose time series is ``timeseries``; returns the PNG paths."""
    ts_path = Path(timeseries)
    out = Path(out_dir) if out_dir is not None else ts_path.parent
    out.mkdir(parents=True, exist_ok=True)
    ts = load_timeseries(ts_path)
    plt = _pyplot()
    paths = []
    for name, draw in (("npt.png", _plot_npt), ("fuel.png", _plot_fuel),
                       ("signals.png", _plot_signals)):
        fig = draw(plt, ts)
        if fig is None:
            continue
        p = out / name
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    paths += _plot_supervisor(ts, ts_path.parent / "events.jsonl", out)
    return paths


def _plot_supervisor(ts: Series, events_path: Path, out: Path) -> list[Path]:
    """The supervisor's residual, state and decision plots (``supervisor.plots``)."""
    import json

    from supervisor.plots import plot_supervisor

    events = []
    if events_path.exists():
        with events_path.open(encoding="utf-8") as fh:
            events = [json.loads(line) for line in fh if line.strip()]
    return plot_supervisor(ts, events, out)


def _plot_npt(plt, ts: Series):  # type: ignore[no-untyped-def]
    truth = ts.get("plant/truth", {})
    if "values.npt" not in truth:
        return None
    fig, ax = plt.subplots(figsize=(10, 4.5))
    t = truth["t"]
    for ch, style in ((1, "C0"), (2, "C1")):
        s = ts.get(f"plant/sensors/{ch}", {})
        if "values.npt" in s:
            ax.plot(s["t"], s["values.npt"], style, lw=0.6, alpha=0.7, label=f"channel {ch}")
    ax.plot(t, truth["values.npt"], "k", lw=1.2, label="true")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("power-turbine speed Npt [rpm]")
    ax.grid(True, alpha=0.3)
    if "values.load_frac" in truth:
        ax2 = ax.twinx()
        ax2.plot(t, 100.0 * truth["values.load_frac"], "C2--", lw=1.0, label="load")
        ax2.set_ylabel("load [% rated]", color="C2")
        ax2.set_ylim(0, 130)
    ax.legend(loc="lower right")
    ax.set_title("Power-turbine speed")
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


def _plot_fuel(plt, ts: Series):  # type: ignore[no-untyped-def]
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
    ax.set_xlabel("time [s]")
    ax.set_ylabel("fuel flow [kg/s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, title="limiter in charge", title_fontsize=8)
    ax.set_title("Fuel demand and the limiter in charge")
    fig.tight_layout()
    return fig


def _plot_signals(plt, ts: Series):  # type: ignore[no-untyped-def]
    truth = ts.get("plant/truth", {})
    if "t" not in truth:
        return None
    fig, axes = plt.subplots(len(SIGNALS), 1, figsize=(10, 2.0 * len(SIGNALS)), sharex=True)
    for ax, sig in zip(axes, SIGNALS, strict=True):
        for ch, style in ((1, "C0"), (2, "C1")):
            s = ts.get(f"plant/sensors/{ch}", {})
            if f"values.{sig}" in s:
                ax.plot(s["t"], s[f"values.{sig}"], style, lw=0.6, alpha=0.8,
                        label=f"channel {ch}")
        if f"values.{sig}" in truth:
            ax.plot(truth["t"], truth[f"values.{sig}"], "k", lw=1.0, label="true")
        spec = SIGNAL_SPECS[sig]
        ax.set_ylabel(f"{sig} [{spec.unit}]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Measured signals: both channels against the true value")
    fig.tight_layout()
    return fig
