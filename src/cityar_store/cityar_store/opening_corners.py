"""The four 3D corners of a door or window from its mesh (thesis 4.3.2, six steps).

The thesis's steps: (1) remove duplicate points, (2) bounding box of the points, (3) sort the points
from farthest to closest to the box centre, (4) keep the farthest 4 (a surface) or 8 (a solid),
(5) of a solid keep the 4 facing the camera, (6) sort them counter-clockwise. Step 6 is made
explicit here as the order the detector and PnP use: top-left, top-right, bottom-right,
bottom-left as a viewer on the side the normal points to sees them (up = map +z).

Step 5 is done per face rather than per point: the 8 corners are split along the opening's thin
axis into its two faces and the face nearer the camera is kept, since "the 4 points nearest the
camera" mixes both faces when the camera looks at the opening obliquely.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cityar_store.errors import StoreError

# Points closer than this are one point (step 1), metres.
DEDUPE_TOLERANCE_M = 1e-4
# An opening thinner than this along its normal is a surface (4 corners), else a solid (8), metres.
SURFACE_THICKNESS_M = 0.01


@dataclass(frozen=True)
class OpeningCorners:
    """Corners of an opening, map frame (m).

    ``corners_map_m`` is 4×3: top-left, top-right, bottom-right, bottom-left as seen from the side
    ``normal_map`` (unit) points to; ``width_m`` and ``height_m`` are the mean edge lengths;
    ``is_solid`` says whether the mesh was a solid (8 corners, one face kept).
    """

    corners_map_m: np.ndarray
    normal_map: np.ndarray
    width_m: float
    height_m: float
    is_solid: bool


def opening_corners(
    points_map_m: np.ndarray,
    camera_position_map_m: np.ndarray | None = None,
    normal_hint_map: np.ndarray | None = None,
) -> OpeningCorners:
    """Corners of an opening from all vertices of its mesh (N×3, map frame, m).

    The normal points to ``camera_position_map_m`` when given, else along ``normal_hint_map``
    (e.g. the area-weighted normal of the opening's triangles, or outward from its building).
    """
    points = np.asarray(points_map_m, dtype=np.float64).reshape(-1, 3)
    unique = _dedupe(points)
    if len(unique) < 4:
        raise StoreError(f"an opening needs at least 4 distinct points, got {len(unique)}")
    centre = 0.5 * (unique.min(axis=0) + unique.max(axis=0))
    normal, thickness_m = _thin_axis(unique)
    is_solid = thickness_m > SURFACE_THICKNESS_M and len(unique) >= 8
    far_first = unique[np.argsort(-np.linalg.norm(unique - centre, axis=1), kind="stable")]
    corners = far_first[: 8 if is_solid else 4]

    toward = None
    if camera_position_map_m is not None:
        toward = np.asarray(camera_position_map_m, dtype=np.float64) - centre
    elif normal_hint_map is not None:
        toward = np.asarray(normal_hint_map, dtype=np.float64)
    if toward is not None and float(normal @ toward) < 0.0:
        normal = -normal

    if is_solid:
        side = (corners - centre) @ normal
        order = np.argsort(-side, kind="stable")
        corners = corners[order[:4]]

    ordered = _order_as_seen(corners, normal)
    width_m = 0.5 * float(
        np.linalg.norm(ordered[1] - ordered[0]) + np.linalg.norm(ordered[2] - ordered[3])
    )
    height_m = 0.5 * float(
        np.linalg.norm(ordered[0] - ordered[3]) + np.linalg.norm(ordered[1] - ordered[2])
    )
    return OpeningCorners(ordered, normal, width_m, height_m, is_solid)


def area_weighted_normal(triangles_map_m: np.ndarray) -> np.ndarray | None:
    """Sum of the triangles' (T×3×3, map, m) normals weighted by area; None when it cancels out
    (a closed solid) or there are no triangles."""
    tris = np.asarray(triangles_map_m, dtype=np.float64).reshape(-1, 3, 3)
    if len(tris) == 0:
        return None
    normals = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    total = normals.sum(axis=0)
    norm = float(np.sqrt(total @ total))
    area = 0.5 * float(np.sqrt((normals * normals).sum(axis=1)).sum())
    if area == 0.0 or 0.5 * norm < 1e-3 * area:
        return None
    return total / norm


def _dedupe(points: np.ndarray) -> np.ndarray:
    keys = np.round(points / DEDUPE_TOLERANCE_M).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


def _thin_axis(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Unit direction in which the points extend least (the opening's normal, sign open) and
    their extent along it (m)."""
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    normal = vt[2] / np.linalg.norm(vt[2])
    along = centred @ normal
    return normal, float(along.max() - along.min())


def _order_as_seen(corners: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Corners sorted top-left, top-right, bottom-right, bottom-left for a viewer on the normal's
    side looking along −normal with map +z up (map +y up for a horizontal opening)."""
    up = np.array([0.0, 0.0, 1.0])
    if abs(float(normal @ up)) > 0.9:
        up = np.array([0.0, 1.0, 0.0])
    right = _cross(up, normal)
    right /= np.sqrt(right @ right)
    up_in_plane = _cross(normal, right)
    centred = corners - corners.mean(axis=0)
    u = centred @ right
    v = centred @ up_in_plane
    by_height = np.argsort(-v, kind="stable")
    top, bottom = by_height[:2], by_height[2:]
    top = top[np.argsort(u[top], kind="stable")]
    bottom = bottom[np.argsort(u[bottom], kind="stable")]
    return corners[[top[0], top[1], bottom[1], bottom[0]]]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~30× more for a single pair)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


# A wall vertex this close (m) to the line through a corner along the normal is on that line.
REVEAL_LATERAL_TOLERANCE_M = 0.01
# Deepest reveal looked for (m): thicker than any wall.
MAX_REVEAL_DEPTH_M = 1.0


def reveal_depth_m(
    corners_map_m: np.ndarray, normal_map: np.ndarray, wall_vertices_map_m: np.ndarray
) -> float:
    """How far (m) an opening sits back from the wall face on its ``normal_map`` side: the depth
    of its reveal (0 when flush or unknown).

    A recessed opening's wall face has a hole whose corners are the opening's corners moved
    along the normal; the depth is the smallest such offset that at least three of the four
    corners share (one may be missing, e.g. at a floor without a sill). Only perpendicular
    reveals are found; a splayed one counts as flush. At an angle, the reveal's near jamb
    hides part of the opening: the image shows the hole's edge there, not the opening's.
    """
    corners = np.asarray(corners_map_m, dtype=np.float64).reshape(4, 3)
    normal = np.asarray(normal_map, dtype=np.float64) / np.linalg.norm(normal_map)
    vertices = np.asarray(wall_vertices_map_m, dtype=np.float64).reshape(-1, 3)
    if not len(vertices):
        return 0.0
    offsets = vertices[None, :, :] - corners[:, None, :]  # 4 × V × 3
    along = offsets @ normal
    lateral = np.linalg.norm(offsets - along[..., None] * normal, axis=2)
    hit = (lateral < REVEAL_LATERAL_TOLERANCE_M) & (along > 1e-3) & (along <= MAX_REVEAL_DEPTH_M)
    depths = np.unique(np.round(along[hit], 3))
    for depth in depths:
        near = hit & (np.abs(along - depth) < REVEAL_LATERAL_TOLERANCE_M)
        if int(np.count_nonzero(near.any(axis=1))) >= 3:
            return float(depth)
    return 0.0
