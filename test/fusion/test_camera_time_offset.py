"""The camera-IMU time offset: an anchor image stamped on a camera clock that runs behind the
IMU's is related to the orientation at its stamp plus the configured offset."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from cityar_ros.phone_frames import t_cam_from_imu
from cityar_tracker.fusion.pose_fusion import FusionConfig, PoseFusion

R_CAM_FROM_IMU = t_cam_from_imu("portrait")[:3, :3]
OFFSET_S = 0.04  # the camera's stamps 40 ms behind the IMU's


def _truth_map_from_imu(t_s: float) -> Rotation:
    """Upright, turning about the vertical at up to 60 deg/s."""
    return Rotation.from_euler("z", 30.0 * np.sin(2.0 * t_s), degrees=True) * Rotation.from_euler(
        "x", 90.0, degrees=True
    )


def _error_deg(config: FusionConfig) -> float:
    """The camera's rotation error (deg) 1 s after one anchor of the image taken at 1 s."""
    fusion = PoseFusion(R_CAM_FROM_IMU, config)
    r_imu_from_cam = Rotation.from_matrix(R_CAM_FROM_IMU).inv()
    for k in range(400):  # 200 Hz for 2 s
        t_s = k * 0.005
        fusion.add_orientation(
            round(t_s * 1e9), _truth_map_from_imu(t_s).as_quat(scalar_first=True)
        )
        if k == 300:  # the anchor arrives 0.5 s late, stamped on the camera clock
            r_map_from_cam = (_truth_map_from_imu(1.0) * r_imu_from_cam).as_matrix()
            camera_stamp_ns = round((1.0 - OFFSET_S) * 1e9)
            assert fusion.add_anchor(camera_stamp_ns, r_map_from_cam, np.zeros(3), np.eye(6) * 1e-4)
    pose = fusion.current()
    assert pose is not None
    truth = _truth_map_from_imu(1.995) * r_imu_from_cam
    return float(np.degrees((Rotation.from_matrix(pose.r_map_from_cam) * truth.inv()).magnitude()))


def test_the_offset_moves_the_anchor_onto_the_imu_clock():
    assert _error_deg(FusionConfig(camera_time_offset_s=OFFSET_S)) < 1e-3
    # Unconfigured, the anchor takes the orientation 40 ms early: 25 deg/s there, ~1 deg off.
    assert _error_deg(FusionConfig()) > 0.8
