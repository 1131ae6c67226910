"""Throwaway certificates for a loopback TLS broker and its tests (the ``openssl`` command).

:func:`make_throwaway_pki` writes a fresh CA (EC P-256), a server certificate
for the loopback names and, optionally, client certificates, valid for two
days, into a directory. Nothing is downloaded; the keys never leave the
directory (mode 0600). For the ground-station laptop's real certificates see
``deploy/groundstation/`` (same recipe, longer validity, the CA key kept aside).
"""

from __future__ import annotations

import ipaddress
import os
import secrets
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from swing_sensor.errors import BrokerError

__all__ = ["ThrowawayPki", "find_openssl", "make_throwaway_pki"]


def find_openssl() -> str | None:
    """Path of the ``openssl`` command, or ``None``."""
    return shutil.which("openssl")


@dataclass(frozen=True, slots=True)
class ThrowawayPki:
    """The files :func:`make_throwaway_pki` wrote.

    Attributes
    ----------
    ca_file, ca_key : Path
        The CA's certificate (give it to clients) and key.
    server_cert, server_key : Path
        The broker's certificate (for ``hosts``) and key.
    clients : dict of str to (Path, Path)
        Client name -> (certificate, key).
    """

    ca_file: Path
    ca_key: Path
    server_cert: Path
    server_key: Path
    clients: dict[str, tuple[Path, Path]] = field(default_factory=dict)


def _openssl(openssl: str, *args: str) -> None:
    r = subprocess.run([openssl, *args], capture_output=True, text=True, timeout=30)
    if r.returncode != 0:
        raise BrokerError(f"openssl {args[0]} failed ({r.returncode}): {r.stderr.strip()[-500:]}")


def _san(hosts: Sequence[str]) -> str:
    entries = []
    for host in hosts:
        try:
            ipaddress.ip_address(host)
            entries.append(f"IP:{host}")
        except ValueError:
            entries.append(f"DNS:{host}")
    return ",".join(entries)


def make_throwaway_pki(
    directory: str | os.PathLike[str],
    *,
    hosts: Sequence[str] = ("127.0.0.1", "localhost"),
    clients: Sequence[str] = (),
    name: str = "TwinLift throwaway",
    days: int = 2,
) -> ThrowawayPki:
    """A CA, a server certificate for ``hosts`` and client certificates, in ``directory``.

    Raises
    ------
    BrokerError
        If ``openssl`` is missing or fails (its message is included).
    """
    openssl = find_openssl()
    if openssl is None:
        raise BrokerError("openssl is not installed (apt install openssl): no TLS test broker")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    ca_file, ca_key = d / "ca.crt", d / "ca.key"
    _openssl(
        openssl,
        "req", "-x509", *ec, "-keyout", str(ca_key), "-out", str(ca_file),
        "-days", str(days), "-subj", f"/CN={name} CA",
        "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign",
    )  # fmt: skip

    def issue(stem: str, common_name: str, extensions: str) -> tuple[Path, Path]:
        cert, key, csr, ext = (d / f"{stem}{s}" for s in (".crt", ".key", ".csr", ".ext"))
        _openssl(
            openssl,
            "req",
            *ec,
            "-keyout",
            str(key),
            "-out",
            str(csr),
            "-subj",
            f"/CN={common_name}",
        )
        ext.write_text(extensions)
        _openssl(
            openssl,
            "x509", "-req", "-in", str(csr), "-CA", str(ca_file), "-CAkey", str(ca_key),
            "-set_serial", f"0x{secrets.token_hex(8)}", "-days", str(days),
            "-out", str(cert), "-extfile", str(ext),
        )  # fmt: skip
        csr.unlink()
        ext.unlink()
        key.chmod(0o600)
        return cert, key

    server_cert, server_key = issue(
        "server",
        hosts[0],
        f"subjectAltName={_san(hosts)}\nbasicConstraints=CA:FALSE\n"
        "keyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth\n",
    )
    issued = {
        client: issue(
            f"client-{client}",
            client,
            "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\n"
            "extendedKeyUsage=clientAuth\n",
        )
        for client in clients
    }
    ca_key.chmod(0o600)
    return ThrowawayPki(ca_file, ca_key, server_cert, server_key, issued)
