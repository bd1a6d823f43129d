"""``duallane export SOURCE --to csv|parquet|mat OUT``: a run's time series and events for
other tools.

``SOURCE`` is a run directory of any mode (``timeseries.npz`` and ``events.jsonl``, or its
``recording.mcap``), a ``timeseries.npz``, or an MCAP recording (``deploy.outputs.files.load_run``).

- ``csv``: folder ``OUT`` with one file per key (``plant/truth`` -> ``plant_truth.csv``, a
  column per field) and ``events.csv``;
- ``parquet``: the same as Parquet files (the optional extra ``parquet``: pyarrow), columns
  named as in ``timeseries.npz``, the key in each file's metadata;
- ``mat``: one MATLAB file ``OUT``, a name ending in ``.mat`` (``scipy.io.savemat``): a
  struct per key (``plant_truth.values_npt``), columns as column vectors, text columns as
  char matrices (``cellstr`` makes them cell arrays); a struct ``events`` (text as cell arrays); and
  ``duallane``: ``names``, a two-column cell array from each MATLAB name to the key and
  column it holds, and ``summary_json``, the run's summary.

``OUT``'s folder must exist: missing parent folders are a usage error, not made.
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from bus.errors import UserError
from deploy.outputs.files import RunData, load_run, save_csv

FORMATS = ("csv", "parquet", "mat")
EVENT_COLUMNS = ("k", "t", "t_wall", "src", "kind", "detail")
MATLAB_NAME_MAX = 63
"""MATLAB's ``namelengthmax``: longer variable and field names are cut."""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", type=Path,
                        help="a run directory, a timeseries.npz or an MCAP recording")
    parser.add_argument("--to", choices=FORMATS, required=True, help="the format to write")
    parser.add_argument("out", type=Path,
                        help="a folder (csv, parquet) or a .mat file (mat)")
    parser.add_argument("--prefix", default=None,
                        help="key prefix of a recording (default: from the recording)")


def main(args: argparse.Namespace) -> int:
    check_out(args.to, args.out)  # before reading the run: a wrong OUT costs nothing
    run = load_run(args.source, args.prefix)
    if not run.ts:
        raise UserError(f"{args.source}: the run has no time series")
    paths = export(run, args.to, args.out)
    print(f"{len(run.ts)} keys, {len(run.events)} events from {args.source} -> {args.out}")
    for p in paths:
        print(f"  {p}")
    return 0


def check_out(fmt: str, out: Path) -> None:
    """A one-line UserError unless ``out`` can take ``fmt``: a ``.mat`` file for ``mat``, a
    folder (made here if missing) for ``csv`` and ``parquet``, in a folder that exists
    (missing parent folders are not made: a typo would scatter files)."""
    if fmt not in FORMATS:
        raise UserError(f"--to: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    if fmt == "mat":
        if out.suffix.lower() != ".mat":
            raise UserError(f"{out}: --to mat writes a MATLAB file; expected a name ending "
                            f"in .mat (e.g. {out.with_suffix('.mat').name})")
        if out.is_dir():
            raise UserError(f"{out}: is a folder; expected a .mat file name")
    elif out.exists() and not out.is_dir():
        raise UserError(f"{out}: --to {fmt} writes a folder; this is a file")
    parent = out.absolute().parent
    if not parent.is_dir():
        raise UserError(f"{out}: folder {parent} does not exist (make it first)")
    if fmt == "parquet":
        from deploy.extras import require

        require("pyarrow", "--to parquet")


def export(run: RunData, fmt: str, out: Path) -> list[Path]:
    """Write ``run`` as ``fmt`` to ``out`` (checked by :func:`check_out`); returns the files
    written."""
    check_out(fmt, out)
    if fmt == "mat":
        return [save_mat(run, out)]
    try:
        out.mkdir(exist_ok=True)
    except OSError as exc:
        raise UserError(f"{out}: cannot create the folder ({exc.strerror})") from None
    if fmt == "csv":
        return [*save_csv(run.ts, out), save_events_csv(run.events, out / "events.csv")]
    return save_parquet(run, out)


def event_columns(events: list[Mapping[str, Any]]) -> dict[str, list[Any]]:
    """Events as columns; ``detail`` (a nested map) as JSON text."""
    cols: dict[str, list[Any]] = {c: [] for c in EVENT_COLUMNS}
    for e in events:
        for c in EVENT_COLUMNS[:-1]:
            cols[c].append(e.get(c))
        cols["detail"].append(json.dumps(e.get("detail", {}), sort_keys=True, default=str))
    return cols


def save_events_csv(events: list[Mapping[str, Any]], path: Path) -> Path:
    import csv

    cols = event_columns(events)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(EVENT_COLUMNS)
        w.writerows(zip(*(cols[c] for c in EVENT_COLUMNS), strict=True))
    return path


# ------------------------------------------------------------------------------- parquet


def save_parquet(run: RunData, folder: Path) -> list[Path]:
    """One Parquet file per key, and ``events.parquet``."""
    from deploy.extras import require

    pa = require("pyarrow", "--to parquet")
    pq = require("pyarrow.parquet", "--to parquet")
    paths = []
    for key, cols in run.ts.items():
        table = pa.table({name: pa.array(arr) for name, arr in cols.items()},
                         metadata={"duallane.key": key})
        p = folder / (key.replace("/", "_") + ".parquet")
        pq.write_table(table, p)
        paths.append(p)
    ev = event_columns(run.events)
    types = {"k": pa.int64(), "t": pa.float64(), "t_wall": pa.float64()}
    table = pa.table({c: pa.array(ev[c], type=types.get(c, pa.string())) for c in EVENT_COLUMNS})
    p = folder / "events.parquet"
    pq.write_table(table, p)
    return [*paths, p]


# ----------------------------------------------------------------------------------- mat


def matlab_name(text: str, taken: set[str]) -> str:
    """A valid MATLAB identifier for ``text``, not in ``taken`` (which it joins): letters,
    digits and ``_``, a letter first, at most :data:`MATLAB_NAME_MAX` characters."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", text)
    if not name or not name[0].isalpha():
        name = "x" + name
    name = name[:MATLAB_NAME_MAX]
    base, i = name, 1
    while name in taken:
        i += 1
        suffix = f"_{i}"
        name = base[:MATLAB_NAME_MAX - len(suffix)] + suffix
    taken.add(name)
    return name


def _mat_column(arr: np.ndarray) -> np.ndarray:
    """A column vector; text becomes a char matrix, a row per value padded with spaces (as
    MATLAB pads; ``cellstr`` in MATLAB trims it). Not a cell array: scipy writes those a cell
    at a time, minutes for a long run. A column of empty texts is one space wide: a char
    matrix of width 0 reads back as no rows at all."""
    arr = np.asarray(arr)
    if arr.dtype.kind == "U" and not np.char.str_len(arr).any():
        arr = np.full(arr.shape, " ", dtype="<U1")
    return arr.reshape(-1, 1)


def _cell(values: list[str]) -> np.ndarray:
    """A cell array column of text (for the few, varied texts: events, names)."""
    cell = np.empty((len(values), 1), dtype=object)
    cell[:, 0] = values
    return cell


def save_mat(run: RunData, path: Path) -> Path:
    """The run as one MATLAB file (see the module docstring)."""
    import scipy.io

    taken = {"events", "duallane"}
    variables: dict[str, Any] = {}
    names: list[tuple[str, str]] = []
    for key, cols in run.ts.items():
        var = matlab_name(key, taken)
        fields: set[str] = set()
        struct = {}
        for col, arr in cols.items():
            f = matlab_name(col, fields)
            struct[f] = _mat_column(arr)
            names.append((f"{var}.{f}", f"{key}:{col}"))
        variables[var] = struct
    ev = event_columns(run.events)
    variables["events"] = {
        c: (np.array([np.nan if v is None else v for v in ev[c]], dtype=float).reshape(-1, 1)
            if c in ("k", "t", "t_wall") else _cell([str(v) for v in ev[c]]))
        for c in EVENT_COLUMNS}
    table = np.empty((len(names), 2), dtype=object)
    for i, pair in enumerate(names):
        table[i, :] = pair
    variables["duallane"] = {"names": table,
                             "summary_json": json.dumps(dict(run.meta), default=str)}
    try:
        scipy.io.savemat(path, variables, long_field_names=True, do_compression=True,
                         oned_as="column")
    except OSError as exc:
        raise UserError(f"{path}: cannot write it ({exc.strerror})") from None
    return path
