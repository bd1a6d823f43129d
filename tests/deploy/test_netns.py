"""The namespace layout: hosts reach each other only over their links; cut, loss, restore
and teardown do what they say."""

from __future__ import annotations

import subprocess
import sys

import pytest

from bus.errors import UserError
from instruments.netns import OWNERS, Layout, NetnsRig, sweep_stale

ACCEPT = ("import socket\ns = socket.socket()\n"
          "s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)\n"
          "s.bind(('0.0.0.0', 5000)); s.listen(); print('up', flush=True)\n"
          "while True:\n    s.accept()[0].close()\n")


def connects(rig: NetnsRig, frm: str, to: str, host: str | None = None) -> bool:
    target = host or rig.address(to)
    probe = f"import socket; socket.create_connection(({target!r}, 5000), timeout=0.5)"
    return rig.run(frm, [sys.executable, "-c", probe]).returncode == 0


def test_layout_links_cut_loss_and_teardown(netns_rig: NetnsRig) -> None:
    rig = netns_rig
    assert rig.host_of("supervisor") == "plant" and rig.address("supervisor") == "10.201.0.1"
    assert rig.node_prefixes()["lane_B"] == ("ip", "netns", "exec", rig.netns("lane_B"))
    server = rig.popen("lane_A", [sys.executable, "-c", ACCEPT], stdout=subprocess.PIPE,
                       text=True)
    assert server.stdout is not None and server.stdout.readline().strip() == "up"
    assert connects(rig, "tool", "lane_A")
    assert not connects(rig, "lane_B", "", host="127.0.0.1")  # each host its own loopback
    rig.cut("lane_A")
    assert not connects(rig, "tool", "lane_A")
    assert connects(rig, "lane_A", "", host="127.0.0.1")  # a cut leaves loopback alone
    rig.restore("lane_A")
    assert connects(rig, "tool", "lane_A")
    rig.cut("lane_A", how="down")
    assert not connects(rig, "tool", "lane_A")
    rig.restore("lane_A")
    assert connects(rig, "tool", "lane_A")
    rig.loss("lane_A", 60)  # a connection needs 3 packets through: most attempts fail
    tries = [connects(rig, "tool", "lane_A") for _ in range(12)]
    assert False in tries and "numgen random mod 100 < 60" in rig.run(
        "lane_A", ["nft", "list", "ruleset"]).stdout
    rig.restore("lane_A")
    assert connects(rig, "tool", "lane_A")
    rig.teardown()
    assert server.wait(timeout=10) == -9  # teardown kills what runs in the layout
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert rig.layout.name + "-" not in listed


def test_leftovers_of_a_killed_run_are_removed(netns_rig: NetnsRig) -> None:
    name = netns_rig.layout.name
    stale = f"{name}x"
    subprocess.run(["ip", "netns", "add", f"{stale}-plant"], check=True)
    (OWNERS / f"{stale}.pid").write_text("999999999\n")  # an owner that cannot be alive
    assert stale in sweep_stale()
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert f"{stale}-plant" not in listed
    busy = OWNERS / f"{stale}.pid"
    busy.write_text("1\n")  # a live owner (init): its layout is not touched
    try:
        with pytest.raises(UserError, match="in use by process 1"), NetnsRig(Layout(name=stale)):
            pass
        assert stale not in sweep_stale()
    finally:
        busy.unlink()


def test_without_root_it_says_why_and_layouts_check_their_names(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import instruments.netns as netns

    monkeypatch.setattr(netns.os, "geteuid", lambda: 1000)
    assert netns.unavailable() == "network namespaces need root"
    monkeypatch.setattr(netns.shutil, "which", lambda name: None)
    with pytest.raises(UserError, match="nft is not installed"):
        netns.ensure_nft()
    for bad in ("", "Rig", "a-b", "toolongname"):
        with pytest.raises(UserError, match="layout name"):
            Layout(name=bad)
    with pytest.raises(UserError, match="must differ"):
        Layout(extra=("plant",))
    assert Layout(extra=("tool",)).address("tool") == "10.201.0.5"
