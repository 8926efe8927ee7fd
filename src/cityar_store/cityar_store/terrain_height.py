"""Terrain height at a horizontal position (thesis 4.3.1), map frame.

Inside a TIN triangle the height is interpolated with barycentric weights; elsewhere it is the
inverse-distance-weighted mean of the nearest terrain points, as the thesis does with its DTM
points. The device height is the terrain height plus the user's body height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cityar_store.errors import StoreError

# How many nearest terrain points the inverse-distance interpolation uses.
NEAREST_POINTS = 4
# Default device height above the terrain (m): a phone held at eye level.
BODY_HEIGHT_M = 1.6


@dataclass(frozen=True)
class TerrainHeight:
    """Terrain height (map z, m) at a position and how it was found: ``method`` is ``tin``
    (interpolated in one triangle) or ``nearest_points``; ``n_points`` the points it used."""

    terrain_z_map_m: float
    method: str
    n_points: int


def height_in_tin(x_map_m: float, y_map_m: float, triangles_map_m: np.ndarray) -> float | None:
    """Height of the first triangle (T×3×3, map, m) whose horizontal projection holds (x, y),
    by barycentric interpolation; None when none does. Vertical triangles are skipped."""
    tris = np.asarray(triangles_map_m, dtype=np.float64).reshape(-1, 3, 3)
    if len(tris) == 0:
        return None
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    det = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    usable = np.abs(det) > 1e-12
    safe = np.where(usable, det, 1.0)
    w_a = (
        (b[:, 1] - c[:, 1]) * (x_map_m - c[:, 0]) + (c[:, 0] - b[:, 0]) * (y_map_m - c[:, 1])
    ) / safe
    w_b = (
        (c[:, 1] - a[:, 1]) * (x_map_m - c[:, 0]) + (a[:, 0] - c[:, 0]) * (y_map_m - c[:, 1])
    ) / safe
    w_c = 1.0 - w_a - w_b
    eps = -1e-9
    inside = usable & (w_a >= eps) & (w_b >= eps) & (w_c >= eps)
    hits = np.flatnonzero(inside)
    if len(hits) == 0:
        return None
    i = int(hits[0])
    return float(w_a[i] * a[i, 2] + w_b[i] * b[i, 2] + w_c[i] * c[i, 2])


def height_from_points(
    x_map_m: float, y_map_m: float, points_map_m: np.ndarray, k: int = NEAREST_POINTS
) -> tuple[float, int]:
    """Inverse-distance-weighted height of the ``k`` terrain points (N×3, map, m) nearest to
    (x, y) horizontally, and how many were used. A point at the position gives its own height."""
    pts = np.asarray(points_map_m, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        raise StoreError("no terrain points near the position: the database has no terrain there")
    d = np.hypot(pts[:, 0] - x_map_m, pts[:, 1] - y_map_m)
    k = min(k, len(pts))
    nearest = np.argpartition(d, k - 1)[:k]
    d_near = d[nearest]
    if float(d_near.min()) < 1e-6:
        return float(pts[nearest[int(np.argmin(d_near))], 2]), 1
    weights = 1.0 / d_near**2
    return float((weights * pts[nearest, 2]).sum() / weights.sum()), k


def terrain_height(
    x_map_m: float,
    y_map_m: float,
    triangles_map_m: np.ndarray,
    points_map_m: np.ndarray,
) -> TerrainHeight:
    """Height from the TIN when a triangle holds (x, y), else from the nearest points."""
    z = height_in_tin(x_map_m, y_map_m, triangles_map_m)
    if z is not None:
        return TerrainHeight(z, "tin", 3)
    z, n = height_from_points(x_map_m, y_map_m, points_map_m)
    return TerrainHeight(z, "nearest_points", n)
