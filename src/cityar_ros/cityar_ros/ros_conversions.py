"""Message ↔ numpy conversions shared by the node shells (ROS quaternions are x y z w; cores use
w x y z, docs/CONVENTIONS.md)."""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, Quaternion
from scipy.spatial.transform import Rotation


def stamp_to_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(stamp_ns: int) -> Time:
    return Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def quat_msg_to_wxyz(q: Quaternion) -> np.ndarray:
    return np.array([q.w, q.x, q.y, q.z])


def pose_msg_to_rt(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """(r_parent_from_child 3×3, p_parent_child_m 3) of a Pose."""
    q = pose.orientation
    r = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    p = np.array([pose.position.x, pose.position.y, pose.position.z])
    return r, p


def rt_to_pose_msg(r: np.ndarray, p: np.ndarray) -> Pose:
    x, y, z, w = Rotation.from_matrix(r).as_quat()
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (
        float(x),
        float(y),
        float(z),
        float(w),
    )
    return pose
