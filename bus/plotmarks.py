"""Event markers of the run plots: a vertical line at each fault, load change, lane switch
and lane fault, a numbered tag above the axes, and a key under the figure saying what each
number is.

Numbered tags replace text written along the lines, which piled up where events come close
together (a fault during a load step, a switch right after it). Tags that would overlap are
set in rows (:func:`declutter`, from the renderer's bounding boxes). Line styles differ by
kind and colour, so a switch (blue, dashed, wide) never reads as a fault (red, dotted).
The event kinds and fields read here are those of ``supervisor/event`` (docs/interfaces.md).
Used by ``deploy.outputs.plots`` and ``supervisor.plots``; matplotlib is imported by the caller.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

TAG_GID = "event-tag"
"""The gid of every marker tag (tests and :func:`declutter` find them by it)."""
KEY_GID = "event-key"
TAG_PAD = 0.2
"""The pad of a tag's box, in font sizes."""
MAX_ROWS = 5
"""Rows of tags above an axes at most; a tag with no room in them is hidden."""
GAP_PX = 2.0
"""The least gap between two tags of a row [px]."""
KEY_MAX = 40
"""Entries in a key at most; the rest are counted in its last line (events.jsonl has all)."""


@dataclass(frozen=True, slots=True)
class Style:
    ls: str
    colour: str
    lw: float
    name: str


STYLES: dict[str, Style] = {
    "fault_injected": Style(":", "tab:red", 1.3, "fault injected"),
    "load_change": Style("-.", "tab:green", 1.0, "load change"),
    "lane_switched": Style("--", "tab:blue", 1.8, "lane switch"),
    "lane_fault": Style("-", "tab:purple", 1.0, "lane fault"),
}
RUN_KINDS = ("fault_injected", "load_change", "lane_switched")
"""What the plant-side plots mark; the decisions plot adds ``lane_fault``."""


@dataclass(frozen=True, slots=True)
class Marker:
    """One marked event: its number in the figure, time, kind, text and (sensor faults)
    the signal it acts on."""

    n: int
    t: float
    kind: str
    text: str
    signal: str | None = None


def describe(e: Mapping[str, Any]) -> str:
    """The key's text of an event: ``bias p3 ch1``, ``load 50 %``, ``lane A→B``, ..."""
    d = e.get("detail", {}) or {}
    kind = e.get("kind")
    if kind == "fault_injected":
        f = d.get("fault", {}) or {}
        what = f.get("signal") or f.get("param") or "?"
        ch = f" ch{f['channel']}" if f.get("channel") not in (None, "", "both") else ""
        return f"{f.get('kind', 'fault')} {what}{ch}"
    if kind == "load_change":
        return f"load {100.0 * float(d.get('frac') or 0.0):.0f} %"
    if kind == "lane_fault":
        return f"lane {d.get('lane', '?')} {d.get('fault', 'fault')}"
    return f"lane {d.get('frm', '?')}→{d.get('to', '?')}"


def markers(events: Iterable[Mapping[str, Any]],
            kinds: Sequence[str] = RUN_KINDS) -> list[Marker]:
    """The events of ``kinds``, numbered 1, 2, ... in time order (lane switches and lane
    faults only from the supervisor)."""
    chosen = [e for e in events if e.get("kind") in kinds and not (
        e.get("kind") in ("lane_switched", "lane_fault")
        and e.get("src", "supervisor") != "supervisor")]
    chosen.sort(key=lambda e: float(e["t"]))
    out = []
    for i, e in enumerate(chosen, start=1):
        f = (e.get("detail", {}) or {}).get("fault", {}) or {}
        sig = f.get("signal") if e["kind"] == "fault_injected" else None
        out.append(Marker(i, float(e["t"]), str(e["kind"]), describe(e), sig))
    return out


def for_signal(marks: Sequence[Marker], signal: str | None) -> list[Marker]:
    """The markers of one signal's panel: its own sensor faults, the component faults, and
    every other kind (``signal`` None: all)."""
    return [m for m in marks if signal is None or m.signal in (None, signal)]


def draw(ax: Any, marks: Sequence[Marker], *, tags: bool = True) -> None:
    """A vertical line per marker, and with ``tags`` its number just above the axes."""
    for m in marks:
        st = STYLES[m.kind]
        ax.axvline(m.t, color=st.colour, ls=st.ls, lw=st.lw, zorder=4)
        if tags:
            ax.annotate(str(m.n), (m.t, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(0.0, 2.0), textcoords="offset points", ha="center",
                        va="bottom", fontsize=7, color="white", fontweight="bold",
                        zorder=6, annotation_clip=False, gid=TAG_GID,
                        bbox={"boxstyle": f"round,pad={TAG_PAD}", "fc": st.colour,
                              "ec": "none"})


def tags_of(ax: Any) -> list[Any]:
    return [t for t in ax.texts if t.get_gid() == TAG_GID]


def key(fig: Any, marks: Sequence[Marker], ncol: int = 4) -> Any:
    """The key under the figure: one entry per marker, ``n  t s  what``, in its style."""
    from matplotlib.lines import Line2D

    shown = list(marks[:KEY_MAX])
    handles = [Line2D([], [], color=STYLES[m.kind].colour, ls=STYLES[m.kind].ls,
                      lw=STYLES[m.kind].lw) for m in shown]
    labels = [f"{m.n}  {m.t:.2f} s  {m.text}" for m in shown]
    if len(marks) > len(shown):
        handles.append(Line2D([], [], color="none"))
        labels.append(f"... and {len(marks) - len(shown)} more (events.jsonl)")
    legend = fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 0.0),
                        ncol=max(1, min(ncol, len(labels))), fontsize=7.5, frameon=False,
                        title="markers: number, time, event", title_fontsize=8,
                        handlelength=2.6, columnspacing=1.5)
    legend.set_gid(KEY_GID)
    return legend


def declutter(fig: Any) -> None:
    """Set the tags of each axes in rows so that no two overlap (renderer bounding boxes):
    each tag goes to the lowest row where it clears the tags already there (at most
    :data:`MAX_ROWS`; a tag with no room is hidden, its line and key entry stay). The axes'
    title moves above the top row."""
    renderer = fig.canvas.get_renderer()
    pt_per_px = 72.0 / fig.dpi
    for ax in fig.axes:
        tags = tags_of(ax)
        if not tags:
            continue
        for tag in tags:  # measured where they start (a hidden text measures as nothing)
            tag.xyann = (0.0, 2.0)
            tag.set_visible(True)
        placed: list[list[Any]] = []
        top = 0.0
        for tag in sorted(tags, key=lambda t: t.get_window_extent(renderer).x0):
            # the text's box and the rounded patch around it (pad in font sizes)
            pad = TAG_PAD * tag.get_fontsize() / pt_per_px
            bb = tag.get_window_extent(renderer).padded(pad)
            row = 0
            while row < len(placed) and any(
                    bb.x0 < o.x1 + GAP_PX and o.x0 < bb.x1 + GAP_PX for o in placed[row]):
                row += 1
            tag.set_visible(row < MAX_ROWS)  # beyond: the line and the key still show it
            if row >= MAX_ROWS:
                continue
            if row == len(placed):
                placed.append([])
            up = row * (bb.height + GAP_PX)
            placed[row].append(bb.translated(0.0, up))
            tag.xyann = (0.0, 2.0 + (up + pad) * pt_per_px)
            top = max(top, 2.0 + (up + bb.height) * pt_per_px)
        if ax.get_title():
            ax.set_title(ax.get_title(), pad=top + 3.0, fontsize=ax.title.get_fontsize())


def finish(fig: Any, marks: Sequence[Marker], ncol: int = 4) -> None:
    """Lay the figure out with its key under it and its tags decluttered: once before the
    layout, so that it gives the rows of tags their room, and once after, on the final
    positions."""
    bottom = 0.0
    if marks:
        legend = key(fig, marks, ncol)
        bottom = legend.get_window_extent(fig.canvas.get_renderer()).height / fig.bbox.height
    declutter(fig)
    fig.tight_layout(rect=(0.0, min(bottom + 0.01, 0.6), 1.0, 1.0))
    declutter(fig)
