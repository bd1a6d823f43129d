"""Session factory: the local profile, config files, and one-line errors."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from bus.errors import UserError
from bus.session import (
    CONFIG_DIR,
    check_port_free,
    free_port,
    open_session,
    parse_endpoint,
    reserve_port,
)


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


def _tcp_states(port: int) -> set[str]:
    """Kernel states (hex codes of /proc/net/tcp) of the IPv4 sockets bound to ``port``."""
    states = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        if int(local.rsplit(":", 1)[1], 16) == port:
            states.add(state)
    return states


TIME_WAIT = "06"


def _leave_time_wait() -> int:
    """A port on which nothing listens but a TIME_WAIT socket is left: the listening side
    closes its accepted connection first, so the TIME_WAIT lands on the listening port (as a
    rig's rendezvous peer leaves it when the nodes' links go at the end of a run)."""
    with socket.socket() as listener:
        # as zenoh's listener binds (tokio sets SO_REUSEADDR); its accepted sockets inherit it
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        port = listener.getsockname()[1]
        client = socket.create_connection(("127.0.0.1", port))
        conn, _ = listener.accept()
        conn.close()  # the active close: this side goes to TIME_WAIT
        time.sleep(0.05)
        client.close()
    end = time.monotonic() + 5.0
    while TIME_WAIT not in _tcp_states(port) and time.monotonic() < end:
        time.sleep(0.01)
    return port


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net/tcp")
def test_a_time_wait_leftover_is_not_a_taken_port() -> None:
    port = _leave_time_wait()
    assert _tcp_states(port) == {TIME_WAIT}
    with socket.socket() as plain, pytest.raises(OSError):  # what a bare bind() makes of it
        plain.bind(("127.0.0.1", port))
    endpoint = f"tcp/127.0.0.1:{port}"
    check_port_free(endpoint, loopback_only=True)  # the launcher's check, before spawning
    session = open_session(endpoint=endpoint, listen=True)  # and the session's
    session.close()


ESTABLISHED = "01"


def _wait_for_state(port: int, state: str, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while state not in _tcp_states(port):
        if time.monotonic() >= end:
            return False
        time.sleep(0.01)
    return True


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net/tcp")
def test_the_next_run_listens_where_the_last_rendezvous_peer_closed_first() -> None:
    """The run-after-run case with zenoh itself: the launcher's listening session closes
    before a node's, and the TIME_WAIT stays on the rig's port; the check and zenoh's own
    listener take the port all the same.

    Which end of the link TCP leaves in TIME_WAIT is a race, even with the hub closed
    first: zenoh's close message can make the node close its socket before the hub closes
    its own (about one time in three here), and then the TIME_WAIT is on the node's port.
    So the run is repeated on the same port until the TIME_WAIT is the rig's (each repeat
    listens beside the TIME_WAIT of the one before: what is tested, too)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = parse_endpoint(endpoint)[2]
    for _ in range(30):
        check_port_free(endpoint, loopback_only=True)
        hub = open_session(endpoint=endpoint, listen=True)
        node = open_session(endpoint=endpoint)
        try:
            # the link is up: the hub's accepted socket, on the rig's port
            assert _wait_for_state(port, ESTABLISHED, 10.0), _tcp_states(port)
        finally:
            hub.close()
            time.sleep(0.1)
            node.close()
        if _wait_for_state(port, TIME_WAIT, 1.0):
            break
    assert TIME_WAIT in _tcp_states(port)
    check_port_free(endpoint, loopback_only=True)
    open_session(endpoint=endpoint, listen=True).close()


def test_a_listener_with_so_reuseaddr_still_takes_its_port() -> None:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # no loophole for the probe
        s.bind(("127.0.0.1", 0))
        s.listen()
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        with pytest.raises(UserError, match="taken") as info:
            check_port_free(endpoint)
        assert "\n" not in str(info.value)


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


def test_port_zero_is_reserved_for_the_listener() -> None:
    """reserve_port: a real port for :0, which no other program can bind while it is held,
    and on which a zenoh listener still opens; a given port comes back as it is."""
    assert reserve_port("tcp/127.0.0.1:7447") == ("tcp/127.0.0.1:7447", None)
    endpoint, held = reserve_port("tcp/127.0.0.1:0")
    assert held is not None
    try:
        port = parse_endpoint(endpoint)[2]
        assert port != 0 and endpoint == f"tcp/127.0.0.1:{port}"
        with socket.socket() as other, pytest.raises(OSError):
            other.bind(("127.0.0.1", port))
        check_port_free(endpoint)  # not taken for the listener
        session = open_session(endpoint=endpoint, listen=True)
    finally:
        held.close()
    try:
        with socket.socket() as probe:
            probe.connect(("127.0.0.1", port))  # the listener holds it now
    finally:
        session.close()
