"""Picking (thesis 4.2.2, Fig 4.10): a pixel → the CityGML object under it and the surface point.

The thesis casts a ray from the near to the far plane and intersects the batched meshes, keeping
a triangle → object index to undo the batching. Here the renderer already resolved the nearest
surface per pixel: the id buffer holds the triangle's object index + 1 and the depth buffer its
camera z, so a pick is one lookup, exact for what the user sees, and costs nothing per triangle.
The surface point is the pixel's ray (undistorted with the camera's distortion) at that depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cityar_render.errors import RenderError
from cityar_render.renderer import Frame
from cityar_ros.camera_model import CameraModel
from cityar_ros.rigid_transform import invert_rigid

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


@dataclass(frozen=True)
class PickResult:
    """The object under a pixel: its index into the scene's object list, its gml:id, and the
    surface point hit in ``map`` (m) and in ``camera_optical`` (m)."""

    object_index: int
    object_id: str
    point_map_m: np.ndarray
    point_cam_m: np.ndarray


def pixel_ray_cam(camera: CameraModel, u: float, v: float) -> np.ndarray:
    """The ray through pixel (u, v) in ``camera_optical``, scaled to z = 1 (distortion removed)."""
    pix = np.array([[[u, v]]], np.float64)
    if camera.dist is None:
        x, y = (np.linalg.inv(camera.k) @ np.array([u, v, 1.0]))[:2]
    else:
        x, y = cv2.undistortPoints(
            pix, camera.k, camera.dist, R=None, P=None, criteria=_UNDISTORT_CRITERIA
        ).reshape(2)
    return np.array([x, y, 1.0])


def pick(
    frame: Frame,
    u: float,
    v: float,
    object_ids: list[str],
    camera: CameraModel,
    t_cam_from_map: np.ndarray,
) -> PickResult | None:
    """The object at pixel (u, v) of ``frame`` (rendered from ``t_cam_from_map`` with
    ``camera``); None where the pixel shows no model. A pixel outside the image is an error."""
    h, w = frame.ids.shape
    col, row = round(float(u)), round(float(v))
    if not (0 <= col < w and 0 <= row < h):
        raise RenderError(f"pixel ({u}, {v}) is outside the {w}x{h} image")
    label = int(frame.ids[row, col])
    if label == 0:
        return None
    index = label - 1
    if index >= len(object_ids):
        raise RenderError(
            f"id buffer names object {index} but the scene has {len(object_ids)} objects"
        )
    point_cam = pixel_ray_cam(camera, float(u), float(v)) * float(frame.depth_m[row, col])
    t_map_from_cam = invert_rigid(np.asarray(t_cam_from_map, np.float64))
    point_map = t_map_from_cam[:3, :3] @ point_cam + t_map_from_cam[:3, 3]
    return PickResult(
        object_index=index,
        object_id=object_ids[index],
        point_map_m=point_map,
        point_cam_m=point_cam,
    )
