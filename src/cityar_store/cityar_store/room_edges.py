"""The edges of a room's surfaces (map, m): where its walls, floor and ceiling meet."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import shapely

from cityar_store.errors import StoreError
from cityar_store.store_backend import StoreDatabase

ROOM_EDGE_CLASSES = ("InteriorWallSurface", "FloorSurface", "CeilingSurface")


def room_edges(
    db: StoreDatabase,
    origin_model_m: np.ndarray,
    room_id: str,
    classes: Sequence[str] = ROOM_EDGE_CLASSES,
) -> np.ndarray:
    """The distinct polygon edges (S×2×3 float64, map, m) of a room's surfaces of ``classes``:
    the lines a camera in the room sees, for edge-based pose refinement. ``origin_model_m``
    is the map origin (model CRS, m); StoreError when ``room_id`` is no Room."""
    key, object_class, _ = db.object_row(room_id)
    if object_class != "Room":
        raise StoreError(f"{room_id!r} is a {object_class}, not a Room")
    marks = ",".join("?" * len(classes))
    rows = db.query(
        f"SELECT ST_AsBinary(geom) FROM geometries WHERE room_id = ? AND object_class IN ({marks})",
        (key, *classes),
    )
    seen: set[tuple] = set()
    edges = []
    for (wkb,) in rows:
        polygon = shapely.from_wkb(wkb)
        for ring in (polygon.exterior, *polygon.interiors):
            xyz = np.asarray(ring.coords, dtype=np.float64)[:, :3] - origin_model_m
            for a, b in itertools.pairwise(xyz):
                if float(np.linalg.norm(b - a)) < 1e-3:
                    continue
                ends = tuple(sorted((tuple(np.round(a, 3)), tuple(np.round(b, 3)))))
                if ends not in seen:
                    seen.add(ends)
                    edges.append([a, b])
    return np.asarray(edges, dtype=np.float64).reshape(-1, 2, 3)
