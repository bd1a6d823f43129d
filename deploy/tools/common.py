"""What every tool shares: bus options, opening a session, finding the rig."""

from __future__ import annotations

import argparse
import time
from typing import Any

from bus.keys import DEFAULT_PREFIX, Keys, check_prefix
from bus.session import DEFAULT_ENDPOINT, open_session
from deploy.exitcodes import RigUnreachable


def add_run_options(parser: argparse.ArgumentParser, verb: str) -> None:
    """``--duration``, ``--wait-s`` and ``--no-wait`` of a tool that ``verb``s a live rig."""
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (default: until Ctrl-C)")
    parser.add_argument("--wait-s", type=float, default=5.0,
                        help="how long to wait for a rig to answer (default 5)")
    parser.add_argument("--no-wait", action="store_true",
                        help=f"{verb} at once, even before any node is alive")


def add_bus_options(parser: argparse.ArgumentParser, *, listen: bool = False) -> None:
    parser.add_argument("--endpoint", default=None,
                        help=f"zenoh endpoint of the rig (default {DEFAULT_ENDPOINT}; with "
                             "--zenoh-config, the file's unless given)")
    parser.add_argument("--prefix", default=DEFAULT_PREFIX,
                        help=f"key prefix of the rig (default {DEFAULT_PREFIX})")
    add_zenoh_config_option(parser)
    if listen:
        parser.add_argument("--listen", action="store_true",
                            help="listen on the endpoint instead of connecting to it")


def add_zenoh_config_option(parser: argparse.ArgumentParser) -> None:
    """``--zenoh-config FILE`` (also ``--config``): a zenoh JSON5 file instead of the local
    profile, e.g. an identity of the secure profile (``DIR/tool.json5``)."""
    parser.add_argument("--zenoh-config", "--config", dest="config", default=None,
                        metavar="FILE",
                        help="a zenoh config file (JSON5) instead of the local profile, "
                             "e.g. DIR/tool.json5 of the secure profile")




def open_tool_session(args: argparse.Namespace) -> Any:
    """Open the tool's zenoh session as ``args`` say (connect to the rig by default)."""
    check_prefix(args.prefix)
    return open_session(profile="local", endpoint=args.endpoint,
                        listen=bool(getattr(args, "listen", False)), config_file=args.config)


def alive_nodes(session: Any, keys: Keys, timeout_s: float = 1.0) -> list[str]:
    """Node ids whose liveliness token is present under the rig's prefix."""
    head = keys.alive("")
    found = set()
    for reply in session.liveliness().get(keys.alive("*"), timeout=timeout_s):
        if reply.ok is not None:
            found.add(str(reply.ok.key_expr)[len(head):])
    return sorted(found)


def wait_for_rig(session: Any, keys: Keys, timeout_s: float) -> list[str]:
    """Wait until at least the plant is alive; raise a clear error if no rig answers."""
    end = time.monotonic() + timeout_s
    while True:
        nodes = alive_nodes(session, keys, timeout_s=min(1.0, max(0.1, timeout_s)))
        if "plant" in nodes:
            return nodes
        if time.monotonic() >= end:
            raise RigUnreachable(
                f"no rig at {keys.prefix} (no plant alive within {timeout_s:g} s); "
                "is `duallane run ... --mode realtime` running with the same "
                "--endpoint and --prefix?"
            )
        time.sleep(0.2)
