"""The one camera model: OpenCV pinhole intrinsics, optional plumb_bob distortion, image size.

Frames (docs/CONVENTIONS.md): points in ``camera_optical`` (x right, y down, z forward, m);
pixels u right, v down, the centre of the top-left pixel at (0, 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from cityar_ros.errors import RosError

_NO_DISTORTION = np.zeros(5)
_NO_DISTORTION.setflags(write=False)


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with optional plumb_bob distortion.

    ``k``: 3×3 OpenCV intrinsics (px); ``width``/``height``: image size (px); ``dist``:
    ``(k1, k2, p1, p2, k3)`` or None (all-zero coefficients become None: "no distortion" has one
    spelling); ``near_m``/``far_m``: clip distances along z (m) for rendering.
    """

    k: np.ndarray
    width: int
    height: int
    dist: np.ndarray | None = None
    near_m: float = 0.05
    far_m: float = 2000.0

    def __post_init__(self) -> None:
        k = np.asarray(self.k, dtype=np.float64)
        if k.shape != (3, 3):
            raise RosError(f"camera matrix must be 3x3, got shape {k.shape}")
        if not np.all(np.isfinite(k)):
            raise RosError(f"camera matrix has non-finite entries: {k.tolist()}")
        if self.width <= 0 or self.height <= 0:
            raise RosError(f"image size must be positive, got {self.width}x{self.height}")
        if not 0 < self.near_m < self.far_m:
            raise RosError(f"need 0 < near_m < far_m, got {self.near_m}, {self.far_m}")
        object.__setattr__(self, "k", k)
        if self.dist is not None:
            dist = np.zeros(5)
            given = np.asarray(self.dist, dtype=np.float64).ravel()
            if given.size > 5:
                raise RosError(f"plumb_bob distortion has at most 5 coefficients, got {given}")
            if not np.all(np.isfinite(given)):
                raise RosError(f"distortion coefficients are not finite: {given.tolist()}")
            dist[: given.size] = given
            object.__setattr__(self, "dist", None if not np.any(dist) else dist)

    @property
    def distorted(self) -> bool:
        """True when the camera has non-zero distortion coefficients."""
        return self.dist is not None

    @property
    def dist_coeffs(self) -> np.ndarray:
        """The five plumb_bob coefficients as OpenCV takes them (zeros when undistorted)."""
        return _NO_DISTORTION if self.dist is None else self.dist

    def undistorted(self) -> CameraModel:
        """The same intrinsics and size without distortion (an image already undistorted)."""
        return CameraModel(
            k=self.k, width=self.width, height=self.height, near_m=self.near_m, far_m=self.far_m
        )

    def project(self, points_cam_m: np.ndarray) -> np.ndarray:
        """Project N×3 ``camera_optical`` points (m, z > 0) to N×2 pixels, with distortion."""
        pts = np.asarray(points_cam_m, dtype=np.float64).reshape(-1, 1, 3)
        uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.k, self.dist_coeffs)
        return uv.reshape(-1, 2)


def camera_from_info(msg: Any) -> CameraModel:
    """A sensor_msgs/CameraInfo (plumb_bob, rational_polynomial without k4..k6, or no
    distortion) as a :class:`CameraModel`; :class:`RosError` when it is not a usable
    calibration."""
    k = np.asarray(msg.k, np.float64).reshape(3, 3)
    if not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise RosError(
            f"camera_info K is not a calibration (fx, fy must be finite and > 0): {k.tolist()}"
        )
    model = msg.distortion_model
    d = np.asarray(msg.d, np.float64)
    if d.size and np.any(d) and model not in ("plumb_bob", "rational_polynomial"):
        raise RosError(f"camera_info distortion model {model!r} is not supported (plumb_bob)")
    if model == "rational_polynomial" and np.any(d[5:]):
        raise RosError("rational_polynomial distortion with k4..k6 is not supported")
    return CameraModel(
        k=k, width=int(msg.width), height=int(msg.height), dist=d[:5] if d.size else None
    )
