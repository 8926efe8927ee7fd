"""Start and stop the node processes a graph test runs (real processes, real DDS)."""

from __future__ import annotations

import signal
import subprocess
import sys


def start_node(module: str, env: dict[str, str], *args: str) -> subprocess.Popen:
    """``python -m MODULE ARGS…`` with stdout and stderr captured as text."""
    return subprocess.Popen(
        [sys.executable, "-m", module, *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def stop_node(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 15.0) -> str:
    """Signal the process (if still running), kill it after ``timeout_s``; returns its output."""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out or ""
