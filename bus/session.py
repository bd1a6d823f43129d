"""Opening zenoh sessions for the rig: the ``local`` profile or a zenoh JSON5 config file.

Public API (stable)::

    from bus.session import open_session, SessionProfile
    session = open_session(profile="local", endpoint="tcp/127.0.0.1:7447", listen=False)
    session = open_session(config_file="deploy/zenoh/peers.json5")
    ...
    session.close()

``local`` (the default, one machine): peer mode, multicast scouting off, the session either
listens on ``endpoint`` (the rendezvous peer, normally the launcher or the first node) or
connects to it and listens only on an ephemeral loopback port for the direct peer-to-peer
links zenoh's gossip sets up. The endpoint must be a loopback TCP address.

A config file (``zenoh.Config.from_file``) covers several hosts, a router per host and the
secure profile (``deploy/zenoh/*.json5``); ``endpoint``/``listen`` then override its
connect/listen endpoints when given.

Failures a user can fix raise :class:`bus.errors.UserError` with one line: a malformed
endpoint, a port already taken, a config file that does not exist or does not load, a TLS
certificate or key the config names that is missing, expired, not yet valid, not signed by
its CA or not a pair (:mod:`bus.tls`, checked before the session opens). Open
sessions only after spawning processes (never fork with a session open) and close them.
"""

from __future__ import annotations

import enum
import ipaddress
import json
import socket
from pathlib import Path
from typing import Final

import zenoh

from bus.errors import UserError
from bus.resources import package_file
from bus.tls import check_tls_section

DEFAULT_ENDPOINT: Final = "tcp/127.0.0.1:7447"
CONFIG_DIR: Final = package_file("deploy", "zenoh")
"""Where the shipped zenoh config profiles live (``deploy/zenoh/<profile>.json5``)."""


class SessionProfile(enum.StrEnum):
    """Named ways to open a session. ``LOCAL`` is built in code; the others are files."""

    LOCAL = "local"
    PEERS = "peers"
    ROUTER_PER_HOST = "router-per-host"
    SECURE = "secure"


def parse_endpoint(endpoint: str, *, loopback_only: bool = False) -> tuple[str, str, int]:
    """``"tcp/127.0.0.1:7447"`` -> ``("tcp", "127.0.0.1", 7447)``; a bad one is a UserError."""
    proto, sep, addr = endpoint.partition("/")
    host, colon, port_s = addr.rpartition(":")
    if not sep or not colon or proto not in ("tcp", "udp", "tls", "quic") or not host:
        raise UserError(f"endpoint {endpoint!r}: expected <tcp|tls|udp|quic>/<host>:<port>")
    try:
        port = int(port_s)
    except ValueError:
        raise UserError(f"endpoint {endpoint!r}: port {port_s!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise UserError(f"endpoint {endpoint!r}: port {port} outside 0..65535")
    if loopback_only:
        bare = host.strip("[]")
        try:
            is_loop = bare == "localhost" or ipaddress.ip_address(bare).is_loopback
        except ValueError:
            is_loop = False
        if not is_loop or proto != "tcp":
            raise UserError(
                f"endpoint {endpoint!r}: the local profile takes a loopback TCP endpoint "
                "(tcp/127.0.0.1:<port>); use --zenoh-config for other hosts"
            )
    return proto, host, port


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (for tests and the launcher's default)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def reserve_port(endpoint: str) -> tuple[str, socket.socket | None]:
    """``endpoint`` with port 0 replaced by a free port, and the socket that holds it.

    Port 0 means "pick a free port": every node must be told the real one before the
    listener opens, so the port is picked here by binding to it, with ``SO_REUSEADDR``
    (as zenoh's listener binds) and without listening. While the caller keeps the socket,
    no other program is handed the port or can bind it without ``SO_REUSEADDR``, yet the
    zenoh listener binds and listens on it; close it once the listener is open. Other
    endpoints come back as they are, with no socket.
    """
    proto, host, port = parse_endpoint(endpoint)
    if port != 0 or proto not in ("tcp", "tls"):
        return endpoint, None
    bare = host.strip("[]")
    s = socket.socket(socket.AF_INET6 if ":" in bare else socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((bare, 0))
    except OSError as exc:
        s.close()
        raise UserError(f"endpoint {endpoint}: cannot pick a free port ({exc.strerror})"
                        ) from None
    return f"{proto}/{host}:{s.getsockname()[1]}", s


def check_port_free(endpoint: str, *, loopback_only: bool = False) -> None:
    """Raise a one-line :class:`UserError` if something listens on ``endpoint``'s TCP port.

    The probe binds with ``SO_REUSEADDR``, as zenoh's own listener does: a TIME_WAIT socket
    left by the previous run on that port does not block it, a listening socket does (Linux
    refuses the bind then, whatever the options), nor does the socket of
    :func:`reserve_port`. Port 0 and UDP-based endpoints are not checked (zenoh picks the
    port, or nothing listens).
    """
    proto, host, port = parse_endpoint(endpoint, loopback_only=loopback_only)
    if port == 0 or proto not in ("tcp", "tls"):
        return
    bare = host.strip("[]")
    family = socket.AF_INET6 if ":" in bare else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((bare, port))
        except OSError as exc:
            raise UserError(
                f"endpoint {endpoint} is taken ({exc.strerror}): another rig or program "
                "listens there; pick another port (e.g. --endpoint tcp/127.0.0.1:0)"
            ) from None


def local_config(endpoint: str = DEFAULT_ENDPOINT, listen: bool = False) -> zenoh.Config:
    """The ``local`` profile: peer, multicast scouting off, loopback only."""
    _, host, _ = parse_endpoint(endpoint, loopback_only=True)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
        conf.insert_json5("connect/endpoints", "[]")
    else:
        # An ephemeral loopback listener, so gossip can link peers directly and nothing
        # listens on the other interfaces (zenoh's default is tcp/[::]:0).
        loop = "[::1]" if ":" in host.strip("[]") else "127.0.0.1"
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/{loop}:0"]))
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return conf


def file_config(
    config_file: str | Path, endpoint: str | None = None, listen: bool = False
) -> zenoh.Config:
    """A zenoh JSON5 config file, optionally with the endpoint overridden."""
    path = Path(config_file)
    if not path.is_file():
        # A bare profile name resolves to the shipped file.
        shipped = CONFIG_DIR / f"{config_file}.json5"
        if shipped.is_file():
            path = shipped
        else:
            raise UserError(f"zenoh config {str(config_file)!r}: file not found")
    if "@CA@" in path.read_text(errors="replace"):
        raise UserError(
            f"zenoh config {str(path)!r} is the secure template: generate certificates and "
            "per-identity configs with `python -m bus.secure DIR`, then pass "
            "--zenoh-config DIR/<identity>.json5"
        )
    try:
        conf = zenoh.Config.from_file(str(path))
    except Exception as exc:  # zenoh raises ZError/ValueError with a multi-line text
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(f"zenoh config {str(path)!r} does not load: {first}") from None
    if endpoint is not None:
        parse_endpoint(endpoint)
        key = "listen/endpoints" if listen else "connect/endpoints"
        conf.insert_json5(key, json.dumps([endpoint]))
    # zenoh reads the TLS files only when a link comes up: check them now, in one line each
    check_tls_section(json.loads(conf.get_json("transport/link/tls")) or {},
                      f"zenoh config {str(path)!r}")
    return conf


def open_session(
    profile: str | SessionProfile = SessionProfile.LOCAL,
    endpoint: str | None = None,
    listen: bool = False,
    config_file: str | Path | None = None,
) -> zenoh.Session:
    """Open a zenoh session; see the module docstring. The caller closes it.

    ``endpoint`` defaults to :data:`DEFAULT_ENDPOINT` for ``local``; with a config file it
    overrides the file's listen (``listen=True``) or connect endpoints only when given.
    """
    profile = str(profile)
    if config_file is None and profile != SessionProfile.LOCAL:
        config_file = profile  # a shipped profile by name
    if config_file is None:
        endpoint = endpoint or DEFAULT_ENDPOINT
        conf = local_config(endpoint, listen)
    else:
        conf = file_config(config_file, endpoint, listen)
    # RUST_LOG, when set, turns on zenoh's own log (stdout): TLS handshakes refused,
    # access-control denials (docs/security.md, "Seeing refusals")
    zenoh.try_init_log_from_env()
    if listen and endpoint is not None:
        # zenoh's own error is a long multi-line text; check first for a one-line message.
        check_port_free(endpoint)
    try:
        return zenoh.open(conf)
    except Exception as exc:
        text = str(exc).strip()
        first = text.splitlines()[0] if text else type(exc).__name__
        if "bound" in text or "in use" in text.lower():
            raise UserError(f"endpoint {endpoint} is taken: {first}") from None
        raise UserError(f"cannot open the zenoh session: {first}") from None
