"""Supervisor plots of a run, from its flattened time series and events (run outputs).

- ``residuals.png``: per signal, the cross-check residual against its threshold and each
  channel's filtered analytical residual against tau_min and tau_max, in multiples of the
  signal's sigma (a panel whose residuals go far above its thresholds is linear up to
  :data:`LINEAR_TO` and logarithmic above, and says so on its axis);
- ``states.png``: per signal and channel, ok / soft / hard over time;
- ``decisions.png``: active lane, control mode and assignment epoch over time, with lane
  faults and lane switches marked.

Every plot marks the injected faults, load changes and lane switches (decisions: and lane
faults) with numbered tags and a key (``bus.plotmarks``).

``plot_supervisor(ts, events, out_dir, fmt)`` returns the paths (PNG, or SVG); it draws
nothing when the run had no supervisor. Thresholds come from the supervisor's
``supervisor_started`` event.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from bus import plotmarks
from bus.keys import REL
from bus.signals import SIGNALS

Series = Mapping[str, Mapping[str, np.ndarray]]
STATE_CODE = {"ok": 0, "soft": 1, "hard": 2}
LINEAR_TO = 10.0
"""A residual panel is linear up to here and logarithmic above (symlog) when its residuals
exceed 3 times its highest threshold; otherwise linear."""
LEGEND_BESIDE = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 8,
                 "borderaxespad": 0.0}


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
    diag = ts.get(REL.diagnosis, {})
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


def _residuals(plt, ts: Series, events, th):  # type: ignore[no-untyped-def]
    from matplotlib.ticker import FixedLocator, FormatStrFormatter

    d = ts[REL.diagnosis]
    t = d["t"]
    marks = plotmarks.markers(events)
    fig, axes = plt.subplots(len(SIGNALS), 1, figsize=(11, 2.1 * len(SIGNALS) + 1.0),
                             sharex=True)
    for ax, s in zip(axes, SIGNALS, strict=True):
        peak = 0.0
        for c, colour in ((0, "tab:blue"), (1, "tab:orange")):
            col = d.get(f"extra.r_a_filtered.{s}.{c}", d.get(f"r_a.{s}.{c}"))
            if col is not None:
                ax.plot(t, col, color=colour, lw=0.9, label=f"r_a ch{c + 1}: |z{c + 1} − z_v|/σ_a")
                peak = max(peak, float(np.nanmax(col, initial=0.0)))
        if f"r_cc.{s}" in d:
            ax.plot(t, d[f"r_cc.{s}"], color="0.5", lw=0.6, alpha=0.7, label="r_cc: |z1 − z2|/σ")
            peak = max(peak, float(np.nanmax(d[f"r_cc.{s}"], initial=0.0)))
        ts_ = th.get(s, {})
        for key, style in (("tau_min", "--"), ("tau_max", "-")):
            if key in ts_:
                ax.axhline(ts_[key], color="tab:red", ls=style, lw=0.9, label=key)
        if "cc_threshold" in ts_:
            ax.axhline(ts_["cc_threshold"], color="0.3", ls="-.", lw=0.8, label="cc threshold")
        plotmarks.draw(ax, plotmarks.for_signal(marks, s))
        top = max([float(ts_[k]) for k in ("tau_min", "tau_max", "cc_threshold") if k in ts_],
                  default=LINEAR_TO)
        if peak > 3.0 * max(top, LINEAR_TO):
            # linear up to LINEAR_TO, so the thresholds read well; logarithmic above
            ax.set_yscale("symlog", linthresh=LINEAR_TO)
            ax.set_ylim(bottom=0.0)
            ticks = [0, 2, 4, 6, 8, 10, 100, 1000, 10000, 100000]
            ax.yaxis.set_major_locator(FixedLocator(ticks))
            ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
            ax.axhspan(LINEAR_TO, ax.get_ylim()[1], color="0.93", zorder=0, lw=0)
            ax.set_ylabel(f"{s} residual [σ]\nlog above {LINEAR_TO:g}")
        else:
            ax.set_ylim(bottom=0.0)
            ax.set_ylabel(f"{s} residual [σ]")
        ax.grid(alpha=0.3)
        ax.legend(**LEGEND_BESIDE)
    fig.suptitle("Residuals in multiples of each signal's σ (channel noise for r_cc, model "
                 "and noise σ_a for r_a) against the thresholds", fontsize=10)
    axes[-1].set_xlabel("time [s]")
    plotmarks.finish(fig, marks)
    return fig


def _states(plt, ts: Series, events, th):  # type: ignore[no-untyped-def]
    d = ts[REL.diagnosis]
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
    from matplotlib.patches import Patch

    marks = plotmarks.markers(events)
    fig, ax = plt.subplots(figsize=(11, 0.35 * len(rows) + 2.5))
    img = np.vstack(rows)
    colours = ["#cfe8cf", "#f6d5a8", "#e06666"]
    ax.imshow(img, aspect="auto", interpolation="nearest", vmin=0, vmax=2,
              cmap=ListedColormap(colours),
              extent=(float(t[0]), float(t[-1]), len(rows) - 0.5, -0.5))
    ax.set_yticks(range(len(rows)), labels, fontsize=8)
    plotmarks.draw(ax, marks)
    ax.legend(handles=[Patch(color=c, label=n) for c, n in zip(colours, STATE_CODE,
                                                                  strict=True)],
              title="state", title_fontsize=8, **LEGEND_BESIDE)
    ax.set_xlabel("time [s]")
    ax.set_title("Sensor states per signal and channel")
    plotmarks.finish(fig, marks)
    return fig


def _decisions(plt, ts: Series, events, th):  # type: ignore[no-untyped-def]
    a = ts.get(REL.assignment, {})
    if "t" not in a:
        return None
    from matplotlib.ticker import MaxNLocator

    t = a["t"]
    marks = plotmarks.markers(events, (*plotmarks.RUN_KINDS, "lane_fault"))
    fig, axes = plt.subplots(3, 1, figsize=(11, 7.0), sharex=True)
    axes[0].step(t, [1 if v == "B" else 0 for v in a["active_lane"]], where="post",
                 color="0.2")
    axes[0].set_yticks([0, 1], ["A", "B"])
    axes[0].set_ylim(-0.3, 1.3)
    axes[0].set_ylabel("active lane")
    axes[1].step(t, [1 if v == "conservative" else 0 for v in a["mode"]], where="post",
                 color="tab:orange")
    axes[1].set_yticks([0, 1], ["normal", "conservative"])
    axes[1].set_ylim(-0.3, 1.3)
    axes[1].set_ylabel("control mode")
    axes[2].step(t, a["epoch"], where="post", color="tab:green")
    axes[2].yaxis.set_major_locator(MaxNLocator(integer=True))
    axes[2].set_ylabel("assignment epoch")
    for ax in axes:
        plotmarks.draw(ax, marks, tags=ax is axes[0])
        ax.grid(alpha=0.3)
    axes[0].set_title("Decisions of the supervisor")
    axes[-1].set_xlabel("time [s]")
    plotmarks.finish(fig, marks)
    return fig
