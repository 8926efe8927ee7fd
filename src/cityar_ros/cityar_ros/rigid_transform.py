"""Rigid transforms as 4×4 homogeneous float64 matrices, named ``t_<to>_from_<from>``
(docs/CONVENTIONS.md): the one inverse and the one (rotation, translation) pair conversion."""

from __future__ import annotations

import numpy as np


def invert_rigid(t_a_from_b: np.ndarray) -> np.ndarray:
    """``t_b_from_a`` of a rigid ``t_a_from_b`` (exact: the rotation's transpose, no general
    matrix inverse)."""
    r = t_a_from_b[:3, :3]
    out = np.eye(4)
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ t_a_from_b[:3, 3]
    return out


def rigid_from_rt(r_a_from_b: np.ndarray, p_a_b_m: np.ndarray) -> np.ndarray:
    """``t_a_from_b`` from its rotation (3×3) and the position of b's origin in a (m)."""
    t = np.eye(4)
    t[:3, :3] = r_a_from_b
    t[:3, 3] = p_a_b_m
    return t
