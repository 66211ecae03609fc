"""Certificates for Zenoh's mutual TLS between hosts: one CA, one certificate per host.

``make_certificates(directory, hosts)`` writes, for a run across machines::

    ca.pem                   the run's certificate authority (public; every host gets it)
    <host>.pem, <host>.key   the host's certificate (CN = host name; SANs: the host name, its
                             addresses, localhost and 127.0.0.1) and its private key (0600)
    <host>.json5             a Zenoh config for every process of that host: TLS only
                             (``transport/link/protocols = ["tls"]``), mutual authentication
                             (``enable_mtls``), the host's certificate for listening and for
                             connecting, the CA as the only root

Give each process of a host ``--zenoh-config <host>.json5`` and ``tls/<address>:<port>``
endpoints; a router, ``dpdp router --zenoh-config <host>.json5``. A session without a
certificate of this CA is refused by every listener (docs/multihost.md). Keys are ECDSA
P-256, certificates valid for 30 days, made with the ``cryptography`` package.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from dpdp.protocol.errors import ConfigError

__all__ = ["Host", "make_certificates", "parse_host", "VALID_DAYS"]

VALID_DAYS = 30
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9.-]{0,62}$")


@dataclass(frozen=True)
class Host:
    """A host of a run: its name (certificate CN and file names) and its addresses (SANs)."""

    name: str
    addresses: tuple[str, ...] = ()


def parse_host(text: str) -> Host:
    """``NAME`` or ``NAME=ADDR[,ADDR...]`` (addresses: IPs or DNS names); ConfigError if bad."""
    name, _, rest = text.partition("=")
    if not _NAME_RE.fullmatch(name):
        raise ConfigError(f"host {text!r}: the name must be 1..63 characters of [A-Za-z0-9.-]")
    addresses = tuple(a for a in rest.split(",") if a) if rest else ()
    for a in addresses:
        if not _is_ip(a) and not _NAME_RE.fullmatch(a):
            raise ConfigError(f"host {text!r}: {a!r} is neither an IP address nor a host name")
    return Host(name, addresses)


def _is_ip(text: str) -> bool:
    try:
        ipaddress.ip_address(text)
        return True
    except ValueError:
        return False


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _pem_key(key) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def zenoh_tls_config(directory: Path, host: str) -> dict:
    """The Zenoh config document of ``host``'s processes (module doc)."""
    d = directory.resolve()
    return {
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": str(d / "ca.pem"),
                    "listen_certificate": str(d / f"{host}.pem"),
                    "listen_private_key": str(d / f"{host}.key"),
                    "connect_certificate": str(d / f"{host}.pem"),
                    "connect_private_key": str(d / f"{host}.key"),
                    "enable_mtls": True,
                },
            }
        }
    }


def make_certificates(directory: str | Path, hosts: list[Host], ca_name: str = "dpdp-run-ca") -> list[Path]:
    """A CA and one certificate per host in ``directory`` (module doc); the files written."""
    if not hosts:
        raise ConfigError("certificates: name at least one host")
    if len({h.name for h in hosts}) != len(hosts):
        raise ConfigError("certificates: host names must differ")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=VALID_DAYS)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (
        x509.CertificateBuilder()
        .subject_name(_name(ca_name))
        .issuer_name(_name(ca_name))
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    written = [directory / "ca.pem"]
    written[0].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    for h in hosts:
        key = ec.generate_private_key(ec.SECP256R1())
        names = dict.fromkeys([h.name, *h.addresses, "localhost", "127.0.0.1"])
        sans = [x509.IPAddress(ipaddress.ip_address(n)) if _is_ip(n) else x509.DNSName(n) for n in names]
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(h.name))
            .issuer_name(ca.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [x509.oid.ExtendedKeyUsageOID.SERVER_AUTH, x509.oid.ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .sign(ca_key, hashes.SHA256())
        )
        (directory / f"{h.name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_private(directory / f"{h.name}.key", _pem_key(key))
        (directory / f"{h.name}.json5").write_text(json.dumps(zenoh_tls_config(directory, h.name), indent=1) + "\n")
        written += [directory / f"{h.name}.pem", directory / f"{h.name}.key", directory / f"{h.name}.json5"]
    return written
