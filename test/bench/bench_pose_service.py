"""Bench: `/cityar/estimate_absolute_pose` end to end — a client process calls the absolute pose
node (its own process, real DDS) with each JPEG frame of a door-approach bag and times the round
trip: request out, image decoded, detect, associate, PnP, refine, response back.

Run: ``.venv/bin/pytest test/bench/bench_pose_service.py -s -o addopts=""`` (``CITYAR_BAG``,
``CITYAR_DB`` as in bench_absolute_pose). Before the calls the node gets the orientation it would
have from the filter (the truth's IMU pose on `/cityar/imu/data`). Prints a table; asserts
nothing about time.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from cityar_testing.node_process import start_node, stop_node
from cityar_tracker.graph.graph_scoring import open_bag

REPO = Path(__file__).resolve().parents[2]
BAG = Path(os.environ.get("CITYAR_BAG", REPO / "bags" / "door_approach_lod4"))


def _bag_messages() -> tuple[list, list, object]:
    """(IMU orientations as Imu messages, (CompressedImage, stamp) per frame, CameraInfo)."""
    from geometry_msgs.msg import Quaternion
    from sensor_msgs.msg import CameraInfo, CompressedImage, Imu

    imus, frames, info = [], [], None
    topics = (
        "/ground_truth/imu_pose",
        "/phone/camera/image_raw/compressed",
        "/phone/camera/camera_info",
    )
    with open_bag(BAG) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            if conn.topic == topics[0]:
                imu = Imu()
                imu.header.stamp.sec, imu.header.stamp.nanosec = (
                    m.header.stamp.sec,
                    m.header.stamp.nanosec,
                )
                imu.header.frame_id = "phone_imu"
                o = m.pose.orientation
                imu.orientation = Quaternion(x=o.x, y=o.y, z=o.z, w=o.w)
                imus.append(imu)
            elif conn.topic == topics[1]:
                image = CompressedImage()
                image.header.stamp.sec, image.header.stamp.nanosec = (
                    m.header.stamp.sec,
                    m.header.stamp.nanosec,
                )
                image.header.frame_id = m.header.frame_id
                image.format = m.format
                image.data = bytes(m.data)
                frames.append(image)
            elif info is None:
                info = CameraInfo()
                info.header.frame_id = m.header.frame_id
                info.width, info.height = int(m.width), int(m.height)
                info.distortion_model = m.distortion_model
                info.d = [float(v) for v in m.d]
                info.k = [float(v) for v in m.k]
    return imus, frames, info  # fmt: skip


def test_pose_service_round_trip(shipped_model_db: Path, ros_env: dict[str, str]) -> None:
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from cityar_msgs.srv import EstimateAbsolutePose
    from cityar_ros.ros_env import apply_to_current_process

    # This process is the client: the same domain, range and DDS profile as the node.
    os.environ.update(
        {k: v for k, v in ros_env.items() if k.startswith(("ROS_", "FASTRTPS_", "FASTDDS_"))}
    )
    imus, frames, info = _bag_messages()
    node_proc = start_node(
        "cityar_tracker.absolute_pose.absolute_pose_node", ros_env, "--ros-args", "-p", f"db:={shipped_model_db}",
        "-p", "use_heading:=true", "-p", "heading_sigma:=0.6",
    )  # fmt: skip
    apply_to_current_process()
    rclpy.init()
    node = rclpy.create_node("pose_service_bench")
    try:
        imu_pub = node.create_publisher(
            type(imus[0]), "/cityar/imu/data", QoSProfile(depth=3000, reliability=ReliabilityPolicy.RELIABLE)
        )  # fmt: skip
        client = node.create_client(EstimateAbsolutePose, "/cityar/estimate_absolute_pose")
        deadline = time.monotonic() + 60
        while not client.wait_for_service(timeout_sec=0.5):
            assert time.monotonic() < deadline, "the absolute pose service did not come up"
        while imu_pub.get_subscription_count() == 0:
            rclpy.spin_once(node, timeout_sec=0.1)
        round_trip_ms, node_ms, ok = [], [], 0
        by_stamp = sorted(imus, key=lambda m: (m.header.stamp.sec, m.header.stamp.nanosec))
        sent = 0
        for frame in frames:
            stamp = (frame.header.stamp.sec, frame.header.stamp.nanosec)
            # The orientation up to a little after the frame, as the filter would have it.
            while sent < len(by_stamp) and (
                by_stamp[sent].header.stamp.sec,
                by_stamp[sent].header.stamp.nanosec,
            ) <= (stamp[0], stamp[1] + 50_000_000):
                imu_pub.publish(by_stamp[sent])
                sent += 1
            end = time.monotonic() + 0.05
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.01)
            request = EstimateAbsolutePose.Request()
            request.compressed_image = frame
            request.camera_info = info
            t0 = time.perf_counter()
            future = client.call_async(request)
            # Waiting, not polling: a busy client would take a core from the node.
            rclpy.spin_until_future_complete(node, future, timeout_sec=30.0)
            round_trip_ms.append((time.perf_counter() - t0) * 1000.0)
            response = future.result()
            node_ms.append(response.latency_ms)
            ok += int(response.success)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        stop_node(node_proc)
    rt, nm = np.array(round_trip_ms), np.array(node_ms)
    print(f"\n/cityar/estimate_absolute_pose on {BAG.name}: {len(frames)} calls, {ok} poses")
    print("| ms | median | p95 | max |")
    print("|---|---|---|---|")
    for name, a in (("round trip (client)", rt), ("in the node (decode → response)", nm)):
        print(f"| {name} | {np.median(a):.1f} | {np.percentile(a, 95):.1f} | {a.max():.1f} |")
