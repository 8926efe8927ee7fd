"""The bridge's self-signed TLS certificate, made once and kept in the user's config dir.

Browsers expose motion sensors, geolocation and the camera only to secure pages, so the bridge
serves HTTPS even on a LAN. The certificate names every address the bridge binds; it is remade
when an address is missing or it is about to expire. Validity stays under Apple's 825-day limit.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from cityar_tracker.errors import TrackerError

VALIDITY_DAYS = 397
_RENEW_BEFORE = datetime.timedelta(days=7)


@dataclass(frozen=True)
class CertificatePair:
    """Paths of a PEM certificate and its PEM private key."""

    cert_path: Path
    key_path: Path


def config_dir() -> Path:
    """``$XDG_CONFIG_HOME/cityar/bridge`` (default ``~/.config/cityar/bridge``)."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "cityar" / "bridge"


def _names(hosts: list[str]) -> list[x509.GeneralName]:
    names: list[x509.GeneralName] = [x509.DNSName("localhost")]
    for host in dict.fromkeys(["127.0.0.1", *hosts]):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return names


def _covers(cert: x509.Certificate, hosts: list[str]) -> bool:
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return False
    present = set(san)
    fresh = cert.not_valid_after_utc - _RENEW_BEFORE > datetime.datetime.now(datetime.UTC)
    return fresh and all(name in present for name in _names(hosts))


def make_self_signed(hosts: list[str], cert_path: Path, key_path: Path) -> None:
    """Write a new P-256 key (mode 0600) and a certificate for ``hosts`` plus localhost."""
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "cityar bridge")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=VALIDITY_DAYS))
        .add_extension(x509.SubjectAlternativeName(_names(hosts)), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH]), critical=False
        )
        .sign(key, hashes.SHA256())
    )
    cert_path.parent.mkdir(parents=True, exist_ok=True)
    key_bytes = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key_bytes)
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def ensure_certificate(hosts: list[str], directory: Path | None = None) -> CertificatePair:
    """The kept certificate for ``hosts``, made (or remade) when missing, stale or too narrow."""
    directory = directory or config_dir()
    pair = CertificatePair(directory / "cert.pem", directory / "key.pem")
    try:
        if pair.cert_path.is_file() and pair.key_path.is_file():
            cert = x509.load_pem_x509_certificate(pair.cert_path.read_bytes())
            if _covers(cert, hosts):
                return pair
        make_self_signed(hosts, pair.cert_path, pair.key_path)
    except (OSError, ValueError) as err:
        raise TrackerError(f"cannot make the bridge certificate in {directory}: {err}") from None
    return pair
