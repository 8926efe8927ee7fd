"""Reading a 6×6 pose covariance (geometry_msgs layout: x y z in m, then rotations about x y z
in rad, row-major)."""

from __future__ import annotations

from typing import Any

import numpy as np


def position_sigma_m(covariance: Any) -> float:
    """RMS of the three position standard deviations (m): ``sqrt(trace(Σ_pos) / 3)``; 0 for a
    covariance without a positive position part."""
    cov = np.asarray(covariance, np.float64).reshape(6, 6)
    return float(np.sqrt(max(np.trace(cov[:3, :3]), 0.0) / 3.0))


def rotation_sigma_rad(covariance: Any) -> float:
    """RMS of the three rotation standard deviations (rad): ``sqrt(trace(Σ_rot) / 3)``; 0 for a
    covariance without a positive rotation part."""
    cov = np.asarray(covariance, np.float64).reshape(6, 6)
    return float(np.sqrt(max(np.trace(cov[3:, 3:]), 0.0) / 3.0))
