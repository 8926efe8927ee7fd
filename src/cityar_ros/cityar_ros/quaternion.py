"""Unit quaternions in the cores' order ``(w, x, y, z)`` (Hamilton, rotating ``<from>`` into
``<to>`` like the matching matrix; docs/CONVENTIONS.md). ROS messages and scipy's default carry
``(x, y, z, w)``: the conversions are here, at one place."""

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


def xyzw_from_wxyz(q_wxyz: np.ndarray) -> np.ndarray:
    """The same quaternion scalar-last (ROS messages, scipy's default)."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    return q[..., [1, 2, 3, 0]]


def wxyz_from_xyzw(q_xyzw: np.ndarray) -> np.ndarray:
    """The same quaternion scalar-first (the cores' order)."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    return q[..., [3, 0, 1, 2]]
