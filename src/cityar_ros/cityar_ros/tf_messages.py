"""TF messages of the graph's frames (docs/ARCHITECTURE.md, Frames): a rigid transform as a
``geometry_msgs/TransformStamped``, the phone's fixed camera ↔ IMU mounting for `/tf_static`, and
the QoS tf2's static broadcaster latches them with (a viewer started later still gets them)."""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import TransformStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from tf2_msgs.msg import TFMessage

from cityar_ros.phone_frames import t_cam_from_imu
from cityar_ros.ros_conversions import ns_to_stamp, rt_to_pose_msg

# tf2_ros.StaticTransformBroadcaster's profile: reliable, transient local, the last message kept.
STATIC_TF_QOS = QoSProfile(
    depth=1,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


def transform_stamped(
    parent: str, child: str, t_parent_from_child: np.ndarray, stamp_ns: int
) -> TransformStamped:
    """The transform ``parent`` → ``child``: the child's pose in the parent, i.e. the 4×4
    ``t_parent_from_child`` (metres), stamped ``stamp_ns``."""
    pose = rt_to_pose_msg(t_parent_from_child[:3, :3], t_parent_from_child[:3, 3])
    tf = TransformStamped()
    tf.header.stamp = ns_to_stamp(stamp_ns)
    tf.header.frame_id = parent
    tf.child_frame_id = child
    tf.transform.translation.x = pose.position.x
    tf.transform.translation.y = pose.position.y
    tf.transform.translation.z = pose.position.z
    tf.transform.rotation = pose.orientation
    return tf


def camera_imu_static_tf(
    screen: str, camera_frame: str, imu_frame: str, stamp_ns: int
) -> TFMessage:
    """`/tf_static` for the phone's mounting at ``screen`` orientation: ``camera_frame`` →
    ``imu_frame`` is ``t_cam_from_imu`` (the IMU's pose in the camera). The camera is the parent
    because the fusion's `/tf` already gives it one (``map``), and a frame has a single parent."""
    return TFMessage(
        transforms=[transform_stamped(camera_frame, imu_frame, t_cam_from_imu(screen), stamp_ns)]
    )
