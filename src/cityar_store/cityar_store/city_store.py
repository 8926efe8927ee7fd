"""The city store: read-only access to a city database written by `cityar import`.

This is the stable library API other packages use (simulator, absolute pose, position/PDR,
renderer). Layout of the database: docs/DATABASE.md. Frames: positions and bboxes in the model
CRS (metres, ``srid``) where a name says ``model``; everything called ``map`` is the model CRS
minus ``origin_model_m``. Returned arrays are numpy; float32 only in ``map``.

Thread-safe: each query takes an idle SQLite connection (opening one when none is idle), so a
:class:`CityStore` may be shared by the threads of a multi-threaded executor. The thesis's
queries Q1–Q5 (5.2.1) are :meth:`CityStore.all_buildings`, :meth:`~CityStore.building`,
:meth:`~CityStore.openings_of_building`,
:meth:`~CityStore.surface_polygons_of_buildings_with_height` and
:meth:`~CityStore.buildings_in_radius`.

:class:`CityStore` is the facade; each query family is a module of functions over the shared
:class:`~cityar_store.store_backend.StoreDatabase` (SpatiaLite or PostGIS):
``store_metadata``, ``scene_selection`` (deciding with ``selection``), ``render_triangles`` (a selection's rows and batches, the whole
model's triangles), ``terrain_tables`` (interpolating with ``terrain_height``),
``typical_queries``, ``object_info``, ``openings`` (corners by ``opening_corners``),
``room_edges`` and ``floor_plan`` (footprints, wall segments). Every read runs under
:func:`~cityar_store.damaged_database.reading`: a damaged file is a StoreError naming it.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from cityar_store import (
    buildings_near,
    facade_edges,
    floor_plan,
    object_info,
    openings,
    render_triangles,
    room_edges,
    scene_selection,
    terrain_tables,
    typical_queries,
)
from cityar_store.damaged_database import reading, reports_damage
from cityar_store.errors import StoreError
from cityar_store.facade_edges import FacadeEdges
from cityar_store.floor_plan import WALL_CLASSES, Footprint
from cityar_store.object_info import ObjectInfo
from cityar_store.opening_corners import OpeningCorners
from cityar_store.openings import Door
from cityar_store.render_triangles import INTERIOR_CLASSES, TriangleSet
from cityar_store.render_triangles import highest_lod as _highest_lod
from cityar_store.room_edges import ROOM_EDGE_CLASSES
from cityar_store.scene import Scene
from cityar_store.selection import SelectionDecision
from cityar_store.store_backend import open_database
from cityar_store.store_connection import MMAP_BYTES, connect_read_only
from cityar_store.store_metadata import SUPPORTED_SCHEMA_VERSIONS, read_metadata
from cityar_store.terrain_height import BODY_HEIGHT_M, TerrainHeight

# Names callers import from this module; ``_highest_lod`` for its unit test.
__all__ = [
    "DEFAULT_RADIUS_M",
    "INTERIOR_CLASSES",
    "MMAP_BYTES",
    "ROOM_EDGE_CLASSES",
    "SUPPORTED_SCHEMA_VERSIONS",
    "WALL_CLASSES",
    "CityStore",
    "Door",
    "Footprint",
    "ObjectInfo",
    "TriangleSet",
    "_highest_lod",
    "connect_read_only",
    "open_store",
]

DEFAULT_RADIUS_M = 100.0


class CityStore:
    """Read-only city database (context manager).

    ``CityStore(db)`` checks the schema and reads the metadata; it raises StoreError for a
    missing, foreign or damaged file (so do the queries, for damage the opening did not meet).
    ``db`` is a SpatiaLite file's path or a ``postgresql://`` URL (store_backend.py);
    :func:`open_store` is the same call for callers that hold a ``db`` string.
    Attributes: ``origin_model_m`` (3, float64, model CRS of the map origin), ``srid`` (EPSG
    code of the model CRS, 0 unknown), ``vertical_srid`` (EPSG code of its heights' CRS, 0 not
    stated), ``bbox_model_m`` (6 floats), ``body_height_m`` (added to the terrain height for the
    device height).
    """

    def __init__(self, db_path: str | Path, body_height_m: float = BODY_HEIGHT_M) -> None:
        self.body_height_m = float(body_height_m)
        self._db = open_database(db_path)
        self.path = self._db.path
        try:
            with reading(self.path):
                meta = read_metadata(self._db)
        except StoreError:
            self._db.close()  # a foreign or damaged file keeps no connection open
            raise
        self.origin_model_m = meta.origin_model_m
        self.srid = meta.srid
        self.vertical_srid = meta.vertical_srid
        self.bbox_model_m = meta.bbox_model_m
        self._utf8 = meta.utf8

    # ---- resources -------------------------------------------------------------------------
    def __enter__(self) -> CityStore:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Close every connection."""
        self._db.close()

    # ---- frames ------------------------------------------------------------------------------
    def to_map(self, position_model_m: Sequence[float]) -> np.ndarray:
        """Model CRS (m) → map (m), float64."""
        return np.asarray(position_model_m, dtype=np.float64) - self.origin_model_m

    def to_model(self, position_map_m: Sequence[float]) -> np.ndarray:
        """Map (m) → model CRS (m), float64."""
        return np.asarray(position_map_m, dtype=np.float64) + self.origin_model_m

    # ---- selection (thesis 4.2.1, Fig 4.5) ------------------------------------------------------
    @reports_damage
    def decide(
        self,
        position: Sequence[float],
        radius_m: float = DEFAULT_RADIUS_M,
        in_map_frame: bool = False,
    ) -> SelectionDecision:
        """Only the Fig 4.5 decision (case, city model, building, room) for a position."""
        p = self._position_model_m(position, in_map_frame)
        return scene_selection.decide_position(self._db, p, radius_m)

    @reports_damage
    def select(
        self,
        position: Sequence[float],
        radius_m: float = DEFAULT_RADIUS_M,
        in_map_frame: bool = False,
        max_lod: int | None = None,
    ) -> Scene:
        """The thesis's selection around ``position`` (model CRS, or map when ``in_map_frame``).

        Outside: the hulls and exterior installations of the buildings within ``radius_m``
        (also for a position in no city model: then possibly none). In a building without a
        room: that building's hull. In a room: the room's own polygons, surfaces, furniture,
        interior installations and openings. Always: terrain triangles and points in the
        radius. Each object (part) at its highest LOD, or with ``max_lod`` (0-4) at its
        highest LOD up to that one (``Scene.lod_range`` says what was drawn). A position that
        is not finite, or a negative ``max_lod``, raises StoreError; ``radius_m`` ≤ 0 is the
        default radius.
        """
        t0 = time.perf_counter()
        if radius_m <= 0:
            radius_m = DEFAULT_RADIUS_M
        p_model = self._position_model_m(position, in_map_frame)
        scene = scene_selection.select_scene(
            self._db,
            p_model,
            radius_m,
            origin_model_m=self.origin_model_m,
            srid=self.srid,
            utf8=self._utf8,
            max_lod=max_lod,
        )
        return replace(
            scene,
            selected_at_map_m=p_model - self.origin_model_m,
            query_ms=1000.0 * (time.perf_counter() - t0),
        )

    def _position_model_m(self, position: Sequence[float], in_map_frame: bool) -> np.ndarray:
        """A selection's position in the model CRS; StoreError for anything but 3 numbers (a
        wrong shape would otherwise fail in the decoding, where it reads as a damaged file)."""
        try:
            p = np.asarray(position, dtype=np.float64)
        except (TypeError, ValueError):
            p = np.zeros(0)
        if p.shape != (3,):
            raise StoreError(f"position {position!r} is not a point (x, y, z): no selection")
        return p + self.origin_model_m if in_map_frame else p

    # ---- object info -----------------------------------------------------------------------
    @reports_damage
    def object_info(self, gml_id: str) -> ObjectInfo:
        """All columns, attributes, generic attributes, addresses, materials and parent chain."""
        return object_info.object_info(self._db, gml_id)

    # ---- openings (thesis 4.3.2) --------------------------------------------------------------
    @reports_damage
    def opening_corners(
        self, gml_id: str, camera_position_map_m: Sequence[float] | None = None
    ) -> OpeningCorners:
        """The 4 corners (map) of a door or window, facing ``camera_position_map_m`` if given."""
        return openings.corners_of_opening(
            self._db, self.origin_model_m, gml_id, camera_position_map_m
        )

    @reports_damage
    def opening_reveal_m(self, gml_id: str, normal_map: Sequence[float]) -> float:
        """Depth (m) of the reveal an opening sits in, seen from the side ``normal_map`` points
        to (see ``opening_corners.reveal_depth_m``); 0 when flush or when its building's walls
        do not show one."""
        return openings.reveal_of_opening_m(self._db, self.origin_model_m, gml_id, normal_map)

    @reports_damage
    def doors(
        self,
        classes: Sequence[str] = ("Door",),
        near_map_m: Sequence[float] | None = None,
        radius_m: float = 30.0,
    ) -> list[Door]:
        """Every opening of ``classes`` (Door; add Window for windows) with its corners; with
        ``near_map_m`` only those whose corners' centre is within ``radius_m`` (3D, map)."""
        return openings.doors(self._db, self.origin_model_m, classes, near_map_m, radius_m)

    @reports_damage
    def opening_count(self, classes: Sequence[str] = ("Door",)) -> int:
        """How many openings of ``classes`` (Door; add Window for windows) the database holds."""
        return openings.opening_count(self._db, classes)

    # ---- terrain (thesis 4.3.1) ---------------------------------------------------------------
    @reports_damage
    def terrain_height(self, x_map_m: float, y_map_m: float) -> TerrainHeight:
        """Terrain height (map z, m) at (x, y) in map: TIN triangle, else nearest points."""
        return terrain_tables.terrain_height_at(self._db, self.origin_model_m, x_map_m, y_map_m)

    @reports_damage
    def device_height(
        self, x_map_m: float, y_map_m: float, body_height_m: float | None = None
    ) -> float:
        """Terrain height plus the body height (``body_height_m`` or the store's), map z (m)."""
        body = self.body_height_m if body_height_m is None or body_height_m < 0 else body_height_m
        return self.terrain_height(x_map_m, y_map_m).terrain_z_map_m + body

    # ---- whole-model exports ----------------------------------------------------------------
    @reports_damage
    def all_triangles(self, include_terrain: bool = True) -> TriangleSet:
        """Every render triangle (and, by default, every terrain triangle as TINRelief)."""
        return render_triangles.all_triangles(self._db, include_terrain)

    @reports_damage
    def footprints(self, building_ids: Sequence[str] | None = None) -> list[Footprint]:
        """Ground outlines (map xy) of buildings: the union of their GroundSurface polygons,
        else the 2D hull of their render triangles."""
        return floor_plan.footprints(self._db, self.origin_model_m, building_ids)

    @reports_damage
    def buildings_near(self, x_map_m: float, y_map_m: float, radius_m: float) -> list[str]:
        """The gml:ids of the buildings whose bbox meets the square of half-side ``radius_m``
        (m) around the map position: every building within ``radius_m`` horizontally (and
        possibly a few more), for reading the city by area."""
        return buildings_near.buildings_near(
            self._db, self.origin_model_m, x_map_m, y_map_m, radius_m
        )

    @reports_damage
    def room_edges(self, room_id: str, classes: Sequence[str] = ROOM_EDGE_CLASSES) -> np.ndarray:
        """The distinct polygon edges (S×2×3 float64, map, m) of a room's surfaces: where its
        walls, floor and ceiling meet — the lines a camera in the room sees, for edge-based pose
        refinement."""
        return room_edges.room_edges(self._db, self.origin_model_m, room_id, classes)

    @reports_damage
    def facade_edges(self, x_map_m: float, y_map_m: float, radius_m: float) -> FacadeEdges:
        """The polygon edges of the walls, roofs, doors and windows (each building's highest LOD)
        of the buildings within ``radius_m`` (m) of the map position, each with its polygon's
        outward normal, and their footprints: what a camera outside sees."""
        return facade_edges.facade_edges(self._db, self.origin_model_m, x_map_m, y_map_m, radius_m)

    @reports_damage
    def wall_segments(self, building_id: str) -> np.ndarray:
        """Horizontal segments (S×2×2 float64, map xy, m) of a building's walls (WallSurface and
        InteriorWallSurface): each wall polygon's extent along its horizontal direction."""
        return floor_plan.wall_segments(self._db, self.origin_model_m, building_id)

    # ---- thesis queries Q1–Q5 (5.2.1) ---------------------------------------------------------
    @reports_damage
    def all_buildings(self) -> list[tuple[str, str | None]]:
        """Q1: every top-level building as (gml_id, name)."""
        return typical_queries.all_buildings(self._db)

    @reports_damage
    def building(self, gml_id: str) -> dict[str, Any]:
        """Q2: one building by gml:id (its columns); StoreError when unknown."""
        return typical_queries.building(self._db, gml_id)

    @reports_damage
    def openings_of_building(self, name: str) -> list[tuple[str, str, str]]:
        """Q3: the openings of the buildings named ``name`` as (gml_id, class, building gml_id)."""
        return typical_queries.openings_of_building(self._db, name)

    @reports_damage
    def surface_polygons_of_buildings_with_height(
        self, height_m: float, tolerance_m: float = 0.005, max_lod: int | None = None
    ) -> list[tuple[int, str | None, str, str]]:
        """Q4: polygons of the boundary surfaces (their parts' included) of the buildings whose
        measured height is ``height_m`` (± ``tolerance_m``): (geometry id, polygon gml_id,
        surface gml_id, surface class), by geometry id; each building (part) at its highest LOD,
        or with ``max_lod`` (0-4) at its highest up to that one. A BuildingPart's own measured
        height is not searched: the schema indexes the height of buildings only."""
        return typical_queries.surface_polygons_of_buildings_with_height(
            self._db, height_m, tolerance_m, max_lod
        )

    @reports_damage
    def buildings_in_radius(
        self, city_model_name: str, position_model_m: Sequence[float], radius_m: float
    ) -> list[tuple[str, float]]:
        """Q5: buildings of the city model named ``city_model_name`` whose bbox is within
        ``radius_m`` of ``position_model_m`` (horizontally): (gml_id, distance m), nearest first."""
        return typical_queries.buildings_in_radius(
            self._db, city_model_name, position_model_m, radius_m
        )


def open_store(db: str | Path, body_height_m: float = BODY_HEIGHT_M) -> CityStore:
    """The city store over ``db``: a SpatiaLite file's path (also ``sqlite:PATH``) or a
    PostgreSQL + PostGIS database's ``postgresql://`` URL; StoreError when it cannot be read."""
    return CityStore(db, body_height_m=body_height_m)
