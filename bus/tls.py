"""The files of a TLS config, checked before a zenoh session opens.

zenoh reads the certificate and key files only when a link is set up: an expired
certificate, a key that is not there or a certificate another CA signed then shows up as a
link that never comes up, and a node that waits for its peers until it gives up. These
checks run first and turn each into one line that names the file and the reason
(:class:`bus.errors.UserError`, exit code 2):

- every file the config names exists and is readable;
- each certificate parses, is valid now (``notBefore`` passed, ``notAfter`` not) and is
  signed by the config's ``root_ca_certificate``;
- each private key parses and belongs to the certificate it is configured with.

Dates and signatures are checked with the ``openssl`` binary (``openssl x509``,
``openssl verify``), key pairs with Python's :mod:`ssl`. Without ``openssl`` on the PATH only
the files' presence and the key pairs are checked.
"""

from __future__ import annotations

import shutil
import ssl
import subprocess
import time
from collections.abc import Mapping
from email.utils import parsedate_to_datetime
from pathlib import Path
from typing import Any

from bus.errors import UserError

CA_FIELD = "root_ca_certificate"
PAIRS = (("listen_certificate", "listen_private_key"),
         ("connect_certificate", "connect_private_key"))
"""The (certificate, private key) fields of zenoh's ``transport/link/tls`` section."""


def _openssl(*args: str) -> subprocess.CompletedProcess[str] | None:
    exe = shutil.which("openssl")
    if exe is None:
        return None
    return subprocess.run([exe, *args], capture_output=True, text=True, check=False)


def _readable(path: Path, what: str) -> None:
    if not path.is_file():
        raise UserError(f"{what} {path}: file not found")
    try:
        with path.open("rb") as fh:
            fh.read(1)
    except OSError as exc:
        raise UserError(f"{what} {path}: cannot read it ({exc.strerror})") from None


def cert_dates(cert: Path) -> tuple[float, float]:
    """``notBefore`` and ``notAfter`` of a PEM certificate [s since the epoch]."""
    proc = _openssl("x509", "-in", str(cert), "-noout", "-startdate", "-enddate")
    if proc is None:
        raise UserError("checking a certificate's dates needs the openssl binary")
    if proc.returncode != 0:
        raise UserError(f"certificate {cert}: not a PEM certificate")
    dates = dict(line.split("=", 1) for line in proc.stdout.splitlines() if "=" in line)
    # openssl prints "Dec 21 12:00:00 2026 GMT"; RFC 2822's parser wants the weekday-less
    # "21 Dec 2026 12:00:00 GMT"
    def parse(text: str) -> float:
        mon, day, hms, year, zone = text.split()
        return parsedate_to_datetime(f"{day} {mon} {year} {hms} {zone}").timestamp()

    return parse(dates["notBefore"]), parse(dates["notAfter"])


def cert_problem(cert: Path, ca: Path | None = None, *, now: float | None = None,
                 margin_s: float = 0.0) -> str | None:
    """Why ``cert`` cannot be used (now, or for ``margin_s`` more), or None if it can.

    Names the reason only (not-yet-valid, expired, not signed by ``ca``); the caller names
    the file.
    """
    now = time.time() if now is None else now
    if shutil.which("openssl") is None:
        return None
    start, end = cert_dates(cert)
    stamp = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(start if start > now else end))
    if start > now:
        return f"not valid before {stamp}"
    if end <= now:
        return f"expired on {stamp}"
    if end <= now + margin_s:
        return f"expires on {stamp}"
    if ca is not None:
        proc = _openssl("verify", "-CAfile", str(ca), str(cert))
        if proc is not None and proc.returncode != 0:
            lines = (proc.stdout + proc.stderr).strip().splitlines()
            why = next((ln.split("lookup:", 1)[-1].strip() for ln in lines if "error" in ln),
                       lines[-1] if lines else "verification failed")
            return f"not signed by the CA {ca} ({why})"
    return None


def key_problem(cert: Path, key: Path) -> str | None:
    """Why ``key`` is not the private key of ``cert``, or None."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    try:
        ctx.load_cert_chain(str(cert), str(key))
    except ssl.SSLError as exc:
        reason = exc.reason or str(exc)
        if "MISMATCH" in reason.upper():
            return f"is not the private key of {cert}"
        return f"is not a usable private key ({reason.lower().replace('_', ' ')})"
    return None


def check_tls_section(tls: Mapping[str, Any], source: str) -> None:
    """Check the files of a zenoh ``transport/link/tls`` section; ``source`` names the config.

    Fields holding inline data (``*_base64``) or left out are not checked.
    """
    ca_text = tls.get(CA_FIELD)
    ca = Path(ca_text) if isinstance(ca_text, str) and ca_text else None
    if ca is not None:
        _readable(ca, f"{source}: {CA_FIELD}")
        problem = cert_problem(ca)
        if problem:
            raise UserError(f"{source}: {CA_FIELD} {ca}: {problem}")
    seen: set[tuple[str, str]] = set()
    for cert_field, key_field in PAIRS:
        cert_text, key_text = tls.get(cert_field), tls.get(key_field)
        if not (isinstance(cert_text, str) and cert_text):
            continue
        cert = Path(cert_text)
        _readable(cert, f"{source}: {cert_field}")
        if isinstance(key_text, str) and key_text:
            _readable(Path(key_text), f"{source}: {key_field}")
        if (cert_text, str(key_text)) in seen:
            continue
        seen.add((cert_text, str(key_text)))
        problem = cert_problem(cert, ca)
        if problem:
            raise UserError(f"{source}: {cert_field} {cert}: {problem}")
        if isinstance(key_text, str) and key_text:
            problem = key_problem(cert, Path(key_text))
            if problem:
                raise UserError(f"{source}: {key_field} {key_text} {problem}")
