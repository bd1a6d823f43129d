"""The bus contract for tools: JSON Schema and the docs tables, from the message types.

Both are generated from :mod:`bus.messages` (types, ``Literal`` sets, bounds), the key table
of :mod:`bus.keys` and the field comments, so neither can drift from what the codec accepts:

- :func:`json_schema` gives the JSON Schema of a message type or of a key (the type's schema
  with the origin the key implies: ``src``, lane, channel as constants). MCAP recordings,
  Foxglove and tools in other languages build on it. Payloads are msgpack; the schema
  describes the same map as JSON (tuples are arrays).
- ``python -m bus.contract --write-docs`` writes ``docs/interfaces.schema.json`` (every type
  and key) and the generated part of ``docs/interfaces.md``; ``--check`` fails when either is
  stale (tests/bus/test_interfaces.py runs it).
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import sys
from pathlib import Path
from typing import Any, Final

import msgspec

from bus import codec
from bus import messages as m
from bus.contract_notes import _field_comments, field_notes
from bus.keys import DEFAULT_PREFIX, Keys, KeySpec
from bus.signals import SIGNAL_SPECS, SIGNALS

ROOT: Final = Path(__file__).resolve().parent.parent
DOC: Final = ROOT / "docs" / "interfaces.md"
SCHEMA_FILE: Final = ROOT / "docs" / "interfaces.schema.json"
BEGIN: Final = "<!-- BEGIN GENERATED: python -m bus.contract --write-docs -->"
END: Final = "<!-- END GENERATED -->"


# ---------------------------------------------------------------------------------------------
# JSON Schema


def _components() -> tuple[dict[type, dict[str, Any]], dict[str, Any]]:
    """msgspec's schema of every message type, with what the codec adds to the types: ``v``
    is required on the wire, and every property says what it means."""
    refs, defs = msgspec.json.schema_components(m.MESSAGE_TYPES)
    for cls in m.MESSAGE_TYPES:
        body = defs[cls.__name__]
        body["required"] = ["v", *(n for n in body.get("required", []) if n != "v")]
        body["description"] = (inspect.getdoc(cls) or "").replace("``", "`")
        for name, note in field_notes(cls).items():
            if note:
                body["properties"][name]["description"] = note
    for name in defs:
        cls = getattr(m, name)
        if issubclass(cls, m.PerSignal):
            defs[name]["description"] = (inspect.getdoc(cls) or "").replace("``", "`")
    return dict(zip(m.MESSAGE_TYPES, refs, strict=True)), defs


def _key_schema(spec: KeySpec, defs: dict[str, Any], prefix: str) -> dict[str, Any]:
    """The schema of one key: its message type, with the envelope the key implies."""
    body = json.loads(json.dumps(defs[spec.msg_type.__name__]))  # a deep copy
    body["title"] = spec.key[len(prefix) + 1 :] if spec.key.startswith(prefix + "/") else spec.key
    body["description"] = f"{spec.what} ({spec.flow}). " + body.get("description", "")
    for name, value in dataclasses.asdict(spec.origin).items():
        if value is not None:
            body["properties"][name] = {**body["properties"][name], "const": value}
    return body


def json_schema(
    key_or_type: str | type[m.Envelope], prefix: str = DEFAULT_PREFIX
) -> dict[str, Any]:
    """JSON Schema (2020-12) of a message type, or of a key (full, or relative to ``prefix``).

    The result is self-contained (``$defs`` holds the per-signal structs it refers to).
    Raises :class:`KeyError` for a key outside the contract, :class:`TypeError` for a type
    that is not a bus message.
    """
    _, defs = _components()
    if isinstance(key_or_type, str):
        keys = Keys(prefix)
        spec = keys.spec(key_or_type) or keys.spec(f"{prefix}/{key_or_type}")
        if spec is None:
            raise KeyError(f"{key_or_type!r} is not a key of the bus contract")
        body = _key_schema(spec, defs, prefix)
    elif key_or_type in m.MESSAGE_TYPES:
        body = dict(defs[key_or_type.__name__])
    else:
        raise TypeError(f"{key_or_type!r} is not a bus message type")
    return _self_contained(body, defs)


def key_schemas(prefix: str = DEFAULT_PREFIX) -> dict[str, dict[str, Any]]:
    """:func:`json_schema` of every key of the contract, by full key, built in one go (the
    schemas take a while to build: a recording needs them all at once)."""
    _, defs = _components()
    return {s.key: _self_contained(_key_schema(s, defs, prefix), defs)
            for s in Keys(prefix).catalog()}


def _self_contained(body: dict[str, Any], defs: dict[str, Any]) -> dict[str, Any]:
    used = {d for d in defs if f'"#/$defs/{d}"' in json.dumps(body)}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        **body,
        "$defs": {d: defs[d] for d in sorted(used)},
    }


def schema_document(prefix: str = DEFAULT_PREFIX) -> dict[str, Any]:
    """Every message type and key in one document (``docs/interfaces.schema.json``)."""
    _, defs = _components()
    keys = Keys(prefix)
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "duallane bus contract",
        "description": "Payloads are msgpack maps (encoding application/msgpack); this "
        "describes the same maps as JSON. `keys` holds one schema per key (under the "
        f"prefix `{prefix}`), `$defs` one per message type and per-signal struct. "
        "Generated by `python -m bus.contract --write-docs`.",
        "keys": {
            s.key[len(prefix) + 1 :]: _key_schema(s, defs, prefix) for s in keys.catalog()
        },
        "$defs": defs,
    }


# ---------------------------------------------------------------------------------------------
# Markdown


def _num(x: float) -> str:
    return f"{x:.6g}"


def accepted(prop: dict[str, Any], defs: dict[str, Any]) -> str:
    """Plain-words description of the values a JSON Schema property lets through."""
    if "$ref" in prop:
        name = prop["$ref"].rsplit("/", 1)[-1]
        if name == "Measurements":
            return "map signal → number within 10 spans of its sensor range (see below)"
        inner = defs[name]["properties"]
        return f"map signal → {accepted(next(iter(inner.values())), defs)} ({name})"
    if "const" in prop:
        return json.dumps(prop["const"])
    if "enum" in prop:
        values = prop["enum"]
        if len(values) == 1:
            return f"{json.dumps(values[0])} (anything else is rejected)"
        return "one of " + ", ".join(json.dumps(v) for v in values)
    kind = prop.get("type")
    if kind in ("integer", "number"):
        word = "integer" if kind == "integer" else "number"
        lo, hi = prop.get("minimum"), prop.get("maximum")
        lo = None if lo in (-m.MAX_INT, -m.FLOAT_MAX) else lo
        hi = None if hi in (m.MAX_INT, m.FLOAT_MAX) else hi
        if lo is None and hi is None:
            return "finite number" if kind == "number" else "integer"
        if hi is None:
            return f"{word} ≥ {_num(lo)}"
        return f"{word} in [{_num(lo)}, {_num(hi)}]"
    if kind == "string":
        return f"string (≤ {prop.get('maxLength')} characters)"
    if kind == "array":
        if "prefixItems" in prop:
            return "array [" + "; ".join(accepted(p, defs) for p in prop["prefixItems"]) + "]"
        limit = f" (≤ {prop['maxItems']})" if "maxItems" in prop else ""
        return f"array{limit} of {accepted(prop.get('items', {}), defs)}"
    if kind == "object":
        names = prop.get("propertyNames", {})
        if "additionalProperties" not in prop:  # dict[str, Any]
            return (f"map of free-form data (≤ {prop.get('maxProperties')} items; finite "
                    "numbers, bounded size and depth; arrays decode as tuples)")
        keys = "/".join(names["enum"]) if "enum" in names else "string"
        limit = f" (≤ {prop['maxProperties']})" if "maxProperties" in prop else ""
        return f"map{limit} {keys} → {accepted(prop['additionalProperties'], defs)}"
    return "free-form msgpack data: finite numbers, bounded size and depth"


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


def _declared_type(cls: type, name: str) -> str:
    """The field's type as written in bus/messages.py (aliases kept: ``Count``, ``Kappa``)."""
    for c in cls.__mro__:
        text = getattr(c, "__annotations__", {}).get(name)
        if text is not None:
            return str(text)
    return ""


def message_section(cls: type[m.Envelope], defs: dict[str, Any]) -> list[str]:
    body = defs[cls.__name__]
    out = [
        f"### {cls.__name__}",
        "",
        body["description"].replace("\n", " "),
        "",
        "| field | type | meaning, unit | accepted | required |",
        "| --- | --- | --- | --- | --- |",
    ]
    defaults = {f.name: f.default for f in msgspec.structs.fields(cls)}
    for name, prop in body["properties"].items():
        if name in body["required"]:
            req = "yes"
        elif defaults[name] is msgspec.NODEFAULT:  # a default factory: an empty map or list
            req = "no (default empty)"
        else:
            req = f"no (default `{defaults[name]!r}`)"
        out.append(
            f"| `{name}` | `{_declared_type(cls, name)}` | {_escape(prop.get('description', ''))}"
            f" | {_escape(accepted(prop, defs))} | {req} |"
        )
    out.append("")
    return out


def per_signal_table(defs: dict[str, Any]) -> list[str]:
    rows = ["| struct | what | keys | each value |", "| --- | --- | --- | --- |"]
    for name, body in defs.items():
        cls = getattr(m, name)
        if isinstance(cls, type) and issubclass(cls, m.PerSignal) and cls is not m.Measurements:
            first = next(iter(body["properties"].values()))
            rows.append(
                f"| `{name}` | {_escape(body.get('description', ''))} | "
                f"{'/'.join(body['properties'])} | {_escape(accepted(first, defs))} |"
            )
    return rows


def report_table() -> list[str]:
    from bus.runner import NodeReport

    comments = _field_comments(NodeReport)
    rows = ["| field | type | meaning |", "| --- | --- | --- |"]
    for f in dataclasses.fields(NodeReport):
        rows.append(f"| `{f.name}` | `{f.type}` | {_escape(comments.get(f.name, ''))} |")
    return rows


_ACTUATOR_READINGS = {
    "lvdt": "fuel valve position on this channel's LVDT, fraction of stroke (plant/actuator.py)",
    "coil": "this channel's lane's torque-motor coil current, as its driver monitors it",
}


def measurements_table() -> list[str]:
    rows = [
        "| name | unit | what | sensor range | accepted on the bus |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, (lo, hi) in m.MEASUREMENT_BOUNDS.items():
        spec = SIGNAL_SPECS.get(name)
        if spec is not None:
            unit, what, rng = (
                spec.unit,
                spec.description,
                f"{spec.range_min:g} … {spec.range_max:g}",
            )
        else:
            unit, elo, ehi = m.EXTRA_MEASUREMENTS[name]
            what = _ACTUATOR_READINGS.get(name, "non-redundant measurement / extra station")
            rng = f"{elo:g} … {ehi:g}"
        rows.append(f"| `{name}` | {unit} | {what} | {rng} | {lo:g} … {hi:g} |")
    return rows


REASON_TEXT: Final[dict[str, str]] = {
    "too_large": f"payload over {codec.MAX_PAYLOAD_BYTES} bytes (not even parsed)",
    "malformed": "not msgpack (or trailing bytes after the map)",
    "not_a_map": "msgpack, but not a map",
    "wrong_version": f"`v` missing or not {m.SCHEMA_VERSION}",
    "missing_field": "a required field is absent",
    "extra_field": "a field the message type does not have",
    "wrong_type": "a field of the wrong type (a float where an integer is due, a string "
    "for a number, a bool for an integer, a tuple of the wrong length, a map key that is "
    "not a string, ...)",
    "non_finite": "NaN or infinity anywhere, nested maps included",
    "out_of_range": "beyond the bounds in the tables (negative frame/time/epoch, a signal "
    "10 spans outside its sensor range, a lane command outside [0, "
    f"{m.WF_COMMAND_MAX_KGPS:g}] kg/s, kappa outside [0, 1], a frame beyond the run, "
    "oversize strings, maps, arrays or nesting)",
    "unknown_signal": "a per-signal map key that is not a known signal or health parameter",
    "wrong_lane": "a lane name other than A/B, or not the lane of the key",
    "bad_value": "an enumerated value (mode, role, source, state, status, what) not in its set",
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
    """The generated part of docs/interfaces.md, markers included."""
    keys = Keys(prefix)
    _, defs = _components()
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
        "Arrays stand for tuples. The JSON Schema of every type and key is in "
        "[interfaces.schema.json](interfaces.schema.json) (`bus.contract.json_schema`).",
        "",
    ]
    for cls in m.MESSAGE_TYPES:
        lines += message_section(cls, defs)
    lines += [
        "## Per-signal maps",
        "",
        f"Maps keyed by signal ({', '.join(SIGNALS)}); a signal may be left out. Python "
        "code gets them as structs that read like the map (`values[\"p3\"]`, `.get`, "
        "`in`, `.items()`).",
        "",
        *per_signal_table(defs),
        "",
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
        "`node_report` event); a rejected message never reaches node logic. On the lane "
        "command keys the plant and the supervisor are told of it in band: the frame's "
        "verdict (`bus.codec.Invalid`: frame, sender, reason, detail) stands where the "
        "command would be, when the payload is a map with a frame `k` of the run. When a "
        "payload has several faults, the first field the decoder meets names the reason.",
        "",
        "| reason | when |",
        "| --- | --- |",
    ]
    lines += [f"| `{r}` | {_escape(REASON_TEXT[r])} |" for r in codec.REASONS]
    lines += ["", END]
    return "\n".join(lines) + "\n"


def schema_text(prefix: str = DEFAULT_PREFIX) -> str:
    return json.dumps(schema_document(prefix), indent=2, ensure_ascii=False) + "\n"


def replace_generated(text: str, generated: str) -> str:
    """``text`` with the part between the markers replaced by ``generated``."""
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise ValueError("the file has no generated section markers")
    return text[:start] + generated.rstrip("\n") + text[end + len(END) :]


def stale_files(doc: Path = DOC, schema: Path = SCHEMA_FILE) -> list[Path]:
    """The generated files whose content is not what the code gives now."""
    stale = []
    if not doc.exists() or replace_generated(doc.read_text(), markdown()) != doc.read_text():
        stale.append(doc)
    if not schema.exists() or schema.read_text() != schema_text():
        stale.append(schema)
    return stale


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bus.contract", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--write-docs", action="store_true",
                        help="write docs/interfaces.schema.json and the tables of "
                        "docs/interfaces.md")
    parser.add_argument("--check", action="store_true",
                        help="exit 1 if either generated file is stale")
    parser.add_argument("--markdown", action="store_true", help="print the generated tables")
    parser.add_argument("--schema", metavar="KEY_OR_TYPE",
                        help="print the JSON Schema of one key (relative to the prefix) or "
                        "message type")
    args = parser.parse_args(argv)
    if args.write_docs:
        DOC.write_text(replace_generated(DOC.read_text(), markdown()))
        SCHEMA_FILE.write_text(schema_text())
    if args.check:
        stale = stale_files()
        for path in stale:
            print(f"{path}: stale; run python -m bus.contract --write-docs", file=sys.stderr)
        return 1 if stale else 0
    if args.markdown:
        sys.stdout.write(markdown())
    if args.schema:
        target: str | type[m.Envelope] = getattr(m, args.schema, None) or args.schema
        try:
            sys.stdout.write(json.dumps(json_schema(target), indent=2) + "\n")
        except (KeyError, TypeError) as exc:
            print(f"--schema: {exc.args[0]}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
