"""Restarts that heal, over real DDS: when the orientation's publisher is another one (a restarted
orientation node: its sequence numbers start over, its filter's heading is its own) the fusion
does not carry on with the old anchor — it publishes nothing until the next door fix, counts the
restart on `/diagnostics` and reports itself degraded (no fix yet) meanwhile."""

from __future__ import annotations

import time

import numpy as np
import pytest

from cityar_testing.node_process import start_node, stop_node

pytestmark = pytest.mark.graph

S = 1_000_000_000
T0_NS = 1_700_000_000 * S
SAMPLE_NS = 5_000_000


def _imu(stamp_ns: int):
    from sensor_msgs.msg import Imu

    msg = Imu()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, S)
    msg.header.frame_id = "phone_imu"
    msg.orientation.w = 1.0
    msg.orientation_covariance = (np.eye(3) * 1e-4).ravel().tolist()
    msg.linear_acceleration.z = 9.81
    return msg


def _anchor(stamp_ns: int):
    from geometry_msgs.msg import PoseWithCovarianceStamped

    msg = PoseWithCovarianceStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, S)
    msg.header.frame_id = "map"
    msg.pose.pose.orientation.w = 1.0
    msg.pose.covariance = (np.eye(6) * 1e-4).ravel().tolist()
    return msg


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * S + msg.header.stamp.nanosec


def _fusion_status(listener) -> tuple[int, str, dict[str, str]] | None:
    """The fusion's latest DiagnosticStatus: level, message, values."""
    for msg in reversed(listener.messages["/diagnostics"]):
        for s in msg.status:
            if s.name == "fusion":
                return s.level[0], s.message, {kv.key: kv.value for kv in s.values}
    return None


def test_fusion_re_anchors_after_the_orientation_publisher_restarted(
    ros_env: dict[str, str],
) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu

    from cityar_testing.ros_listener import Listener

    node = start_node("cityar_tracker.fusion.fusion_node", ros_env)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    listened = {"/cityar/camera_pose": PoseStamped, "/diagnostics": DiagnosticArray}
    try:
        with Listener(ros_env, listened) as listener:
            anchor_pub = listener.node.create_publisher(
                PoseWithCovarianceStamped, "/cityar/absolute_pose", qos
            )

            def orientation_publisher():
                pub = listener.node.create_publisher(Imu, "/cityar/imu/data", qos)
                assert listener.wait_for(lambda: pub.get_subscription_count() > 0, 30.0), stop_node(
                    node
                )
                return pub

            def feed(pub, first_ns: int, n: int) -> int:
                for k in range(n):
                    pub.publish(_imu(first_ns + k * SAMPLE_NS))
                    time.sleep(0.003)
                return first_ns + n * SAMPLE_NS

            first = orientation_publisher()
            assert listener.wait_for(lambda: anchor_pub.get_subscription_count() > 0, 30.0)
            stamp = T0_NS
            deadline = time.monotonic() + 20.0
            while not listener.count("/cityar/camera_pose") and time.monotonic() < deadline:
                stamp = feed(first, stamp, 20)
                anchor_pub.publish(_anchor(stamp - 10 * SAMPLE_NS))
                time.sleep(0.05)
            stamp = feed(first, stamp, 20)
            assert listener.wait_for(
                lambda: (
                    _stamp_ns(listener.messages["/cityar/camera_pose"][-1]) >= stamp - SAMPLE_NS
                ),
                10.0,
            ), stop_node(node)
            # The orientation node restarts: another publisher, its numbers from 1 again.
            listener.node.destroy_publisher(first)
            second = orientation_publisher()
            restart_ns = stamp
            stamp = feed(second, stamp, 100)
            assert listener.wait_for(
                lambda: (
                    (_fusion_status(listener) or (0, "", {}))[2].get("orientation_restarts") == "1"
                ),
                10.0,
            ), (_fusion_status(listener), stop_node(node))
            after = [
                m
                for m in listener.messages["/cityar/camera_pose"]
                if _stamp_ns(m) >= restart_ns + SAMPLE_NS
            ]
            assert not after, "the fusion kept the old anchor after the orientation restarted"
            assert listener.wait_for(
                lambda: "no fix yet" in (_fusion_status(listener) or (0, "", {}))[1], 5.0
            ), _fusion_status(listener)
            assert _fusion_status(listener)[0] == 1
            anchor_pub.publish(_anchor(stamp - 10 * SAMPLE_NS))
            time.sleep(0.1)
            stamp = feed(second, stamp, 20)
            assert listener.wait_for(
                lambda: _stamp_ns(listener.messages["/cityar/camera_pose"][-1]) > restart_ns,
                10.0,
            ), stop_node(node)
    finally:
        stop_node(node)
