"""`cityar bridge` at its boundary: what it binds, and user errors as messages, not tracebacks."""

from __future__ import annotations

import pytest

from cityar_tracker.bridge.bridge_command import bind_hosts, main
from cityar_tracker.errors import TrackerError


def test_loopback_is_always_bound_and_wildcards_never():
    assert bind_hosts("127.0.0.1") == ["127.0.0.1"]
    assert bind_hosts("192.168.1.20") == ["127.0.0.1", "192.168.1.20"]
    assert bind_hosts(None)[0] == "127.0.0.1"
    assert "0.0.0.0" not in bind_hosts(None)
    for wildcard in ("0.0.0.0", "::", ""):
        with pytest.raises(TrackerError, match="every interface"):
            bind_hosts(wildcard)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--host", "0.0.0.0"], "would bind every interface"),
        (["--host", "127.0.0.1", "--cert", "c.pem"], "--cert and --key together"),
        (["--host", "127.0.0.1", "--cert", "c.pem", "--key", "k.pem"], "cannot load certificate"),
        (["--host", "127.0.0.1", "--camera-info", "missing.yaml"], "cannot read missing.yaml"),
        (["--host", "127.0.0.1", "--max-image-mpx", "0"], "--max-image-mpx must be above 0"),
    ],
)
def test_user_errors_exit_1_with_a_message(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    assert main([*argv, "--port", "0", "--no-qr"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("cityar bridge: ") and message in err
    assert "Traceback" not in err


def test_pairing_prints_the_url_and_a_terminal_qr_code(capsys):
    from cityar_tracker.bridge.bridge_command import _print_pairing

    url = "https://192.168.1.20:8443/?token=abc"
    _print_pairing(url, qr=True)
    out = capsys.readouterr().out
    assert f"open {url}" in out
    assert len([line for line in out.splitlines() if "█" in line]) >= 10
