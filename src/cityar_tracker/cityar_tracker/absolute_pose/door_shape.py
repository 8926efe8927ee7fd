"""What a door quadrilateral's image says about the rectangle in the world, for telling doors
from door-like things on walls (posters, framed pictures, whiteboards, window panes).

- ``metric_aspect``: the height / width of the world rectangle whose image the quadrilateral
  is, from the camera matrix (Zhang & He, "Whiteboard scanning and image enhancement", 2007:
  the rectangle's plane and its aspect follow from the four corners and the focal length). A
  door leaf or its frame is 2.0-2.2 m by 0.6-1.3 m: 1.55-3.7. A poster seen at 60° may look
  as tall and narrow in the image as a door; its world aspect stays that of an A-size sheet
  (1.41), a picture or a window pane. A focal length 10 % off moves the aspect of a door at
  60° by 7 %; a frontal view's aspect does not depend on it.
- ``eye_level_fraction``: where the camera's eye level crosses the posts, as a share of the
  post from the bottom. The top and bottom lines of a vertical rectangle meet on the horizon;
  the horizon through that point, across the posts, is the height of the camera. A phone held
  upright at 1.2-1.7 m sees a 2.0-2.4 m door's bottom far below its eye and its top a little
  above: 0.5-0.85 up the posts. A poster or picture hangs around eye level (about 0.5), a
  window pane above it. Only where the top and bottom lines converge enough to place the
  horizon (``convergence_deg``); a frontal view does not say.

Pixels: u right, v down; quadrilaterals Q×4×2 in the order top-left, top-right, bottom-right,
bottom-left (image view).
"""

from __future__ import annotations

import numpy as np


def default_camera_matrix(width_px: int, height_px: int, focal_rel: float) -> np.ndarray:
    """A phone camera's matrix where the calibration is not known: focal length ``focal_rel``
    times the larger image side (px), principal point at the image centre."""
    f = focal_rel * max(width_px, height_px)
    return np.array([[f, 0.0, 0.5 * (width_px - 1)], [0.0, f, 0.5 * (height_px - 1)], [0, 0, 1]])


def metric_aspect(quads_px: np.ndarray, camera_matrix: np.ndarray) -> np.ndarray:
    """Height / width (Q,) of the world rectangles imaged as ``quads_px`` (Q×4×2) by a camera
    with ``camera_matrix`` (3×3, px); NaN where the corners are not a rectangle's image."""
    q = np.asarray(quads_px, np.float64)
    ones = np.ones((*q.shape[:2], 1))
    m = np.concatenate([q, ones], axis=2)
    # Zhang & He's corner names: m1 (0, 0), m2 (w, 0), m3 (0, h), m4 (w, h).
    m1, m2, m4, m3 = m[:, 0], m[:, 1], m[:, 2], m[:, 3]
    c14 = np.cross(m1, m4)
    with np.errstate(divide="ignore", invalid="ignore"):
        k2 = np.einsum("ij,ij->i", c14, m3) / np.einsum("ij,ij->i", np.cross(m2, m4), m3)
        k3 = np.einsum("ij,ij->i", c14, m2) / np.einsum("ij,ij->i", np.cross(m3, m4), m2)
        k_inv = np.linalg.inv(camera_matrix)
        # The images of the rectangle's width and height vectors, back in camera rays.
        width_ray = (k2[:, None] * m2 - m1) @ k_inv.T
        height_ray = (k3[:, None] * m3 - m1) @ k_inv.T
        aspect = np.sqrt(
            np.einsum("ij,ij->i", height_ray, height_ray)
            / np.einsum("ij,ij->i", width_ray, width_ray)
        )
    return np.where(np.isfinite(aspect), aspect, np.nan)


def eye_level_fraction(quads_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per quadrilateral (Q×4×2): the share of the posts (in the world) below the camera's eye
    level (mean of both posts; NaN where top and bottom are parallel) and the angle between the
    top and the bottom line (deg), which says how well the horizon is placed."""
    q = np.asarray(quads_px, np.float64)
    tl, tr, br, bl = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    ones = np.ones((len(q), 1))
    top = np.cross(np.hstack([tl, ones]), np.hstack([tr, ones]))
    bottom = np.cross(np.hstack([bl, ones]), np.hstack([br, ones]))
    vanishing = np.cross(top, bottom)
    dt, db = tr - tl, br - bl
    convergence = np.degrees(
        np.abs(np.arctan2(dt[:, 1], dt[:, 0]) - np.arctan2(db[:, 1], db[:, 0]))
    )
    # The horizon through the vanishing point runs across the posts' mean direction (an
    # upright phone's vertical lines are nearly parallel, and a roll turns both alike).
    up = (tl - bl) + (tr - br)
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    # The posts meet at the vertical vanishing point (at infinity for a level camera); the
    # image share along a post becomes the world share through the cross-ratio with it.
    vertical = np.cross(
        np.cross(np.hstack([tl, ones]), np.hstack([bl, ones])),
        np.cross(np.hstack([tr, ones]), np.hstack([br, ones])),
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        point = vanishing[:, :2] / vanishing[:, 2:3]
        shares = []
        for t, b in ((tl, bl), (tr, br)):
            d = t - b
            image_share = np.einsum("ij,ij->i", point - b, up) / np.einsum("ij,ij->i", d, up)
            # 1 / (the vertical vanishing point's parameter along b → t): 0 at infinity.
            w = vertical[:, 2]
            inverse = (
                w
                * np.einsum("ij,ij->i", d, d)
                / np.einsum("ij,ij->i", vertical[:, :2] - b * w[:, None], d)
            )
            shares.append(image_share * (inverse - 1.0) / (image_share * inverse - 1.0))
    share = 0.5 * (shares[0] + shares[1])
    return np.where(np.isfinite(share), share, np.nan), convergence
