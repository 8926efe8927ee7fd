"""The simulated phone's rear camera: the thesis's calibration and the camera ↔ IMU mounting.

Calibration: thesis Table 5.1, Google Nexus 5, calibration C1, measured at 3264×2448 px. Scaling
to another image size scales fx, fy, cx, cy (pixel-centre convention: a pixel at u in the full
image is at (u + 0.5)·s − 0.5 in the scaled one); the distortion coefficients act on normalised
coordinates and do not change. The aspect ratio must stay 4:3 (a crop would move the principal
point, which the thesis does not describe).

Mounting: ``phone_imu`` is Android's device frame (x right, y to the top of the screen, z out of
the screen); the rear camera looks along −z_imu. The mounting per screen orientation is
:func:`t_cam_from_imu`, a parameter of the simulator, never a constant in a callback.
"""

from __future__ import annotations

import numpy as np

from cityar_render.errors import RenderError
from cityar_render.renderer import CameraModel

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
        raise RenderError(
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


def t_cam_from_imu(screen: str = "portrait") -> np.ndarray:
    """4×4 rigid transform ``phone_imu`` → ``camera_optical`` for a screen orientation.

    ``portrait``: image right = x_imu, image down = −y_imu, forward = −z_imu.
    ``landscape``: the phone turned 90° counter-clockwise (its top to the left): image right =
    −y_imu, image down = −x_imu, forward = −z_imu.
    The camera sits at the IMU (the lever arm of a few centimetres is neglected).
    """
    if screen == "portrait":
        r = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    elif screen == "landscape":
        r = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    else:
        raise RenderError(f"screen orientation must be portrait or landscape, got {screen!r}")
    t = np.eye(4)
    t[:3, :3] = r
    return t
