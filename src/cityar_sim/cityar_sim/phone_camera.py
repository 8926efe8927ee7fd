"""The simulated phone's rear camera: the thesis's calibration.

Calibration: thesis Table 5.1, Google Nexus 5, calibration C1, measured at 3264×2448 px. Scaling
to another image size scales fx, fy, cx, cy (pixel-centre convention: a pixel at u in the full
image is at (u + 0.5)·s − 0.5 in the scaled one); the distortion coefficients act on normalised
coordinates and do not change. The aspect ratio must stay 4:3 (a crop would move the principal
point, which the thesis does not describe).

The camera's mounting in the IMU's frame is :func:`cityar_ros.phone_frames.t_cam_from_imu`.
"""

from __future__ import annotations

import numpy as np

from cityar_ros.camera_model import CameraModel
from cityar_sim.errors import SimulationError

# Thesis Table 5.1, Nexus 5, C1 (px at 3264x2448; k1 k2 p1 p2 k3).
NEXUS5_C1_SIZE = (3264, 2448)
NEXUS5_C1_K = np.array(
    [[2841.648444, 0.0, 1648.266667], [0.0, 2841.648444, 1233.133333], [0.0, 0.0, 1.0]]
)
NEXUS5_C1_DIST = np.array([0.06926731, -0.07528287, -0.00030605, 0.00041346, 0.0])


def nexus5_camera(width: int, height: int, distortion: bool = True) -> CameraModel:
    """The Nexus 5 C1 calibration scaled to ``width``×``height`` (4:3, px)."""
    full_w, full_h = NEXUS5_C1_SIZE
    if width <= 0 or height <= 0 or abs(width * full_h - height * full_w) > full_h:
        raise SimulationError(
            f"image size {width}x{height} is not 4:3 like the calibrated camera "
            f"({full_w}x{full_h}); use e.g. 640x480 or 320x240"
        )
    sx, sy = width / full_w, height / full_h
    k = NEXUS5_C1_K.copy()
    k[0, 0] *= sx
    k[1, 1] *= sy
    k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
    k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
    return CameraModel(k=k, width=width, height=height, dist=NEXUS5_C1_DIST if distortion else None)
