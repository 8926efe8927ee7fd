"""A node that fails on something a restart cannot change (a damaged city database) exits with
``EXIT_PERMANENT``: the launcher does not restart it, stops the graph and exits non-zero naming
the node and the reason."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cityar_ros.ros_env import EXIT_PERMANENT

pytestmark = pytest.mark.graph


def test_a_bad_database_is_not_restarted_and_the_launch_names_it(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    bad_db = tmp_path / "damaged.sqlite"
    bad_db.write_bytes(b"this is no SQLite database" * 100)
    config = tmp_path / "graph.yaml"
    config.write_text(
        f"""
position:
  launch:
    node: cityar_tracker.position.position_node
    max_restarts: 3
  ros__parameters:
    db: {bad_db}
"""
    )
    result = subprocess.run(
        [sys.executable, "-m", "cityar_tracker.cli", "launch", str(config)],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    out = result.stdout
    assert result.returncode == 1, out
    assert f"exited with code {EXIT_PERMANENT}" in out and "not restarted" in out, out
    assert "restarting in" not in out, out
    last = out.strip().splitlines()[-1]
    assert f"position cannot run (exit {EXIT_PERMANENT})" in last and "damaged.sqlite" in last, out
