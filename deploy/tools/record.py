"""``duallane record OUT.mcap [--duration S] [--encoding json|msgpack]``: record a running
rig's messages to MCAP (see :mod:`deploy.stream.mcap`)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from bus.errors import UserError
from bus.keys import Keys
from bus.session import DEFAULT_ENDPOINT
from deploy.stream.mcap import add_encoding_argument
from deploy.stream.recorder import BusRecorder
from deploy.tools.common import add_bus_options, add_run_options, open_tool_session, wait_for_rig


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", type=Path, help="MCAP file to write")
    add_run_options(parser, "record")
    add_encoding_argument(parser)
    add_bus_options(parser, listen=True)


def main(args: argparse.Namespace) -> int:
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration: expected a positive number of seconds, got {args.duration}")
    keys = Keys(args.prefix)
    session = open_tool_session(args)
    try:
        if not args.no_wait:
            wait_for_rig(session, keys, args.wait_s)
        where = args.endpoint or args.config or DEFAULT_ENDPOINT
        meta = {"prefix": args.prefix, "endpoint": where, "mode": "recorded"}
        recorder = BusRecorder(session, keys.everything, args.out, metadata=meta,
                               encoding=args.encoding)
        try:
            end = None if args.duration is None else time.monotonic() + args.duration
            while end is None or time.monotonic() < end:
                time.sleep(0.05 if end is None else max(0.0, min(0.05, end - time.monotonic())))
        except KeyboardInterrupt:
            pass
        finally:
            if recorder.to_transcode:
                print(f"{args.out}: writing the JSON recording ({recorder.to_transcode} "
                      "messages)", file=sys.stderr, flush=True)
            recorder.close()
        left_out = sum(recorder.rejected.values())
        print(f"{args.out}: {recorder.count} messages"
              + (f" ({left_out} outside the bus contract left out)" if left_out else ""))
    finally:
        session.close()
    return 0
