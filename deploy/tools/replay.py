"""``duallane replay recording.mcap [--speed X]``: republish a recording with its timing.

Payloads go out byte for byte on their original keys (or under ``--prefix`` instead of the
recorded one), spaced by their recorded log times divided by ``--speed``. By default the
replayer listens on the endpoint, standing in for the rig, so that tools can connect to it.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from bus.errors import UserError
from bus.keys import check_prefix
from deploy.stream.mcap import read_metadata, read_recording
from deploy.tools.common import DEFAULT_ENDPOINT, add_zenoh_config_option, open_tool_session

ENCODING = "application/msgpack"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", type=Path, help="an MCAP file from `duallane record` or a run")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="time scale: 2 plays twice as fast (default 1)")
    parser.add_argument("--endpoint", default=DEFAULT_ENDPOINT,
                        help=f"zenoh endpoint (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--connect", action="store_true",
                        help="connect to the endpoint instead of listening on it")
    parser.add_argument("--prefix", default=None,
                        help="publish under this prefix (default: the recorded one)")
    add_zenoh_config_option(parser)
    parser.add_argument("--wait-s", type=float, default=5.0,
                        help="wait up to this long for a subscriber before starting (default 5)")


def rekey(key: str, old_prefix: str, new_prefix: str) -> str:
    """Move ``key`` from under ``old_prefix`` to under ``new_prefix``."""
    head = old_prefix + "/"
    return new_prefix + "/" + key[len(head):] if key.startswith(head) else key


def _publisher(session: Any, key: str) -> Any:
    import zenoh

    # block rather than drop: a replay should lose nothing, even at high speed
    return session.declare_publisher(key, encoding=ENCODING,
                                     congestion_control=zenoh.CongestionControl.BLOCK)


def _wait_for_subscriber(publisher: Any, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while not publisher.matching_status.matching:
        if time.monotonic() >= end:
            return False
        time.sleep(0.02)
    return True


def main(args: argparse.Namespace) -> int:
    if not args.speed > 0 or args.speed != args.speed or args.speed == float("inf"):
        raise UserError(f"--speed: expected a positive finite number, got {args.speed}")
    old_prefix = read_metadata(args.recording).get("prefix", "")
    new_prefix = check_prefix(args.prefix) if args.prefix else old_prefix
    records = list(read_recording(args.recording))  # read fully first: a bad file fails early
    if not records:
        print(f"{args.recording}: no messages")
        return 0
    ns = argparse.Namespace(endpoint=args.endpoint, prefix=new_prefix or "replay",
                            listen=not args.connect, config=args.config)
    session = open_tool_session(ns)
    publishers: dict[str, Any] = {}
    sent = 0
    try:
        first_key = rekey(records[0].key, old_prefix, new_prefix)
        publishers[first_key] = _publisher(session, first_key)
        _wait_for_subscriber(publishers[first_key], args.wait_s)
        t_first = records[0].log_time_ns
        start = time.monotonic()
        for rec in records:
            due = start + (rec.log_time_ns - t_first) * 1e-9 / args.speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            key = rekey(rec.key, old_prefix, new_prefix)
            pub = publishers.get(key)
            if pub is None:
                pub = publishers[key] = _publisher(session, key)
            pub.put(rec.payload)
            sent += 1
    except KeyboardInterrupt:
        pass
    finally:
        for pub in publishers.values():
            pub.undeclare()
        session.close()
    print(f"replayed {sent} of {len(records)} messages from {args.recording}")
    return 0
