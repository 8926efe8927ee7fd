"""The thesis's typical queries Q1–Q5 (5.2.1) on the database's tables and indices."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from cityar_store.errors import StoreError
from cityar_store.selection import Box
from cityar_store.store_backend import StoreDatabase


def all_buildings(db: StoreDatabase) -> list[tuple[str, str | None]]:
    """Q1: every top-level building as (gml_id, name)."""
    return db.query("SELECT gml_id, name FROM buildings ORDER BY id")


def building(db: StoreDatabase, gml_id: str) -> dict[str, Any]:
    """Q2: one building by gml:id (its columns); StoreError when unknown."""
    rows = db.query_dicts("SELECT * FROM buildings WHERE gml_id = ?", (gml_id,))
    if not rows:
        raise StoreError(f"no building with gml:id {gml_id!r} in {db.path}")
    return rows[0]


def openings_of_building(db: StoreDatabase, name: str) -> list[tuple[str, str, str]]:
    """Q3: the openings of the buildings named ``name`` as (gml_id, class, building gml_id)."""
    return db.query(
        "SELECT o.gml_id, o.class, b.gml_id FROM buildings b "
        "JOIN openings o ON o.building_id = b.id WHERE b.name = ? ORDER BY o.id",
        (name,),
    )


def surface_polygons_of_buildings_with_height(
    db: StoreDatabase, height_m: float, tolerance_m: float, max_lod: int | None = None
) -> list[tuple[int, str | None, str, str]]:
    """Q4: polygons of the boundary surfaces (their parts' included) of the buildings whose
    measured height is ``height_m`` (± ``tolerance_m``): (geometry id, polygon gml_id,
    surface gml_id, surface class), by geometry id. Each building (part) at its highest LOD, or
    with ``max_lod`` (0-4) at its highest up to that one, as the selection draws it. A
    BuildingPart's own measured height is not searched: the schema indexes the height of
    buildings only."""
    if max_lod is not None and not 0 <= max_lod <= 4:
        raise StoreError(f"LOD {max_lod}: 0-4, or none for each object's highest")
    rows = db.query(
        "SELECT g.id, g.gml_id, g.object_gml_id, g.object_class, g.building_id, "
        "g.building_part_id, g.lod FROM buildings b "
        "JOIN geometries g ON g.building_id = b.id "
        "JOIN boundary_surfaces s ON s.id = g.object_id "
        "WHERE b.measured_height_m BETWEEN ? AND ? ORDER BY g.id",
        (height_m - tolerance_m, height_m + tolerance_m),
    )
    # Geometry without an LOD (-1) is drawn only where its building (part) has no other.
    lod = [-1 if r[6] is None else int(r[6]) for r in rows]
    best: dict[tuple, int] = {}
    for r, n in zip(rows, lod, strict=True):
        if (max_lod is None or n <= max_lod) and n > best.get((r[4], r[5]), -2):
            best[(r[4], r[5])] = n
    return [
        tuple(r[:4])  # type: ignore[misc]
        for r, n in zip(rows, lod, strict=True)
        if best.get((r[4], r[5]), -2) == n
    ]


def buildings_in_radius(
    db: StoreDatabase, city_model_name: str, position_model_m: Sequence[float], radius_m: float
) -> list[tuple[str, float]]:
    """Q5: buildings of the city model named ``city_model_name`` whose bbox is within
    ``radius_m`` of ``position_model_m`` (horizontally): (gml_id, distance m), nearest first."""
    x, y = float(position_model_m[0]), float(position_model_m[1])
    rows = db.query(
        "SELECT b.gml_id, b.min_x, b.min_y, b.max_x, b.max_y FROM object_bbox_rtree r "
        "JOIN buildings b ON b.id = r.id JOIN city_models c ON c.id = b.city_model_id "
        f"WHERE {db.bbox_window('r')} AND c.name = ?",
        (x - radius_m, y - radius_m, x + radius_m, y + radius_m, city_model_name),
    )
    out = []
    for gml_id, x0, y0, x1, y1 in rows:
        d = Box(x0, y0, 0.0, x1, y1, 0.0).distance_xy(x, y)
        if d <= radius_m:
            out.append((gml_id, d))
    return sorted(out, key=lambda t: t[1])
