"""The terrain tables (thesis 4.3.1): TIN triangles and DTM points around a position, read
through their spatial indices, and the terrain height at a map position from them (the
interpolation itself is :mod:`cityar_store.terrain_height`)."""

from __future__ import annotations

import numpy as np

from cityar_store.errors import StoreError
from cityar_store.store_backend import StoreDatabase
from cityar_store.terrain_height import (
    NEAREST_POINTS,
    TerrainHeight,
    height_from_points,
    height_in_tin,
)

# Search radii (m) tried in turn for the nearest terrain points.
TERRAIN_SEARCH_RADII_M = (10.0, 40.0, 160.0, 640.0, 2560.0)


def terrain_triangle_rows(db: StoreDatabase, p_model: np.ndarray, radius_m: float) -> list[tuple]:
    """Terrain triangles whose bbox is within the radius (m) of ``p_model`` (model CRS, m,
    horizontally): (relief id, 9 map coordinates)."""
    x, y = float(p_model[0]), float(p_model[1])
    return db.query(
        "SELECT t.relief_id, x0_map_m, y0_map_m, z0_map_m, x1_map_m, y1_map_m, z1_map_m, "
        "x2_map_m, y2_map_m, z2_map_m FROM terrain_triangles t "
        f"WHERE t.id IN ({db.spatial_ids('terrain_triangles')})",
        (x - radius_m, y - radius_m, x + radius_m, y + radius_m),
    )


def terrain_points_near(
    db: StoreDatabase, origin_model_m: np.ndarray, p_model: np.ndarray, radius_m: float
) -> np.ndarray:
    """DTM points (N×3 float64, map, m) within ``radius_m`` of ``p_model`` (model CRS, m),
    horizontally."""
    x, y = float(p_model[0]), float(p_model[1])
    rows = db.query(
        "SELECT x_map_m, y_map_m, z_map_m FROM terrain_points "
        f"WHERE id IN ({db.spatial_ids('terrain_points')})",
        (x - radius_m, y - radius_m, x + radius_m, y + radius_m),
    )
    pts = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    centre = (np.asarray(p_model, dtype=np.float64) - origin_model_m)[:2]
    return pts[np.hypot(*(pts[:, :2] - centre).T) <= radius_m]


def terrain_height_at(
    db: StoreDatabase, origin_model_m: np.ndarray, x_map_m: float, y_map_m: float
) -> TerrainHeight:
    """Terrain height (map z, m) at (x, y) in map: TIN triangle, else nearest points."""
    x, y = float(x_map_m) + origin_model_m[0], float(y_map_m) + origin_model_m[1]
    rows = db.query(
        "SELECT x0_map_m, y0_map_m, z0_map_m, x1_map_m, y1_map_m, z1_map_m, "
        "x2_map_m, y2_map_m, z2_map_m FROM terrain_triangles "
        f"WHERE id IN ({db.spatial_ids('terrain_triangles')})",
        (x, y, x, y),
    )
    z = height_in_tin(x_map_m, y_map_m, np.asarray(rows, dtype=np.float64).reshape(-1, 3, 3))
    if z is not None:
        return TerrainHeight(z, "tin", 3)
    for r in TERRAIN_SEARCH_RADII_M:
        pts = terrain_points_near(db, origin_model_m, np.array([x, y, 0.0]), r)
        tin = terrain_triangle_rows(db, np.array([x, y, 0.0]), r)
        tin_pts = np.asarray([t[1:] for t in tin], dtype=np.float64).reshape(-1, 3)
        pts = np.vstack([pts, tin_pts])
        if len(pts) >= NEAREST_POINTS or (r == TERRAIN_SEARCH_RADII_M[-1] and len(pts)):
            z, n = height_from_points(x_map_m, y_map_m, pts)
            return TerrainHeight(z, "nearest_points", n)
    raise StoreError(
        f"no terrain within {TERRAIN_SEARCH_RADII_M[-1]:.0f} m of map ({x_map_m:.2f}, "
        f"{y_map_m:.2f}) in {db.path} (import a DTM with `cityar import --terrain`)"
    )
