"""A run's outputs, derived from its message stream (docs/architecture.md "A run's output").

:class:`RunRecorder` is a sink ``(key, msg)``: it flattens every message into columns per key
(envelope ``k``, ``t``, ``t_wall``, then every scalar field; maps become ``field.name``,
tuples ``field.name.0``) and keeps events apart. From it:

- ``timeseries.npz``: one array per key and column, named ``<key>:<column>`` with the key
  relative to the rig prefix (``plant/truth:values.npt``); strings (lane, source, limiter)
  are kept as unicode arrays;
- ``events.jsonl``: one JSON object per event (``k``, ``t``, ``t_wall``, ``src``, ``kind``,
  ``detail``);
- ``summary.json``: a dict built by the functions of :data:`SUMMARY_PARTS`, each taking the
  :class:`RunData` and returning some fields (append a function to add fields).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import repeat
from operator import attrgetter, is_, itemgetter
from pathlib import Path
from typing import Any

import numpy as np
from msgspec import UNSET, Struct

from bus.keys import Keys
from bus.messages import Envelope, Event, PerSignal

SEP = ":"
"""Separator between key and column in ``timeseries.npz`` names."""


def flatten(msg: Any) -> dict[str, Any]:
    """Scalar columns of one message (numbers, bools, strings); lists are left out."""
    row: dict[str, Any] = {}
    if isinstance(msg, Struct):
        items: Iterable[tuple[str, Any]] = ((n, getattr(msg, n)) for n in msg.__struct_fields__)
    elif isinstance(msg, Mapping):
        items = msg.items()
    else:
        return row
    for name, value in items:
        _flatten_into(row, str(name), value)
    return row


def _flatten_into(row: dict[str, Any], name: str, value: Any) -> None:
    if isinstance(value, bool | int | float | str):
        row[name] = value
    elif isinstance(value, Mapping):
        for k, v in value.items():
            _flatten_into(row, f"{name}.{k}", v)
    elif isinstance(value, tuple):
        for i, v in enumerate(value):
            _flatten_into(row, f"{name}.{i}", v)


CHUNK_MESSAGES = 256
"""Messages of one key kept as objects before they are packed into column arrays. Small, so
the objects held stay few: the garbage collector's full passes walk every one of them (with
2048 they were a fifth of a long in-process run), and a chunk is packed while in cache."""


class RunRecorder:
    """The sink that keeps a run's stream: columns per key, and the events.

    Messages are kept as they come and packed into column arrays every
    :data:`CHUNK_MESSAGES` messages of a key, so long runs hold arrays, not objects.
    """

    def __init__(self, keys: Keys | None = None) -> None:
        self.keys = keys or Keys()
        self._prefix = self.keys.prefix + "/"
        self._relative: dict[str, str] = {}  # key -> key relative to the prefix (a few keys)
        self.by_key: dict[str, list[Any]] = {}  # messages not yet packed
        self._pending: dict[str, tuple[str, list[Any]]] = {}  # key -> (relative, by_key's list)
        self._chunks: dict[str, list[tuple[int, dict[str, np.ndarray]]]] = {}
        self._packed: dict[str, int] = {}  # messages packed per relative key
        self.events: list[dict[str, Any]] = []
        self.messages = 0

    def relative(self, key: str) -> str:
        rel = self._relative.get(key)
        if rel is None:
            rel = self._relative[key] = (key[len(self._prefix):] if key.startswith(self._prefix)
                                         else key)
        return rel

    @property
    def counts(self) -> dict[str, int]:
        """Messages recorded per key (relative to the prefix), events apart."""
        return {rel: self._packed.get(rel, 0) + len(msgs) for rel, msgs in self.by_key.items()}

    def __call__(self, key: str, msg: Envelope) -> None:
        self.messages += 1
        if isinstance(msg, Event):
            self.events.append({"k": msg.k, "t": msg.t, "t_wall": msg.t_wall, "src": msg.src,
                                "kind": msg.kind, "detail": msg.detail})
            return
        held = self._pending.get(key)
        if held is None:
            rel = self.relative(key)
            held = self._pending[key] = (rel, self.by_key.setdefault(rel, []))
        pending = held[1]
        pending.append(msg)
        if len(pending) >= CHUNK_MESSAGES:
            self._pack(held[0])

    def _pack(self, key: str) -> None:
        msgs = self.by_key.get(key)
        if msgs:
            self._chunks.setdefault(key, []).append((len(msgs), _columns(msgs)))
            self._packed[key] = self._packed.get(key, 0) + len(msgs)
            msgs.clear()  # the same list stays the key's pending one

    def timeseries(self) -> dict[str, dict[str, np.ndarray]]:
        """Columns per key; a column missing from some rows is NaN (numbers) or "" there."""
        for key in list(self.by_key):
            self._pack(key)
        return {key: _concat(chunks) for key, chunks in self._chunks.items()}


def _columns(msgs: list[Any]) -> dict[str, np.ndarray]:
    cols: dict[str, Any] = {}
    first = msgs[0]
    if isinstance(first, Struct) and all(type(m) is type(first) for m in msgs):
        names = list(first.__struct_fields__)
        # One pass over the messages, transposed to one sequence per field.
        rows = map(attrgetter(*names), msgs) if len(names) > 1 else ((
            getattr(m, names[0]),) for m in msgs)
        for name, values in zip(names, zip(*rows, strict=True), strict=True):
            _field_columns(cols, name, values)
    else:
        flat = [flatten(m) for m in msgs]
        keys = dict.fromkeys(n for r in flat for n in r)
        cols = {n: [r.get(n) for r in flat] for n in keys}
    return {name: _column(values) for name, values in cols.items()}


def _concat(chunks: list[tuple[int, dict[str, np.ndarray]]]) -> dict[str, np.ndarray]:
    if len(chunks) == 1:
        return chunks[0][1]
    names = dict.fromkeys(n for _, cols in chunks for n in cols)
    out: dict[str, np.ndarray] = {}
    for name in names:
        parts = [cols.get(name) for _, cols in chunks]
        if all(p is not None for p in parts):
            out[name] = np.concatenate(parts)  # type: ignore[arg-type]
            continue
        text = any(p is not None and p.dtype.kind == "U" for p in parts)
        out[name] = np.concatenate([
            p if p is not None and text == (p.dtype.kind == "U") and p.dtype.kind != "b"
            else (np.full(n, "") if text else np.full(n, np.nan)) if p is None
            else p.astype(str if text else float)
            for (n, _), p in zip(chunks, parts, strict=True)])
    return out


_SCALAR = (bool, int, float, str)
_DTYPES: dict[type, Any] = {float: float, int: np.int64, bool: bool, str: str}
"""Column dtype of a field whose values are all of one exact scalar type (the fast path)."""
_FLOAT64 = np.dtype(np.float64)


def _field_columns(cols: dict[str, Any], name: str, values: Sequence[Any]) -> None:
    """Columns of one field over all messages: scalars as they are, maps and tuples per entry
    (``name.key``, ``name.0``), lists and other values left out.

    Fast paths, for a field whose values all have one exact type (the common case): scalars
    become their array at once, maps with the same keys, per-signal structs and tuples of the
    same length are transposed in one pass. Anything else takes the general path, with the
    same result. A field that holds one object in every message (a map or struct a node keeps
    while it holds, an interned string) has its columns worked out once and repeated."""
    first, n = values[0], len(values)
    if n > 1 and all(map(is_, values, repeat(first, n))):
        one: dict[str, Any] = {}
        _field_columns(one, name, (first,))
        for col_name, col in one.items():
            cols[col_name] = np.repeat(col, n) if isinstance(col, np.ndarray) else list(col) * n
        return
    if type(first) is float:
        arr = _float_column(values)
        if arr is not None:
            cols[name] = arr
            return
    kinds = set(map(type, values))
    if len(kinds) == 1:
        kind = kinds.pop()
        if kind is str and len(set(values)) == 1:
            cols[name] = np.full(len(values), values[0])  # a constant: no pass per value
            return
        dtype = _DTYPES.get(kind)
        if dtype is not None:
            cols[name] = np.array(values, dtype=dtype)
            return
        if kind is list or kind is type(None):
            return
        if issubclass(kind, PerSignal):
            _per_signal_columns(cols, name, kind, values)
            return
        width = len(values[0])
        if kind in (dict, tuple) and width > 1 and set(map(len, values)) == {width}:
            if kind is tuple:
                for i, column in enumerate(zip(*values, strict=True)):
                    _field_columns(cols, f"{name}.{i}", column)
                return
            keys = tuple(values[0])
            try:  # same size and every key of the first: the same keys
                rows = list(map(itemgetter(*keys), values))
            except KeyError:
                rows = None
            if rows is not None:
                for k, column in zip(keys, zip(*rows, strict=True), strict=True):
                    _field_columns(cols, f"{name}.{k}", column)
                return
    if all(v is None or isinstance(v, _SCALAR) for v in values):
        if any(v is not None for v in values):
            cols[name] = values
        return
    if all(v is None or isinstance(v, Mapping) for v in values):
        keys = dict.fromkeys(k for v in values if v is not None for k in v)
        for k in keys:
            _field_columns(cols, f"{name}.{k}",
                           [None if v is None else v.get(k) for v in values])
        return
    if all(v is None or isinstance(v, tuple) for v in values):
        width = max(len(v) for v in values if v is not None)
        for i in range(width):
            _field_columns(cols, f"{name}.{i}",
                           [v[i] if v is not None and i < len(v) else None for v in values])


def _float_column(values: Sequence[Any]) -> np.ndarray | None:
    """The column of a field that holds numbers only, or None when it may hold anything else.

    Most fields are floats: this is numpy's own type discovery, without a type test per value
    first. A flat float64 array means numbers only (floats, with perhaps ints or bools among
    them; anything else, UNSET or None included, makes it an object or text array), and the
    general path's float(v) per value gives that same array."""
    try:
        arr = np.array(values)
    except (ValueError, TypeError, OverflowError):
        return None
    return arr if arr.dtype == _FLOAT64 and arr.ndim == 1 else None


def _per_signal_columns(cols: dict[str, Any], name: str, kind: type[PerSignal],
                        values: Sequence[PerSignal]) -> None:
    """The general path's columns of a field of per-signal structs of one type, from one
    transposition: an entry unset in every message is no column, one unset in some is None
    there, and the columns come in the order the general path finds them (by the first
    message that sets each, then in field order)."""
    fields = kind.__struct_fields__
    rows = map(attrgetter(*fields), values) if len(fields) > 1 else (
        (getattr(v, fields[0]),) for v in values)
    found = []
    for j, column in enumerate(zip(*rows, strict=True)):
        first = 0 if column[0] is not UNSET else next(
            (i for i, v in enumerate(column) if v is not UNSET), -1)
        if first >= 0:
            found.append((first, j, column))
    for first, j, column in sorted(found):
        if first == 0 and type(column[0]) is float:  # set in every message, most often
            arr = _float_column(column)
            if arr is not None:
                cols[f"{name}.{fields[j]}"] = arr
                continue
        if UNSET in column:
            column = tuple(None if v is UNSET else v for v in column)
        _field_columns(cols, f"{name}.{fields[j]}", column)


def _column(values: Sequence[Any] | np.ndarray) -> np.ndarray:
    if isinstance(values, np.ndarray):
        return values
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, str) for v in present):
        return np.array(["" if v is None else v for v in values], dtype=str)
    if all(isinstance(v, bool) for v in present):
        return np.array([bool(v) for v in values], dtype=bool)
    if all(isinstance(v, int) and not isinstance(v, bool) for v in present) and \
            len(present) == len(values):
        return np.array(values, dtype=np.int64)
    return np.array([math.nan if not isinstance(v, int | float) else float(v)
                     for v in values], dtype=float)


def save_timeseries(ts: Mapping[str, Mapping[str, np.ndarray]], path: Path) -> None:
    arrays = {f"{key}{SEP}{col}": arr for key, cols in ts.items() for col, arr in cols.items()}
    np.savez_compressed(path, **arrays)  # type: ignore[arg-type]


def load_timeseries(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """Read ``timeseries.npz`` back into ``{key: {column: array}}``."""
    out: dict[str, dict[str, np.ndarray]] = {}
    with np.load(path, allow_pickle=False) as data:
        for name in data.files:
            key, _, col = name.rpartition(SEP)
            out.setdefault(key, {})[col] = data[name]
    return out


def save_csv(ts: Mapping[str, Mapping[str, np.ndarray]], folder: Path) -> list[Path]:
    """One CSV file per key (``plant/truth`` -> ``plant_truth.csv``), a column per field."""
    import csv

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, cols in ts.items():
        p = folder / (key.replace("/", "_") + ".csv")
        names = list(cols)
        with p.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            w.writerows(zip(*(cols[n].tolist() for n in names), strict=True))
        paths.append(p)
    return paths


def load_events(path: str | Path) -> list[dict[str, Any]]:
    """Read ``events.jsonl`` back (an absent file: no events)."""
    p = Path(path)
    if not p.exists():
        return []
    with p.open(encoding="utf-8") as fh:
        return [json.loads(line) for line in fh if line.strip()]


def save_events(events: Iterable[Mapping[str, Any]], path: Path) -> None:
    with path.open("w", encoding="utf-8") as fh:
        for ev in events:
            fh.write(json.dumps(_finite(dict(ev)), default=_json_default, allow_nan=False) + "\n")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, tuple | set):
        return list(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    return repr(obj)


def _finite(x: Any) -> Any:
    """JSON has no NaN: non-finite floats become None, recursively."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


# ---------------------------------------------------------------------------------- summary


@dataclass(frozen=True, slots=True)
class RunData:
    """What the summary functions read: the time series, the events and run facts."""

    ts: Mapping[str, Mapping[str, np.ndarray]]
    events: list[dict[str, Any]]
    meta: Mapping[str, Any] = field(default_factory=dict)

    def col(self, key: str, column: str) -> np.ndarray | None:
        return self.ts.get(key, {}).get(column)


RECOVERY_BAND_FRAC = 0.005
"""Speed recovery: Npt back within this fraction of its pre-step value, and staying there."""


def summary_run(d: RunData) -> dict[str, Any]:
    t = d.col("plant/truth", "t")
    return {**dict(d.meta), "frames": 0 if t is None else len(t),
            "simulated_s": 0.0 if t is None or len(t) == 0 else float(t[-1])}


def summary_speed(d: RunData) -> dict[str, Any]:
    t, npt = d.col("plant/truth", "t"), d.col("plant/truth", "values.npt")
    if t is None or npt is None or len(npt) == 0:
        return {}
    return {"npt_peak_rpm": float(np.max(npt)), "npt_min_rpm": float(np.min(npt)),
            "load_steps": load_step_recovery(t, npt, d.events)}


def load_step_recovery(t: np.ndarray, npt: np.ndarray, events: list[dict[str, Any]],
                       band_frac: float = RECOVERY_BAND_FRAC) -> list[dict[str, Any]]:
    """Per load change: the Npt excursion and the time until Npt is back within ``band_frac``
    of its value just before the change (and stays there until the next change or the end);
    ``recovery_s`` is None when it never settles."""
    steps = [e for e in events if e["kind"] == "load_change"]
    out = []
    for i, e in enumerate(steps):
        t0 = float(e["t"])
        t1 = float(steps[i + 1]["t"]) if i + 1 < len(steps) else float(t[-1]) + 1.0
        before = (t < t0) & (t >= t0 - 1.0)
        i0 = int(np.searchsorted(t, t0))
        ref = float(np.mean(npt[before])) if np.any(before) else float(npt[max(i0 - 1, 0)])
        window = (t >= t0) & (t < t1)
        tw, nw = t[window], npt[window]
        if len(nw) == 0:
            continue
        dev = nw - ref
        outside = np.abs(dev) > band_frac * abs(ref)
        if not np.any(outside):
            rec: float | None = 0.0
        elif outside[-1]:
            rec = None
        else:
            last = int(np.nonzero(outside)[0][-1])
            rec = float(tw[last + 1] - t0)
        j = int(np.argmax(np.abs(dev)))
        out.append({"t_s": t0, "frac": e["detail"].get("frac"), "npt_ref_rpm": ref,
                    "peak_deviation_rpm": float(dev[j]),
                    "peak_deviation_pct": float(100.0 * dev[j] / ref) if ref else None,
                    "recovery_s": rec})
    return out


def summary_fuel(d: RunData) -> dict[str, Any]:
    src = d.col("plant/actuator", "source")
    out: dict[str, Any] = {}
    if src is not None:
        names, counts = np.unique(src, return_counts=True)
        out["fuel_source_frames"] = {str(n): int(c) for n, c in zip(names, counts, strict=True)}
    for lane in ("A", "B"):
        lim = d.col(f"lane/{lane}/command", "limiter")
        if lim is not None:
            names, counts = np.unique(lim, return_counts=True)
            out.setdefault("limiter_frames", {})[lane] = {
                str(n): int(c) for n, c in zip(names, counts, strict=True)}
    return out


def summary_decel_margin(d: RunData) -> dict[str, Any]:
    """Smallest margin of the applied fuel demand over the lanes' deceleration schedule
    (normal settings, the flame-out side), ``(wf - wf_decel) / wf_decel`` in %, with the
    schedule evaluated on the true Ngg, T0 and P3 of each frame."""
    truth, act = d.ts.get("plant/truth", {}), d.ts.get("plant/actuator", {})
    need = ("values.ngg", "values.t0", "values.p3")
    if not all(c in truth for c in need) or "wf_demand" not in act or len(act["t"]) < 2:
        return {}
    from bus.config import load_dataclass
    from lanes.config import LaneConfig
    from lanes.lane import decel_floor

    cfg = load_dataclass(LaneConfig, dict(d.meta.get("lanes", {})), "lanes", prefix="lanes")
    floor = decel_floor(cfg, "normal")
    wf, t_act = act["wf_demand"], act["t"]
    cols = [truth[c] for c in ("values.ngg", "values.p3", "values.t0")]  # decel_floor's order
    if "k" in truth and "k" in act and not np.array_equal(truth["k"], act["k"]):
        # a recording with a gap (a loaded host): compare the frames both keys have
        _, it, ia = np.intersect1d(truth["k"], act["k"], return_indices=True)
        wf, t_act, cols = wf[ia], t_act[ia], [c[it] for c in cols]
        if len(wf) < 2:
            return {}
    wf_dec = np.array([floor(float(n), float(p), float(t)) for n, p, t in zip(
        *cols, strict=True)])
    margin = 100.0 * (wf - wf_dec) / wf_dec
    i = int(np.argmin(margin[1:])) + 1  # frame 0 is the trim, not a lane's command
    return {"decel_margin_min_pct": float(margin[i]), "decel_margin_min_t_s": float(t_act[i])}


def summary_surge(d: RunData) -> dict[str, Any]:
    """The compressor's smallest surge margin (truth) and the run's outcome: ``surged`` when
    the plant reported a ``surge`` event, ``flameout`` after a flame-out, else ``ok``."""
    kinds = {e["kind"] for e in d.events}
    out: dict[str, Any] = {"outcome": "surged" if "surge" in kinds else
                           "flameout" if "flameout" in kinds else "ok"}
    t, sm = d.col("plant/truth", "t"), d.col("plant/truth", "surge_margin_pct")
    if t is not None and sm is not None and len(sm) and sm.dtype != object:
        i = int(np.argmin(sm))
        out["surge_margin_min_pct"] = float(sm[i])
        out["surge_margin_min_t_s"] = float(t[i])
    return out


def summary_faults(d: RunData) -> dict[str, Any]:
    return {"faults": [{"t_s": e["t"], **e["detail"].get("fault", {})}
                       for e in d.events if e["kind"] == "fault_injected"]}


def summary_events(d: RunData) -> dict[str, Any]:
    counts: dict[str, int] = {}
    for e in d.events:
        counts[e["kind"]] = counts.get(e["kind"], 0) + 1
    return {"event_counts": counts}


def summary_fault_timing(d: RunData) -> dict[str, Any]:
    """Per injected fault: onset, crossing, confirmation, isolation, decision, applied
    (``supervisor.timing``); only for runs with a supervisor."""
    if "supervisor/diagnosis" not in d.ts:
        return {}
    from supervisor.timing import fault_timing_from_run

    return {"fault_timing": fault_timing_from_run(d.ts, d.events)}


SUMMARY_PARTS: list[Callable[[RunData], dict[str, Any]]] = [
    summary_run, summary_speed, summary_fuel, summary_decel_margin, summary_surge,
    summary_faults,
    summary_events,
    summary_fault_timing]
"""The summary is the union of these functions' dicts, in order."""


def build_summary(d: RunData) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for part in SUMMARY_PARTS:
        out.update(part(d))
    return _finite(out)


def run_from_recording(path: str | Path, prefix: str | None = None) -> RunData:
    """A run rebuilt from its MCAP recording, as the run built it (``meta``: the recording's
    metadata, the path and what was left out); ``prefix`` defaults to the recording's own."""
    from bus.errors import UserError
    from deploy.recording import read_metadata, recorded_run

    metadata = read_metadata(path)
    prefix = prefix or metadata.get("prefix")
    if not prefix:
        raise UserError(f"{path}: the recording does not name its prefix; give --prefix")
    rejects: dict[str, int] = {}
    sink, _ = recorded_run(path, prefix, rejects)
    if not sink.messages:
        raise UserError(f"{path}: no message under the prefix {prefix!r}")
    return RunData(ts=sink.timeseries(), events=sink.events,
                   meta={**metadata, "prefix": prefix, "recording": str(path),
                         "messages": sink.messages, "recorder_rejects": rejects})


def load_run(source: str | Path, prefix: str | None = None) -> RunData:
    """A run's outputs read back, from any mode's run directory or file:

    - a run directory: its ``timeseries.npz``, ``events.jsonl`` and ``summary.json`` (as
      ``meta``), or its ``recording.mcap`` when it has no time series;
    - a ``timeseries.npz`` (``events.jsonl`` and ``summary.json`` beside it, if there);
    - an MCAP recording (``duallane record``, a run's): :func:`run_from_recording`.
    """
    from bus.errors import UserError

    src = Path(source)
    if src.is_dir():
        if (src / "timeseries.npz").is_file():
            src = src / "timeseries.npz"
        elif (src / "recording.mcap").is_file():
            return run_from_recording(src / "recording.mcap", prefix)
        else:
            raise UserError(f"{source}: not a run directory (no timeseries.npz or "
                            "recording.mcap)")
    if not src.is_file():
        raise UserError(f"{source}: no such run directory or file")
    if src.suffix == ".mcap":
        return run_from_recording(src, prefix)
    if src.suffix != ".npz":
        raise UserError(f"{source}: expected a run directory, a timeseries.npz or an .mcap "
                        "recording")
    try:
        ts = load_timeseries(src)
    except (OSError, ValueError) as exc:
        raise UserError(f"{source}: not a readable time series ({exc})") from None
    summary = src.parent / "summary.json"
    meta = json.loads(summary.read_text(encoding="utf-8")) if summary.is_file() else {}
    return RunData(ts=ts, events=load_events(src.parent / "events.jsonl"), meta=meta)


def write_outputs(rec: RunRecorder, out_dir: Path, meta: Mapping[str, Any]) -> dict[str, Path]:
    """Write ``timeseries.npz``, ``events.jsonl`` and ``summary.json`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    ts = rec.timeseries()
    paths = {"timeseries": out_dir / "timeseries.npz", "events": out_dir / "events.jsonl",
             "summary": out_dir / "summary.json"}
    save_timeseries(ts, paths["timeseries"])
    save_events(rec.events, paths["events"])
    summary = build_summary(RunData(ts=ts, events=rec.events, meta=meta))
    paths["summary"].write_text(json.dumps(summary, indent=2, default=_json_default) + "\n",
                                encoding="utf-8")
    return paths
