"""msgpack codec for zenoh-cli (PyPI ``zenoh-cli``, executable ``zenoh``)::

    zenoh --connect tcp/127.0.0.1:7447 --cfg scouting/multicast/enabled:false \\
        subscribe -k 'duallane/rig0/**' --decoder msgpack --line '{key} {value}'

Registered through the ``zenoh_cli.codecs.decoders`` / ``encoders`` entry points in
pyproject.toml, so installing duallane next to zenoh-cli is enough. Payloads are shown as one
line of JSON; bytes (never sent by the rig) as their hex string. docs/interfaces.md has the
commands.
"""

from __future__ import annotations

import json
from typing import Any

import msgpack


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, bytes):
        return obj.hex()
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def decode_to_json(key: str, value: bytes) -> str:
    """A msgpack payload of ``key`` as one line of JSON (the zenoh-cli decoder signature)."""
    return json.dumps(msgpack.unpackb(value, raw=False), default=_jsonable, allow_nan=True)


def encode_from_json(key: str, value: str) -> bytes:
    """One line of JSON as the msgpack payload to put on ``key`` (zenoh-cli encoder)."""
    return msgpack.packb(json.loads(value), use_bin_type=True)
