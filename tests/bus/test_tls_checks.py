"""The secure profile's files checked before a session opens (bus/tls.py), and the test PKI
that ``duallane run --secure DIR`` makes or reuses (bus/secure.py)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from bus.secure import generate, make_cert, rig_configs
from bus.tls import cert_dates, cert_problem, key_problem
from deploy.cli import main

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")

ENDPOINT = "tls/127.0.0.1:17999"  # never opened: every case fails before the session


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("pki")
    generate(out, ("plant", "lane_A"), endpoint=ENDPOINT)
    generate(out / "other", ("lane_A",), endpoint=ENDPOINT, ca_name="someone-else")
    return out


def _node_error(config: Path, capsys: pytest.CaptureFixture[str]) -> str:
    code = main(["node", "lane_A", "--scenario", "no_fault", "--zenoh-config", str(config)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err  # ExitCode.USAGE, one line
    return err


def _copy(pki: Path, tmp: Path) -> Path:
    work = tmp / "pki"
    shutil.copytree(pki, work)
    generate(work, ("plant", "lane_A"), endpoint=ENDPOINT, reuse=True)  # configs for work/
    return work


def test_expired_certificate(pki: Path, tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    work = _copy(pki, tmp_path)
    make_cert(work, "lane_A", days=-1)
    err = _node_error(work / "lane_A.json5", capsys)
    assert f"{work / 'lane_A.pem'}: expired on " in err and "lane_A.json5" in err


def test_missing_key_file(pki: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    work = _copy(pki, tmp_path)
    (work / "lane_A.key").unlink()
    err = _node_error(work / "lane_A.json5", capsys)
    assert f"private_key {work / 'lane_A.key'}: file not found" in err


def test_certificate_of_another_ca(pki: Path, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    work = _copy(pki, tmp_path)
    for ext in ("pem", "key"):
        shutil.copy(work / "other" / f"lane_A.{ext}", work / f"lane_A.{ext}")
    err = _node_error(work / "lane_A.json5", capsys)
    assert f"{work / 'lane_A.pem'}: not signed by the CA {work / 'ca.pem'}" in err


def test_key_of_another_certificate(pki: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    work = _copy(pki, tmp_path)
    shutil.copy(work / "plant.key", work / "lane_A.key")
    err = _node_error(work / "lane_A.json5", capsys)
    assert f"{work / 'lane_A.key'} is not the private key of {work / 'lane_A.pem'}" in err
    assert key_problem(work / "plant.pem", work / "plant.key") is None


def test_not_yet_valid_and_expiring_soon(pki: Path) -> None:
    cert = pki / "lane_A.pem"
    start, end = cert_dates(cert)
    assert 29 * 86400 < end - start <= 30 * 86400 + 1  # make_cert's 30 days
    assert cert_problem(cert, pki / "ca.pem") is None
    assert (cert_problem(cert, now=start - 3600) or "").startswith("not valid before ")
    assert (cert_problem(cert, now=end + 1) or "").startswith("expired on ")
    assert (cert_problem(cert, margin_s=31 * 86400) or "").startswith("expires on ")


def test_rig_pki_is_reused_while_valid_and_remade_where_not(tmp_path: Path) -> None:
    nodes = ("plant", "lane_A", "lane_B")
    configs = rig_configs(tmp_path, nodes, endpoint=ENDPOINT)
    assert set(configs) == {*nodes, "observer", "tool", "recorder"}
    assert '"tls/127.0.0.1:17999"' in configs["recorder"].read_text()  # it listens there
    ca = (tmp_path / "ca.pem").read_bytes()
    lane_b = (tmp_path / "lane_B.pem").read_bytes()
    made: list[str] = []
    generate(tmp_path, (*nodes, "observer", "tool"), endpoint="tls/127.0.0.1:18000",
             reuse=True, made=made)
    assert made == [] and (tmp_path / "ca.pem").read_bytes() == ca
    make_cert(tmp_path, "lane_A", days=-1)  # expired
    (tmp_path / "plant.key").unlink()  # missing
    generate(tmp_path, nodes, endpoint=ENDPOINT, reuse=True, made=made)
    assert made == ["plant", "lane_A"] and (tmp_path / "lane_B.pem").read_bytes() == lane_b
    generate(tmp_path, nodes, endpoint="tls/10.9.8.7:7447", reuse=True, made=made)
    assert made[2:] == list(nodes)  # a host the certificates do not name: new ones
    (tmp_path / "ca.key").unlink()  # no CA key: nothing can be signed, all made again
    generate(tmp_path, nodes, endpoint=ENDPOINT, reuse=True, made=made)
    assert made[5:] == ["ca", *nodes] and (tmp_path / "ca.pem").read_bytes() != ca
