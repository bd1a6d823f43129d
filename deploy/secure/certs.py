"""Test certificates and per-identity zenoh configs for the secure profile.

``python -m deploy.secure.certs DIR [--endpoint tls/127.0.0.1:7447] [--prefix P]`` writes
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
from collections.abc import Sequence
from pathlib import Path

from bus.errors import UserError
from bus.keys import DEFAULT_PREFIX
from bus.resources import package_file

TEMPLATE = package_file("deploy", "zenoh", "secure.json5")
IDENTITIES = ("plant", "lane_A", "lane_B", "virtual_sensor", "supervisor", "tool", "observer")
"""Certificate common names the access-control rules of the template know."""
DEFAULT_ENDPOINT = "tls/127.0.0.1:7447"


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
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
            "-keyout",
            "ca.key",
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
    out: Path, identity: str, hosts: Sequence[str] = ("localhost", "127.0.0.1"), days: int = 30
) -> None:
    """Key and certificate for ``identity`` (its common name), signed by ``out/ca.pem``."""
    openssl = find_openssl()
    sans = ",".join(
        f"IP:{h}" if h.replace(".", "").isdigit() or ":" in h else f"DNS:{h}" for h in hosts
    )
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
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
            "-keyout",
            f"{identity}.key",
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
) -> Path:
    """``out/<identity>.json5`` from the template, for the certificate files in ``out``."""
    text = template.read_text()
    fields = {
        "@CA@": str((out / "ca.pem").resolve()),
        "@CERT@": str((out / f"{identity}.pem").resolve()),
        "@KEY@": str((out / f"{identity}.key").resolve()),
        "@LISTEN@": json.dumps(list(listen)),
        "@CONNECT@": json.dumps(list(connect)),
        "@PREFIX@": prefix,
    }
    for name, value in fields.items():
        text = text.replace(name, value)
    path = out / f"{identity}.json5"
    path.write_text(text)
    return path


def generate(
    out: str | Path,
    identities: Sequence[str] = IDENTITIES,
    *,
    endpoint: str = DEFAULT_ENDPOINT,
    rendezvous: str = "plant",
    prefix: str = DEFAULT_PREFIX,
    ca_name: str = "duallane-test-ca",
) -> dict[str, Path]:
    """CA, certificates and configs for ``identities`` in ``out``; returns identity -> config.

    ``rendezvous`` listens on ``endpoint``; the others connect to it and listen on an
    ephemeral port of the endpoint's host (for direct peer links).
    """
    out = Path(out)
    if not endpoint.startswith("tls/"):
        raise UserError(f"endpoint {endpoint!r}: the secure profile uses tls/<host>:<port>")
    host = endpoint[len("tls/") :].rpartition(":")[0]
    make_ca(out, ca_name)
    configs = {}
    for identity in identities:
        make_cert(out, identity)
        if identity == rendezvous:
            listen, connect = [endpoint], []
        else:
            listen, connect = [f"tls/{host}:0"], [endpoint]
        configs[identity] = render_config(
            out, identity, listen=listen, connect=connect, prefix=prefix
        )
    return configs


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m deploy.secure.certs", description=__doc__.splitlines()[0]
    )
    parser.add_argument("dir", help="output directory")
    parser.add_argument("--endpoint", default=DEFAULT_ENDPOINT)
    parser.add_argument("--prefix", default=DEFAULT_PREFIX)
    parser.add_argument("--rendezvous", default="plant", help="identity that listens")
    parser.add_argument("--identities", default=",".join(IDENTITIES))
    args = parser.parse_args(argv)
    try:
        configs = generate(
            args.dir,
            [i for i in args.identities.split(",") if i],
            endpoint=args.endpoint,
            rendezvous=args.rendezvous,
            prefix=args.prefix,
        )
    except UserError as exc:
        print(f"certs: error: {exc}", file=sys.stderr)
        return 2
    for identity, path in configs.items():
        print(f"{identity}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
