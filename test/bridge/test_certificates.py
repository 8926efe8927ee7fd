"""The kept self-signed certificate: made once, reused, remade when an address is missing."""

from __future__ import annotations

import ssl
import stat

from cryptography import x509

from cityar_tracker.bridge.certificates import config_dir, ensure_certificate


def _addresses(pem: bytes) -> set[str]:
    cert = x509.load_pem_x509_certificate(pem)
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    return {str(a) for a in san.get_values_for_type(x509.IPAddress)} | set(
        san.get_values_for_type(x509.DNSName)
    )


def test_certificate_is_made_kept_and_widened(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    assert config_dir() == tmp_path / "cityar" / "bridge"
    pair = ensure_certificate(["127.0.0.1", "192.168.1.20"])
    assert pair.cert_path.parent == config_dir()
    assert stat.S_IMODE(pair.key_path.stat().st_mode) == 0o600
    first = pair.cert_path.read_bytes()
    assert {"localhost", "127.0.0.1", "192.168.1.20"} <= _addresses(first)
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    context.load_cert_chain(pair.cert_path, pair.key_path)

    assert ensure_certificate(["192.168.1.20"]).cert_path.read_bytes() == first
    widened = ensure_certificate(["10.0.0.7"]).cert_path.read_bytes()
    assert widened != first
    assert "10.0.0.7" in _addresses(widened)
