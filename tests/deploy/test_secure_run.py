"""``duallane run --secure DIR``: the full rig under the secure profile on one machine, in
lockstep (the inprocess events) and realtime (tools with their own identities)."""

from __future__ import annotations

import json
import shutil
import signal
from pathlib import Path

import pytest
from test_distributed import _duallane, _events, _reap, _run, _scenario, _start_realtime

from bus.session import free_port
from bus.signals import NODES

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


def test_lockstep_under_the_secure_profile_gives_the_inprocess_events(tmp_path: Path) -> None:
    scenario = _scenario(tmp_path)
    pki = tmp_path / "pki"
    res = _run(scenario, tmp_path / "secure", "lockstep", "--secure", str(pki))
    assert res.returncode == 0, res.stdout + res.stderr
    ref = _run(scenario, tmp_path / "inprocess", "inprocess")
    assert ref.returncode == 0, ref.stderr
    assert _events(tmp_path / "secure") == _events(tmp_path / "inprocess")
    dist = json.loads((tmp_path / "secure" / "summary.json").read_text())["distributed"]
    assert dist["secure"] == str(pki) and dist["endpoint"].startswith("tls/")
    assert dist["node_rejects"] == dict.fromkeys(NODES, 0)
    for name in NODES:  # each node under its own identity
        log = (tmp_path / "secure" / "nodes" / f"{name}.json").read_text()
        assert json.loads(log)["frames_stepped"] > 0
        assert f'"{pki.resolve() / name}.pem"' in (pki / f"{name}.json5").read_text()


def test_tools_take_their_identity_from_zenoh_config(tmp_path: Path) -> None:
    prefix = f"test/s{free_port()}"
    pki = tmp_path / "pki"
    proc, _, _ = _start_realtime(tmp_path, 60.0, prefix, f"tls/127.0.0.1:{free_port()}",
                                 "--secure", str(pki))
    as_tool = ["--zenoh-config", str(pki / "tool.json5"), "--prefix", prefix]
    as_observer = ["--zenoh-config", str(pki / "observer.json5"), "--prefix", prefix]
    try:
        load = _duallane("inject", "load", "--frac", "0.8", "--timeout-s", "60", *as_tool,
                         timeout=120)
        assert load.returncode == 0 and "load_change" in load.stdout, load.stderr
        mon = _duallane("monitor", "--once", *as_observer, timeout=120)
        assert mon.returncode == 0 and "frame " in mon.stdout, mon.stderr
        # an observer may not inject: the plant never sees the request, nothing answers
        denied = _duallane("inject", "load", "--frac", "0.5", "--timeout-s", "3", *as_observer,
                           timeout=120)
        assert denied.returncode == 3 and "no answer" in denied.stderr, denied.stderr
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    finally:
        _reap(proc)
    assert proc.returncode == 130, output
