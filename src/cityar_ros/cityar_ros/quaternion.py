"""Unit quaternions in the cores' order ``(w, x, y, z)`` (Hamilton, rotating ``<from>`` into
``<to>`` like the matching matrix; docs/CONVENTIONS.md). ROS messages carry ``(x, y, z, w)``:
``cityar_ros.ros_conversions`` converts them at the node shell; scipy is called with
``scalar_first=True``."""

from __future__ import annotations

import numpy as np


def multiply_wxyz(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` (the rotation q, then p)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )
