"""Recording a rig's bus traffic to MCAP and reading it back.

One MCAP channel per key expression. Each channel of a key in the bus contract carries that
key's JSON Schema (schema encoding ``jsonschema``, from :func:`bus.contract.json_schema`), and
its messages are encoded one of two ways (:data:`ENCODINGS`):

- ``json`` (default): each message as plain JSON of the same map as the wire, which Foxglove
  and PlotJuggler decode and plot. Only messages the bus contract admits are written (there is
  no schema for anything else); the rest are counted in :attr:`McapWriter.rejected`.
- ``msgpack``: the payload exactly as it went over zenoh, garbage included, so a recording
  replays byte for byte. A key outside the contract gets a schema-less channel.

A live recording (:class:`deploy.stream.recorder.BusRecorder`) keeps the payloads as they came
while the run goes, and writes a ``json`` file from them when it closes.

:func:`read_recording` gives the bus (msgpack) payload for either encoding, so replay, report
and export read both. Each message has two clocks (epoch nanoseconds):

- ``log_time``: when the recorder received it;
- ``publish_time``: the zenoh timestamp of the sample when the publisher's session stamps its
  samples, else the log time.

The rig's key prefix is stored in the file's ``duallane`` metadata record so that tools can
strip it again.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import IO, Any, Final

import msgspec

from bus.codec import Freshness, Rejected, decode
from bus.contract import key_schemas
from bus.errors import UserError
from bus.keys import DEFAULT_PREFIX, KEY_TABLE, Keys, KeySpec

ENCODINGS: Final = ("json", "msgpack")
"""Message encodings of a recording's channels; the first is the default."""
SCHEMA_ENCODING: Final = "jsonschema"
METADATA_NAME = "duallane"
PROFILE = ""  # no registered MCAP profile fits bus messages


def add_encoding_argument(parser: argparse.ArgumentParser) -> None:
    """``--encoding json|msgpack``: the message encoding of the recording a command writes."""
    parser.add_argument("--encoding", choices=ENCODINGS, default=ENCODINGS[0],
                        help="message encoding of the recording: json (default; Foxglove and "
                             "PlotJuggler plot it) or msgpack (the bus payloads, byte for byte)")


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One bus message as recorded: full key, raw payload and both clocks [ns since epoch]."""

    key: str
    payload: bytes
    log_time_ns: int
    publish_time_ns: int


_SPECS: Mapping[str, KeySpec] = MappingProxyType({s.key: s for s in KEY_TABLE})


def decode_bus(key: str, payload: bytes) -> Any:
    """Decode a payload seen on ``key`` (relative to the prefix), as the nodes would.

    Raises :class:`bus.codec.Rejected` for a key outside the contract or a bad payload.
    """
    spec = _SPECS.get(key)
    if spec is None:
        raise Rejected("unknown_key", key)
    return decode(payload, spec.msg_type, spec.origin)


def decoded_stream(
    messages: Iterable[RecordedMessage], prefix: str, rejects: dict[str, int] | None = None
) -> Iterator[tuple[str, Any, RecordedMessage]]:
    """``(key after the prefix, message, record)`` for every message under ``prefix`` that a
    node would admit: it decodes, and its frame (and assignment epoch) is not older than what
    came before on its key (:class:`bus.codec.Freshness`), so garbage or stale messages from
    a rogue publisher do not become part of the run.

    What is left out is counted per key in ``rejects`` (if given).
    """
    head = prefix.rstrip("/") + "/"
    fresh = Freshness()
    for rec in messages:
        if not rec.key.startswith(head):
            continue
        key = rec.key[len(head):]
        try:
            msg = decode_bus(key, rec.payload)
            fresh.admit(key, msg)
        except Rejected:
            if rejects is not None:
                rejects[key] = rejects.get(key, 0) + 1
            continue
        yield key, msg, rec


def channel_schema(spec: KeySpec, schemas: Mapping[str, dict[str, Any]]) -> tuple[str, bytes]:
    """Name (``duallane.<MessageType>``) and JSON text of the schema of a contract key's
    channel, from :func:`bus.contract.key_schemas` (recordings and the live Foxglove view)."""
    text = json.dumps(schemas[spec.key], separators=(",", ":"))
    return f"duallane.{spec.msg_type.__name__}", text.encode()


def json_message(msg: Any) -> bytes:
    """A decoded bus message as the JSON of the same map as the wire (a ``json`` channel)."""
    return msgspec.json.encode(msg)


def check_encoding(encoding: str) -> None:
    """Raise :class:`UserError` unless ``encoding`` is one of :data:`ENCODINGS`."""
    if encoding not in ENCODINGS:
        raise UserError(f"--encoding: expected one of {', '.join(ENCODINGS)}, "
                        f"got {encoding!r}")


class McapWriter:
    """Append bus messages to an MCAP file, one channel per key, with its JSON Schema.

    ``encoding`` is ``json`` or ``msgpack`` (see the module docstring). The rig's key prefix,
    which the schemas and the JSON encoding need, is ``metadata["prefix"]`` (default
    :data:`bus.keys.DEFAULT_PREFIX`). ``with_schemas=False``: schema-less channels, for a
    file only this module reads back (a live JSON recording's ``.part``). Not thread-safe: one
    thread writes (see :class:`deploy.stream.recorder.BusRecorder`).
    """

    def __init__(self, path: str | Path, *, metadata: dict[str, str] | None = None,
                 encoding: str = ENCODINGS[0], with_schemas: bool = True) -> None:
        check_encoding(encoding)
        self.path = Path(path)
        self.encoding = encoding
        self._with_schemas = with_schemas
        self._prefix = (metadata or {}).get("prefix", DEFAULT_PREFIX)
        self._specs = {spec.key: spec for spec in Keys(self._prefix).catalog()}
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh: IO[bytes] = self.path.open("wb")
        except OSError as exc:
            raise UserError(f"cannot write recording {self.path}: {exc.strerror}") from None
        from mcap.writer import CompressionType, Writer  # the `record` extra: imported on use

        self._writer = Writer(self._fh, compression=CompressionType.LZ4)
        self._writer.start(profile=PROFILE, library="duallane")
        if metadata:
            self._writer.add_metadata(METADATA_NAME, dict(metadata))
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, dict[str, Any]] | None = None  # see prepare()
        self._sequence = 0
        self.count = 0
        self.rejected: dict[str, int] = {}
        """json: messages left out, per full key (outside the contract, or not admitted)."""
        self._closed = False

    def prepare(self) -> dict[str, dict[str, Any]]:
        """The channels' schemas, built on the first call (about a second of CPU, holding
        the GIL: a live recorder calls this before it subscribes)."""
        if self._schemas is None:
            self._schemas = key_schemas(self._prefix)
        return self._schemas

    def _channel(self, key: str, spec: KeySpec | None) -> int:
        channel = self._channels.get(key)
        if channel is None:
            schema_id = 0  # schema-less: a key outside the contract (msgpack only), or no schemas
            if spec is not None and self._with_schemas:
                name, schema = channel_schema(spec, self.prepare())
                schema_id = self._writer.register_schema(name, SCHEMA_ENCODING, schema)
            channel = self._writer.register_channel(key, self.encoding, schema_id=schema_id)
            self._channels[key] = channel
        return channel

    def write(self, msg: RecordedMessage, decoded: Any = None) -> None:
        """Write one message; ``decoded`` is its message struct, if the caller has it (saves
        decoding the payload again for JSON)."""
        spec = self._specs.get(msg.key)
        data = msg.payload
        if self.encoding == "json":
            try:
                if spec is None:
                    raise Rejected("unknown_key", msg.key)
                if decoded is None:
                    decoded = decode(msg.payload, spec.msg_type, spec.origin)
            except Rejected:
                self.rejected[msg.key] = self.rejected.get(msg.key, 0) + 1
                return
            data = json_message(decoded)
        channel = self._channel(msg.key, spec)
        self._sequence += 1
        self._writer.add_message(
            channel, log_time=msg.log_time_ns, data=data,
            publish_time=msg.publish_time_ns, sequence=self._sequence,
        )
        self.count += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._fh.close()

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``duallane`` metadata record of a recording (empty if it has none)."""
    from mcap.reader import make_reader

    with _open(path) as fh:
        for record in make_reader(fh).iter_metadata():
            if record.name == METADATA_NAME:
                return dict(record.metadata)
    return {}


def read_recording(path: str | Path, *, log_time_order: bool = True
                   ) -> Iterator[RecordedMessage]:
    """Every message of a recording in log-time order (``log_time_order=False``: in the
    order they were written), with its bus (msgpack) payload.

    A ``json`` message becomes the msgpack map of the same JSON map, which is the bytes the
    bus carried; JSON that does not parse is passed on as it is, for the bus decoder to reject.
    """
    from mcap.reader import make_reader

    with _open(path) as fh:
        reader = make_reader(fh)
        try:
            for _schema, channel, message in reader.iter_messages(log_time_order=log_time_order):
                data = bytes(message.data)
                if channel.message_encoding == "json":
                    data = _json_to_msgpack(data)
                yield RecordedMessage(channel.topic, data, message.log_time, message.publish_time)
        except Exception as exc:  # mcap raises assorted errors on a damaged file
            raise UserError(f"{path}: not a readable MCAP recording ({exc})") from None


def transcode(src: str | Path, dst: str | Path, *, metadata: dict[str, str] | None = None,
              encoding: str = ENCODINGS[0]) -> McapWriter:
    """Write recording ``src`` again as ``dst`` in ``encoding``, message for message in the
    order written, both clocks kept. Returns the closed writer (its ``count`` and
    ``rejected``)."""
    with McapWriter(dst, metadata=metadata, encoding=encoding) as out:
        for msg in read_recording(src, log_time_order=False):
            out.write(msg)
    return out


def _json_to_msgpack(data: bytes) -> bytes:
    try:
        return msgspec.msgpack.encode(msgspec.json.decode(data))
    except msgspec.DecodeError:
        return data


def _open(path: str | Path) -> IO[bytes]:
    p = Path(path)
    try:
        fh = p.open("rb")
    except OSError as exc:
        raise UserError(f"cannot open recording {p}: {exc.strerror}") from None
    if fh.read(8) != b"\x89MCAP0\r\n":
        fh.close()
        raise UserError(f"{p}: not an MCAP file")
    fh.seek(0)
    return fh


