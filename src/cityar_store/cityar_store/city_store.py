"""The city store: read-only access to a city database written by `cityar import`.

This is the stable library API other packages use (simulator, absolute pose, position/PDR,
renderer). Layout of the database: docs/DATABASE.md. Frames: positions and bboxes in the model
CRS (metres, ``srid``) where a name says ``model``; everything called ``map`` is the model CRS
minus ``origin_model_m``. Returned arrays are numpy; float32 only in ``map``.

Thread-safe: each query takes an idle SQLite connection (opening one when none is idle), so a
:class:`CityStore` may be shared by the threads of a multi-threaded executor. The thesis's queries Q1–Q5 (5.2.1) are :meth:`CityStore.all_buildings`,
:meth:`~CityStore.building`, :meth:`~CityStore.openings_of_building`,
:meth:`~CityStore.surface_polygons_of_buildings_with_height` and
:meth:`~CityStore.buildings_in_radius`.
"""

from __future__ import annotations

import itertools
import json
import queue
import sqlite3
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from types import TracebackType
from typing import Any
from urllib.parse import quote

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from cityar_store.errors import StoreError
from cityar_store.opening_corners import (
    MAX_REVEAL_DEPTH_M,
    OpeningCorners,
    area_weighted_normal,
    opening_corners,
    reveal_depth_m,
)
from cityar_store.scene import DEFAULT_RGBA, FALLBACK_RGBA, MeshBatch, Scene
from cityar_store.selection import (
    IN_ROOM,
    OUTSIDE,
    Box,
    Candidate,
    SelectionDecision,
    decide,
)
from cityar_store.terrain_height import (
    BODY_HEIGHT_M,
    NEAREST_POINTS,
    TerrainHeight,
    height_from_points,
    height_in_tin,
)

DEFAULT_RADIUS_M = 100.0
MMAP_BYTES = 256 * 2**20
SUPPORTED_SCHEMA_VERSIONS = (1,)

# Classes only seen from inside a room: left out of building hulls (thesis 4.2.1).
INTERIOR_CLASSES = (
    "Room",
    "InteriorWallSurface",
    "CeilingSurface",
    "FloorSurface",
    "BuildingFurniture",
    "IntBuildingInstallation",
)
WALL_CLASSES = ("WallSurface", "InteriorWallSurface")
ROOM_EDGE_CLASSES = ("InteriorWallSurface", "FloorSurface", "CeilingSurface")
# Search radii (m) tried in turn for the nearest terrain points.
_TERRAIN_SEARCH_RADII_M = (10.0, 40.0, 160.0, 640.0, 2560.0)

_BOX_COLUMNS = "min_x, min_y, min_z, max_x, max_y, max_z"


@dataclass(frozen=True)
class ObjectInfo:
    """Everything the database knows of one object.

    ``info`` holds the object's columns (bbox in the model CRS, m), ``attributes`` and
    ``generic_attributes`` decoded from JSON, ``addresses`` and ``materials`` (lists of dicts);
    ``parent_chain`` the gml:ids from its parent up to its city model.
    """

    gml_id: str
    object_class: str
    info: dict[str, Any]
    parent_chain: list[str]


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


@dataclass(frozen=True)
class Footprint:
    """A building's ground outline in map xy (m): a shapely (Multi)Polygon, 2D."""

    building_id: str
    polygon_map: BaseGeometry


@dataclass(frozen=True)
class TriangleSet:
    """Every render triangle of the model, map frame.

    ``vertices_map_m`` is T×3×3 float32; ``triangle_object_index`` (T,) indexes ``object_ids`` /
    ``object_classes``; ``triangle_material_index`` (T,) indexes ``materials``, a list of
    ``(material_id, diffuse_rgba)``.
    """

    vertices_map_m: np.ndarray
    triangle_object_index: np.ndarray
    object_ids: list[str]
    object_classes: list[str]
    triangle_material_index: np.ndarray
    materials: list[tuple[str, tuple[float, float, float, float]]]


def connect_read_only(path: str | Path) -> sqlite3.Connection:
    """Open a city database read-only with mod_spatialite loaded; StoreError when impossible."""
    db = Path(path)
    if not db.is_file():
        raise StoreError(
            f"no city database at {db} (create one with `cityar import FILE --db {db}`)"
        )
    try:
        # Each connection is used by one thread only; close() may run on another.
        conn = sqlite3.connect(
            f"file:{quote(str(db.resolve()))}?mode=ro", uri=True, check_same_thread=False
        )
        conn.enable_load_extension(True)
        conn.load_extension("mod_spatialite")
        conn.enable_load_extension(False)
        # Wide selections read tens of MB of rows: memory-mapped reads skip a copy per page.
        conn.execute(f"PRAGMA mmap_size = {MMAP_BYTES}")
    except sqlite3.Error as err:
        raise StoreError(
            f"could not open city database {db}: {err} (is libsqlite3-mod-spatialite installed?)"
        ) from None
    return conn


class CityStore:
    """Read-only city database (context manager).

    ``CityStore(path)`` checks the schema and reads the metadata; it raises StoreError for a
    missing or foreign file. Attributes: ``origin_model_m`` (3, float64, model CRS of the map
    origin), ``srid`` (EPSG code of the model CRS, 0 unknown), ``bbox_model_m`` (6 floats),
    ``body_height_m`` (added to the terrain height for the device height).
    """

    def __init__(self, db_path: str | Path, body_height_m: float = BODY_HEIGHT_M) -> None:
        self.path = Path(db_path)
        self.body_height_m = float(body_height_m)
        # Idle connections, each used by one thread at a time: a multi-threaded executor's
        # threads share the ones already open (opening one loads SpatiaLite: tens of ms).
        self._idle: queue.SimpleQueue[sqlite3.Connection] = queue.SimpleQueue()
        self._all_connections: list[sqlite3.Connection] = []
        self._lock = threading.Lock()
        meta = self._metadata()
        version = meta.get("schema_version")
        if version not in SUPPORTED_SCHEMA_VERSIONS:
            raise StoreError(
                f"{self.path} has schema version {version}; this store reads "
                f"{SUPPORTED_SCHEMA_VERSIONS} (re-import it with this version of `cityar import`)"
            )
        self.origin_model_m = np.asarray(meta.get("origin", [0.0, 0.0, 0.0]), dtype=np.float64)
        self.srid = int(meta.get("srid") or 0)
        self.bbox_model_m = list(meta.get("bbox") or [0.0] * 6)
        self._utf8 = self._query("PRAGMA encoding")[0][0] == "UTF-8"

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
        with self._lock:
            for conn in self._all_connections:
                conn.close()
            self._all_connections.clear()
            self._idle = queue.SimpleQueue()

    @contextmanager
    def _connection(self) -> Iterator[sqlite3.Connection]:
        try:
            conn = self._idle.get_nowait()
        except queue.Empty:
            conn = connect_read_only(self.path)
            with self._lock:
                self._all_connections.append(conn)
        try:
            yield conn
        finally:
            self._idle.put(conn)

    def _query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple]:
        try:
            with self._connection() as conn:
                return conn.execute(sql, params).fetchall()
        except sqlite3.Error as err:
            raise StoreError(f"query on {self.path} failed: {err}") from None

    def _query_dicts(self, sql: str, params: Sequence[Any] = ()) -> list[dict[str, Any]]:
        """Rows as {column: value}."""
        try:
            with self._connection() as conn:
                cur = conn.execute(sql, params)
                names = [c[0] for c in cur.description]
                return [dict(zip(names, r, strict=True)) for r in cur.fetchall()]
        except sqlite3.Error as err:
            raise StoreError(f"query on {self.path} failed: {err}") from None

    def _metadata(self) -> dict[str, Any]:
        try:
            with self._connection() as conn:
                rows = conn.execute("SELECT key, value FROM metadata").fetchall()
        except sqlite3.DatabaseError as err:
            raise StoreError(
                f"{self.path} is not a city database ({err}); create one with `cityar import`"
            ) from None
        return {k: json.loads(v) for k, v in rows}

    # ---- frames ------------------------------------------------------------------------------
    def to_map(self, position_model_m: Sequence[float]) -> np.ndarray:
        """Model CRS (m) → map (m), float64."""
        return np.asarray(position_model_m, dtype=np.float64) - self.origin_model_m

    def to_model(self, position_map_m: Sequence[float]) -> np.ndarray:
        """Map (m) → model CRS (m), float64."""
        return np.asarray(position_map_m, dtype=np.float64) + self.origin_model_m

    # ---- ids ---------------------------------------------------------------------------------
    def _object_row(self, gml_id: str) -> tuple[int, str, str]:
        """(id, class, table) of a gml:id; StoreError when unknown."""
        rows = self._query("SELECT id, class, table_name FROM objects WHERE gml_id = ?", (gml_id,))
        if not rows:
            raise StoreError(f"no object with gml:id {gml_id!r} in {self.path}")
        return rows[0]

    def _gml_ids(self, ids: Iterable[int]) -> dict[int, tuple[str, str]]:
        """object id → (gml_id, class)."""
        wanted = sorted({int(i) for i in ids})
        if not wanted:
            return {}
        rows = self._query(
            "SELECT id, gml_id, class FROM objects WHERE id IN (SELECT value FROM json_each(?))",
            (json.dumps(wanted),),
        )
        return {r[0]: (r[1], r[2]) for r in rows}

    # ---- selection (thesis 4.2.1, Fig 4.5) ------------------------------------------------------
    def decide(
        self,
        position: Sequence[float],
        radius_m: float = DEFAULT_RADIUS_M,
        in_map_frame: bool = False,
    ) -> SelectionDecision:
        """Only the Fig 4.5 decision (case, city model, building, room) for a position."""
        p = self.to_model(position) if in_map_frame else np.asarray(position, dtype=np.float64)
        return self._decide(p, radius_m)

    def _decide(self, p_model: np.ndarray, radius_m: float) -> SelectionDecision:
        try:
            return decide(_SqlSelectionSource(self), *map(float, p_model[:3]), radius_m)
        except StoreError as err:
            b = self.bbox_model_m
            raise StoreError(
                f"{err}: the models cover x {b[0]:.1f}..{b[3]:.1f}, y {b[1]:.1f}..{b[4]:.1f} "
                f"(model CRS, EPSG:{self.srid}); a map-frame position needs in_map_frame / --map"
            ) from None

    def select(
        self,
        position: Sequence[float],
        radius_m: float = DEFAULT_RADIUS_M,
        in_map_frame: bool = False,
    ) -> Scene:
        """The thesis's selection around ``position`` (model CRS, or map when ``in_map_frame``).

        Outside: the hulls and exterior installations of the buildings within ``radius_m``. In a
        building without a room: that building's hull. In a room: the room's surfaces, furniture,
        interior installations and openings. Always: terrain triangles and points in the radius.
        A position in no city model raises StoreError.
        """
        t0 = time.perf_counter()
        if radius_m <= 0:
            radius_m = DEFAULT_RADIUS_M
        p_model = self.to_model(position) if in_map_frame else np.asarray(position, np.float64)
        d = self._decide(p_model, radius_m)
        if d.case == IN_ROOM:
            rows = self._room_render_set(d.room.key)  # type: ignore[union-attr]
        else:
            keys = [b.key for b in d.near] if d.case == OUTSIDE else [d.building.key]  # type: ignore[union-attr]
            rows = self._hull_render_set(keys)
        terrain_rows = self._terrain_triangle_rows(p_model, radius_m)
        scene = self._scene(d, rows, terrain_rows, self._terrain_points_near(p_model, radius_m))
        return replace(scene, query_ms=1000.0 * (time.perf_counter() - t0))

    # Render rows: (object id, gml_id, class, material id, n_triangles, float32 BLOB, lod). The
    # gml_id comes by join: cheaper than a second lookup of tens of thousands of ids.
    _ROW_COLUMNS = (
        "t.object_id, o.gml_id, o.class, t.material_id, t.n_triangles, t.vertices_map, t.lod"
    )
    _ROW_FROM = "render_triangles t JOIN objects o ON o.id = t.object_id"
    # The same rows folded by SQLite into one row of concatenated columns: a wide selection
    # then builds a handful of Python objects instead of seven per polygon (the row path's
    # cost is mostly that). group_concat keeps the scan order in every column and, in a UTF-8
    # database, appends a BLOB's bytes as they are (CAST back to BLOB); gml:ids cannot hold the
    # separator (XML forbids U+001F). Used when no row has a material and all share one LOD.
    _FOLDED_COLUMNS = (
        "count(*), group_concat(t.object_id), group_concat(o.gml_id, char(31)), "
        "group_concat(o.class, char(31)), group_concat(t.n_triangles), "
        "CAST(group_concat(t.vertices_map, '') AS BLOB), count(t.material_id), "
        "min(coalesce(t.lod, -1)), max(coalesce(t.lod, -1))"
    )

    def _hull_render_set(self, building_keys: Sequence[int]) -> _RenderSet:
        if not building_keys:
            return _RenderSet.empty()
        marks = ",".join("?" * len(INTERIOR_CLASSES))
        where = (
            "WHERE t.building_id IN (SELECT value FROM json_each(?)) AND t.room_id IS NULL "
            f"AND t.object_class NOT IN ({marks})"
        )
        params = (json.dumps(list(building_keys)), *INTERIOR_CLASSES)
        folded = self._folded(where, params, one_lod=True)
        if folded is not None:
            return folded
        rows = self._query(
            f"SELECT {self._ROW_COLUMNS}, t.building_id, t.building_part_id "
            f"FROM {self._ROW_FROM} {where}",
            params,
        )
        # Several LODs: keep, per building (part), only its highest, so it is drawn once.
        return _RenderSet.from_rows(_highest_lod(rows))

    def _room_render_set(self, room_key: int) -> _RenderSet:
        """The room's surfaces, furniture, installations and openings. Those whose geometry is
        an xlink (the room's side of a door) have their own copy of it (the importer's xlink
        copies); the Room's own solid only references its surfaces and is left out."""
        where = "WHERE t.room_id = ? AND t.object_class != 'Room'"
        folded = self._folded(where, (room_key,), one_lod=False)
        if folded is not None:
            return folded
        return _RenderSet.from_rows(
            self._query(f"SELECT {self._ROW_COLUMNS} FROM {self._ROW_FROM} {where}", (room_key,))
        )

    def _folded(self, where: str, params: Sequence[Any], one_lod: bool) -> _RenderSet | None:
        """The render rows as one folded row; None when the row path is needed (materials,
        or several LODs where ``one_lod`` asks for one)."""
        n, keys, gml_ids, classes, counts, blob, n_materials, low, high = self._query(
            f"SELECT {self._FOLDED_COLUMNS} FROM {self._ROW_FROM} {where}", params
        )[0]
        if n == 0:
            return _RenderSet.empty()
        if n_materials or (one_lod and low != high) or not self._utf8:
            return None
        return _RenderSet(
            object_keys=np.fromstring(keys, dtype=np.int64, sep=","),
            gml_ids=gml_ids.split("\x1f"),
            classes=classes.split("\x1f"),
            material_keys=None,
            n_triangles=np.fromstring(counts, dtype=np.int64, sep=","),
            vertices=blob,
        )

    def _terrain_triangle_rows(self, p_model: np.ndarray, radius_m: float) -> list[tuple]:
        """Terrain triangles whose bbox is within the radius: (relief id, 9 map coordinates)."""
        x, y = float(p_model[0]), float(p_model[1])
        rows = self._query(
            "SELECT t.relief_id, x0_map_m, y0_map_m, z0_map_m, x1_map_m, y1_map_m, z1_map_m, "
            "x2_map_m, y2_map_m, z2_map_m FROM terrain_triangles t WHERE t.id IN ("
            "SELECT pkid FROM idx_terrain_triangles_geom "
            "WHERE xmin <= ? AND xmax >= ? AND ymin <= ? AND ymax >= ?)",
            (x + radius_m, x - radius_m, y + radius_m, y - radius_m),
        )
        return rows

    def _terrain_points_near(self, p_model: np.ndarray, radius_m: float) -> np.ndarray:
        x, y = float(p_model[0]), float(p_model[1])
        rows = self._query(
            "SELECT x_map_m, y_map_m, z_map_m FROM terrain_points WHERE id IN ("
            "SELECT pkid FROM idx_terrain_points_geom "
            "WHERE xmin <= ? AND xmax >= ? AND ymin <= ? AND ymax >= ?)",
            (x + radius_m, x - radius_m, y + radius_m, y - radius_m),
        )
        pts = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
        centre = self.to_map(p_model)[:2]
        return pts[np.hypot(*(pts[:, :2] - centre).T) <= radius_m]

    def _scene(
        self,
        d: SelectionDecision,
        rows: _RenderSet,
        terrain_rows: list[tuple],
        terrain_points: np.ndarray,
    ) -> Scene:
        object_ids, object_classes, batches = self._batches(rows)
        if terrain_rows:
            reliefs = list(dict.fromkeys(r[0] for r in terrain_rows))
            names = self._gml_ids(reliefs)
            first = len(object_ids)
            object_ids += [names.get(k, (f"relief:{k}", ""))[0] for k in reliefs]
            object_classes += [names.get(k, ("", "TINRelief"))[1] for k in reliefs]
            index_of = {k: first + i for i, k in enumerate(reliefs)}
            tri = np.asarray([r[1:] for r in terrain_rows], dtype=np.float32).reshape(-1, 3)
            obj = np.asarray([index_of[r[0]] for r in terrain_rows], dtype=np.uint32)
            batches.append(MeshBatch("default:TINRelief", DEFAULT_RGBA["TINRelief"], tri, obj))
        return Scene(
            case=d.case,
            city_model_id=d.city_model_id,
            building_id=d.building_id,
            room_id=d.room_id,
            origin_model_m=self.origin_model_m.copy(),
            srid=self.srid,
            object_ids=object_ids,
            object_classes=object_classes,
            batches=batches,
            polygon_count=len(rows.object_keys),
            terrain_points_map_m=terrain_points,
            buildings_in_radius=list(d.buildings_in_radius),
        )

    def _batches(self, rows: _RenderSet) -> tuple[list[str], list[str], list[MeshBatch]]:
        """Render rows → (object gml_ids, their classes, one batch per material); objects
        without a material are batched per class. Column-wise numpy, so that a 45k-polygon
        selection spends its time in SQLite, not in Python loops."""
        if len(rows.object_keys) == 0:
            return [], [], []
        # Objects in ascending id order; row_object maps each row to its object's index.
        _, first, row_object = np.unique(rows.object_keys, return_index=True, return_inverse=True)
        row_object = row_object.reshape(-1)
        first_rows = first.tolist()
        object_ids = [rows.gml_ids[i] for i in first_rows]
        object_classes = [rows.classes[i] for i in first_rows]

        row_keys: Sequence[Any] = rows.classes
        if rows.material_keys is not None:
            row_keys = [
                m if m is not None else c
                for m, c in zip(rows.material_keys, rows.classes, strict=True)
            ]
        code_of = {k: i for i, k in enumerate(dict.fromkeys(row_keys))}
        codes = np.fromiter(map(code_of.__getitem__, row_keys), np.int64, len(row_keys))
        batch_keys = list(code_of)
        n_tri = rows.n_triangles
        triangles = np.frombuffer(rows.vertices, np.float32).reshape(-1, 9)
        tri_code = np.repeat(codes, n_tri)
        by_code = np.argsort(tri_code, kind="stable")
        triangles = triangles[by_code].reshape(-1, 3)
        tri_object = np.repeat(row_object.astype(np.uint32), n_tri)[by_code]
        tri_per_code = np.bincount(tri_code, minlength=len(batch_keys)).tolist()
        looked_up = self._materials([k for k in batch_keys if isinstance(k, int)])
        out = []
        start = 0
        for key, n in zip(batch_keys, tri_per_code, strict=True):
            if n == 0:
                continue
            end = start + n
            if isinstance(key, int):
                material_id, rgba = looked_up.get(key, (f"material:{key}", FALLBACK_RGBA))
            else:
                material_id, rgba = f"default:{key}", DEFAULT_RGBA.get(key, FALLBACK_RGBA)
            out.append(
                MeshBatch(material_id, rgba, triangles[3 * start : 3 * end], tri_object[start:end])
            )
            start = end
        return object_ids, object_classes, out

    def _materials(self, keys: Sequence[int]) -> dict[int, tuple[str, tuple[float, ...]]]:
        if not keys:
            return {}
        rows = self._query(
            "SELECT id, gml_id, diffuse_r, diffuse_g, diffuse_b, transparency FROM appearances "
            "WHERE id IN (SELECT value FROM json_each(?))",
            (json.dumps(list(keys)),),
        )
        out = {}
        for key, gml_id, r, g, b, transparency in rows:
            base = FALLBACK_RGBA
            rgba = (
                base[0] if r is None else float(r),
                base[1] if g is None else float(g),
                base[2] if b is None else float(b),
                1.0 - float(transparency or 0.0),
            )
            out[key] = (gml_id, rgba)
        return out

    # ---- object info -----------------------------------------------------------------------
    def object_info(self, gml_id: str) -> ObjectInfo:
        """All columns, attributes, generic attributes, addresses, materials and parent chain."""
        key, object_class, table = self._object_row(gml_id)
        info = self._query_dicts(f"SELECT * FROM {table} WHERE id = ?", (key,))[0]
        for column in ("attributes", "generic_attributes"):
            if isinstance(info.get(column), str):
                info[column] = json.loads(info[column])
        info["addresses"] = self._addresses(key)
        info["materials"] = self._object_materials(key)
        return ObjectInfo(gml_id, object_class, info, self._parent_chain(key, table))

    def _addresses(self, key: int) -> list[dict[str, Any]]:
        return self._query_dicts(
            "SELECT gml_id, country, locality, thoroughfare, house_number, postal_code, formatted "
            "FROM addresses WHERE parent_id = ?",
            (key,),
        )

    def _object_materials(self, key: int) -> list[dict[str, Any]]:
        return self._query_dicts(
            "SELECT gml_id, class, theme, diffuse_r, diffuse_g, diffuse_b, transparency, "
            "shininess FROM appearances WHERE id IN "
            "(SELECT DISTINCT material_id FROM geometries WHERE object_id = ?)",
            (key,),
        )

    def _parent_chain(self, key: int, table: str) -> list[str]:
        chain: list[str] = []
        seen = {key}
        parent = self._query(f"SELECT parent_id FROM {table} WHERE id = ?", (key,))[0][0]
        while parent is not None and parent not in seen:
            seen.add(parent)
            rows = self._query("SELECT gml_id, table_name FROM objects WHERE id = ?", (parent,))
            if not rows:
                break
            gml_id, parent_table = rows[0]
            chain.append(gml_id)
            parent = self._query(f"SELECT parent_id FROM {parent_table} WHERE id = ?", (parent,))[
                0
            ][0]
        return chain

    # ---- openings (thesis 4.3.2) --------------------------------------------------------------
    def opening_corners(
        self, gml_id: str, camera_position_map_m: Sequence[float] | None = None
    ) -> OpeningCorners:
        """The 4 corners (map) of a door or window, facing ``camera_position_map_m`` if given."""
        key, object_class, _ = self._object_row(gml_id)
        if object_class not in ("Door", "Window"):
            raise StoreError(f"{gml_id!r} is a {object_class}, not a Door or Window")
        return self._corners_of(self._opening_rows([key])[key], camera_position_map_m)

    def opening_reveal_m(self, gml_id: str, normal_map: Sequence[float]) -> float:
        """Depth (m) of the reveal an opening sits in, seen from the side ``normal_map`` points
        to (see ``opening_corners.reveal_depth_m``); 0 when flush or when its building's walls
        do not show one."""
        key, object_class, _ = self._object_row(gml_id)
        if object_class not in ("Door", "Window"):
            raise StoreError(f"{gml_id!r} is a {object_class}, not a Door or Window")
        entry = self._opening_rows([key])[key]
        corners = self._corners_of(entry, None)
        normal = np.asarray(normal_map, dtype=np.float64)
        if float(normal @ corners.normal_map) < 0.0:
            corners = self._corners_of(entry, corners.corners_map_m.mean(axis=0) + normal)
        if entry["building"] is None:
            return 0.0
        box_min = corners.corners_map_m.min(axis=0) - MAX_REVEAL_DEPTH_M + self.origin_model_m
        box_max = corners.corners_map_m.max(axis=0) + MAX_REVEAL_DEPTH_M + self.origin_model_m
        rows = self._query(
            "SELECT AsBinary(geom) FROM geometries WHERE building_id = ? "
            "AND object_class IN (?, ?) AND MbrIntersects(geom, BuildMbr(?, ?, ?, ?))",
            (entry["building"], *WALL_CLASSES, box_min[0], box_min[1], box_max[0], box_max[1]),
        )
        if not rows:
            return 0.0
        vertices = shapely.get_coordinates(shapely.from_wkb([r[0] for r in rows]), include_z=True)
        return reveal_depth_m(
            corners.corners_map_m, corners.normal_map, vertices - self.origin_model_m
        )

    def doors(
        self,
        classes: Sequence[str] = ("Door",),
        near_map_m: Sequence[float] | None = None,
        radius_m: float = 30.0,
    ) -> list[Door]:
        """Every opening of ``classes`` (Door; add Window for windows) with its corners; with
        ``near_map_m`` only those whose corners' centre is within ``radius_m`` (3D, map)."""
        marks = ",".join("?" * len(classes))
        where, params = f"o.class IN ({marks})", list(classes)
        if near_map_m is not None:
            x, y, z = self.to_model(near_map_m)
            # Openings defined only by an xlink have no bbox of their own: test those after.
            where += (
                " AND (o.min_x IS NULL OR (o.min_x <= ? AND o.max_x >= ? AND o.min_y <= ? "
                "AND o.max_y >= ? AND o.min_z <= ? AND o.max_z >= ?))"
            )
            params += [x + radius_m, x - radius_m, y + radius_m, y - radius_m]
            params += [z + radius_m, z - radius_m]
        openings = self._query(
            "SELECT o.id, o.gml_id, o.class, o.name, b.gml_id, r.gml_id FROM openings o "
            "LEFT JOIN buildings b ON b.id = o.building_id LEFT JOIN rooms r ON r.id = o.room_id "
            f"WHERE {where} ORDER BY o.id",
            tuple(params),
        )
        geometry = self._opening_rows([o[0] for o in openings])
        out = []
        for key, gml_id, object_class, name, building, room in openings:
            if key not in geometry:
                continue
            corners = self._corners_of(geometry[key], None)
            if near_map_m is not None:
                centre = corners.corners_map_m.mean(axis=0)
                if float(np.linalg.norm(centre - np.asarray(near_map_m, float))) > radius_m:
                    continue
            out.append(Door(gml_id, object_class, building or "", room, name, corners))
        return out

    def _opening_rows(self, keys: Sequence[int]) -> dict[int, dict[str, Any]]:
        """Per opening: its polygons (WKB, model CRS), triangles (float32 blobs), and the
        bboxes of its room and building (model CRS). A room's door whose geometry is an xlink
        to the exterior door has its own copy of that polygon (the importer's xlink copies)."""
        rows = self._query(
            "SELECT o.id, AsBinary(g.geom), t.vertices_map, o.room_id, o.building_id "
            "FROM openings o JOIN geometries g ON g.object_id = o.id "
            "LEFT JOIN render_triangles t ON t.geometry_id = g.id "
            "WHERE o.id IN (SELECT value FROM json_each(?))",
            (json.dumps(list(keys)),),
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
            raise StoreError(
                f"opening {self._gml_ids(missing).get(missing[0], missing)} has no geometry"
            )
        boxes = self._boxes(
            {v["room"] for v in out.values()} | {v["building"] for v in out.values()}
        )
        for entry in out.values():
            entry["room_box"] = boxes.get(entry["room"])
            entry["building_box"] = boxes.get(entry["building"])
        return out

    def _boxes(self, keys: Iterable[int | None]) -> dict[int, np.ndarray]:
        wanted = [k for k in keys if k is not None]
        if not wanted:
            return {}
        rows = self._query(
            f"SELECT id, {_BOX_COLUMNS} FROM rooms WHERE id IN (SELECT value FROM json_each(?1)) "
            f"UNION ALL SELECT id, {_BOX_COLUMNS} FROM buildings "
            "WHERE id IN (SELECT value FROM json_each(?1))",
            (json.dumps(wanted),),
        )
        return {r[0]: np.asarray(r[1:], dtype=np.float64) for r in rows if None not in r[1:]}

    def _corners_of(
        self, entry: dict[str, Any], camera_position_map_m: Sequence[float] | None
    ) -> OpeningCorners:
        geoms = shapely.from_wkb(entry["wkb"])
        points_model = shapely.get_coordinates(geoms, include_z=True)
        points_map = points_model - self.origin_model_m
        centre_map = 0.5 * (points_map.min(axis=0) + points_map.max(axis=0))
        # Which side an opening is seen from: into its room for a room's opening (that is where
        # its viewer stands), else the winding of its triangles (CityGML: the front faces out),
        # else away from its building.
        hint = None
        if entry["room_box"] is not None:
            hint = _box_centre(entry["room_box"]) - self.origin_model_m - centre_map
        elif entry["triangles"]:
            tris = np.frombuffer(b"".join(entry["triangles"]), np.float32).reshape(-1, 3, 3)
            hint = area_weighted_normal(tris)
        if hint is None and entry["building_box"] is not None:
            hint = centre_map - (_box_centre(entry["building_box"]) - self.origin_model_m)
        camera = None if camera_position_map_m is None else np.asarray(camera_position_map_m)
        return opening_corners(points_map, camera, hint)

    # ---- terrain (thesis 4.3.1) ---------------------------------------------------------------
    def terrain_height(self, x_map_m: float, y_map_m: float) -> TerrainHeight:
        """Terrain height (map z, m) at (x, y) in map: TIN triangle, else nearest points."""
        x, y = float(x_map_m) + self.origin_model_m[0], float(y_map_m) + self.origin_model_m[1]
        rows = self._query(
            "SELECT x0_map_m, y0_map_m, z0_map_m, x1_map_m, y1_map_m, z1_map_m, "
            "x2_map_m, y2_map_m, z2_map_m FROM terrain_triangles WHERE id IN ("
            "SELECT pkid FROM idx_terrain_triangles_geom "
            "WHERE xmin <= ?1 AND xmax >= ?1 AND ymin <= ?2 AND ymax >= ?2)",
            (x, y),
        )
        z = height_in_tin(x_map_m, y_map_m, np.asarray(rows, dtype=np.float64).reshape(-1, 3, 3))
        if z is not None:
            return TerrainHeight(z, "tin", 3)
        for r in _TERRAIN_SEARCH_RADII_M:
            pts = self._terrain_points_near(np.array([x, y, 0.0]), r)
            tin = self._terrain_triangle_rows(np.array([x, y, 0.0]), r)
            tin_pts = np.asarray([t[1:] for t in tin], dtype=np.float64).reshape(-1, 3)
            pts = np.vstack([pts, tin_pts])
            if len(pts) >= NEAREST_POINTS or (r == _TERRAIN_SEARCH_RADII_M[-1] and len(pts)):
                z, n = height_from_points(x_map_m, y_map_m, pts)
                return TerrainHeight(z, "nearest_points", n)
        raise StoreError(
            f"no terrain within {_TERRAIN_SEARCH_RADII_M[-1]:.0f} m of map ({x_map_m:.2f}, "
            f"{y_map_m:.2f}) in {self.path} (import a DTM with `cityar import --terrain`)"
        )

    def device_height(
        self, x_map_m: float, y_map_m: float, body_height_m: float | None = None
    ) -> float:
        """Terrain height plus the body height (``body_height_m`` or the store's), map z (m)."""
        body = self.body_height_m if body_height_m is None or body_height_m < 0 else body_height_m
        return self.terrain_height(x_map_m, y_map_m).terrain_z_map_m + body

    # ---- whole-model exports ----------------------------------------------------------------
    def all_triangles(self, include_terrain: bool = True) -> TriangleSet:
        """Every render triangle (and, by default, every terrain triangle as TINRelief)."""
        rows = self._query(
            "SELECT object_id, object_class, material_id, n_triangles, vertices_map "
            "FROM render_triangles ORDER BY geometry_id"
        )
        terrain = (
            self._query(
                "SELECT relief_id, x0_map_m, y0_map_m, z0_map_m, x1_map_m, y1_map_m, z1_map_m, "
                "x2_map_m, y2_map_m, z2_map_m FROM terrain_triangles ORDER BY id"
            )
            if include_terrain
            else []
        )
        keys = list(dict.fromkeys([r[0] for r in rows] + [r[0] for r in terrain]))
        index_of = {k: i for i, k in enumerate(keys)}
        names = self._gml_ids(keys)
        material_keys = list(dict.fromkeys(r[2] if r[2] is not None else r[1] for r in rows))
        if terrain:
            material_keys.append("TINRelief")
        looked_up = self._materials([k for k in material_keys if isinstance(k, int)])
        materials = [
            looked_up.get(k, (f"material:{k}", FALLBACK_RGBA))
            if isinstance(k, int)
            else (f"default:{k}", DEFAULT_RGBA.get(k, FALLBACK_RGBA))
            for k in material_keys
        ]
        material_index = {k: i for i, k in enumerate(material_keys)}
        counts = np.fromiter((r[3] for r in rows), np.int64, len(rows))
        vertices = np.frombuffer(b"".join(r[4] for r in rows), np.float32).reshape(-1, 3, 3)
        obj = np.repeat(np.fromiter((index_of[r[0]] for r in rows), np.uint32, len(rows)), counts)
        mat = np.repeat(
            np.fromiter(
                (material_index[r[2] if r[2] is not None else r[1]] for r in rows),
                np.uint32,
                len(rows),
            ),
            counts,
        )
        if terrain:
            tv = np.asarray([t[1:] for t in terrain], dtype=np.float32).reshape(-1, 3, 3)
            vertices = np.concatenate([vertices, tv])
            obj = np.concatenate([obj, [index_of[t[0]] for t in terrain]]).astype(np.uint32)
            mat = np.concatenate(
                [mat, np.full(len(terrain), material_index["TINRelief"], np.uint32)]
            )
        return TriangleSet(
            vertices_map_m=vertices,
            triangle_object_index=obj,
            object_ids=[names.get(k, (str(k), ""))[0] for k in keys],
            object_classes=[names.get(k, ("", "TINRelief"))[1] for k in keys],
            triangle_material_index=mat,
            materials=materials,
        )

    def footprints(self, building_ids: Sequence[str] | None = None) -> list[Footprint]:
        """Ground outlines (map xy) of buildings: the union of their GroundSurface polygons,
        else the 2D hull of their render triangles."""
        rows = self._query(
            "SELECT b.gml_id, b.id, AsBinary(g.geom) FROM buildings b "
            "LEFT JOIN geometries g ON g.building_id = b.id AND g.object_class = 'GroundSurface' "
            + ("WHERE b.gml_id IN (SELECT value FROM json_each(?)) " if building_ids else "")
            + "ORDER BY b.id",
            (json.dumps(list(building_ids)),) if building_ids else (),
        )
        by_building: dict[str, tuple[int, list[bytes]]] = {}
        for gml_id, key, wkb in rows:
            wkbs = by_building.setdefault(gml_id, (key, []))[1]
            if wkb is not None:
                wkbs.append(wkb)
        if building_ids:
            unknown = set(building_ids) - set(by_building)
            if unknown:
                raise StoreError(f"no building with gml:id {sorted(unknown)[0]!r} in {self.path}")
        out = []
        for gml_id, (key, wkbs) in by_building.items():
            polygon = (
                self._footprint_from_wkb(wkbs) if wkbs else self._footprint_from_triangles(key)
            )
            if polygon is not None:
                out.append(Footprint(gml_id, polygon))
        return out

    def _footprint_from_wkb(self, wkbs: list[bytes]) -> BaseGeometry:
        ox, oy = self.origin_model_m[:2]
        polys = shapely.force_2d(shapely.from_wkb(wkbs))
        polys = shapely.transform(polys, lambda c: c - np.array([ox, oy]))
        return shapely.union_all(shapely.make_valid(polys))

    def _footprint_from_triangles(self, key: int) -> BaseGeometry | None:
        blobs = self._query(
            "SELECT vertices_map FROM render_triangles WHERE building_id = ?", (key,)
        )
        if not blobs:
            return None
        xy = np.frombuffer(b"".join(b[0] for b in blobs), np.float32).reshape(-1, 3)[:, :2]
        return shapely.convex_hull(shapely.multipoints(xy.astype(np.float64)))

    def room_edges(self, room_id: str, classes: Sequence[str] = ROOM_EDGE_CLASSES) -> np.ndarray:
        """The distinct polygon edges (S×2×3 float64, map, m) of a room's surfaces: where its
        walls, floor and ceiling meet — the lines a camera in the room sees, for edge-based pose
        refinement."""
        key, object_class, _ = self._object_row(room_id)
        if object_class != "Room":
            raise StoreError(f"{room_id!r} is a {object_class}, not a Room")
        marks = ",".join("?" * len(classes))
        rows = self._query(
            f"SELECT AsBinary(geom) FROM geometries WHERE room_id = ? AND object_class IN ({marks})",
            (key, *classes),
        )
        seen: set[tuple] = set()
        edges = []
        for (wkb,) in rows:
            polygon = shapely.from_wkb(wkb)
            for ring in (polygon.exterior, *polygon.interiors):
                xyz = np.asarray(ring.coords, dtype=np.float64)[:, :3] - self.origin_model_m
                for a, b in itertools.pairwise(xyz):
                    if float(np.linalg.norm(b - a)) < 1e-3:
                        continue
                    ends = tuple(sorted((tuple(np.round(a, 3)), tuple(np.round(b, 3)))))
                    if ends not in seen:
                        seen.add(ends)
                        edges.append([a, b])
        return np.asarray(edges, dtype=np.float64).reshape(-1, 2, 3)

    def wall_segments(self, building_id: str) -> np.ndarray:
        """Horizontal segments (S×2×2 float64, map xy, m) of a building's walls (WallSurface and
        InteriorWallSurface): each wall polygon's extent along its horizontal direction."""
        key, object_class, _ = self._object_row(building_id)
        if object_class != "Building":
            raise StoreError(f"{building_id!r} is a {object_class}, not a Building")
        rows = self._query(
            "SELECT AsBinary(geom) FROM geometries WHERE building_id = ? "
            "AND object_class IN (?, ?)",
            (key, *WALL_CLASSES),
        )
        segments = []
        for (wkb,) in rows:
            xy = shapely.get_coordinates(shapely.from_wkb(wkb)) - self.origin_model_m[:2]
            centred = xy - xy.mean(axis=0)
            if float(np.abs(centred).max()) < 1e-6:
                continue
            _, _, vt = np.linalg.svd(centred, full_matrices=False)
            along = centred @ vt[0]
            segments.append(
                [xy.mean(axis=0) + along.min() * vt[0], xy.mean(axis=0) + along.max() * vt[0]]
            )
        return np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)

    # ---- thesis queries Q1–Q5 (5.2.1) ---------------------------------------------------------
    def all_buildings(self) -> list[tuple[str, str | None]]:
        """Q1: every top-level building as (gml_id, name)."""
        return self._query("SELECT gml_id, name FROM buildings ORDER BY id")

    def building(self, gml_id: str) -> dict[str, Any]:
        """Q2: one building by gml:id (its columns); StoreError when unknown."""
        rows = self._query_dicts("SELECT * FROM buildings WHERE gml_id = ?", (gml_id,))
        if not rows:
            raise StoreError(f"no building with gml:id {gml_id!r} in {self.path}")
        return rows[0]

    def openings_of_building(self, name: str) -> list[tuple[str, str, str]]:
        """Q3: the openings of the buildings named ``name`` as (gml_id, class, building gml_id)."""
        return self._query(
            "SELECT o.gml_id, o.class, b.gml_id FROM buildings b "
            "JOIN openings o ON o.building_id = b.id WHERE b.name = ? ORDER BY o.id",
            (name,),
        )

    def surface_polygons_of_buildings_with_height(
        self, height_m: float, tolerance_m: float = 0.005
    ) -> list[tuple[int, str | None, str, str]]:
        """Q4: polygons of the boundary surfaces (their parts' included) of the buildings whose
        measured height is ``height_m`` (± ``tolerance_m``): (geometry id, polygon gml_id,
        surface gml_id, surface class), by geometry id. A BuildingPart's own measured height is
        not searched: the schema indexes the height of buildings only."""
        return self._query(
            "SELECT g.id, g.gml_id, g.object_gml_id, g.object_class FROM buildings b "
            "JOIN geometries g ON g.building_id = b.id "
            "JOIN boundary_surfaces s ON s.id = g.object_id "
            "WHERE b.measured_height_m BETWEEN ? AND ? ORDER BY g.id",
            (height_m - tolerance_m, height_m + tolerance_m),
        )

    def buildings_in_radius(
        self, city_model_name: str, position_model_m: Sequence[float], radius_m: float
    ) -> list[tuple[str, float]]:
        """Q5: buildings of the city model named ``city_model_name`` whose bbox is within
        ``radius_m`` of ``position_model_m`` (horizontally): (gml_id, distance m), nearest first."""
        x, y = float(position_model_m[0]), float(position_model_m[1])
        rows = self._query(
            "SELECT b.gml_id, b.min_x, b.min_y, b.max_x, b.max_y FROM object_bbox_rtree r "
            "JOIN buildings b ON b.id = r.id JOIN city_models c ON c.id = b.city_model_id "
            "WHERE r.min_x <= ? AND r.max_x >= ? AND r.min_y <= ? AND r.max_y >= ? "
            "AND c.name = ?",
            (x + radius_m, x - radius_m, y + radius_m, y - radius_m, city_model_name),
        )
        out = []
        for gml_id, x0, y0, x1, y1 in rows:
            d = Box(x0, y0, 0.0, x1, y1, 0.0).distance_xy(x, y)
            if d <= radius_m:
                out.append((gml_id, d))
        return sorted(out, key=lambda t: t[1])


@dataclass(frozen=True)
class _RenderSet:
    """Render rows column-wise: per row (polygon) its object id, gml_id, class, material key
    (None for all rows: none has a material), triangle count; all triangles' float32 map
    vertices concatenated in row order."""

    object_keys: np.ndarray
    gml_ids: Sequence[str]
    classes: Sequence[str]
    material_keys: Sequence[int | None] | None
    n_triangles: np.ndarray
    vertices: bytes

    @staticmethod
    def empty() -> _RenderSet:
        return _RenderSet(np.zeros(0, np.int64), [], [], None, np.zeros(0, np.int64), b"")

    @staticmethod
    def from_rows(rows: list[tuple]) -> _RenderSet:
        """From rows (object id, gml_id, class, material id, n_triangles, BLOB, lod, …)."""
        if not rows:
            return _RenderSet.empty()
        keys, gml_ids, classes, materials, counts, blobs = list(zip(*rows, strict=True))[:6]
        return _RenderSet(
            object_keys=np.asarray(keys, dtype=np.int64),
            gml_ids=gml_ids,
            classes=classes,
            material_keys=None if materials.count(None) == len(materials) else materials,
            n_triangles=np.asarray(counts, dtype=np.int64),
            vertices=b"".join(blobs),
        )


class _SqlSelectionSource:
    """The selection's questions answered from the database's indices (model CRS)."""

    def __init__(self, store: CityStore) -> None:
        self._store = store

    def city_models_near(self, x: float, y: float, radius_m: float) -> list[Candidate]:
        # A database holds one city model per source file: a scan of that small table is
        # cheaper than an R*Tree window that may hold thousands of buildings.
        rows = self._store._query(
            f"SELECT id, gml_id, {_BOX_COLUMNS} FROM city_models "
            "WHERE min_x <= ?1 + ?3 AND max_x >= ?1 - ?3 AND min_y <= ?2 + ?3 AND max_y >= ?2 - ?3",
            (x, y, radius_m),
        )
        return [_candidate(r) for r in rows if None not in r[2:]]

    def buildings_near(
        self, city_models: Sequence[Candidate], x: float, y: float, radius_m: float
    ) -> list[Candidate]:
        rows = self._store._query(
            "SELECT b.id, b.gml_id, b.min_x, b.min_y, b.min_z, b.max_x, b.max_y, b.max_z "
            "FROM object_bbox_rtree r JOIN buildings b ON b.id = r.id "
            "WHERE r.min_x <= ? AND r.max_x >= ? AND r.min_y <= ? AND r.max_y >= ? "
            "AND b.city_model_id IN (SELECT value FROM json_each(?))",
            (
                x + radius_m,
                x - radius_m,
                y + radius_m,
                y - radius_m,
                json.dumps([m.key for m in city_models]),
            ),
        )
        rows = [r for r in rows if None not in r[2:]]
        if not rows:
            return []
        box = np.asarray([r[2:] for r in rows], dtype=np.float64)
        dx = np.maximum.reduce([box[:, 0] - x, np.zeros(len(box)), x - box[:, 3]])
        dy = np.maximum.reduce([box[:, 1] - y, np.zeros(len(box)), y - box[:, 4]])
        keep = np.flatnonzero(np.hypot(dx, dy) <= radius_m).tolist()
        return [Candidate(rows[i][1], Box._make(rows[i][2:]), rows[i][0]) for i in keep]

    def rooms_of(self, building: Candidate) -> list[Candidate]:
        rows = self._store._query(
            f"SELECT id, gml_id, {_BOX_COLUMNS} FROM rooms WHERE building_id = ?", (building.key,)
        )
        return [_candidate(r) for r in rows if None not in r[2:]]

    def footprint_holds(self, building: Candidate, x: float, y: float) -> bool | None:
        rows = self._store._query(
            "SELECT AsBinary(geom) FROM geometries WHERE building_id = ? "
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


def _box_centre(box: np.ndarray) -> np.ndarray:
    return 0.5 * (box[:3] + box[3:])


def _highest_lod(rows: list[tuple]) -> list[tuple]:
    """Render rows tagged with (building, part) → the plain rows of each group's highest LOD."""
    best: dict[tuple, int] = {}
    for r in rows:
        lod = -1 if r[6] is None else r[6]
        if lod > best.get(r[7:], -2):
            best[r[7:]] = lod
    return [r[:7] for r in rows if (-1 if r[6] is None else r[6]) == best[r[7:]]]
