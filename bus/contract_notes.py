"""The descriptions of the contract's message fields: notes by field name (and by message type
and field), and the # comments of the message classes, which the JSON Schema and
docs/interfaces.md carry (:mod:`bus.contract`)."""

from __future__ import annotations

import inspect
import re
from typing import Final

from bus import messages as m

FIELD_NOTES: Final[dict[str, str]] = {
    "v": "schema version",
    "k": "frame index (frame 0 = the trimmed initial state)",
    "t": "simulated time of the frame, t = k / frame_rate_hz [s]",
    "src": "node id of the sender (`plant`, `lane_A`, `lane_B`, `virtual_sensor`, "
    "`supervisor`; tools: their own name)",
    "t_wall": "wall-clock time at which the frame's sensors were sampled [s since the Unix "
    "epoch]; 0 when not tied to a frame",
    "channel": "hardware channel, 1 or 2",
    "values": "readings per signal, SI units except speeds in rpm (see the measurement table)",
    "lane": "lane name",
    "mode": "control mode",
    "role": "the lane's role",
    "source": "where the applied fuel came from",
    "status": "tuner state",
    "kind": "event kind (e.g. `fault_injected`, `lane_switched`, `component_fault`, `node_report`; "
    "the supervisor's kinds and their details: docs/diagnosis.md)",
    "detail": "event details (free-form map)",
    "fault": "a fault in the scenario file's fault schema (see docs/scenarios.md)",
    "load_frac": "target load, fraction of rated power",
    "ramp_s": "ramp time to the target [s]; 0 = step",
    "what": '`"all"`, `"sensors"`, `"lanes"` or one signal name',
    "epoch": "assignment epoch",
    "event": "the event the request produced, as on `supervisor/event` (empty: none)",
    "active_lane": "the lane whose command the plant applies",
    "limiter": "loop in charge of the fuel demand",
}
"""Meanings for fields that carry no comment in bus/messages.py."""



TYPE_FIELD_NOTES: Final[dict[tuple[str, str], str]] = {
    ("ResetRequest", "channel"): "hardware channel 1 or 2, or 0 for both",
    ("VirtualEstimate", "values"): "virtual measurement per signal, sensor lag included "
    "(see the measurement table)",
}
"""Per-type meanings that take precedence over the field comments."""



def _field_comments(cls: type) -> dict[str, str]:
    """Trailing ``# comment`` of each field line in the class source (with continuations)."""
    try:
        lines = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):
        return {}
    out: dict[str, str] = {}
    last: str | None = None
    for line in lines:
        field = re.match(r"\s+(\w+): [^#]+?(?:#\s*(.*))?$", line)
        if field and not line.strip().startswith("#"):
            last = field.group(1)
            if field.group(2):
                out[last] = field.group(2).strip()
            continue
        cont = re.match(r"\s+#\s*(.*)$", line)
        if cont and last in out:
            out[last] += " " + cont.group(1).strip()
        else:
            last = None
    return out



def field_notes(cls: type[m.Envelope]) -> dict[str, str]:
    """Meaning (and unit) of every field of ``cls``, from its comments and the tables above."""
    comments: dict[str, str] = {}
    for c in cls.__mro__:
        if isinstance(c, type) and issubclass(c, m.Envelope):
            for name, text in _field_comments(c).items():
                comments.setdefault(name, text)
    return {
        name: TYPE_FIELD_NOTES.get((cls.__name__, name))
        or comments.get(name)
        or FIELD_NOTES.get(name, "")
        for name in cls.__struct_fields__
    }
