"""Angles between the z-up frames of the fusion (``map`` and the orientation filter's
``world``): yaw of a rotation, the turn about the vertical between two attitudes, wrapping."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from cityar_ros.quaternion import multiply_wxyz


def yaw_of(r: Rotation) -> float:
    """Rotation about z (rad) of a rotation between two z-up frames (its x axis's azimuth)."""
    m = r.as_matrix()
    return float(np.arctan2(m[1, 0], m[0, 0]))


def world_z_turn(q0_wxyz: np.ndarray, q1_wxyz: np.ndarray) -> float:
    """The turn about the world's z from attitude q0 to q1 (world_from_body, rad): the twist
    about z of q1·q0⁻¹ (once per orientation sample)."""
    w0, x0, y0, z0 = q0_wxyz
    w, _, _, z = multiply_wxyz(q1_wxyz, (w0, -x0, -y0, -z0))
    return wrap_rad(2.0 * math.atan2(z, w))


def wrap_rad(angle_rad: float) -> float:
    """``angle_rad`` brought into [-π, π]."""
    return float(np.arctan2(np.sin(angle_rad), np.cos(angle_rad)))
