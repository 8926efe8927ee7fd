"""The phone's fixed frames: the rear camera's mounting in the IMU's device frame.

``phone_imu`` is Android's device frame (x right, y to the top of the screen, z out of the
screen); the rear camera looks along −z_imu. The mounting depends on the screen orientation and
is a parameter of every node that needs it, never a constant in a callback (docs/CONVENTIONS.md).
"""

from __future__ import annotations

import numpy as np

from cityar_ros.errors import RosError

SCREEN_ORIENTATIONS = ("portrait", "landscape")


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
        raise RosError(f"screen orientation must be portrait or landscape, got {screen!r}")
    t = np.eye(4)
    t[:3, :3] = r
    return t
