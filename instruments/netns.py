"""Hosts of the rig as Linux network namespaces: a multi-host layout on one machine, for the
instruments that measure a rig spread over hosts (``bench faults``, the namespace tests); the
rig itself only takes the per-node command prefixes and zenoh profile it gives
(:class:`deploy.rig.options.RunOptions` ``node_prefix``, ``zenoh_config``).

A :class:`Layout` names the hosts and the nodes each one runs; the default puts the plant
and the supervisor on one host and each lane and the virtual sensor on a host of its own.
:class:`NetnsRig` makes the layout (root only), lets commands run on its hosts, cuts and
restores their links, adds random loss, and always removes it again::

    from instruments.netns import Layout, NetnsRig, unavailable

    why = unavailable()                 # None, or why this machine cannot (not root, ...)
    with NetnsRig(Layout(name="dlt", extra=("tool",))) as rig:
        rig.address("plant")            # "10.201.0.1": the plant host's address
        rig.host_of("supervisor")       # "plant": the host a node runs on
        rig.command("lane_A", ["duallane", "node", "lane_A", ...])  # argv on lane_A's host
        proc = rig.popen("tool", ["sleep", "60"])  # subprocess.Popen on that host
        rig.run("lane_A", ["true"])     # subprocess.run on that host, output captured
        rig.cut("lane_A")               # nft drop-all on the host: its link carries nothing
        rig.cut("lane_A", how="down")   # or the link itself down (the bridge's end)
        rig.restore("lane_A")           # undo cut() and loss()
        rig.loss("lane_B", 5.0)         # each direction drops 5 % of packets at random
        with rig.entered("plant"):      # this thread (and what it starts) on the plant host
            ...
        rig.node_prefixes()             # node -> ("ip", "netns", "exec", ns): for the launcher
        rig.teardown()                  # what __exit__ does (safe to call twice)

Hosts (and nodes, which name their host) are the arguments of every method. What is made,
for a layout named ``N``:

- a namespace ``N-hub`` holding the bridge ``br0``, and one namespace ``N-<host>`` per host;
- per host a veth pair: ``eth0`` inside the host (address ``<subnet>.<i+1>/24``, and ``lo``
  up), its peer ``p<i>`` on the bridge; no address anywhere outside the namespaces, nothing
  in the machine's own namespace;
- faults live in the host's own nft table ``inet duallane`` (input and output chains), so a
  restore is deleting that table; ``how="down"`` sets the bridge's end of the veth down.
  A cut TCP connection is not reset: zenoh sees silence, as with a cable pulled.

Teardown always runs (``__exit__``, on errors and Ctrl-C too): every process still in the
layout's namespaces is killed (they were started there by the layout's user), then the
namespaces go, and with them the veths and the bridge. ``__enter__`` first removes every
layout whose owner process (``/run/duallane-netns/<name>.pid``) is gone
(:func:`sweep_stale`: a run killed before its teardown) and what is left under its own
name; a layout whose owner is alive is refused with a :class:`UserError`, so two users
pick two names (the tests and ``duallane bench faults`` put their process id in it). Nft
is needed for cut and loss: :func:`ensure_nft` installs the Debian package ``nftables``
when it is missing and this process is root. The pytest fixture ``netns_rig``
(``tests/deploy/conftest.py``) gives a test the default layout plus a ``tool`` host, or
skips it with the reason.
"""

from __future__ import annotations

import contextlib
import ctypes
import ipaddress
import os
import re
import shutil
import signal
import subprocess
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from bus.errors import UserError

DEFAULT_HOSTS: Final = (("plant", ("plant", "supervisor")), ("lane_A", ("lane_A",)),
                        ("lane_B", ("lane_B",)), ("virtual", ("virtual_sensor",)))
"""Host -> the nodes it runs: the plant and supervisor together, the rest alone."""
HUB: Final = "hub"
OWNERS: Final = Path("/run/duallane-netns")
NFT_TABLE: Final = "duallane"
CLONE_NEWNET: Final = 0x40000000


@dataclass(frozen=True, slots=True)
class Layout:
    """Which hosts there are and which nodes run on each.

    ``name`` prefixes every namespace (``<name>-<host>``): at most 8 characters of
    ``[a-z0-9]``, one per concurrent user. ``extra`` adds hosts with no node (a tool's,
    a second recorder's). ``subnet`` is a /24 of which host i gets address i+1.
    """

    name: str = "dl"
    hosts: tuple[tuple[str, tuple[str, ...]], ...] = DEFAULT_HOSTS
    extra: tuple[str, ...] = ()
    subnet: str = "10.201.0.0/24"

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[a-z0-9]{1,8}", self.name):
            raise UserError(f"netns layout name {self.name!r}: expected 1-8 characters a-z0-9")
        names = self.host_names
        if len(set(names)) != len(names) or HUB in names:
            raise UserError(f"netns layout {self.name}: host names must differ and not be "
                            f"{HUB!r}, got {', '.join(names)}")
        net = ipaddress.ip_network(self.subnet)
        if net.prefixlen != 24 or net.version != 4:
            raise UserError(f"netns layout {self.name}: subnet {self.subnet}: expected an "
                            "IPv4 /24")

    @property
    def host_names(self) -> tuple[str, ...]:
        return tuple(h for h, _ in self.hosts) + self.extra

    def netns(self, host: str) -> str:
        """The namespace of a host (or of the hub)."""
        return f"{self.name}-{host}"

    def address(self, host: str) -> str:
        net = ipaddress.ip_network(self.subnet)
        return str(net.network_address + 1 + self.host_names.index(host))


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise UserError(f"ip {' '.join(args)}: {proc.stderr.strip() or proc.returncode}")
    return proc


def unavailable() -> str | None:
    """Why network namespaces cannot be used here (not root, no ``ip``, no namespaces), or
    None when they can; a one-line reason for a skipped test."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    probe = f"dlprobe{os.getpid()}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"cannot make a network namespace: {made.stderr.strip()}"
    try:
        veth = _ip("-n", probe, "link", "add", "a0", "type", "veth", "peer", "name", "b0",
                   check=False)
        if veth.returncode != 0:
            return f"cannot make a veth link: {veth.stderr.strip()}"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


def ensure_nft() -> str:
    """The ``nft`` binary, installed from Debian (``apt-get install -y nftables``) when it is
    missing and this process is root; a UserError says why when it cannot be had."""
    found = shutil.which("nft")
    if found:
        return found
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        raise UserError("nft is not installed (Debian package nftables; needs root and apt-get)")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    for cmd in (["apt-get", "install", "-y", "-q", "nftables"],
                ["apt-get", "update", "-q"], ["apt-get", "install", "-y", "-q", "nftables"]):
        subprocess.run(cmd, capture_output=True, env=env, timeout=600)
        found = shutil.which("nft")
        if found:
            return found
    raise UserError("nft: apt-get install nftables failed (no Debian mirror reachable?)")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _layout_netns(name: str) -> list[str]:
    listed = _ip("netns", "list", check=False).stdout.splitlines()
    return [line.split()[0] for line in listed if line.startswith(f"{name}-")]


def _remove_netns(ns: str) -> None:
    """Kill what runs in a namespace, then remove it (its devices go with it)."""
    for pid in _ip("netns", "pids", ns, check=False).stdout.split():
        with contextlib.suppress(ProcessLookupError, ValueError):
            os.kill(int(pid), signal.SIGKILL)
    _ip("netns", "del", ns, check=False)


def sweep_stale() -> list[str]:
    """Remove the layouts whose owner process is gone (killed before its teardown ran);
    returns their names."""
    swept = []
    for path in sorted(OWNERS.glob("*.pid")) if OWNERS.is_dir() else ():
        try:
            pid = int(path.read_text())
        except (OSError, ValueError):
            pid = 0
        if pid and _pid_alive(pid):
            continue
        for ns in _layout_netns(path.stem):
            _remove_netns(ns)
        path.unlink(missing_ok=True)
        swept.append(path.stem)
    return swept


@dataclass
class NetnsRig:
    """A made :class:`Layout` (a context manager); see the module docstring."""

    layout: Layout = field(default_factory=Layout)
    _made: list[str] = field(default_factory=list)

    # -- names ------------------------------------------------------------------------------
    def host_of(self, node_or_host: str) -> str:
        """The host a node runs on (a host's name is its own host)."""
        if node_or_host in self.layout.host_names:
            return node_or_host
        for host, nodes in self.layout.hosts:
            if node_or_host in nodes:
                return host
        raise UserError(f"netns layout {self.layout.name}: no host or node {node_or_host!r}; "
                        f"hosts {', '.join(self.layout.host_names)}")

    def netns(self, node_or_host: str) -> str:
        return self.layout.netns(self.host_of(node_or_host))

    def address(self, node_or_host: str) -> str:
        return self.layout.address(self.host_of(node_or_host))

    def node_prefixes(self) -> dict[str, tuple[str, ...]]:
        """Node -> the command that runs a program on its host (for the launcher)."""
        return {n: ("ip", "netns", "exec", self.layout.netns(h))
                for h, nodes in self.layout.hosts for n in nodes}

    # -- running things on a host -----------------------------------------------------------
    def command(self, node_or_host: str, argv: Sequence[str]) -> list[str]:
        """``argv`` to run on a host (``ip netns exec``: the pid is the program's own)."""
        return ["ip", "netns", "exec", self.netns(node_or_host), *argv]

    def popen(self, node_or_host: str, argv: Sequence[str], **kw: Any) -> subprocess.Popen:
        return subprocess.Popen(self.command(node_or_host, argv), **kw)

    def run(self, node_or_host: str, argv: Sequence[str], *, check: bool = False,
            timeout: float | None = 30.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run(self.command(node_or_host, argv), capture_output=True, text=True,
                              check=check, timeout=timeout)

    @contextlib.contextmanager
    def entered(self, node_or_host: str) -> Iterator[None]:
        """This thread in a host's namespace for the block (then back). Threads and
        processes it starts meanwhile stay there: enter before opening zenoh sessions."""
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        back = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
        target = os.open(f"/run/netns/{self.netns(node_or_host)}", os.O_RDONLY)
        try:
            if libc.setns(target, CLONE_NEWNET) != 0:
                raise UserError(f"setns {self.netns(node_or_host)}: "
                                f"{os.strerror(ctypes.get_errno())}")
            try:
                yield
            finally:
                libc.setns(back, CLONE_NEWNET)
        finally:
            os.close(target)
            os.close(back)

    # -- faults -----------------------------------------------------------------------------
    def _nft(self, node_or_host: str, rules: str) -> None:
        nft = ensure_nft()
        proc = subprocess.run(self.command(node_or_host, [nft, "-f", "-"]), input=rules,
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise UserError(f"nft on {self.netns(node_or_host)}: {proc.stderr.strip()}")

    def _filter(self, node_or_host: str, verdict: str) -> None:
        """One rule per direction in the host's own table: ``<match> <verdict>`` on every
        packet that does not stay on loopback."""
        chains = "".join(f"  chain {hook} {{\n    type filter hook {hook} priority 0; "
                         f"policy accept;\n    {dev} != \"lo\" {verdict}\n  }}\n"
                         for hook, dev in (("input", "iifname"), ("output", "oifname")))
        self._nft(node_or_host, f"table inet {NFT_TABLE}\ndelete table inet {NFT_TABLE}\n"
                                f"table inet {NFT_TABLE} {{\n{chains}}}\n")

    def cut(self, node_or_host: str, how: str = "drop") -> None:
        """Cut a host off: ``drop`` (nft drops everything in and out but loopback) or
        ``down`` (the bridge's end of its veth down)."""
        if how == "drop":
            self._filter(node_or_host, "drop")
        elif how == "down":
            _ip("-n", self.layout.netns(HUB), "link", "set", self._port(node_or_host), "down")
        else:
            raise UserError(f"cut: how {how!r}: expected drop or down")

    def loss(self, node_or_host: str, percent: float) -> None:
        """Random loss on a host's link: each packet in or out is dropped with ``percent``
        (0-100, whole percent) probability (nft ``numgen random mod 100``)."""
        if not 0.0 <= percent <= 100.0:
            raise UserError(f"loss: expected 0..100 %, got {percent}")
        self._filter(node_or_host, f"numgen random mod 100 < {round(percent)} drop")

    def restore(self, node_or_host: str) -> None:
        """Undo :meth:`cut` (both kinds) and :meth:`loss` on a host."""
        _ip("-n", self.layout.netns(HUB), "link", "set", self._port(node_or_host), "up")
        if shutil.which("nft") is not None:
            subprocess.run(self.command(node_or_host, ["nft", "delete", "table", "inet",
                                                       NFT_TABLE]), capture_output=True)

    def _port(self, node_or_host: str) -> str:
        return f"p{self.layout.host_names.index(self.host_of(node_or_host))}"

    # -- making and removing ----------------------------------------------------------------
    def __enter__(self) -> NetnsRig:
        why = unavailable()
        if why:
            raise UserError(f"netns layout {self.layout.name}: {why}")
        sweep_stale()
        self._claim()
        self.remove_leftovers()
        try:
            self._make()
        except BaseException:
            self.teardown()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.teardown()

    def _owner_file(self) -> Path:
        return OWNERS / f"{self.layout.name}.pid"

    def _claim(self) -> None:
        OWNERS.mkdir(parents=True, exist_ok=True)
        path = self._owner_file()
        with contextlib.suppress(OSError, ValueError):
            pid = int(path.read_text())
            if pid != os.getpid() and _pid_alive(pid):
                raise UserError(f"netns layout {self.layout.name} is in use by process {pid}; "
                                "pick another layout name")
        path.write_text(f"{os.getpid()}\n")

    def _all_netns(self) -> list[str]:
        return _layout_netns(self.layout.name)

    def remove_leftovers(self) -> None:
        """Remove every namespace of this layout's name (a killed earlier run's)."""
        for ns in self._all_netns():
            _remove_netns(ns)

    def _make(self) -> None:
        hub = self.layout.netns(HUB)
        self._add(hub)
        _ip("-n", hub, "link", "add", "br0", "type", "bridge")
        _ip("-n", hub, "link", "set", "br0", "up")
        for i, host in enumerate(self.layout.host_names):
            ns = self.layout.netns(host)
            self._add(ns)
            # made in the hub (nothing in the machine's own namespace), then moved
            _ip("-n", hub, "link", "add", f"p{i}", "type", "veth", "peer", "name", f"h{i}")
            _ip("-n", hub, "link", "set", f"h{i}", "netns", ns)
            _ip("-n", hub, "link", "set", f"p{i}", "master", "br0", "up")
            _ip("-n", ns, "link", "set", f"h{i}", "name", "eth0")
            _ip("-n", ns, "addr", "add", f"{self.layout.address(host)}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")

    def _add(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self._made.append(ns)

    def teardown(self) -> None:
        """Kill what runs in the layout's namespaces, remove them (safe to call twice)."""
        for ns in [*reversed(self._made), *self._all_netns()]:
            _remove_netns(ns)
        self._made.clear()
        with contextlib.suppress(OSError):
            path = self._owner_file()
            if path.read_text().strip() == str(os.getpid()):
                path.unlink()

