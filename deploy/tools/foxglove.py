"""``duallane foxglove``: serve a running rig's keys over the Foxglove WebSocket protocol.

One Foxglove channel per key of the bus contract (topic: the full key, as in a recording),
message encoding ``json``, schema the key's JSON Schema from the contract
(:func:`bus.contract.key_schemas`, schema name ``duallane.<MessageType>``): the same channels
as a ``recording.mcap``, so a Foxglove layout made for a recording works on the live rig.
Only messages the contract admits are forwarded (:func:`deploy.stream.mcap.decode_bus`); the
rest are counted and printed at the end. Needs the ``foxglove`` extra
(``pip install 'duallane[foxglove]'``, the ``foxglove-sdk`` package).

The zenoh callback only stamps and enqueues; the main loop decodes and logs to the server.
"""

from __future__ import annotations

import argparse
import math
import queue
import signal
import sys
import threading
import time
from typing import Any

from bus.codec import Rejected
from bus.contract import key_schemas
from bus.errors import UserError
from bus.keys import Keys
from deploy.stream.mcap import SCHEMA_ENCODING, channel_schema, decode_bus, json_message
from deploy.tools.common import add_bus_options, add_run_options, open_tool_session, wait_for_rig

DEFAULT_WS_HOST = "127.0.0.1"
DEFAULT_WS_PORT = 8765


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default=DEFAULT_WS_HOST,
                        help=f"address the WebSocket server binds to (default {DEFAULT_WS_HOST}; "
                             "0.0.0.0 to reach it from another machine)")
    parser.add_argument("--port", type=int, default=DEFAULT_WS_PORT,
                        help=f"WebSocket port (default {DEFAULT_WS_PORT}; 0 picks a free one)")
    add_run_options(parser, "serve")
    add_bus_options(parser)


def _sdk() -> Any:
    from deploy.extras import require

    return require("foxglove", "the Foxglove bridge (foxglove-sdk)")


class FoxgloveBridge:
    """Bus messages -> Foxglove channels of one SDK context (no zenoh in here).

    ``publish(key, payload, log_time_ns)`` takes a full key and its msgpack payload.
    """

    def __init__(self, prefix: str, context: Any) -> None:
        foxglove = _sdk()
        self.head = prefix.rstrip("/") + "/"
        schemas = key_schemas(prefix)
        self.channels: dict[str, Any] = {}
        for spec in Keys(prefix).catalog():
            name, data = channel_schema(spec, schemas)
            self.channels[spec.key] = foxglove.Channel(
                spec.key, message_encoding="json", context=context,
                schema=foxglove.Schema(name=name, encoding=SCHEMA_ENCODING, data=data))
        self.forwarded = 0
        self.rejected: dict[str, int] = {}
        """Messages not forwarded, per key after the prefix (outside the contract, or bad)."""

    def publish(self, key: str, payload: bytes, log_time_ns: int) -> bool:
        channel = self.channels.get(key)
        rel = key[len(self.head):] if key.startswith(self.head) else key
        try:
            if channel is None:
                raise Rejected("unknown_key", key)
            msg = decode_bus(rel, payload)
        except Rejected:
            self.rejected[rel] = self.rejected.get(rel, 0) + 1
            return False
        channel.log(json_message(msg), log_time=log_time_ns)
        self.forwarded += 1
        return True

    def close(self) -> None:
        for channel in self.channels.values():
            channel.close()


def start_server(context: Any, host: str, port: int) -> Any:
    """The SDK's WebSocket server on ``host:port`` for ``context``; a taken port or a bad
    address is a :class:`UserError`."""
    foxglove = _sdk()
    if not 0 <= port <= 65535:
        raise UserError(f"--port: expected 0..65535, got {port}")
    try:
        return foxglove.start_server(name="duallane", host=host, port=port, context=context)
    except Exception as exc:  # the SDK raises its own error type for a failed bind
        raise UserError(f"cannot serve on {host}:{port} ({exc})") from None


def main(args: argparse.Namespace) -> int:
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration: expected a positive number of seconds, got {args.duration}")
    foxglove = _sdk()
    keys = Keys(args.prefix)
    session = open_tool_session(args)
    try:
        if not args.no_wait:
            wait_for_rig(session, keys, args.wait_s)
        context = foxglove.Context()
        bridge = FoxgloveBridge(args.prefix, context)
        server = start_server(context, args.host, args.port)
        inbox: queue.SimpleQueue[tuple[str, bytes, int]] = queue.SimpleQueue()
        sub = session.declare_subscriber(
            keys.everything,
            lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes(), time.time_ns())))
        t0, cpu0 = time.monotonic(), time.process_time()
        stop = threading.Event()
        # Ctrl-C and SIGTERM end the loop between messages, never inside the SDK's calls.
        previous = {sig: signal.signal(sig, lambda *_: stop.set())
                    for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            host = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
            print(f"serving {args.prefix} for Foxglove on ws://{host}:{server.port} "
                  f"({len(bridge.channels)} channels)", flush=True)
            end = time.monotonic() + (args.duration if args.duration else math.inf)
            while time.monotonic() < end and not stop.is_set():
                try:
                    key, payload, t_ns = inbox.get(timeout=0.05)
                except queue.Empty:
                    continue
                bridge.publish(key, payload, t_ns)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            sub.undeclare()
            server.stop()
            bridge.close()
        left_out = sum(bridge.rejected.values())
        print(f"{bridge.forwarded} messages forwarded in {time.monotonic() - t0:.1f} s "
              f"(CPU {time.process_time() - cpu0:.1f} s)"
              + (f", {left_out} left out (outside the bus contract or not decodable)"
                 if left_out else ""), file=sys.stderr)
    finally:
        session.close()
    return 0
