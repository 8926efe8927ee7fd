"""A recording with foreign topic names, stored as sqlite3 and without its ground truth, replayed
with `cityar play --remap … --remap-file …` reaches the graph's topics byte-identical to the
original recording's messages (frame ids and all): the graph sees what it sees of the original, so
it gives the fixes it gives there."""

from __future__ import annotations

from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from cityar_ros import topics
from cityar_testing.bag_fixtures import copy_bag
from cityar_testing.bag_replay import play_while_recording

pytestmark = pytest.mark.graph

REPO = Path(__file__).resolve().parents[2]
BAG = REPO / "bags" / "door_approach_lod4"
CONTRACT = [topics.IMU_RAW, topics.MAG, topics.CAMERA_IMAGE_COMPRESSED, topics.CAMERA_INFO]


def _messages(bag: Path, wanted: list[str]) -> dict[str, list[bytes]]:
    got: dict[str, list[bytes]] = {t: [] for t in wanted}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in got]
        for conn, _, raw in reader.messages(connections=conns):
            got[conn.topic].append(bytes(raw))
    return got


@pytest.mark.timeout(180)
def test_a_renamed_sqlite3_recording_plays_as_the_original(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    source = tmp_path / "android_sqlite3"
    copy_bag(
        BAG,
        source,
        drop_prefixes=("/ground_truth/",),
        rename={
            topics.IMU_RAW: "/android/imu",
            topics.MAG: "/android/mag",
            topics.CAMERA_IMAGE_COMPRESSED: "/cam/image/compressed",
        },
        storage="sqlite3",
    )
    rules = tmp_path / "remap.yaml"
    rules.write_text("/android/mag: /phone/imu/mag\n/cam/image/compressed: /wrong/in/the/file\n")
    recorded = tmp_path / "recorded"
    play = play_while_recording(
        source,
        recorded,
        CONTRACT,
        [
            "--rate", "4", "--wait-subscribers", "20",
            "--remap", "/android/imu:=/phone/imu/data_raw", "--remap-file", str(rules),
            # The command line wins over the file.
            "--remap", "/cam/image/compressed:=/phone/camera/image_raw/compressed",
        ],
        ros_env,
        timeout_s=90,
    )  # fmt: skip
    assert play.returncode == 0, play.stderr
    assert "remapped /android/mag -> /phone/imu/mag" in play.stderr
    # rcl never saw the rules as its own (deprecated) remap arguments.
    assert "deprecated" not in play.stderr
    sent = _messages(BAG, CONTRACT)
    got = _messages(recorded, CONTRACT)
    for topic in CONTRACT:
        assert len(got[topic]) == len(sent[topic]), f"{topic}: {len(got[topic])} back"
        for i, (a, b) in enumerate(zip(sent[topic], got[topic], strict=True)):
            # DDS pads a serialized message to 4 bytes (a JPEG's length is any).
            assert b[: len(a)] == a and b[len(a) :] == bytes(len(b) - len(a)), (topic, i)
            assert len(b) - len(a) < 4, (topic, i)
