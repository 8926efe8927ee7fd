"""The fusion node in a real ROS 2 graph: paced orientation samples come out as fused poses, one
each (the IMU rate the contract names); after a burst the node has fallen behind on, the newest
sample's pose still goes out (the node publishes only the samples it is not behind on)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from cityar_testing.node_process import start_node, stop_node

pytestmark = pytest.mark.graph

T0_NS = 1_700_000_000 * 10**9
SAMPLE_NS = 5_000_000  # 200 Hz of data


def _imu(stamp_ns: int):
    from sensor_msgs.msg import Imu

    msg = Imu()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    msg.header.frame_id = "phone_imu"
    # A slow turn about the vertical; the accelerometer at rest.
    half = 0.5 * 0.2 * (stamp_ns - T0_NS) / 1e9
    msg.orientation.z, msg.orientation.w = float(np.sin(half)), float(np.cos(half))
    msg.linear_acceleration.z = 9.81
    return msg


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def test_paced_samples_each_give_a_pose_and_a_burst_ends_current(ros_env: dict[str, str]) -> None:
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu

    from cityar_testing.ros_listener import Listener

    node = start_node("cityar_tracker.fusion.fusion_node", ros_env)
    try:
        with Listener(ros_env, {"/cityar/camera_pose": PoseStamped}) as listener:
            qos = QoSProfile(depth=4000, reliability=ReliabilityPolicy.RELIABLE)
            imu_pub = listener.node.create_publisher(Imu, "/cityar/imu/data", qos)
            anchor_pub = listener.node.create_publisher(
                PoseWithCovarianceStamped, "/cityar/absolute_pose", qos
            )
            assert listener.wait_for(
                lambda: imu_pub.get_subscription_count() and anchor_pub.get_subscription_count(),
                30.0,
            ), stop_node(node)
            stamp = T0_NS
            # Orientation, then an anchor inside it, again until the first pose comes out: the
            # first best-effort samples may go before the node's subscription has matched, and
            # an anchor older than every sample the node has is dropped.
            deadline = time.monotonic() + 20.0
            while not listener.count("/cityar/camera_pose") and time.monotonic() < deadline:
                for _ in range(20):
                    imu_pub.publish(_imu(stamp))
                    stamp += SAMPLE_NS
                    time.sleep(0.002)
                anchor = PoseWithCovarianceStamped()
                anchor.header.stamp.sec, anchor.header.stamp.nanosec = divmod(
                    stamp - 10 * SAMPLE_NS, 10**9
                )
                anchor.header.frame_id = "map"
                anchor.pose.pose.orientation.w = 1.0
                anchor.pose.covariance = (np.eye(6) * 1e-4).ravel().tolist()
                anchor_pub.publish(anchor)
                time.sleep(0.05)
            assert listener.count("/cityar/camera_pose"), stop_node(node)
            first_paced = stamp
            paced = []
            for _ in range(200):  # 100 samples a second: a node keeping up publishes each
                imu_pub.publish(_imu(stamp))
                paced.append(stamp)
                stamp += SAMPLE_NS
                time.sleep(0.01)
            assert listener.wait_for(
                lambda: (
                    listener.count("/cityar/camera_pose")
                    and _stamp_ns(listener.messages["/cityar/camera_pose"][-1]) >= paced[-1]
                ),
                10.0,
            ), stop_node(node)
            got = {_stamp_ns(m) for m in listener.messages["/cityar/camera_pose"]}
            assert len(got & set(paced)) >= 0.9 * len(paced)
            burst = [stamp + i * SAMPLE_NS for i in range(3000)]
            for s in burst:
                imu_pub.publish(_imu(s))
            assert listener.wait_for(
                lambda: _stamp_ns(listener.messages["/cityar/camera_pose"][-1]) == burst[-1],
                20.0,
            ), stop_node(node)
            stamps = [_stamp_ns(m) for m in listener.messages["/cityar/camera_pose"]]
            assert np.all(np.diff(stamps) > 0)
            assert set(stamps) <= set(paced) | set(burst) | set(
                range(T0_NS, first_paced, SAMPLE_NS)
            )
    finally:
        stop_node(node)
