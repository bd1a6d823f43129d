"""Tuner plots in the style of seed 1, Figs. 7–8: health indices and correction factors."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def write_tuner_plots(t: Sequence[float], indices: Mapping[str, Sequence[float]],
                      kappa: Mapping[str, Sequence[float]], out_dir: str | Path,
                      prefix: str = "", title: str = "",
                      true_indices: Mapping[str, Sequence[float]] | None = None,
                      events: Mapping[str, float] | None = None) -> list[Path]:
    """Write ``<prefix>health_indices.png`` (I = 100 (h - 1) [%] per health parameter, eq. 33;
    true values dashed when given) and ``<prefix>kappa.png`` (correction factor per signal,
    eq. 28) into ``out_dir``; ``events`` maps a label to a time [s] drawn as a vertical line.
    Returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tt = np.asarray(t, dtype=float)
    paths: list[Path] = []

    fig, ax = plt.subplots(figsize=(8, 4.5))
    draw_health_indices(ax, tt, indices, true_indices)
    _events(ax, events)
    ax.set_title(title or "Tuning of the RTM: health indices (dashed: true)")
    ax.legend(loc="best", fontsize=8, ncol=2)
    fig.tight_layout()
    p = out / f"{prefix}health_indices.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(figsize=(8, 3.5))
    draw_kappa(ax, tt, kappa)
    _events(ax, events)
    ax.set_title((title + ": " if title else "") + "compensation matrix correction factors")
    ax.legend(loc="best", fontsize=8, ncol=3)
    fig.tight_layout()
    p = out / f"{prefix}kappa.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def draw_health_indices(ax: Any, t: Sequence[float], indices: Mapping[str, Sequence[float]],
                        true_indices: Mapping[str, Sequence[float]] | None = None,
                        t_true: Sequence[float] | None = None) -> None:
    """Health indices I = 100 (h - 1) [%] over time (seed 1 eq. 33, Fig. 7): one solid line
    per parameter, its true value dashed in the same colour (over ``t_true``, default ``t``)."""
    tt = np.asarray(t, dtype=float)
    tv = tt if t_true is None else np.asarray(t_true, dtype=float)
    for i, (name, values) in enumerate(indices.items()):
        line = ax.plot(tt, np.asarray(values, dtype=float), label=name, color=f"C{i}")[0]
        if true_indices is not None and name in true_indices:
            ax.plot(tv, np.asarray(true_indices[name], dtype=float), "--",
                    color=line.get_color(), linewidth=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("health index I [%]")
    ax.grid(True, alpha=0.3)


def draw_kappa(ax: Any, t: Sequence[float], kappa: Mapping[str, Sequence[float]]) -> None:
    """The tuner's correction factor κ per signal over time (seed 1 eq. 28, Fig. 8)."""
    tt = np.asarray(t, dtype=float)
    for name, values in kappa.items():
        ax.plot(tt, np.asarray(values, dtype=float), label=name)
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("correction factor κ [-]")
    ax.grid(True, alpha=0.3)


def _events(ax: object, events: Mapping[str, float] | None) -> None:
    for label, when in (events or {}).items():
        ax.axvline(when, color="grey", linewidth=0.8, linestyle=":")  # type: ignore[attr-defined]
        ax.annotate(label, (when, 1.0), xycoords=("data", "axes fraction"),  # type: ignore[attr-defined]
                    fontsize=7, rotation=90, va="top", ha="right")
