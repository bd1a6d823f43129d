"""The bus contract as Markdown, generated from the code so the docs cannot drift.

``python -m bus.schema --markdown`` prints the generated part of ``docs/interfaces.md``
(keys, message fields with types, units and accepted values, measurement bounds, rejection
reasons); ``python -m bus.schema --write docs/interfaces.md`` replaces the part between the
markers in that file. Units and meanings come from the field comments in
:mod:`bus.messages` and from :data:`FIELD_NOTES`; accepted values from the codec's checkers.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import sys
import typing
from pathlib import Path
from typing import Any, Final

from bus import codec
from bus import messages as m
from bus.keys import DEFAULT_PREFIX, Keys
from bus.signals import SIGNAL_SPECS

BEGIN: Final = "<!-- BEGIN GENERATED: python -m bus.schema --write docs/interfaces.md -->"
END: Final = "<!-- END GENERATED -->"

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
    "source": "where the applied fuel came from",
    "heartbeat": "increments every frame the lane computes",
    "kind": "event kind (e.g. `fault_injected`, `lane_switched`, `node_report`)",
    "detail": "event details (free-form map)",
    "fault": "a fault in the scenario file's fault schema (see docs/scenarios.md)",
    "load_frac": "target load, fraction of rated power",
    "ramp_s": "ramp time to the target [s]; 0 = step",
    "what": '`"all"`, `"sensors"`, `"lanes"` or one signal name',
    "epoch": "assignment epoch",
    "event": "the event the request produced, as on `supervisor/event` (empty: none)",
}
"""Meanings for fields that carry no comment in bus/messages.py."""
TYPE_FIELD_NOTES: Final[dict[tuple[str, str], str]] = {
    ("ResetRequest", "channel"): "hardware channel 1 or 2, or 0 for both",
    ("SensorFrame", "values"): "readings per signal, SI units except speeds in rpm "
    "(see the measurement table)",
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


def _type_name(tp: Any) -> str:
    text = str(tp).replace("typing.", "")
    text = re.sub(r"<class '(\w+)'>", r"\1", text)
    return text


def _escape(text: str) -> str:
    return text.replace("|", "\\|")


def keys_table(keys: Keys) -> list[str]:
    rows = [
        "| key (after the prefix) | message | from → to | envelope must match | what |",
        "| --- | --- | --- | --- | --- |",
    ]
    plen = len(keys.prefix) + 1
    for s in keys.catalog():
        match = (
            ", ".join(
                f"{name}={value!r}"
                for name, value in dataclasses.asdict(s.origin).items()
                if value is not None
            )
            or "—"
        )
        rows.append(
            f"| `{s.key[plen:]}` | [{s.msg_type.__name__}](#{s.msg_type.__name__.lower()})"
            f" | {s.flow} | {_escape(match)} | {_escape(s.what)} |"
        )
    rows.append(
        "| `alive/<node>` | liveliness token | every node → all | — | one per running "
        "node (plant, lane_A, lane_B, virtual_sensor, supervisor; the launcher's "
        "recorder declares `alive/recorder`) |"
    )
    return rows


def message_section(cls: type[m.Envelope]) -> list[str]:
    doc = (inspect.getdoc(cls) or "").replace("``", "`")
    comments = _field_comments(cls)
    for base in cls.__mro__[1:]:
        for name, text in _field_comments(base).items():
            comments.setdefault(name, text)
    hints = typing.get_type_hints(cls)
    schema = codec._SCHEMAS[cls]  # the codec's own checkers: what is accepted
    out = [
        f"### {cls.__name__}",
        "",
        doc.replace("\n", " "),
        "",
        "| field | type | meaning, unit | accepted | required |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, required, check in schema.checks:
        f = next(x for x in dataclasses.fields(cls) if x.name == name)
        if required or name == "v":  # decode insists on the version
            req = "yes"
        elif f.default is not dataclasses.MISSING:
            req = f"no (default `{f.default!r}`)"
        else:
            req = "no (default empty)"
        note = (
            TYPE_FIELD_NOTES.get((cls.__name__, name))
            or comments.get(name)
            or FIELD_NOTES.get(name, "")
        )
        out.append(
            f"| `{name}` | `{_type_name(hints[name])}` | {_escape(note)} | "
            f"{_escape(codec.accepts(check))} | {req} |"
        )
    out.append("")
    return out


def report_table() -> list[str]:
    from bus.runner import NodeReport

    comments = _field_comments(NodeReport)
    hints = typing.get_type_hints(NodeReport)
    rows = ["| field | type | meaning |", "| --- | --- | --- |"]
    for f in dataclasses.fields(NodeReport):
        rows.append(
            f"| `{f.name}` | `{_type_name(hints[f.name])}` | {_escape(comments.get(f.name, ''))} |"
        )
    return rows


def measurements_table() -> list[str]:
    rows = [
        "| name | unit | what | sensor range | accepted on the bus |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, (lo, hi) in codec.MEASUREMENT_BOUNDS.items():
        spec = SIGNAL_SPECS.get(name)
        if spec is not None:
            unit, what, rng = (
                spec.unit,
                spec.description,
                f"{spec.range_min:g} … {spec.range_max:g}",
            )
        else:
            unit, elo, ehi = codec.EXTRA_MEASUREMENTS[name]
            what, rng = "non-redundant measurement / extra station", f"{elo:g} … {ehi:g}"
        rows.append(f"| `{name}` | {unit} | {what} | {rng} | {lo:g} … {hi:g} |")
    return rows


REASON_TEXT: Final[dict[str, str]] = {
    "too_large": f"payload over {codec.MAX_PAYLOAD_BYTES} bytes (not even parsed)",
    "malformed": "not msgpack",
    "not_a_map": "msgpack, but not a map",
    "wrong_version": f"`v` missing or not {m.SCHEMA_VERSION}",
    "missing_field": "a required field is absent",
    "extra_field": "a field the message type does not have",
    "wrong_type": "a field of the wrong type (a float where an integer is due, a string "
    "for a number, a bool for an integer, ...)",
    "non_finite": "NaN or infinity anywhere, nested maps included",
    "out_of_range": "beyond the bounds in the tables (negative frame/time/epoch, a signal "
    "10 spans outside its sensor range, kappa outside [0, 1], a frame beyond the run, "
    "oversize strings or maps)",
    "unknown_signal": "a per-signal map key that is not a known signal or health parameter",
    "wrong_lane": "a lane name other than A/B, or not the lane of the key",
    "bad_value": "an enumerated string (mode, role, source, state, status) not in its set",
    "wrong_src": "`src` is not the node that owns the key",
    "wrong_channel": "`channel` is not the channel of the key",
    "stale_frame": "a frame older than the newest already seen on that key from that sender",
    "stale_epoch": "an assignment whose epoch is lower than the newest assignment's",
    "overflow": "the node's inbox or request queue was full (a flood): dropped unread",
    "refused": "a well-formed request the node would not carry out (a fault that does not "
    "parse, a load outside the envelope, a reset whose residuals are not back in band, a run "
    "that ended first); the reply's `why` and event say why",
}


def markdown(prefix: str = DEFAULT_PREFIX) -> str:
    keys = Keys(prefix)
    lines = [
        BEGIN,
        "",
        f"## Keys (prefix `{prefix}`)",
        "",
        *keys_table(keys),
        "",
        "## Messages",
        "",
        "Every message is one msgpack map of the fields below (envelope first: `v`, "
        "`k`, `t`, `src`, `t_wall`), put with the encoding `application/msgpack`. "
        "Arrays stand for tuples.",
        "",
    ]
    for cls in m.MESSAGE_TYPES:
        lines += message_section(cls)
    lines += [
        "## Node reports",
        "",
        "Each node's counters, in the `detail` of its `node_report` event (published when it "
        "stops) and in the JSON `duallane node` prints or writes (`--report`).",
        "",
        *report_table(),
        "",
        "## Measurements",
        "",
        "Keys of `SensorFrame.values` and `VirtualEstimate.values`. A reading outside "
        "the sensor range is a sensor fault for the supervisor and passes; beyond the "
        "last column it is garbage and is rejected.",
        "",
        *measurements_table(),
        "",
        "## Rejection reasons",
        "",
        "Counted per reason and key by every node (`NodeReport.rejects`, the "
        "`node_report` event); a rejected message never reaches node logic.",
        "",
        "| reason | when |",
        "| --- | --- |",
    ]
    lines += [f"| `{r}` | {_escape(REASON_TEXT[r])} |" for r in codec.REASONS]
    lines += ["", END]
    return "\n".join(lines) + "\n"


def replace_generated(text: str, generated: str) -> str:
    """``text`` with the part between the markers replaced by ``generated``."""
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise ValueError("the file has no generated section markers")
    return text[:start] + generated.rstrip("\n") + text[end + len(END) :]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bus.schema", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--markdown", action="store_true", help="print the generated part")
    parser.add_argument("--write", metavar="FILE", help="replace the generated part of FILE")
    parser.add_argument("--prefix", default=DEFAULT_PREFIX)
    args = parser.parse_args(argv)
    generated = markdown(args.prefix)
    if args.write:
        path = Path(args.write)
        path.write_text(replace_generated(path.read_text(), generated))
    else:
        sys.stdout.write(generated)
    return 0


if __name__ == "__main__":
    sys.exit(main())
