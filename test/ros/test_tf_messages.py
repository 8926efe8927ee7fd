"""TF messages on plain data: a transform carries the child's pose in the parent (a point of the
child frame maps like ``t_parent_from_child``), the phone's camera → IMU mounting per screen
orientation, and the latched QoS of /tf_static."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from scipy.spatial.transform import Rotation

from cityar_ros.phone_frames import t_cam_from_imu
from cityar_ros.tf_messages import STATIC_TF_QOS, camera_imu_static_tf, transform_stamped


def _matrix(tf) -> np.ndarray:
    q, p = tf.transform.rotation, tf.transform.translation
    t = np.eye(4)
    t[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    t[:3, 3] = [p.x, p.y, p.z]
    return t


def test_a_transform_carries_the_childs_pose_in_the_parent() -> None:
    t_map_from_cam = np.eye(4)
    t_map_from_cam[:3, :3] = Rotation.from_euler("zyx", [30, -10, 5], degrees=True).as_matrix()
    t_map_from_cam[:3, 3] = [12.5, -3.0, 1.6]
    tf = transform_stamped("map", "camera_optical", t_map_from_cam, 1_700_000_000_123_456_789)
    assert (tf.header.frame_id, tf.child_frame_id) == ("map", "camera_optical")
    assert (tf.header.stamp.sec, tf.header.stamp.nanosec) == (1_700_000_000, 123_456_789)
    np.testing.assert_allclose(_matrix(tf), t_map_from_cam, atol=1e-12)


@pytest.mark.parametrize("screen", ["portrait", "landscape"])
def test_the_static_mounting_maps_imu_points_into_the_camera(screen: str) -> None:
    msg = camera_imu_static_tf(screen, "camera_optical", "phone_imu", 0)
    (tf,) = msg.transforms
    assert (tf.header.frame_id, tf.child_frame_id) == ("camera_optical", "phone_imu")
    np.testing.assert_allclose(_matrix(tf), t_cam_from_imu(screen), atol=1e-12)
    # The phone's back (−z_imu) is where the camera looks (+z_cam).
    forward_cam = _matrix(tf)[:3, :3] @ np.array([0.0, 0.0, -1.0])
    np.testing.assert_allclose(forward_cam, [0.0, 0.0, 1.0], atol=1e-12)


def test_static_transforms_are_latched_as_tf2_does() -> None:
    assert STATIC_TF_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert STATIC_TF_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert STATIC_TF_QOS.depth == 1
