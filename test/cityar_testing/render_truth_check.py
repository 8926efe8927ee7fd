"""Checks a rendered id mask of a flat quad against the exact camera model, pixel by pixel.

A binary mask cannot place an edge better than its pixel grid, so instead of fitting corners
the check asks the question the 0.5 px requirement is about: is every pixel the renderer got
"wrong" within ``tol_px`` of the quad's true outline? For each pixel centre the truth is the ray
through it (``cv2.undistortPoints``, tight criteria: the inverse of ``cv2.projectPoints``) hitting
the quad's plane inside the quad. A misclassified pixel is excused only when a point within
``tol_px`` of its centre is classified the other way by the truth.
"""

from __future__ import annotations

import cv2
import numpy as np

from cityar_ros.camera_model import CameraModel

_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


def inside_quad(
    camera: CameraModel, t_cam_from_map: np.ndarray, quad_map_m: np.ndarray, px: np.ndarray
) -> np.ndarray:
    """True where the ray through pixel ``px`` (N×2, distorted image) hits the convex quad."""
    dist = np.zeros(5) if camera.dist is None else camera.dist
    norm = cv2.undistortPoints(
        px.reshape(-1, 1, 2).astype(np.float64), camera.k, dist, criteria=_CRITERIA
    ).reshape(-1, 2)
    r, t = t_cam_from_map[:3, :3], t_cam_from_map[:3, 3]
    eye = -r.T @ t
    rays = np.c_[norm, np.ones(len(norm))] @ r  # rows: R^T d
    q = np.asarray(quad_map_m, np.float64)
    n = np.cross(q[1] - q[0], q[2] - q[0])
    s = ((q[0] - eye) @ n) / (rays @ n)
    hit = eye + s[:, None] * rays
    inside = s > 0
    # n follows the quad's own winding, so inside points are left of every edge about n.
    for i in range(4):
        a, b = q[i], q[(i + 1) % 4]
        inside &= np.cross(b - a, hit - a) @ n >= 0
    return inside


def misclassified_far_from_edge(
    mask: np.ndarray,
    camera: CameraModel,
    t_cam_from_map: np.ndarray,
    quad_map_m: np.ndarray,
    tol_px: float = 0.5,
    count: str = "both",
) -> tuple[int, int]:
    """(pixels wrong by more than ``tol_px``, pixels of the true quad) for a rendered mask;
    ``count``: ``both``, ``missing`` (true pixels not in the mask) or ``extra`` (the reverse)."""
    h, w = mask.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    centres = np.c_[u.ravel(), v.ravel()]
    truth = inside_quad(camera, t_cam_from_map, quad_map_m, centres)
    selected = {
        "both": truth != mask.ravel(),
        "missing": truth & ~mask.ravel(),
        "extra": ~truth & mask.ravel(),
    }[count]
    wrong = np.flatnonzero(selected)
    angles = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring = tol_px * np.c_[np.cos(angles), np.sin(angles)]
    probes = (centres[wrong][:, None, :] + ring[None]).reshape(-1, 2)
    flipped = inside_quad(camera, t_cam_from_map, quad_map_m, probes).reshape(len(wrong), -1)
    near_edge = np.any(flipped != truth[wrong][:, None], axis=1)
    return int(np.count_nonzero(~near_edge)), int(truth.sum())
