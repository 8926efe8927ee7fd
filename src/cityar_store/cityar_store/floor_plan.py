"""Buildings in plan (map xy, m): their ground outlines and the horizontal run of their walls,
what pedestrian dead reckoning keeps a walker inside of and out of."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from cityar_store.errors import StoreError
from cityar_store.store_backend import StoreDatabase

WALL_CLASSES = ("WallSurface", "InteriorWallSurface")


@dataclass(frozen=True)
class Footprint:
    """A building's ground outline in map xy (m): a shapely (Multi)Polygon, 2D."""

    building_id: str
    polygon_map: BaseGeometry


def footprints(
    db: StoreDatabase, origin_model_m: np.ndarray, building_ids: Sequence[str] | None = None
) -> list[Footprint]:
    """Ground outlines (map xy) of buildings (all when ``building_ids`` is None or empty): the
    union of their GroundSurface polygons, else the 2D hull of their render triangles.
    ``origin_model_m`` is the map origin (model CRS, m); StoreError for an unknown gml:id."""
    where, params = "", ()
    if building_ids:
        values, param = db.in_values(list(building_ids))
        where, params = f"WHERE b.gml_id IN ({values}) ", (param,)
    rows = db.query(
        "SELECT b.gml_id, b.id, ST_AsBinary(g.geom) FROM buildings b "
        "LEFT JOIN geometries g ON g.building_id = b.id AND g.object_class = 'GroundSurface' "
        f"{where}ORDER BY b.id",
        params,
    )
    by_building: dict[str, tuple[int, list[bytes]]] = {}
    for gml_id, key, wkb in rows:
        wkbs = by_building.setdefault(gml_id, (key, []))[1]
        if wkb is not None:
            wkbs.append(wkb)
    if building_ids:
        unknown = set(building_ids) - set(by_building)
        if unknown:
            raise StoreError(f"no building with gml:id {sorted(unknown)[0]!r} in {db.path}")
    out = []
    for gml_id, (key, wkbs) in by_building.items():
        polygon = (
            _footprint_from_wkb(origin_model_m, wkbs)
            if wkbs
            else _footprint_from_triangles(db, key)
        )
        if polygon is not None:
            out.append(Footprint(gml_id, polygon))
    return out


def _footprint_from_wkb(origin_model_m: np.ndarray, wkbs: list[bytes]) -> BaseGeometry:
    ox, oy = origin_model_m[:2]
    polys = shapely.force_2d(shapely.from_wkb(wkbs))
    polys = shapely.transform(polys, lambda c: c - np.array([ox, oy]))
    return shapely.union_all(shapely.make_valid(polys))


def _footprint_from_triangles(db: StoreDatabase, key: int) -> BaseGeometry | None:
    blobs = db.query("SELECT vertices_map FROM render_triangles WHERE building_id = ?", (key,))
    if not blobs:
        return None
    xy = np.frombuffer(b"".join(b[0] for b in blobs), np.float32).reshape(-1, 3)[:, :2]
    return shapely.convex_hull(shapely.multipoints(xy.astype(np.float64)))


def wall_segments(db: StoreDatabase, origin_model_m: np.ndarray, building_id: str) -> np.ndarray:
    """Horizontal segments (S×2×2 float64, map xy, m) of a building's walls (WallSurface and
    InteriorWallSurface): each wall polygon's extent along its horizontal direction.
    ``origin_model_m`` is the map origin (model CRS, m); StoreError when it is no Building."""
    key, object_class, _ = db.object_row(building_id)
    if object_class != "Building":
        raise StoreError(f"{building_id!r} is a {object_class}, not a Building")
    rows = db.query(
        "SELECT ST_AsBinary(geom) FROM geometries WHERE building_id = ? AND object_class IN (?, ?)",
        (key, *WALL_CLASSES),
    )
    segments = []
    for (wkb,) in rows:
        xy = shapely.get_coordinates(shapely.from_wkb(wkb)) - origin_model_m[:2]
        centred = xy - xy.mean(axis=0)
        if float(np.abs(centred).max()) < 1e-6:
            continue
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        along = centred @ vt[0]
        segments.append(
            [xy.mean(axis=0) + along.min() * vt[0], xy.mean(axis=0) + along.max() * vt[0]]
        )
    return np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)
