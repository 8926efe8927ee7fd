"""The launcher over real DDS: two nodes in separate processes exchange messages; a killed node is
restarted (the shared-memory segments it left removed) and traffic resumes; Ctrl-C stops
everything within 5 s."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cityar_ros.shm_segments import segments_of
from cityar_testing.bag_fixtures import write_test_bag
from cityar_testing.ros_listener import Listener

pytestmark = pytest.mark.graph


def _pid_of(log: Path, name: str) -> int | None:
    pids = re.findall(rf"\[launch\] started {name} \(pid (\d+)\)", log.read_text())
    return int(pids[-1]) if pids else None


def test_relay_restart_and_stop(tmp_path: Path, ros_env: dict[str, str]) -> None:
    bag = tmp_path / "bag"
    write_test_bag(bag, seconds=1.0)
    config = tmp_path / "graph.yaml"
    config.write_text(
        f"""
player:
  launch:
    node: cityar_tracker.graph.bag_player
    args: [{bag}, --loop, --quiet, --delay, "0", --topics, /cityar/doors]
  ros__parameters: {{}}
relay:
  launch:
    node: cityar_tracker.graph.topic_relay
    remap: {{/relay/in: /cityar/doors}}
  ros__parameters:
    output: /relayed
    type: cityar_msgs/msg/DoorDetections
"""
    )
    log = tmp_path / "launch.log"
    with log.open("w") as out:
        launcher = subprocess.Popen(
            [sys.executable, "-m", "cityar_tracker.cli", "launch", str(config)],
            env=ros_env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    try:
        from cityar_msgs.msg import DoorDetections

        with Listener(ros_env, {"/relayed": DoorDetections}) as listener:
            assert listener.wait_for(lambda: listener.count("/relayed") >= 5, 30), log.read_text()
            relay_pid = _pid_of(log, "relay")
            assert relay_pid is not None
            relay_segments = segments_of(relay_pid)
            assert relay_segments, "the relay holds no FastDDS shared-memory segment"
            os.kill(relay_pid, signal.SIGKILL)
            assert listener.wait_for(lambda: "restarting in" in log.read_text(), 10), (
                log.read_text()
            )
            # SIGKILL left the relay's segments in /dev/shm; the launcher removed them.
            assert "shared-memory segment(s) relay left" in log.read_text()
            assert not any(p.exists() for p in relay_segments)
            assert listener.wait_for(lambda: (_pid_of(log, "relay") or relay_pid) != relay_pid, 10)
            after_restart = listener.count("/relayed")
            assert listener.wait_for(lambda: listener.count("/relayed") >= after_restart + 5, 30), (
                log.read_text()
            )
            assert listener.messages["/relayed"][-1].doors[0].door_id.startswith("door_")
        t0 = time.monotonic()
        launcher.send_signal(signal.SIGINT)
        launcher.wait(timeout=10)
        assert time.monotonic() - t0 < 5.0
        assert launcher.returncode == 0, log.read_text()
        for name in ("player", "relay"):
            pid = _pid_of(log, name)
            assert pid is not None
            with pytest.raises(ProcessLookupError):
                os.kill(pid, 0)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()


def test_node_failing_for_good_makes_launch_fail(tmp_path: Path, ros_env: dict[str, str]) -> None:
    config = tmp_path / "graph.yaml"
    config.write_text(
        """
broken:
  launch:
    node: cityar_tracker.no_such_module
    max_restarts: 2
  ros__parameters: {}
"""
    )
    result = subprocess.run(
        [sys.executable, "-m", "cityar_tracker.cli", "launch", str(config)],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 1
    assert "restart 2/2" in result.stdout
    assert "failed for good: broken" in result.stdout


def test_a_terminated_eval_stops_its_graph(
    tmp_path: Path, ros_env: dict[str, str], lod4_db: Path
) -> None:
    """SIGTERM to `cityar eval` (a job runner's stop): the nodes, in their own sessions, are
    stopped with it, and the eval says the run is incomplete instead of scoring it."""
    bag = Path(__file__).resolve().parents[2] / "bags" / "door_approach_lod4"
    log = tmp_path / "eval.log"
    with log.open("w") as out:
        evaluation = subprocess.Popen(
            [sys.executable, "-m", "cityar_tracker.cli", "eval", str(bag), "--db", str(lod4_db)],
            env=ros_env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    try:
        deadline = time.monotonic() + 60
        while _pid_of(log, "player") is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert _pid_of(log, "player") is not None, log.read_text()
        evaluation.send_signal(signal.SIGTERM)
        evaluation.wait(timeout=15)
        text = log.read_text()
        assert evaluation.returncode != 0 and "stopped by SIGTERM" in text, text[-2000:]
        names = re.findall(r"\[launch\] started (\w+) \(pid", text)
        assert {"absolute_pose", "fusion", "player"} <= set(names)
        for name in names:
            with pytest.raises(ProcessLookupError):
                os.kill(_pid_of(log, name), 0)
    finally:
        if evaluation.poll() is None:
            evaluation.kill()
            evaluation.wait()
