"""The outside of buildings as edges (map, m): the polygon edges of walls, roofs, doors and
windows around a position, each with the outward normal of its polygon — the lines a camera
outside sees on facades, for model-edge tracking between door fixes.

Which side is out is read from the building's footprint, not from the ring order: real files
orient their rings either way. A roof's normal points up, an OuterFloorSurface's (the underside
of a passage or an overhang) down.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from cityar_store.floor_plan import footprints
from cityar_store.store_connection import StoreConnection

FACADE_EDGE_CLASSES = (
    "WallSurface",
    "RoofSurface",
    "Door",
    "Window",
    "OuterCeilingSurface",
    "OuterFloorSurface",
)
# How far (m) to either side of a wall polygon the footprint is probed to tell out from in,
# nearest first: a door or window sits up to a thick wall's depth inside the footprint.
OUTSIDE_PROBES_M = (0.5, 1.0, 2.0)
# Two polygons whose normals are this close (°) lie in one plane.
COPLANAR_DEG = 5.0


@dataclass(frozen=True)
class FacadeEdges:
    """Polygon edges (S×2×3, map, m), each with its polygon's outward unit normal (S×3, map) and
    a point of that polygon (S×3, map: the mean of its outer ring), and the buildings' footprints
    (map xy, what hides one facade from another). An edge two polygons share (a building's
    corner) is there once per polygon: the camera sees it where either faces it."""

    segments_map_m: np.ndarray
    normals_map: np.ndarray
    points_map_m: np.ndarray
    footprints_map: tuple[BaseGeometry, ...] = ()

    def __len__(self) -> int:
        return len(self.segments_map_m)


def _newell_normal(ring: np.ndarray) -> np.ndarray:
    """Unit normal of a closed ring (N×3) by Newell's method; zeros for a degenerate one."""
    a, b = ring, np.roll(ring, -1, axis=0)
    n = np.array(
        [
            np.sum((a[:, 1] - b[:, 1]) * (a[:, 2] + b[:, 2])),
            np.sum((a[:, 2] - b[:, 2]) * (a[:, 0] + b[:, 0])),
            np.sum((a[:, 0] - b[:, 0]) * (a[:, 1] + b[:, 1])),
        ]
    )
    norm = float(np.linalg.norm(n))
    return n / norm if norm > 1e-12 else np.zeros(3)


def facade_edges(
    db: StoreConnection, origin_model_m: np.ndarray, x_map_m: float, y_map_m: float, radius_m: float
) -> FacadeEdges:
    """The edges of the exterior surfaces (``FACADE_EDGE_CLASSES``, each building's highest LOD
    among them, as the renderer draws) of the buildings whose box lies within ``radius_m`` (m)
    of the map position; none of a room's surfaces."""
    x, y = x_map_m + float(origin_model_m[0]), y_map_m + float(origin_model_m[1])
    buildings = db.query(
        "SELECT b.id, b.gml_id FROM object_bbox_rtree r JOIN buildings b ON b.id = r.id "
        f"WHERE {db.bbox_window('r')}",
        (x - radius_m, y - radius_m, x + radius_m, y + radius_m),
    )
    empty = FacadeEdges(np.empty((0, 2, 3)), np.empty((0, 3)), np.empty((0, 3)))
    if not buildings:
        return empty
    marks = ",".join("?" * len(FACADE_EDGE_CLASSES))
    keys, keys_param = db.in_values([b[0] for b in buildings])
    rows = db.query(
        "SELECT building_id, lod, object_class, ST_AsBinary(geom) FROM geometries "
        f"WHERE building_id IN ({keys}) AND room_id IS NULL "
        f"AND object_class IN ({marks}) AND geom IS NOT NULL ORDER BY id",
        (keys_param, *FACADE_EDGE_CLASSES),
    )
    best_lod: dict[int, int] = {}
    for building, lod, _, _ in rows:
        best_lod[building] = max(best_lod.get(building, -1), -1 if lod is None else lod)
    plans = {
        f.building_id: f.polygon_map
        for f in footprints(db, origin_model_m, [b[1] for b in buildings])
    }
    for plan in plans.values():
        shapely.prepare(plan)
    gml_of = dict(buildings)
    segments, normals, points = [], [], []
    for building, lod, object_class, wkb in rows:
        if (-1 if lod is None else lod) != best_lod[building]:
            continue
        polygon = shapely.from_wkb(wkb)
        outer = np.asarray(polygon.exterior.coords, dtype=np.float64)[:-1, :3] - origin_model_m
        if len(outer) < 3:
            continue
        normal = _newell_normal(outer)
        if not normal.any():
            continue
        point = outer.mean(axis=0)
        plan = plans.get(gml_of[building])
        if abs(normal[2]) > 0.7:
            down = object_class == "OuterFloorSurface"
            normal = -normal if (normal[2] < 0) != down else normal
        elif plan is not None:
            normal = _outward(plan, point, normal)
        for ring in (polygon.exterior, *polygon.interiors):
            xyz = np.asarray(ring.coords, dtype=np.float64)[:, :3] - origin_model_m
            ends = np.stack([xyz[:-1], xyz[1:]], axis=1)
            ends = ends[np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1) >= 1e-3]
            segments.append(ends)
            normals.append(np.broadcast_to(normal, (len(ends), 3)))
            points.append(np.broadcast_to(point, (len(ends), 3)))
    if not segments:
        return replace(empty, footprints_map=tuple(plans.values()))
    edges = FacadeEdges(
        np.concatenate(segments),
        np.concatenate(normals),
        np.concatenate(points),
        tuple(plans.values()),
    )
    keep = ~_between_coplanar(edges.segments_map_m, edges.normals_map)
    return replace(
        edges,
        segments_map_m=edges.segments_map_m[keep],
        normals_map=edges.normals_map[keep],
        points_map_m=edges.points_map_m[keep],
    )


def _outward(plan: BaseGeometry, point_map_m: np.ndarray, normal_map: np.ndarray) -> np.ndarray:
    """The wall normal turned out of the footprint: towards the side a probe finds outside
    while the other side's is inside; as given where no probe tells (a free-standing wall)."""
    for probe_m in OUTSIDE_PROBES_M:
        ahead, behind = (point_map_m[:2] + s * probe_m * normal_map[:2] for s in (1.0, -1.0))
        inside_ahead = bool(shapely.contains_xy(plan, *ahead))
        if inside_ahead != bool(shapely.contains_xy(plan, *behind)):
            return -normal_map if inside_ahead else normal_map
    return normal_map


def segment_keys(segments: np.ndarray) -> np.ndarray:
    """One row (S×6) per segment (S×2×3) that is the same for the segment either way round: its
    ends rounded to the millimetre, the lexicographically smaller first."""
    a, b = np.round(segments[:, 0], 3), np.round(segments[:, 1], 3)
    a_first = (a[:, 0] < b[:, 0]) | (
        (a[:, 0] == b[:, 0]) & ((a[:, 1] < b[:, 1]) | ((a[:, 1] == b[:, 1]) & (a[:, 2] <= b[:, 2])))
    )
    return np.concatenate(
        [np.where(a_first[:, None], a, b), np.where(a_first[:, None], b, a)], axis=1
    )


def _between_coplanar(segments: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Which segments (S×2×3) lie between two polygons of one plane (normals within
    COPLANAR_DEG): a wall split into parts shows no line there, and a tracked sample on it would
    find some texture instead."""
    _, group = np.unique(segment_keys(segments), axis=0, return_inverse=True)
    group = group.reshape(-1)
    out = np.zeros(len(segments), bool)
    cos_min = np.cos(np.radians(COPLANAR_DEG))
    order = np.argsort(group, kind="stable")
    bounds = np.flatnonzero(np.diff(group[order])) + 1
    for members in np.split(order, bounds):
        if len(members) < 2:
            continue
        n = normals[members]
        if np.all(n @ n[0] > cos_min):
            out[members] = True
    return out
