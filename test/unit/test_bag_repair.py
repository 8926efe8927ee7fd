"""`cityar reindex` on MCAP files cut where a killed recorder leaves them (no ROS): the recorder's
own writer (``BagSink``) fills a bag, flushing as it does on its interval, and the file's bytes at
some moment are what a SIGKILL leaves. The repair gives back every complete message, byte for byte
and in order, never a part of one, and the metadata.yaml a clean stop writes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from ruamel.yaml import YAML

from cityar_ros.bag_typestore import project_typestore
from cityar_tracker import cli
from cityar_tracker.errors import TrackerError
from cityar_tracker.graph.bag_recorder import BagSink
from cityar_tracker.graph.bag_repair import has_summary, reindex_bag

IMU = "/phone/imu/data_raw"
DOORS = "/cityar/doors"
TYPES = {IMU: "sensor_msgs/msg/Imu", DOORS: "cityar_msgs/msg/DoorDetections"}
START_NS = 1_700_000_000_000_000_000


def _messages(n_imu: int) -> list[tuple[str, int, bytes]]:
    """Imu at 100 Hz and DoorDetections (a project type) at 5 Hz, in time order."""
    ts = project_typestore()
    rng = np.random.default_rng(3)
    header = ts.types["std_msgs/msg/Header"]
    time = ts.types["builtin_interfaces/msg/Time"]
    vec = ts.types["geometry_msgs/msg/Vector3"]
    point = ts.types["geometry_msgs/msg/Point32"]
    out = []
    for i in range(n_imu):
        t = START_NS + i * 10_000_000
        stamp = header(stamp=time(sec=t // 10**9, nanosec=t % 10**9), frame_id="phone_imu")
        imu = ts.types["sensor_msgs/msg/Imu"](
            header=stamp,
            orientation=ts.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.array([-1.0] + [0.0] * 8),
            angular_velocity=vec(*rng.normal(0, 0.01, 3)),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=vec(*rng.normal(0, 0.05, 3)),
            linear_acceleration_covariance=np.zeros(9),
        )
        out.append((IMU, t, bytes(ts.serialize_cdr(imu, TYPES[IMU]))))
        if i % 20 == 0:
            corners = [point(x=float(i), y=2.0, z=0.0)] * 4
            door = ts.types["cityar_msgs/msg/DoorDetection"](
                corners_px=corners, score=0.5, door_id=f"door_{i}"
            )
            doors = ts.types["cityar_msgs/msg/DoorDetections"](
                header=stamp, doors=[door], detect_ms=1.0
            )
            out.append((DOORS, t + 1, bytes(ts.serialize_cdr(doors, TYPES[DOORS]))))
    return out


def _record(
    bag: Path, messages: list[tuple[str, int, bytes]], flush_every: int, kill_after: int
) -> tuple[bytes, int]:
    """Write ``messages`` with the recorder's sink, flushing every ``flush_every`` messages (its
    interval); returns the file's bytes after ``kill_after`` messages (what a SIGKILL then leaves)
    and how many messages the last flush before that wrote. The sink is closed cleanly after."""
    sink = BagSink(bag)
    for topic, typ in TYPES.items():
        sink.add_topic(topic, typ)
    mcap_file = bag / f"{bag.name}.mcap"
    killed, flushed = b"", 0
    for i, (topic, t, raw) in enumerate(messages, start=1):
        sink.write(topic, t, raw)
        if i % flush_every == 0:
            sink.flush()
            if i <= kill_after:
                flushed = i
        if i == kill_after:
            killed = mcap_file.read_bytes()
    sink.close()
    return killed, flushed


def _killed_bag(tmp_path: Path, name: str, content: bytes) -> Path:
    bag = tmp_path / name / "rec"
    bag.mkdir(parents=True)
    (bag / "rec.mcap").write_bytes(content)
    return bag


def _read(bag: Path) -> list[tuple[str, int, bytes]]:
    with AnyReader([bag]) as reader:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]


def _yaml(path: Path) -> dict:
    return YAML(typ="safe").load(path.read_text())["rosbag2_bagfile_information"]


def test_a_killed_recording_comes_back_up_to_its_last_flush(tmp_path: Path) -> None:
    messages = _messages(300)
    clean = tmp_path / "clean" / "rec"
    clean.parent.mkdir()
    killed, flushed = _record(clean, messages, flush_every=60, kill_after=250)
    assert flushed == 240
    bag = _killed_bag(tmp_path, "killed", killed)
    assert not has_summary(bag / "rec.mcap")
    with pytest.raises(Exception):  # noqa: B017 - what a reader says of the killed bag varies
        _read(bag)

    report = reindex_bag(bag)

    assert not report.already_complete
    got = _read(bag)
    assert got == messages[:flushed]
    assert report.message_count == flushed
    assert report.topics[IMU].messages == sum(1 for m in messages[:flushed] if m[0] == IMU)
    assert report.start_ns == messages[0][1]
    assert report.end_ns == messages[flushed - 1][1]
    # The damaged file is kept beside the bag, unchanged; the new one has index and summary.
    assert report.backup == bag / "rec.mcap.orig"
    assert report.backup.read_bytes() == killed
    assert report.complete_bytes == report.file_bytes == len(killed)  # flushed: whole records
    assert has_summary(bag / "rec.mcap")
    with (bag / "rec.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == flushed
    assert summary.chunk_indexes
    # metadata.yaml as a clean stop writes it: same topics, types, hashes; the counts recovered.
    meta, ref = _yaml(bag / "metadata.yaml"), _yaml(clean / "metadata.yaml")
    assert meta.keys() == ref.keys()
    assert meta["relative_file_paths"] == ref["relative_file_paths"] == ["rec.mcap"]
    assert [t["topic_metadata"] for t in meta["topics_with_message_count"]] == [
        t["topic_metadata"] for t in ref["topics_with_message_count"]
    ]
    assert meta["message_count"] == flushed
    assert meta["starting_time"] == ref["starting_time"]
    assert meta["duration"]["nanoseconds"] == messages[flushed - 1][1] - messages[0][1]
    # A second run finds the bag complete and leaves it be.
    again = reindex_bag(bag)
    assert again.already_complete and again.backup is None
    assert not (bag / "rec.mcap.orig.2").exists()


def test_a_cut_anywhere_gives_back_whole_messages_in_order(tmp_path: Path) -> None:
    messages = _messages(200)
    clean = tmp_path / "clean" / "rec"
    clean.parent.mkdir()
    killed, flushed = _record(clean, messages, flush_every=25, kill_after=len(messages))
    sizes = sorted({*range(200, len(killed), max(1, len(killed) // 47)), len(killed)})
    recovered = []
    for i, size in enumerate(sizes):
        bag = _killed_bag(tmp_path, f"cut{i}", killed[:size])
        try:
            report = reindex_bag(bag)
        except TrackerError as err:
            assert "no complete message" in str(err)
            assert (bag / "rec.mcap").read_bytes() == killed[:size]  # untouched
            assert not (bag / "metadata.yaml").exists()
            recovered.append(0)
            continue
        got = _read(bag)
        assert got == messages[: len(got)], f"cut at {size}: not a prefix of what was written"
        assert report.message_count == len(got)
        recovered.append(len(got))
    assert recovered == sorted(recovered)
    assert recovered[-1] == flushed
    # Cuts inside a chunk give back its complete messages (the recorder's chunks are uncompressed).
    assert len(set(recovered)) > len(messages) // 25 + 1


def test_the_command_says_what_it_recovered(tmp_path: Path, capsys) -> None:
    messages = _messages(120)
    clean = tmp_path / "clean" / "rec"
    clean.parent.mkdir()
    killed, flushed = _record(clean, messages, flush_every=50, kill_after=110)
    bag = _killed_bag(tmp_path, "killed", killed)

    assert cli.main(["reindex", str(bag), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["message_count"] == flushed
    assert out["messages"] == {
        DOORS: sum(1 for m in messages[:flushed] if m[0] == DOORS),
        IMU: sum(1 for m in messages[:flushed] if m[0] == IMU),
    }
    assert out["duration_s"] == pytest.approx((messages[flushed - 1][1] - messages[0][1]) / 1e9)
    assert out["dropped_bytes"] == 0  # the file ends at the last flush, in complete records

    assert cli.main(["reindex", str(clean)]) == 0
    assert "is complete" in capsys.readouterr().out


def test_what_cannot_be_repaired_is_left_as_it_is(tmp_path: Path, capsys) -> None:
    empty = _killed_bag(tmp_path, "empty", b"")
    not_mcap = _killed_bag(tmp_path, "text", b"hello, this is no MCAP file at all")
    for bag in (empty, not_mcap):
        before = (bag / "rec.mcap").read_bytes()
        assert cli.main(["reindex", str(bag)]) == 1
        assert "cityar reindex:" in capsys.readouterr().err
        assert (bag / "rec.mcap").read_bytes() == before
        assert sorted(p.name for p in bag.parent.iterdir()) == ["rec"]  # no work dir left
    assert cli.main(["reindex", str(tmp_path / "nothing")]) == 1
    shutil.rmtree(empty.parent)
