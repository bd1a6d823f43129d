"""Session factory: the local profile, config files, and one-line errors."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from bus.errors import UserError
from bus.session import CONFIG_DIR, free_port, open_session, parse_endpoint


def test_endpoint_taken_is_a_clear_error() -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    first = open_session(endpoint=endpoint, listen=True)
    try:
        with pytest.raises(UserError, match="taken") as info:
            open_session(endpoint=endpoint, listen=True)
        assert "\n" not in str(info.value)
    finally:
        first.close()


def test_endpoint_taken_by_another_program() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(UserError, match="taken"):
            open_session(endpoint=f"tcp/127.0.0.1:{port}", listen=True)


@pytest.mark.parametrize(
    "endpoint",
    [
        "127.0.0.1:7447",
        "tcp/127.0.0.1",
        "tcp/127.0.0.1:http",
        "tcp/127.0.0.1:70000",
        "carrier-pigeon/127.0.0.1:1",
        "tcp/10.1.2.3:7447",
        "tcp/example.com:7447",
    ],
)
def test_local_profile_rejects_bad_or_remote_endpoints(endpoint: str) -> None:
    with pytest.raises(UserError, match="endpoint"):
        open_session(endpoint=endpoint)


def test_parse_endpoint() -> None:
    assert parse_endpoint("tcp/127.0.0.1:7447") == ("tcp", "127.0.0.1", 7447)
    assert parse_endpoint("tcp/[::1]:7447", loopback_only=True) == ("tcp", "[::1]", 7447)


def test_local_peers_talk_over_loopback() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = open_session(endpoint=endpoint, listen=True)
    peer = open_session(endpoint=endpoint)
    got: list[bytes] = []
    sub = peer.declare_subscriber("t/s", lambda s: got.append(s.payload.to_bytes()))
    try:
        end = time.monotonic() + 10.0
        while not got and time.monotonic() < end:
            hub.put("t/s", b"x")
            time.sleep(0.05)
        assert got and got[0] == b"x"
    finally:
        sub.undeclare()
        peer.close()
        hub.close()


def test_config_file_errors(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="not found"):
        open_session(config_file=tmp_path / "missing.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text('{ mode: "peer", warp_drive: true }')
    with pytest.raises(UserError, match="does not load") as info:
        open_session(config_file=bad)
    assert "\n" not in str(info.value)


def test_shipped_profiles_load(tmp_path: Path) -> None:
    # Each shipped file is valid zenoh config; a client of a router that is not running
    # fails with one line rather than hanging.
    import zenoh

    for name in ("local", "peers", "router-per-host"):
        zenoh.Config.from_file(str(CONFIG_DIR / f"{name}.json5"))
    port = free_port()
    with pytest.raises(UserError):
        open_session(profile="router-per-host", endpoint=f"tcp/127.0.0.1:{port}")
