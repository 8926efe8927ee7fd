"""Fusion node: `/cityar/absolute_pose` anchors (door fixes) and `/cityar/tracked_pose` (model-edge
tracking from this node's own prediction, taken as the new estimate) + `/cityar/imu/data`
rotation (+ `/cityar/position`) → `/cityar/camera_pose` and `/tf` (map → camera_optical) at IMU
rate — while the node keeps up: on samples it takes more than 20 ms after their arrival, every
50 ms at least. The algorithm is ``pose_fusion.PoseFusion``, what goes out when is
``fusion_session.FusionSession``; this shell only converts messages and parameters.

Parameters: ``screen_orientation`` (portrait | landscape: t_cam_from_imu), ``fixed_frame``,
``camera_frame``, ``publish_tf`` (also the fixed ``camera_frame`` → ``imu_frame`` mounting on
`/tf_static`, latched), ``imu_frame`` (phone_imu), ``use_coarse_position`` (subscribe to
`/cityar/position`), ``camera_time_offset`` (s: the IMU clock minus the camera clock; an anchor
image stamped t gets the orientation at t + offset; logged at start).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu
from tf2_msgs.msg import TFMessage

from cityar_ros import topics
from cityar_ros.diagnostics_publisher import DiagnosticsPublisher
from cityar_ros.input_validation import (
    DropReason,
    InputGuard,
    PublisherSequence,
    finite_problem,
    frame_problem,
    quaternion_problem,
)
from cityar_ros.message_validation import pose_message_problem
from cityar_ros.ros_conversions import (
    ns_to_stamp,
    pose_msg_to_rt,
    quat_msg_to_wxyz,
    rt_to_pose_msg,
    stamp_to_ns,
)
from cityar_ros.wall_timer import create_wall_timer
from cityar_tracker.fusion.fusion_session import (
    MIN_PUBLISH_INTERVAL_NS,
    FusionSession,
    Publication,
)


class FusionNode:
    """The session's ROS shell on ``node``: its publishers, subscriptions and timer; each
    callback validates and converts the message (``input_validation``), calls the session and
    publishes what it returns. When the inputs' time jumps back (a looped bag) the fusion
    starts over from ``new_session``: no heading of the old time line carries into the new; so it
    does when the orientation's publisher restarted (its sequence numbers start over), whose
    new filter's heading the old anchor does not fit."""

    def __init__(
        self, node: Node, new_session: Callable[[], FusionSession], use_coarse_position: bool
    ) -> None:
        self._new_session = new_session
        session = new_session()
        self._session = session
        self._log = node.get_logger()
        self.guard = InputGuard()
        self._writers = PublisherSequence()
        DiagnosticsPublisher(
            node,
            self.guard,
            degraded=lambda: self._session.degraded(),
            extra=lambda: {
                "orientation_restarts": str(self._writers.restarts.get(topics.ORIENTATION, 0))
            },
        )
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
        create_wall_timer(node, MIN_PUBLISH_INTERVAL_NS / 1e9, self.on_timer)

    def _accept(self, stream: str, header: Any, problem: DropReason | None) -> bool:
        if not self.guard.accept(stream, problem, stamp_to_ns(header.stamp)):
            return False
        if self.guard.take_restart():
            self._session = self._new_session()
            self._log.warning(f"{stream}: time jumped back; fusion restarted (no anchor)")
        return True

    def on_imu(self, msg: Imu, info: dict[str, Any]) -> None:
        """An orientation sample; ``info`` (rclpy's message info) holds its reception time."""
        o = msg.orientation
        problem = quaternion_problem([o.x, o.y, o.z, o.w]) or self.guard.frames.problem(
            topics.ORIENTATION, msg.header.frame_id
        )
        if not self._accept(topics.ORIENTATION, msg.header, problem):
            return
        if self._writers.restarted(topics.ORIENTATION, info.get("publication_sequence_number")):
            # A restarted orientation node's filter has a heading of its own: the anchor's
            # yaw offset no longer holds, so the fusion waits for the next fix.
            self._session = self._new_session()
            self._log.warning(
                "orientation publisher restarted: fusion re-anchors (no pose until the next fix)"
            )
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
        if self._accept(
            topics.ABSOLUTE_POSE, msg.header, pose_message_problem(msg, self._session.fixed_frame)
        ):
            self._anchor(msg, tracked=False)

    def on_tracked_pose(self, msg: PoseWithCovarianceStamped) -> None:
        if self._accept(
            topics.TRACKED_POSE, msg.header, pose_message_problem(msg, self._session.fixed_frame)
        ):
            self._anchor(msg, tracked=True)

    def on_position(self, msg: PoseWithCovarianceStamped) -> None:
        p = msg.pose.pose.position
        problem = finite_problem([p.x, p.y, p.z]) or frame_problem(
            msg.header.frame_id, self._session.fixed_frame
        )
        if not self._accept(topics.POSITION, msg.header, problem):
            return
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
    from cityar_ros.tf_messages import STATIC_TF_QOS, camera_imu_static_tf
    from cityar_tracker.fusion.pose_fusion import FusionConfig, PoseFusion

    node = start_node("fusion", argv)
    screen = node.declare_parameter("screen_orientation", "portrait").value
    fixed_frame = node.declare_parameter("fixed_frame", "map").value
    camera_frame = node.declare_parameter("camera_frame", "camera_optical").value
    publish_tf = node.declare_parameter("publish_tf", True).value
    use_coarse = node.declare_parameter("use_coarse_position", True).value
    offset_s = float(node.declare_parameter("camera_time_offset", 0.0).value)

    def new_session() -> FusionSession:
        return FusionSession(
            PoseFusion(t_cam_from_imu(screen)[:3, :3], FusionConfig(camera_time_offset_s=offset_s)),
            fixed_frame,
            camera_frame,
            bool(publish_tf),
            clock_ns=time.time_ns,
        )

    # The node's subscriptions and timer hold the shell's callbacks, and with them the shell.
    FusionNode(node, new_session, use_coarse_position=bool(use_coarse))
    if publish_tf:
        imu_frame = node.declare_parameter("imu_frame", "phone_imu").value
        static_tf = node.create_publisher(TFMessage, topics.TF_STATIC, STATIC_TF_QOS)
        static_tf.publish(
            camera_imu_static_tf(
                screen, camera_frame, imu_frame, node.get_clock().now().nanoseconds
            )
        )
    node.get_logger().info(
        f"fusing into {fixed_frame} -> {camera_frame} ({screen}), camera-IMU time offset "
        f"{offset_s * 1e3:+.1f} ms"
    )
    spin_until_shutdown(node)
    return 0


if __name__ == "__main__":
    sys.exit(main())
