"""Fusion node: `/cityar/absolute_pose` anchors (door fixes) and `/cityar/tracked_pose` (model-edge
tracking from this node's own prediction, taken as the new estimate) + `/cityar/imu/data`
rotation (+ `/cityar/position`) → `/cityar/camera_pose` and `/tf` (map → camera_optical) at IMU
rate — while the node keeps up: on samples it takes more than 20 ms after their arrival, every
50 ms at least. The algorithm is ``pose_fusion.PoseFusion``, what goes out when is
``fusion_session.FusionSession``; this shell only converts messages and parameters.

Parameters: ``screen_orientation`` (portrait | landscape: t_cam_from_imu), ``fixed_frame``,
``camera_frame``, ``publish_tf``, ``use_coarse_position`` (subscribe to `/cityar/position`),
``camera_time_offset`` (s: the IMU clock minus the camera clock; an anchor image stamped t gets
the orientation at t + offset; logged at start).
"""

from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu
from tf2_msgs.msg import TFMessage

from cityar_ros import topics
from cityar_ros.ros_conversions import (
    ns_to_stamp,
    pose_msg_to_rt,
    quat_msg_to_wxyz,
    rt_to_pose_msg,
    stamp_to_ns,
)
from cityar_tracker.fusion.fusion_session import (
    MIN_PUBLISH_INTERVAL_NS,
    FusionSession,
    Publication,
)


class FusionNode:
    """The session's ROS shell on ``node``: its publishers, subscriptions and timer; each
    callback converts the message, calls the session and publishes what it returns."""

    def __init__(self, node: Node, session: FusionSession, use_coarse_position: bool) -> None:
        self._session = session
        self._log = node.get_logger()
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self._pose_pub = node.create_publisher(PoseStamped, topics.CAMERA_POSE, reliable)
        self._cov_pub = node.create_publisher(
            PoseWithCovarianceStamped, topics.CAMERA_POSE_WITH_COVARIANCE, reliable
        )
        self._tf_pub = (
            node.create_publisher(TFMessage, topics.TF, 100) if session.publish_tf else None
        )
        # Best effort matches any orientation publisher; a deep queue rides out a busy CPU
        # without dropping samples (every sample goes into the fusion).
        imu_qos = QoSProfile(depth=400, reliability=ReliabilityPolicy.BEST_EFFORT)
        node.create_subscription(Imu, topics.ORIENTATION, self.on_imu, imu_qos)
        node.create_subscription(
            PoseWithCovarianceStamped, topics.ABSOLUTE_POSE, self.on_absolute_pose, reliable
        )
        node.create_subscription(
            PoseWithCovarianceStamped, topics.TRACKED_POSE, self.on_tracked_pose, reliable
        )
        if use_coarse_position:
            node.create_subscription(
                PoseWithCovarianceStamped, topics.POSITION, self.on_position, reliable
            )
        node.create_timer(MIN_PUBLISH_INTERVAL_NS / 1e9, self.on_timer)

    def on_imu(self, msg: Imu, info: dict[str, Any]) -> None:
        """An orientation sample; ``info`` (rclpy's message info) holds its reception time."""
        a = msg.linear_acceleration
        out = self._session.on_orientation(
            stamp_to_ns(msg.header.stamp),
            quat_msg_to_wxyz(msg.orientation),
            np.array([a.x, a.y, a.z]),
            int(info.get("received_timestamp", 0)),
        )
        if out is not None:
            self._publish(out)

    def on_timer(self) -> None:
        out = self._session.on_timer()
        if out is not None:
            self._publish(out)

    def on_absolute_pose(self, msg: PoseWithCovarianceStamped) -> None:
        self._anchor(msg, tracked=False)

    def on_tracked_pose(self, msg: PoseWithCovarianceStamped) -> None:
        self._anchor(msg, tracked=True)

    def on_position(self, msg: PoseWithCovarianceStamped) -> None:
        p = msg.pose.pose.position
        self._session.on_position(stamp_to_ns(msg.header.stamp), np.array([p.x, p.y, p.z]))

    def _anchor(self, msg: PoseWithCovarianceStamped, tracked: bool) -> None:
        try:
            r, p = pose_msg_to_rt(msg.pose.pose)
        except ValueError as err:  # scipy: a zero-norm quaternion
            self._log.warning(f"absolute pose dropped: {err}", throttle_duration_sec=5.0)
            return
        cov = np.array(msg.pose.covariance, dtype=np.float64).reshape(6, 6)
        if not self._session.on_anchor(stamp_to_ns(msg.header.stamp), r, p, cov, tracked):
            self._log.warning(self._session.last_drop, throttle_duration_sec=5.0)

    def _publish(self, out: Publication) -> None:
        fused = out.pose
        pose = rt_to_pose_msg(fused.r_map_from_cam, fused.p_map_cam_m)
        stamped = PoseStamped()
        stamped.header.stamp = ns_to_stamp(fused.stamp_ns)
        stamped.header.frame_id = out.frame_id
        stamped.pose = pose
        self._pose_pub.publish(stamped)
        cov = PoseWithCovarianceStamped()
        cov.header = stamped.header
        cov.pose.pose = pose
        cov.pose.covariance = fused.covariance.ravel().tolist()
        self._cov_pub.publish(cov)
        if out.tf_child_frame_id is not None and self._tf_pub is not None:
            tf = TransformStamped()
            tf.header = stamped.header
            tf.child_frame_id = out.tf_child_frame_id
            tf.transform.translation.x = pose.position.x
            tf.transform.translation.y = pose.position.y
            tf.transform.translation.z = pose.position.z
            tf.transform.rotation = pose.orientation
            self._tf_pub.publish(TFMessage(transforms=[tf]))


def main(argv: list[str] | None = None) -> int:
    from cityar_ros.phone_frames import t_cam_from_imu
    from cityar_ros.ros_env import spin_until_shutdown, start_node
    from cityar_tracker.fusion.pose_fusion import FusionConfig, PoseFusion

    node = start_node("fusion", argv)
    screen = node.declare_parameter("screen_orientation", "portrait").value
    fixed_frame = node.declare_parameter("fixed_frame", "map").value
    camera_frame = node.declare_parameter("camera_frame", "camera_optical").value
    publish_tf = node.declare_parameter("publish_tf", True).value
    use_coarse = node.declare_parameter("use_coarse_position", True).value
    offset_s = float(node.declare_parameter("camera_time_offset", 0.0).value)
    session = FusionSession(
        PoseFusion(t_cam_from_imu(screen)[:3, :3], FusionConfig(camera_time_offset_s=offset_s)),
        fixed_frame,
        camera_frame,
        bool(publish_tf),
        clock_ns=time.time_ns,
    )
    # The node's subscriptions and timer hold the shell's callbacks, and with them the shell.
    FusionNode(node, session, use_coarse_position=bool(use_coarse))
    node.get_logger().info(
        f"fusing into {fixed_frame} -> {camera_frame} ({screen}), camera-IMU time offset "
        f"{offset_s * 1e3:+.1f} ms"
    )
    spin_until_shutdown(node)
    return 0


if __name__ == "__main__":
    sys.exit(main())
