"""The buildings around a position in plan: what a client that reads the city by area (the
position node's footprints and walls) asks for first, on either backend."""

from __future__ import annotations

import numpy as np

from cityar_store.store_backend import StoreDatabase


def buildings_near(
    db: StoreDatabase, origin_model_m: np.ndarray, x_map_m: float, y_map_m: float, radius_m: float
) -> list[str]:
    """The gml:ids of the buildings whose bbox meets the square of half-side ``radius_m`` (m)
    around the map position (x, y in m), by object id: every building with a point within
    ``radius_m`` horizontally, and possibly a few more. ``origin_model_m``: the map origin
    (model CRS, m)."""
    x, y = x_map_m + float(origin_model_m[0]), y_map_m + float(origin_model_m[1])
    rows = db.query(
        "SELECT b.gml_id FROM object_bbox_rtree r JOIN buildings b ON b.id = r.id "
        f"WHERE {db.bbox_window('r')} ORDER BY b.id",
        (x - radius_m, y - radius_m, x + radius_m, y + radius_m),
    )
    return [r[0] for r in rows]
