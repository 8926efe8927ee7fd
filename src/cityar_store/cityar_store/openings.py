"""Doors and windows read from the database (thesis 4.3.2): their corners in map (the six steps
are :mod:`cityar_store.opening_corners`), the depth of the reveal they sit in, and the doors
near a position."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely

from cityar_store.errors import StoreError
from cityar_store.floor_plan import WALL_CLASSES
from cityar_store.opening_corners import (
    MAX_REVEAL_DEPTH_M,
    OpeningCorners,
    area_weighted_normal,
    opening_corners,
    reveal_depth_m,
)
from cityar_store.store_backend import StoreDatabase
from cityar_store.store_connection import BOX_COLUMNS

OPENING_CLASSES = ("Door", "Window")


@dataclass(frozen=True)
class Door:
    """A door or window with its corners (map frame); building/room are gml:ids (room None when
    the opening belongs to no room)."""

    gml_id: str
    object_class: str
    building_id: str
    room_id: str | None
    name: str | None
    corners: OpeningCorners


def corners_of_opening(
    db: StoreDatabase,
    origin_model_m: np.ndarray,
    gml_id: str,
    camera_position_map_m: Sequence[float] | None = None,
) -> OpeningCorners:
    """The 4 corners (map) of a door or window, facing ``camera_position_map_m`` if given;
    ``origin_model_m`` is the map origin (model CRS, m)."""
    key = _opening_key(db, gml_id)
    return _corners_of(origin_model_m, _opening_rows(db, [key])[key], camera_position_map_m)


def reveal_of_opening_m(
    db: StoreDatabase, origin_model_m: np.ndarray, gml_id: str, normal_map: Sequence[float]
) -> float:
    """Depth (m) of the reveal an opening sits in, seen from the side ``normal_map`` points
    to (see ``opening_corners.reveal_depth_m``); 0 when flush or when its building's walls
    do not show one. ``origin_model_m`` is the map origin (model CRS, m)."""
    key = _opening_key(db, gml_id)
    entry = _opening_rows(db, [key])[key]
    corners = _corners_of(origin_model_m, entry, None)
    normal = np.asarray(normal_map, dtype=np.float64)
    if float(normal @ corners.normal_map) < 0.0:
        corners = _corners_of(origin_model_m, entry, corners.corners_map_m.mean(axis=0) + normal)
    if entry["building"] is None:
        return 0.0
    box_min = corners.corners_map_m.min(axis=0) - MAX_REVEAL_DEPTH_M + origin_model_m
    box_max = corners.corners_map_m.max(axis=0) + MAX_REVEAL_DEPTH_M + origin_model_m
    rows = db.query(
        "SELECT ST_AsBinary(geom) FROM geometries WHERE building_id = ? "
        f"AND object_class IN (?, ?) AND {db.geom_in_window('geom')}",
        (entry["building"], *WALL_CLASSES, box_min[0], box_min[1], box_max[0], box_max[1]),
    )
    if not rows:
        return 0.0
    vertices = shapely.get_coordinates(shapely.from_wkb([r[0] for r in rows]), include_z=True)
    return reveal_depth_m(corners.corners_map_m, corners.normal_map, vertices - origin_model_m)


def doors(
    db: StoreDatabase,
    origin_model_m: np.ndarray,
    classes: Sequence[str],
    near_map_m: Sequence[float] | None,
    radius_m: float,
) -> list[Door]:
    """Every opening of ``classes`` with its corners; with ``near_map_m`` only those whose
    corners' centre is within ``radius_m`` (3D, map, m). ``origin_model_m`` is the map origin
    (model CRS, m)."""
    marks = ",".join("?" * len(classes))
    where, params = f"o.class IN ({marks})", list(classes)
    if near_map_m is not None:
        x, y, z = np.asarray(near_map_m, dtype=np.float64) + origin_model_m
        # Openings defined only by an xlink have no bbox of their own: test those after.
        where += (
            " AND (o.min_x IS NULL OR (o.min_x <= ? AND o.max_x >= ? AND o.min_y <= ? "
            "AND o.max_y >= ? AND o.min_z <= ? AND o.max_z >= ?))"
        )
        params += [x + radius_m, x - radius_m, y + radius_m, y - radius_m]
        params += [z + radius_m, z - radius_m]
    openings = db.query(
        "SELECT o.id, o.gml_id, o.class, o.name, b.gml_id, r.gml_id FROM openings o "
        "LEFT JOIN buildings b ON b.id = o.building_id LEFT JOIN rooms r ON r.id = o.room_id "
        f"WHERE {where} ORDER BY o.id",
        tuple(params),
    )
    geometry = _opening_rows(db, [o[0] for o in openings])
    out = []
    for key, gml_id, object_class, name, building, room in openings:
        if key not in geometry:
            continue
        corners = _corners_of(origin_model_m, geometry[key], None)
        if near_map_m is not None:
            centre = corners.corners_map_m.mean(axis=0)
            if float(np.linalg.norm(centre - np.asarray(near_map_m, float))) > radius_m:
                continue
        out.append(Door(gml_id, object_class, building or "", room, name, corners))
    return out


def opening_count(db: StoreDatabase, classes: Sequence[str]) -> int:
    """How many openings of ``classes`` the database holds (one indexless count, no rows)."""
    marks = ",".join("?" * len(classes))
    return int(
        db.query(f"SELECT count(*) FROM openings WHERE class IN ({marks})", tuple(classes))[0][0]
    )


def _opening_key(db: StoreDatabase, gml_id: str) -> int:
    """Row id of a door or window; StoreError for an unknown gml:id or another class."""
    key, object_class, _ = db.object_row(gml_id)
    if object_class not in OPENING_CLASSES:
        raise StoreError(f"{gml_id!r} is a {object_class}, not a Door or Window")
    return key


def _opening_rows(db: StoreDatabase, keys: Sequence[int]) -> dict[int, dict[str, Any]]:
    """Per opening: its polygons (WKB, model CRS), triangles (float32 blobs), and the
    bboxes of its room and building (model CRS). A room's door whose geometry is an xlink
    to the exterior door has its own copy of that polygon (the importer's xlink copies)."""
    values, param = db.in_values(list(keys))
    rows = db.query(
        "SELECT o.id, ST_AsBinary(g.geom), t.vertices_map, o.room_id, o.building_id "
        "FROM openings o JOIN geometries g ON g.object_id = o.id "
        "LEFT JOIN render_triangles t ON t.geometry_id = g.id "
        f"WHERE o.id IN ({values})",
        (param,),
    )
    out: dict[int, dict[str, Any]] = {}
    for oid, wkb, blob, room_key, building_key in rows:
        entry = out.setdefault(
            oid, {"wkb": [], "triangles": [], "room": room_key, "building": building_key}
        )
        if wkb is not None:
            entry["wkb"].append(wkb)
        if blob is not None:
            entry["triangles"].append(blob)
    missing = [k for k in keys if k not in out]
    if len(keys) == 1 and missing:
        raise StoreError(f"opening {db.gml_ids(missing).get(missing[0], missing)} has no geometry")
    boxes = _boxes(db, {v["room"] for v in out.values()} | {v["building"] for v in out.values()})
    for entry in out.values():
        entry["room_box"] = boxes.get(entry["room"])
        entry["building_box"] = boxes.get(entry["building"])
    return out


def _boxes(db: StoreDatabase, keys: Iterable[int | None]) -> dict[int, np.ndarray]:
    """Room or building row id → its bbox (6 floats, model CRS, m)."""
    wanted = [k for k in keys if k is not None]
    if not wanted:
        return {}
    values, param = db.in_values(wanted)
    rows = db.query(
        f"SELECT id, {BOX_COLUMNS} FROM rooms WHERE id IN ({values}) "
        f"UNION ALL SELECT id, {BOX_COLUMNS} FROM buildings WHERE id IN ({values})",
        (param, param),
    )
    return {r[0]: np.asarray(r[1:], dtype=np.float64) for r in rows if None not in r[1:]}


def _corners_of(
    origin_model_m: np.ndarray,
    entry: dict[str, Any],
    camera_position_map_m: Sequence[float] | None,
) -> OpeningCorners:
    geoms = shapely.from_wkb(entry["wkb"])
    points_model = shapely.get_coordinates(geoms, include_z=True)
    points_map = points_model - origin_model_m
    centre_map = 0.5 * (points_map.min(axis=0) + points_map.max(axis=0))
    # Which side an opening is seen from: into its room for a room's opening (that is where
    # its viewer stands), else the winding of its triangles (CityGML: the front faces out),
    # else away from its building.
    hint = None
    if entry["room_box"] is not None:
        hint = _box_centre(entry["room_box"]) - origin_model_m - centre_map
    elif entry["triangles"]:
        tris = np.frombuffer(b"".join(entry["triangles"]), np.float32).reshape(-1, 3, 3)
        hint = area_weighted_normal(tris)
    if hint is None and entry["building_box"] is not None:
        hint = centre_map - (_box_centre(entry["building_box"]) - origin_model_m)
    camera = None if camera_position_map_m is None else np.asarray(camera_position_map_m)
    return opening_corners(points_map, camera, hint)


def _box_centre(box: np.ndarray) -> np.ndarray:
    return 0.5 * (box[:3] + box[3:])
