"""A simulated bag plays into a live ROS graph with `cityar play` (real DDS, separate processes)
and comes back from `cityar record` message for message, truth and custom types included."""

from __future__ import annotations

from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from cityar_sim.sim_world import box_room_world
from cityar_sim.simulate import SimulationRequest, simulate_bag
from cityar_testing.bag_replay import play_while_recording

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
    play = play_while_recording(
        bag, recorded, TOPICS, ["--topics", *TOPICS, "--wait-subscribers", "20", "--quiet"], ros_env
    )
    assert play.returncode == 0, play.stderr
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
