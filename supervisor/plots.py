"""Supervisor plots of a run, from its flattened time series and events (run outputs).

- ``residuals.png``: per signal, the cross-check residual against its threshold and each
  channel's filtered analytical residual against tau_min and tau_max;
- ``states.png``: per signal and channel, ok / soft / hard over time;
- ``decisions.png``: active lane, control mode and assignment epoch over time, with lane
  faults and lane switches marked.

``plot_supervisor(ts, events, out_dir, fmt)`` returns the paths (PNG, or SVG); it draws
nothing when the run had no supervisor. Thresholds come from the supervisor's
``supervisor_started`` event.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from bus.signals import SIGNALS

Series = Mapping[str, Mapping[str, np.ndarray]]
STATE_CODE = {"ok": 0, "soft": 1, "hard": 2}


def _pyplot():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _thresholds(events: Iterable[Mapping[str, Any]]) -> dict[str, dict[str, float]]:
    for e in events:
        if e.get("kind") == "supervisor_started" and e.get("src") == "supervisor":
            return dict(e.get("detail", {}).get("thresholds", {}))
    return {}


def plot_supervisor(ts: Series, events: list[Mapping[str, Any]],
                    out_dir: str | Path, fmt: str = "png") -> list[Path]:
    """Draw the supervisor's plots into ``out_dir`` as ``fmt`` files (png, svg); see the
    module docstring."""
    diag = ts.get("supervisor/diagnosis", {})
    if "t" not in diag or len(diag["t"]) == 0:
        return []
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plt = _pyplot()
    th = _thresholds(events)
    paths = []
    for name, draw in (("residuals", _residuals), ("states", _states),
                       ("decisions", _decisions)):
        fig = draw(plt, ts, events, th)
        if fig is None:
            continue
        p = out / f"{name}.{fmt}"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


def _mark_faults(ax, events: list[Mapping[str, Any]], signal: str | None = None) -> None:  # type: ignore[no-untyped-def]
    for e in events:
        if e.get("kind") == "fault_injected":
            f = e.get("detail", {}).get("fault", {})
            if signal is None or f.get("signal") == signal:
                ax.axvline(float(e["t"]), color="k", ls=":", lw=0.8)


def _residuals(plt, ts: Series, events, th):  # type: ignore[no-untyped-def]
    from matplotlib.ticker import FixedLocator, FormatStrFormatter

    d = ts["supervisor/diagnosis"]
    t = d["t"]
    fig, axes = plt.subplots(len(SIGNALS), 1, figsize=(10, 2.0 * len(SIGNALS)), sharex=True)
    for ax, s in zip(axes, SIGNALS, strict=True):
        for c, colour in ((0, "tab:blue"), (1, "tab:orange")):
            col = d.get(f"extra.r_a_filtered.{s}.{c}", d.get(f"r_a.{s}.{c}"))
            if col is not None:
                ax.plot(t, col, color=colour, lw=0.9, label=f"r_a ch{c + 1}")
        if f"r_cc.{s}" in d:
            ax.plot(t, d[f"r_cc.{s}"], color="0.5", lw=0.6, alpha=0.7, label="r_cc")
        ts_ = th.get(s, {})
        for key, style in (("tau_min", "--"), ("tau_max", "-")):
            if key in ts_:
                ax.axhline(ts_[key], color="tab:red", ls=style, lw=0.9, label=key)
        if "cc_threshold" in ts_:
            ax.axhline(ts_["cc_threshold"], color="0.3", ls="-.", lw=0.8, label="cc threshold")
        _mark_faults(ax, events, s)
        ax.set_yscale("symlog", linthresh=10.0)  # linear up to 10, so thresholds read well
        ax.set_ylim(bottom=0.0)
        ax.yaxis.set_major_locator(FixedLocator([0, 2, 4, 6, 8, 10, 100, 1000, 10000]))
        ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
        ax.set_ylabel(s)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=7, ncol=6)
    axes[0].set_title("Residuals (normalised) against thresholds")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def _states(plt, ts: Series, events, th):  # type: ignore[no-untyped-def]
    d = ts["supervisor/diagnosis"]
    t = d["t"]
    rows, labels = [], []
    for s in SIGNALS:
        for c in (0, 1):
            col = d.get(f"state.{s}.{c}")
            if col is None:
                continue
            rows.append(np.array([STATE_CODE.get(str(v), 0) for v in col]))
            labels.append(f"{s} ch{c + 1}")
    if not rows:
        return None
    from matplotlib.colors import ListedColormap

    fig, ax = plt.subplots(figsize=(10, 0.35 * len(rows) + 1.5))
    img = np.vstack(rows)
    ax.imshow(img, aspect="auto", interpolation="nearest", vmin=0, vmax=2,
              cmap=ListedColormap(["#cfe8cf", "#f6d5a8", "#e06666"]),
              extent=(float(t[0]), float(t[-1]), len(rows) - 0.5, -0.5))
    ax.set_yticks(range(len(rows)), labels, fontsize=8)
    _mark_faults(ax, events)
    ax.set_xlabel("t [s]")
    ax.set_title("Sensor states: green ok, orange soft, red hard")
    fig.tight_layout()
    return fig


def _decisions(plt, ts: Series, events, th):  # type: ignore[no-untyped-def]
    a = ts.get("supervisor/assignment", {})
    if "t" not in a:
        return None
    t = a["t"]
    fig, axes = plt.subplots(3, 1, figsize=(10, 5.5), sharex=True)
    axes[0].step(t, [1 if v == "B" else 0 for v in a["active_lane"]], where="post")
    axes[0].set_yticks([0, 1], ["A", "B"])
    axes[0].set_ylabel("active lane")
    axes[1].step(t, [1 if v == "conservative" else 0 for v in a["mode"]], where="post",
                 color="tab:orange")
    axes[1].set_yticks([0, 1], ["normal", "conservative"])
    axes[1].set_ylabel("mode")
    axes[2].step(t, a["epoch"], where="post", color="tab:green")
    axes[2].set_ylabel("epoch")
    for e in events:
        if e.get("src") != "supervisor":
            continue
        if e.get("kind") == "lane_fault":
            axes[0].axvline(float(e["t"]), color="tab:red", lw=0.8)
            axes[0].annotate(f"lane {e['detail'].get('lane')} {e['detail'].get('fault')}",
                             (float(e["t"]), 0.5), fontsize=7, color="tab:red")
        elif e.get("kind") == "lane_switched":
            axes[0].axvline(float(e["t"]), color="tab:blue", ls="--", lw=0.8)
    for ax in axes:
        _mark_faults(ax, events)
        ax.grid(alpha=0.3)
    axes[0].set_title("Decisions (dotted: fault injected; red: lane fault; dashed: switch)")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig
