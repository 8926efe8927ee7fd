"""A simulated bag plays into a live ROS graph with `cityar play` (real DDS, separate processes)
and comes back from `cityar record` message for message, truth and custom types included."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from cityar_sim.sim_world import box_room_world
from cityar_sim.simulate import SimulationRequest, simulate_bag

pytestmark = pytest.mark.graph

TOPICS = [
    "/phone/camera/image_raw/compressed",
    "/phone/camera/camera_info",
    "/phone/imu/data_raw",
    "/phone/imu/mag",
    "/ground_truth/camera_pose",
    "/ground_truth/doors",
]


def raw_by_topic(bag: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(bytes(raw))
    return out


def test_simulated_bag_plays_into_the_graph(tmp_path: Path, ros_env: dict[str, str]) -> None:
    bag = tmp_path / "sim"
    simulate_bag(
        box_room_world(), SimulationRequest("rest", seed=2, duration_s=2.0, width=160), bag
    )
    sent = raw_by_topic(bag)
    recorded = tmp_path / "recorded"
    cityar = [sys.executable, "-m", "cityar_tracker.cli"]
    recorder = subprocess.Popen(
        [*cityar, "record", str(recorded), "--topics", *TOPICS],
        env=ros_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        play = subprocess.run(
            [*cityar, "play", str(bag), "--topics", *TOPICS, "--wait-subscribers", "20", "--quiet"],
            env=ros_env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert play.returncode == 0, play.stderr
        time.sleep(1.0)
        recorder.send_signal(signal.SIGINT)
        out, _ = recorder.communicate(timeout=10)
        assert recorder.returncode == 0, out
    finally:
        if recorder.poll() is None:
            recorder.terminate()
            try:
                recorder.wait(timeout=5)
            except subprocess.TimeoutExpired:
                recorder.kill()
                recorder.wait()
    got = raw_by_topic(recorded)
    for topic in TOPICS:
        back = got.get(topic, [])
        assert len(back) == len(sent[topic]), f"{topic}: {len(back)} of {len(sent[topic])} back"
        for a, b in zip(sent[topic], back, strict=True):
            # rclpy pads a serialized message to 4 bytes, rosbags does not: same message.
            assert (
                b[: len(a)] == a
                and b[len(a) :] == b"\0" * (len(b) - len(a))
                and len(b) - len(a) < 4
            )
