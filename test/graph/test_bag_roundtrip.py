"""`cityar play` → DDS → `cityar record` returns every message byte-identical (Imu, Image and a
cityar_msgs type), and the recorder stopped with Ctrl-C leaves a complete bag."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from cityar_testing.bag_fixtures import write_test_bag
from cityar_testing.bag_replay import play_while_recording

pytestmark = pytest.mark.graph

TOPICS = ["/phone/imu/data_raw", "/phone/camera/image_raw", "/cityar/doors"]


def test_play_record_round_trip(tmp_path: Path, ros_env: dict[str, str]) -> None:
    source = tmp_path / "source"
    sent = write_test_bag(source, seconds=1.0)
    recorded = tmp_path / "recorded"
    play = play_while_recording(
        source, recorded, TOPICS, ["--wait-subscribers", "20", "--quiet"], ros_env
    )
    assert play.returncode == 0, play.stderr

    got: dict[str, list[bytes]] = {t: [] for t in TOPICS}
    with AnyReader([recorded]) as reader:
        for conn, _, raw in reader.messages():
            got[conn.topic].append(bytes(raw))
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types["/cityar/doors"] == "cityar_msgs/msg/DoorDetections"
    for topic in TOPICS:
        assert got[topic] == sent[topic], f"{topic}: {len(got[topic])} of {len(sent[topic])} back"
    # The bag is complete for other readers too (MCAP summary written at close).
    mcap_file = next(recorded.glob("*.mcap"))
    with mcap_file.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert summary.statistics.message_count == sum(len(v) for v in sent.values())
