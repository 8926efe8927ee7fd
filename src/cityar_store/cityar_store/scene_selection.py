"""The thesis's selection (4.2.1, Fig 4.5) run on the database: the decision of
:mod:`cityar_store.selection` asked through the database's indices, and the render-ready
:class:`~cityar_store.scene.Scene` of what it selected."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import shapely

from cityar_store.render_triangles import (
    DRAWN_FEATURE_CLASSES,
    RenderSet,
    hull_render_set,
    mesh_batches,
    room_render_set,
)
from cityar_store.scene import DEFAULT_RGBA, MeshBatch, Scene
from cityar_store.selection import IN_ROOM, OUTSIDE, Box, Candidate, SelectionDecision, decide
from cityar_store.store_backend import StoreDatabase
from cityar_store.store_connection import BOX_COLUMNS
from cityar_store.terrain_tables import terrain_points_near, terrain_triangle_rows


def decide_position(db: StoreDatabase, p_model: np.ndarray, radius_m: float) -> SelectionDecision:
    """The Fig 4.5 decision for ``p_model`` (model CRS, m) within ``radius_m`` (m); StoreError
    for a position that is not finite (a position outside every model is case ``outside``)."""
    return decide(SqlSelectionSource(db), *map(float, p_model[:3]), radius_m)


def select_scene(
    db: StoreDatabase,
    p_model: np.ndarray,
    radius_m: float,
    *,
    origin_model_m: np.ndarray,
    srid: int,
    utf8: bool,
    max_lod: int | None = None,
) -> Scene:
    """What the selection around ``p_model`` (model CRS, m) within ``radius_m`` (m, > 0) shows.

    Outside (also outside every city model): the hulls and exterior installations of the
    buildings within the radius, possibly none, and of the other top-level features there that
    are drawn (bridges, tunnels, roads, vegetation, city furniture, generic objects:
    DRAWN_FEATURE_CLASSES). In a building without a room: that building's hull. In a room:
    everything of the room (its own polygons, surfaces, furniture, interior installations,
    openings). Always: terrain triangles and points in the radius. Each object (part) at its
    highest LOD, or with ``max_lod`` at its highest LOD up to that one. ``origin_model_m``,
    ``srid`` and ``utf8`` are the database's metadata.
    """
    d = decide_position(db, p_model, radius_m)
    features: list[Candidate] = []
    if d.case == IN_ROOM:
        rows = room_render_set(db, d.room.key, utf8, max_lod)  # type: ignore[union-attr]
    elif d.case == OUTSIDE:
        features = SqlSelectionSource(db).features_near(*map(float, p_model[:2]), radius_m)
        keys = [b.key for b in d.near] + [f.key for f in features]
        rows = hull_render_set(db, keys, utf8, max_lod)
    else:
        rows = hull_render_set(db, [d.building.key], utf8, max_lod)  # type: ignore[union-attr]
    terrain_rows = terrain_triangle_rows(db, p_model, radius_m)
    terrain_points = terrain_points_near(db, origin_model_m, p_model, radius_m)
    object_ids, object_classes, batches = _batches_with_terrain(db, rows, terrain_rows)
    return Scene(
        case=d.case,
        city_model_id=d.city_model_id,
        building_id=d.building_id,
        room_id=d.room_id,
        origin_model_m=origin_model_m.copy(),
        srid=srid,
        object_ids=object_ids,
        object_classes=object_classes,
        batches=batches,
        polygon_count=len(rows.object_keys),
        terrain_points_map_m=terrain_points,
        buildings_in_radius=list(d.buildings_in_radius),
        max_lod=max_lod,
        lod_range=rows.lod_range,
        features_in_radius=[f.gml_id for f in features],
    )


def _batches_with_terrain(
    db: StoreDatabase, rows: RenderSet, terrain_rows: list[tuple]
) -> tuple[list[str], list[str], list[MeshBatch]]:
    """The render rows' batches, plus one batch of the terrain triangles whose objects are
    their TINReliefs, listed after the city objects."""
    object_ids, object_classes, batches = mesh_batches(db, rows)
    if terrain_rows:
        reliefs = list(dict.fromkeys(r[0] for r in terrain_rows))
        names = db.gml_ids(reliefs)
        first = len(object_ids)
        object_ids += [names.get(k, (f"relief:{k}", ""))[0] for k in reliefs]
        object_classes += [names.get(k, ("", "TINRelief"))[1] for k in reliefs]
        index_of = {k: first + i for i, k in enumerate(reliefs)}
        tri = np.asarray([r[1:] for r in terrain_rows], dtype=np.float32).reshape(-1, 3)
        obj = np.asarray([index_of[r[0]] for r in terrain_rows], dtype=np.uint32)
        batches.append(MeshBatch("default:TINRelief", DEFAULT_RGBA["TINRelief"], tri, obj))
    return object_ids, object_classes, batches


class SqlSelectionSource:
    """The selection's questions answered from the database's indices (model CRS)."""

    def __init__(self, db: StoreDatabase) -> None:
        self._db = db

    def city_models_near(self, x: float, y: float, radius_m: float) -> list[Candidate]:
        # A database holds one city model per source file: a scan of that small table is
        # cheaper than an R*Tree window that may hold thousands of buildings.
        rows = self._db.query(
            f"SELECT id, gml_id, {BOX_COLUMNS} FROM city_models "
            "WHERE min_x <= ? AND max_x >= ? AND min_y <= ? AND max_y >= ?",
            (x + radius_m, x - radius_m, y + radius_m, y - radius_m),
        )
        return [_candidate(r) for r in rows if None not in r[2:]]

    def buildings_near(
        self, city_models: Sequence[Candidate], x: float, y: float, radius_m: float
    ) -> list[Candidate]:
        models, models_param = self._db.in_values([m.key for m in city_models])
        rows = self._db.query(
            "SELECT b.id, b.gml_id, b.min_x, b.min_y, b.min_z, b.max_x, b.max_y, b.max_z "
            "FROM object_bbox_rtree r JOIN buildings b ON b.id = r.id "
            f"WHERE {self._db.bbox_window('r')} AND b.city_model_id IN ({models})",
            (x - radius_m, y - radius_m, x + radius_m, y + radius_m, models_param),
        )
        rows = [r for r in rows if None not in r[2:]]
        if not rows:
            return []
        box = np.asarray([r[2:] for r in rows], dtype=np.float64)
        dx = np.maximum.reduce([box[:, 0] - x, np.zeros(len(box)), x - box[:, 3]])
        dy = np.maximum.reduce([box[:, 1] - y, np.zeros(len(box)), y - box[:, 4]])
        keep = np.flatnonzero(np.hypot(dx, dy) <= radius_m).tolist()
        return [Candidate(rows[i][1], Box._make(rows[i][2:]), rows[i][0]) for i in keep]

    def features_near(self, x: float, y: float, radius_m: float) -> list[Candidate]:
        """Top-level features of DRAWN_FEATURE_CLASSES whose box is within ``radius_m`` of
        (x, y), through the R*Tree (which holds every top-level feature's box)."""
        marks = ",".join("?" * len(DRAWN_FEATURE_CLASSES))
        rows = self._db.query(
            "SELECT o.id, o.gml_id, r.min_x, r.min_y, r.min_z, r.max_x, r.max_y, r.max_z "
            "FROM object_bbox_rtree r JOIN objects o ON o.id = r.id "
            f"WHERE {self._db.bbox_window('r')} AND o.class IN ({marks}) ORDER BY o.id",
            (x - radius_m, y - radius_m, x + radius_m, y + radius_m, *DRAWN_FEATURE_CLASSES),
        )
        found = [Candidate(r[1], Box._make(r[2:8]), r[0]) for r in rows]
        return [c for c in found if c.box.distance_xy(x, y) <= radius_m]

    def rooms_of(self, building: Candidate) -> list[Candidate]:
        rows = self._db.query(
            f"SELECT id, gml_id, {BOX_COLUMNS} FROM rooms WHERE building_id = ?", (building.key,)
        )
        return [_candidate(r) for r in rows if None not in r[2:]]

    def footprint_holds(self, building: Candidate, x: float, y: float) -> bool | None:
        rows = self._db.query(
            "SELECT ST_AsBinary(geom) FROM geometries WHERE building_id = ? "
            "AND object_class = 'GroundSurface'",
            (building.key,),
        )
        if not rows:
            return None
        ground = shapely.force_2d(shapely.from_wkb([r[0] for r in rows]))
        # A position on the outline (a door sill) counts as inside; 5 cm covers rounding.
        return bool(np.any(shapely.dwithin(ground, shapely.Point(x, y), 0.05)))


def _candidate(row: Sequence[Any]) -> Candidate:
    """(id, gml_id, 6 box values) → Candidate."""
    return Candidate(row[1], Box._make(row[2:8]), row[0])
