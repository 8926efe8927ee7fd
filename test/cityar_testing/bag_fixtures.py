"""Bags for graph tests, written with rosbags: a small one with Imu, Image and a cityar_msgs type;
copies of a recording without some topics, with others renamed, in MCAP or sqlite3 storage."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer

from cityar_ros.bag_typestore import project_typestore

START_NS = 1_700_000_000_000_000_000


def write_test_bag(
    path: Path, seconds: float = 1.0, seed: int = 7, images: bool = True
) -> dict[str, list[bytes]]:
    """Imu 100 Hz, 640×480 rgb8 Image 10 Hz (unless ``images`` is off), DoorDetections 5 Hz;
    returns the raw CDR by topic."""
    ts = project_typestore()
    rng = np.random.default_rng(seed)
    Imu = ts.types["sensor_msgs/msg/Imu"]
    Image = ts.types["sensor_msgs/msg/Image"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Quat = ts.types["geometry_msgs/msg/Quaternion"]
    Vec = ts.types["geometry_msgs/msg/Vector3"]
    Point32 = ts.types["geometry_msgs/msg/Point32"]
    Door = ts.types["cityar_msgs/msg/DoorDetection"]
    Doors = ts.types["cityar_msgs/msg/DoorDetections"]

    def header(t_ns: int, frame: str):
        return Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame)

    raw: dict[str, list[bytes]] = {
        "/phone/imu/data_raw": [],
        "/phone/camera/image_raw": [],
        "/cityar/doors": [],
    }
    events: list[tuple[int, str, object]] = []
    for i in range(int(seconds * 100)):
        t = START_NS + i * 10_000_000
        cov = np.zeros(9)
        cov[0] = -1.0
        msg = Imu(
            header=header(t, "phone_imu"),
            orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=cov,
            angular_velocity=Vec(*rng.normal(0, 0.01, 3)),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=Vec(*(rng.normal(0, 0.05, 3) + np.array([0.0, 0.0, 9.81]))),
            linear_acceleration_covariance=np.zeros(9),
        )
        events.append((t, "/phone/imu/data_raw", msg))
    for i in range(int(seconds * 10) if images else 0):
        t = START_NS + i * 100_000_000
        pixels = rng.integers(0, 255, size=640 * 480 * 3, dtype=np.uint8)
        msg = Image(
            header=header(t, "camera_optical"),
            height=480,
            width=640,
            encoding="rgb8",
            is_bigendian=0,
            step=640 * 3,
            data=pixels,
        )
        events.append((t, "/phone/camera/image_raw", msg))
    for i in range(int(seconds * 5)):
        t = START_NS + i * 200_000_000
        corners = [
            Point32(x=float(u), y=float(v), z=0.0)
            for u, v in ((10, 20), (90, 20), (90, 200), (10, 200))
        ]
        msg = Doors(
            header=header(t, "camera_optical"),
            doors=[Door(corners_px=corners, score=0.9, door_id=f"door_{i}")],
            detect_ms=3.5,
        )
        events.append((t, "/cityar/doors", msg))
    events.sort(key=lambda e: e[0])
    types = {
        "/phone/imu/data_raw": "sensor_msgs/msg/Imu",
        "/phone/camera/image_raw": "sensor_msgs/msg/Image",
        "/cityar/doors": "cityar_msgs/msg/DoorDetections",
    }
    if not images:
        del types["/phone/camera/image_raw"], raw["/phone/camera/image_raw"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {
            topic: writer.add_connection(topic, typ, typestore=ts) for topic, typ in types.items()
        }
        for t, topic, msg in events:
            data = ts.serialize_cdr(msg, types[topic])
            raw[topic].append(bytes(data))
            writer.write(conns[topic], t, data)
    return raw


def copy_bag(
    source: Path,
    out: Path,
    drop_prefixes: Sequence[str] = (),
    rename: Mapping[str, str] | None = None,
    storage: str = "mcap",
) -> dict[str, int]:
    """Copy the rosbag2 recording ``source`` to ``out`` (``storage``: "mcap" or "sqlite3"),
    message by message as raw CDR with the original log times, leaving out the topics starting
    with one of ``drop_prefixes`` and renaming the topics of ``rename`` (old: new). Returns the
    messages written per (new) topic."""
    rename = dict(rename or {})
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    ts = project_typestore()
    counts: dict[str, int] = {}
    with AnyReader([source]) as reader, Writer(out, version=9, storage_plugin=plugin) as writer:
        kept = [c for c in reader.connections if not c.topic.startswith(tuple(drop_prefixes))]
        conns = {}
        for c in kept:
            topic = rename.get(c.topic, c.topic)
            conns[c.id] = writer.add_connection(topic, c.msgtype, typestore=ts)
            counts.setdefault(topic, 0)
        for conn, log_ns, raw in reader.messages(connections=kept):
            writer.write(conns[conn.id], log_ns, raw)
            counts[rename.get(conn.topic, conn.topic)] += 1
    return counts
