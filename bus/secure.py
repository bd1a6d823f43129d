"""The transport's secure profile: test certificates and per-identity zenoh configs (the
checks of a site's own certificates are :mod:`bus.tls`'s).

``python -m bus.secure DIR [--endpoint tls/127.0.0.1:7447] [--prefix P]`` writes
into DIR: a test CA (``ca.pem``, ``ca.key``), one key and certificate per identity
(``<identity>.pem``, ``<identity>.key``; the common name is the identity, with
``localhost``/``127.0.0.1`` as subject alternative names and both server and client use),
and ``<identity>.json5``, rendered from ``deploy/zenoh/secure.json5``. The plant's config
listens on the endpoint; every other identity connects to it. Then, e.g.::

    duallane node plant --scenario no_fault --zenoh-config DIR/plant.json5
    duallane node lane_A --scenario no_fault --zenoh-config DIR/lane_A.json5

The certificates are for tests and lab use (short-lived, keys unencrypted); a site's own PKI
replaces them by pointing the same template at its files. Needs the ``openssl`` binary.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from bus.errors import UserError
from bus.keys import DEFAULT_PREFIX
from bus.resources import package_file
from bus.tls import cert_problem, key_problem

TEMPLATE = package_file("deploy", "zenoh", "secure.json5")
IDENTITIES = ("plant", "lane_A", "lane_B", "virtual_sensor", "supervisor", "tool", "observer")
"""Certificate common names the access-control rules of the template know."""
DEFAULT_ENDPOINT = "tls/127.0.0.1:7447"
DEFAULT_HOSTS = ("localhost", "127.0.0.1")
"""Subject alternative names of every certificate (the endpoint's host is added)."""
REUSE_MARGIN_S = 3600.0
"""A certificate that expires within this is made again rather than reused."""


def _new_key(keyout: str) -> list[str]:
    """``openssl req`` arguments of a new unencrypted EC P-256 key written to ``keyout``."""
    return ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
            "-keyout", keyout]


def _openssl(args: Sequence[str], cwd: Path, openssl: str) -> None:
    proc = subprocess.run([openssl, *args], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise UserError(f"openssl {args[0]} failed: {last}")


def find_openssl() -> str:
    """Path of the ``openssl`` binary, or a UserError saying it is needed."""
    path = shutil.which("openssl")
    if path is None:
        raise UserError("the secure profile's test certificates need the openssl binary")
    return path


def make_ca(out: Path, name: str = "duallane-test-ca", days: int = 30) -> None:
    """A self-signed EC P-256 CA: ``out/ca.pem`` and ``out/ca.key``."""
    out.mkdir(parents=True, exist_ok=True)
    _openssl(
        [
            "req",
            "-x509",
            *_new_key("ca.key"),
            "-out",
            "ca.pem",
            "-days",
            str(days),
            "-subj",
            f"/CN={name}",
            "-addext",
            "basicConstraints=critical,CA:TRUE",
            "-addext",
            "keyUsage=critical,keyCertSign,cRLSign",
        ],
        out,
        find_openssl(),
    )


def make_cert(
    out: Path, identity: str, hosts: Sequence[str] = DEFAULT_HOSTS, days: int = 30
) -> None:
    """Key and certificate for ``identity`` (its common name), signed by ``out/ca.pem``.

    ``days`` < 0 makes one that has already expired (for tests of the checks)."""
    openssl = find_openssl()
    sans = ",".join(_sans(hosts))
    ext = out / f"{identity}.ext"
    ext.write_text(
        "basicConstraints=CA:FALSE\n"
        "keyUsage=critical,digitalSignature,keyEncipherment\n"
        "extendedKeyUsage=serverAuth,clientAuth\n"
        f"subjectAltName={sans}\n"
    )
    _openssl(
        [
            "req",
            *_new_key(f"{identity}.key"),
            "-out",
            f"{identity}.csr",
            "-subj",
            f"/CN={identity}",
        ],
        out,
        openssl,
    )
    _openssl(
        [
            "x509",
            "-req",
            "-in",
            f"{identity}.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            f"{identity}.pem",
            "-days",
            str(days),
            "-extfile",
            ext.name,
        ],
        out,
        openssl,
    )
    (out / f"{identity}.csr").unlink()
    ext.unlink()


def render_config(
    out: Path,
    identity: str,
    *,
    listen: Sequence[str],
    connect: Sequence[str],
    prefix: str = DEFAULT_PREFIX,
    template: Path = TEMPLATE,
    name: str | None = None,
) -> Path:
    """``out/<name>.json5`` (``name`` defaults to ``identity``) from the template, for the
    certificate files of ``identity`` in ``out``."""
    text = template.read_text()
    fields = {
        "@CA@": str((out / "ca.pem").resolve()),
        "@CERT@": str((out / f"{identity}.pem").resolve()),
        "@KEY@": str((out / f"{identity}.key").resolve()),
        "@LISTEN@": json.dumps(list(listen)),
        "@CONNECT@": json.dumps(list(connect)),
        "@PREFIX@": prefix,
    }
    for field_name, value in fields.items():
        text = text.replace(field_name, value)
    path = out / f"{name or identity}.json5"
    path.write_text(text)
    return path


def _sans(hosts: Sequence[str]) -> list[str]:
    return [f"IP:{h}" if h.replace(".", "").isdigit() or ":" in h else f"DNS:{h}" for h in hosts]


def cert_sans(cert: Path) -> set[str]:
    """The subject alternative names of a certificate, as ``IP:x``/``DNS:x``."""
    proc = subprocess.run([find_openssl(), "x509", "-in", str(cert), "-noout", "-ext",
                           "subjectAltName"], capture_output=True, text=True, check=False)
    names = proc.stdout.splitlines()[1:] if proc.returncode == 0 else []
    return {n.strip().replace("IP Address:", "IP:") for line in names for n in line.split(",")}


def reusable(out: Path, identity: str, hosts: Sequence[str], margin_s: float) -> bool:
    """Whether ``out/<identity>.pem`` and its key can stay: present, valid for ``margin_s``
    more, signed by ``out/ca.pem`` (or, for ``ca``, self-signed), a pair, and naming
    ``hosts``."""
    cert, key = out / f"{identity}.pem", out / f"{identity}.key"
    if not (cert.is_file() and key.is_file()):
        return False
    try:
        if cert_problem(cert, out / "ca.pem", margin_s=margin_s) or key_problem(cert, key):
            return False
    except UserError:  # not a certificate at all
        return False
    return identity == "ca" or set(_sans(hosts)) <= cert_sans(cert)


def generate(
    out: str | Path,
    identities: Sequence[str] = IDENTITIES,
    *,
    endpoint: str = DEFAULT_ENDPOINT,
    rendezvous: str = "plant",
    prefix: str = DEFAULT_PREFIX,
    ca_name: str = "duallane-test-ca",
    hosts: Sequence[str] = DEFAULT_HOSTS,
    listen: Mapping[str, Sequence[str]] | None = None,
    reuse: bool = False,
    made: list[str] | None = None,
) -> dict[str, Path]:
    """CA, certificates and configs for ``identities`` in ``out``; returns identity -> config.

    ``rendezvous`` listens on ``endpoint``; the others connect to it and listen on an
    ephemeral port of the endpoint's host (for direct peer links), or on ``listen[identity]``
    when given (e.g. its own host's address, each node on a host of its own). Every
    certificate names ``hosts`` and the endpoint's host. With ``reuse``, a CA and
    certificates already in ``out`` that are valid for another hour (signed by that CA, key
    pairs, naming the hosts) are kept and only what is missing or not valid is made again
    (a new CA makes every certificate again); ``made`` collects what was made. The configs
    are always written anew.
    """
    out = Path(out)
    if not endpoint.startswith("tls/"):
        raise UserError(f"endpoint {endpoint!r}: the secure profile uses tls/<host>:<port>")
    host = endpoint[len("tls/") :].rpartition(":")[0]
    names = list(dict.fromkeys([*hosts, host.strip("[]")]))
    made = [] if made is None else made
    if not (reuse and reusable(out, "ca", names, REUSE_MARGIN_S) and (out / "ca.key").is_file()):
        make_ca(out, ca_name)
        made.append("ca")
    configs = {}
    for identity in identities:
        if "ca" in made or not (reuse and reusable(out, identity, names, REUSE_MARGIN_S)):
            make_cert(out, identity, names)
            made.append(identity)
        if identity == rendezvous:
            own_listen, connect = [endpoint], []
        else:
            own_listen, connect = [f"tls/{host}:0"], [endpoint]
        if identity != rendezvous and listen is not None and identity in listen:
            own_listen = list(listen[identity])
        configs[identity] = render_config(
            out, identity, listen=own_listen, connect=connect, prefix=prefix
        )
    return configs


RECORDER_CONFIG = "recorder"
"""The launcher's recorder: the ``observer`` identity, listening on the rig's endpoint."""


def rig_configs(out: str | Path, nodes: Sequence[str], *, endpoint: str,
                prefix: str = DEFAULT_PREFIX) -> dict[str, Path]:
    """The PKI of ``duallane run --secure DIR`` on one machine, made or reused in ``out``.

    A config per node (connecting to ``endpoint``), ``observer.json5`` and ``tool.json5`` for
    tools beside the rig, and ``recorder.json5``: the observer's certificate, listening on
    ``endpoint`` (the launcher is the rendezvous peer, as in the local profile).
    """
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--secure {out}: cannot create the folder ({exc.strerror})") from None
    configs = generate(out, (*nodes, "observer", "tool"), endpoint=endpoint,
                       rendezvous=RECORDER_CONFIG, prefix=prefix, reuse=True)
    configs[RECORDER_CONFIG] = render_config(out, "observer", listen=[endpoint], connect=[],
                                             prefix=prefix, name=RECORDER_CONFIG)
    return configs


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bus.secure", description=__doc__.splitlines()[0]
    )
    parser.add_argument("dir", help="output directory")
    parser.add_argument("--endpoint", default=DEFAULT_ENDPOINT)
    parser.add_argument("--prefix", default=DEFAULT_PREFIX)
    parser.add_argument("--rendezvous", default="plant", help="identity that listens")
    parser.add_argument("--identities", default=",".join(IDENTITIES))
    parser.add_argument("--hosts", default=",".join(DEFAULT_HOSTS),
                        help="names and addresses every certificate is valid for "
                             "(comma-separated; the endpoint's host is added)")
    parser.add_argument("--reuse", action="store_true",
                        help="keep the CA and certificates in DIR that are still valid")
    args = parser.parse_args(argv)
    try:
        configs = generate(
            args.dir,
            [i for i in args.identities.split(",") if i],
            endpoint=args.endpoint,
            rendezvous=args.rendezvous,
            prefix=args.prefix,
            hosts=[h for h in args.hosts.split(",") if h],
            reuse=args.reuse,
        )
    except UserError as exc:
        print(f"certs: error: {exc}", file=sys.stderr)
        return 2
    for identity, path in configs.items():
        print(f"{identity}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
