"""Fusion node: `/cityar/absolute_pose` anchors (door fixes) and `/cityar/tracked_pose` (model-edge
tracking from this node's own prediction, taken as the new estimate) + `/cityar/imu/data`
rotation (+ `/cityar/position`) → `/cityar/camera_pose` and `/tf` (map → camera_optical) at IMU
rate — while the node keeps up: on samples it takes more than 20 ms after their arrival, every
50 ms at least. The algorithm is ``pose_fusion.PoseFusion``; this shell only converts messages
and parameters."""

from __future__ import annotations

import sys
import time

import numpy as np

from cityar_ros import topics

# A sample taken this long (ns) after it arrived finds the node behind: then the newest pose
# goes out at this interval (ns) only, until it has caught up.
MAX_BACKLOG_NS = 20_000_000
MIN_PUBLISH_INTERVAL_NS = 50_000_000


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu
    from tf2_msgs.msg import TFMessage

    from cityar_ros.phone_frames import t_cam_from_imu
    from cityar_ros.ros_conversions import (
        ns_to_stamp,
        pose_msg_to_rt,
        quat_msg_to_wxyz,
        rt_to_pose_msg,
        stamp_to_ns,
    )
    from cityar_ros.ros_env import apply_to_current_process, spin_until_shutdown
    from cityar_tracker.fusion.pose_fusion import PoseFusion

    apply_to_current_process()
    rclpy.init(args=sys.argv if argv is None else argv)
    node = rclpy.create_node("fusion")
    log = node.get_logger()
    screen = node.declare_parameter("screen_orientation", "portrait").value
    fixed_frame = node.declare_parameter("fixed_frame", "map").value
    camera_frame = node.declare_parameter("camera_frame", "camera_optical").value
    publish_tf = node.declare_parameter("publish_tf", True).value
    use_coarse = node.declare_parameter("use_coarse_position", True).value
    fusion = PoseFusion(t_cam_from_imu(screen)[:3, :3])

    reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    pose_pub = node.create_publisher(PoseStamped, topics.CAMERA_POSE, reliable)
    cov_pub = node.create_publisher(
        PoseWithCovarianceStamped, topics.CAMERA_POSE_WITH_COVARIANCE, reliable
    )
    tf_pub = node.create_publisher(TFMessage, "/tf", 100) if publish_tf else None

    # A sample taken in while behind is published by the timer (the newest at most 50 ms late).
    unpublished = [False]

    def on_imu(msg: Imu, info: dict) -> None:
        q = quat_msg_to_wxyz(msg.orientation)
        if not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1.0) > 1e-3:
            return
        a = msg.linear_acceleration
        force = np.array([a.x, a.y, a.z])
        # An all-zero reading is "not measured" (a publisher without an accelerometer).
        usable = bool(np.all(np.isfinite(force)) and np.any(force))
        fusion.add_orientation(stamp_to_ns(msg.header.stamp), q, force if usable else None)
        # Every sample goes into the fusion, but a pose goes out only for those the node is not
        # behind on: publishing each of a backlog costs ~4x taking it in, and on a starved CPU
        # the backlog then only grew (the fused pose 1.3 s late in a demo at load 2.7, most
        # camera frames without an overlay).
        now_ns = time.time_ns()
        if now_ns - (int(info.get("received_timestamp", 0)) or now_ns) > MAX_BACKLOG_NS:
            unpublished[0] = True
            return
        publish_current()

    def publish_current() -> None:
        unpublished[0] = False
        fused = fusion.current()
        if fused is None:
            return
        pose = rt_to_pose_msg(fused.r_map_from_cam, fused.p_map_cam_m)
        out = PoseStamped()
        out.header.stamp = ns_to_stamp(fused.stamp_ns)
        out.header.frame_id = fixed_frame
        out.pose = pose
        pose_pub.publish(out)
        cov = PoseWithCovarianceStamped()
        cov.header = out.header
        cov.pose.pose = pose
        cov.pose.covariance = fused.covariance.ravel().tolist()
        cov_pub.publish(cov)
        if tf_pub is not None:
            tf = TransformStamped()
            tf.header = out.header
            tf.child_frame_id = camera_frame
            tf.transform.translation.x = pose.position.x
            tf.transform.translation.y = pose.position.y
            tf.transform.translation.z = pose.position.z
            tf.transform.rotation = pose.orientation
            tf_pub.publish(TFMessage(transforms=[tf]))

    def publish_if_behind() -> None:
        if unpublished[0]:
            publish_current()

    def on_anchor(msg: PoseWithCovarianceStamped, tracked: bool = False) -> None:
        r, p = pose_msg_to_rt(msg.pose.pose)
        cov = np.array(msg.pose.covariance, dtype=np.float64).reshape(6, 6)
        if not fusion.add_anchor(stamp_to_ns(msg.header.stamp), r, p, cov, tracked):
            log.warning(
                "absolute pose older than the orientation buffer (or before any IMU): dropped"
            )

    def on_position(msg: PoseWithCovarianceStamped) -> None:
        p = msg.pose.pose.position
        fusion.add_coarse_position(stamp_to_ns(msg.header.stamp), np.array([p.x, p.y, p.z]))

    # Best effort matches any orientation publisher; a deep queue rides out a busy CPU without
    # dropping samples (every sample goes into the fusion).
    imu_qos = QoSProfile(depth=400, reliability=ReliabilityPolicy.BEST_EFFORT)
    node.create_subscription(Imu, topics.ORIENTATION, on_imu, imu_qos)
    node.create_subscription(PoseWithCovarianceStamped, topics.ABSOLUTE_POSE, on_anchor, reliable)
    node.create_subscription(
        PoseWithCovarianceStamped,
        topics.TRACKED_POSE,
        lambda msg: on_anchor(msg, tracked=True),
        reliable,
    )
    if use_coarse:
        node.create_subscription(PoseWithCovarianceStamped, topics.POSITION, on_position, reliable)
    node.create_timer(MIN_PUBLISH_INTERVAL_NS / 1e9, publish_if_behind)
    log.info(f"fusing into {fixed_frame} -> {camera_frame} ({screen})")
    spin_until_shutdown(node)
    return 0


if __name__ == "__main__":
    sys.exit(main())
