"""What the simulator knows of a city model: render triangles with their class, doors, rooms.

Everything is in the ``map`` frame (metres). :func:`load_sim_world` reads it from a city database
through ``cityar_store``; :func:`box_room_world` builds a small synthetic hall with one door, a
window and a table for tests that must not depend on the importer. "In a building" means in its
ground outline (the store's footprint polygon) between its lowest and highest point: a rotated
building's axis-aligned box also covers the street in front of it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from cityar_sim.errors import SimulationError


@dataclass(frozen=True)
class SimDoor:
    """A door: ``corners_map_m`` 4×3 top-left, top-right, bottom-right, bottom-left as seen from
    the side ``normal_map`` (unit, horizontal) points to; ``room_id`` the room it opens into
    (None: none known); ``back_gml_id`` the gml:id CityGML gives it on its back side."""

    object_id: int
    gml_id: str
    corners_map_m: np.ndarray
    normal_map: np.ndarray
    room_id: int | None = None
    back_gml_id: str | None = None

    def gml_id_seen_from(self, eye_map_m: np.ndarray) -> str:
        """The gml:id of the door as seen from ``eye_map_m``: the back's when it has one."""
        behind = np.dot(self.normal_map, np.asarray(eye_map_m) - self.centre_map_m) < 0
        return self.back_gml_id if behind and self.back_gml_id else self.gml_id

    @property
    def centre_map_m(self) -> np.ndarray:
        """Centre of the four corners (m, map)."""
        return self.corners_map_m.mean(axis=0)

    @property
    def width_m(self) -> float:
        """Mean of the top and bottom edge lengths (m)."""
        c = self.corners_map_m
        return float(0.5 * (np.linalg.norm(c[1] - c[0]) + np.linalg.norm(c[2] - c[3])))

    @property
    def height_m(self) -> float:
        """Mean of the left and right edge lengths (m)."""
        c = self.corners_map_m
        return float(0.5 * (np.linalg.norm(c[3] - c[0]) + np.linalg.norm(c[2] - c[1])))


@dataclass(frozen=True)
class SimRoom:
    """A room's axis-aligned box in ``map`` (m)."""

    object_id: int
    gml_id: str
    min_map_m: np.ndarray
    max_map_m: np.ndarray

    def contains(self, points_map_m: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """True for the N×3 points inside the box shrunk by ``margin_m``."""
        p = np.asarray(points_map_m, dtype=np.float64).reshape(-1, 3)
        return np.all((p >= self.min_map_m + margin_m) & (p <= self.max_map_m - margin_m), axis=1)


@dataclass(frozen=True)
class SimFootprint:
    """A building's ground outline ``polygon_map`` (shapely (Multi)Polygon in map xy, m) and the
    heights ``min_z_m``..``max_z_m`` (map z, m) it stands between; ±inf where the store has no
    box for it."""

    gml_id: str
    polygon_map: BaseGeometry
    min_z_m: float
    max_z_m: float


@dataclass(frozen=True)
class SimWorld:
    """A model for the simulator.

    ``triangles_map_m`` (T, 3, 3) float32; ``object_ids`` (T,) int64 (≥ 0); ``classes`` (T,) the
    CityGML class of each triangle's object; ``rgba`` (T, 4) its material's diffuse colour (from
    the model's X3DMaterial or a per-class default); ``buildings_min/max_map_m`` (B, 3) boxes of
    the top-level buildings (the site's extent); ``footprints`` every building's (and building
    part's) ground outline, what "indoors" and "in a building" test; ``srid``/``origin_crs_m``:
    the DB's CRS and origin; ``vertical_srid``: its heights' CRS (0 not stated).
    """

    triangles_map_m: np.ndarray
    object_ids: np.ndarray
    classes: np.ndarray
    rgba: np.ndarray
    doors: tuple[SimDoor, ...]
    rooms: tuple[SimRoom, ...]
    buildings_min_map_m: np.ndarray
    buildings_max_map_m: np.ndarray
    footprints: tuple[SimFootprint, ...]
    srid: int
    origin_crs_m: np.ndarray
    name: str = ""
    vertical_srid: int = 0

    def indoor(self, points_map_m: np.ndarray) -> np.ndarray:
        """True for the N×3 ``map`` points (m) inside a building: in its footprint and between
        its lowest and highest point. The GNSS has no fix and the magnetometer is disturbed
        there."""
        p = np.asarray(points_map_m, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(p.shape[0], bool)
        for f in self.footprints:
            between = (p[:, 2] >= f.min_z_m) & (p[:, 2] <= f.max_z_m)
            out |= between & shapely.contains_xy(f.polygon_map, p[:, 0], p[:, 1])
        return out

    def in_footprint(self, points_map_m: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """True for the N×2 or N×3 ``map`` points (m) whose xy lies in a building's footprint
        grown by ``margin_m`` (m), whatever their height."""
        p = np.asarray(points_map_m, dtype=np.float64)
        p = p.reshape(-1, p.shape[-1])
        out = np.zeros(p.shape[0], bool)
        for f in self.footprints:
            polygon = shapely.buffer(f.polygon_map, margin_m) if margin_m > 0 else f.polygon_map
            out |= shapely.contains_xy(polygon, p[:, 0], p[:, 1])
        return out

    def footprint_union(self, margin_m: float = 0.0) -> BaseGeometry:
        """All footprints as one geometry (map xy, m), grown by ``margin_m`` (m); empty when the
        model has no building."""
        polygons = [f.polygon_map for f in self.footprints]
        if margin_m > 0.0:
            polygons = [shapely.buffer(g, margin_m) for g in polygons]
        return shapely.union_all(polygons)

    def room(self, room_id: int | None) -> SimRoom | None:
        """The room with this object id (None when unknown)."""
        return next((r for r in self.rooms if r.object_id == room_id), None)

    def ray_distance_m(
        self, origin_map_m: np.ndarray, direction_map: np.ndarray, skip_ids: set[int] = frozenset()
    ) -> float:
        """Distance (m) along the unit ``direction_map`` to the nearest triangle (inf: none)."""
        tri = self.triangles_map_m.astype(np.float64)
        keep = ~np.isin(self.object_ids, list(skip_ids))
        tri = tri[keep]
        o = np.asarray(origin_map_m, np.float64)
        d = np.asarray(direction_map, np.float64)
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        pvec = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, pvec)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tvec = o - tri[:, 0]
        u = np.einsum("ij,ij->i", tvec, pvec) * inv
        qvec = np.cross(tvec, e1)
        v = (qvec @ d) * inv
        t = np.einsum("ij,ij->i", e2, qvec) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6)
        return float(t[hit].min()) if np.any(hit) else float("inf")


def _quad(a, b, c, d) -> list[np.ndarray]:
    return [np.array([a, b, c]), np.array([a, c, d])]


def _box(lo, hi) -> list[np.ndarray]:
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    p = [
        (x0, y0, z0),
        (x1, y0, z0),
        (x1, y1, z0),
        (x0, y1, z0),
        (x0, y0, z1),
        (x1, y0, z1),
        (x1, y1, z1),
        (x0, y1, z1),
    ]
    faces = [(0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    out: list[np.ndarray] = []
    for f in faces:
        out += _quad(*(np.array(p[i], float) for i in f))
    return out


def box_room_world(
    size_m: tuple[float, float, float] = (8.0, 11.0, 3.0),
    door_x_m: tuple[float, float] = (3.5, 4.5),
    door_height_m: float = 2.05,
) -> SimWorld:
    """A hall ``size_m`` (x, y, z) with a door in the wall y = 0 opening into it (+y), a window in
    the wall x = max and a table: classes as CityGML names, ids as in a database."""
    sx, sy, sz = size_m
    dx0, dx1 = door_x_m
    parts: list[tuple[int, str, list[np.ndarray]]] = []
    wall_y0 = (
        _quad((0, 0, 0), (dx0, 0, 0), (dx0, 0, sz), (0, 0, sz))
        + _quad((dx1, 0, 0), (sx, 0, 0), (sx, 0, sz), (dx1, 0, sz))
        + _quad((dx0, 0, door_height_m), (dx1, 0, door_height_m), (dx1, 0, sz), (dx0, 0, sz))
    )
    win = (sy * 0.4, sy * 0.6, 1.0, 2.2)  # y0, y1, z0, z1 on the wall x = sx
    wall_x1 = (
        _quad((sx, 0, 0), (sx, win[0], 0), (sx, win[0], sz), (sx, 0, sz))
        + _quad((sx, win[1], 0), (sx, sy, 0), (sx, sy, sz), (sx, win[1], sz))
        + _quad((sx, win[0], 0), (sx, win[1], 0), (sx, win[1], win[2]), (sx, win[0], win[2]))
        + _quad((sx, win[0], win[3]), (sx, win[1], win[3]), (sx, win[1], sz), (sx, win[0], sz))
    )
    parts.append((11, "InteriorWallSurface", wall_y0))
    parts.append((12, "InteriorWallSurface", wall_x1))
    parts.append((13, "InteriorWallSurface", _quad((0, 0, 0), (0, sy, 0), (0, sy, sz), (0, 0, sz))))
    parts.append(
        (14, "InteriorWallSurface", _quad((0, sy, 0), (sx, sy, 0), (sx, sy, sz), (0, sy, sz)))
    )
    parts.append((15, "FloorSurface", _quad((0, 0, 0), (sx, 0, 0), (sx, sy, 0), (0, sy, 0))))
    parts.append((16, "CeilingSurface", _quad((0, 0, sz), (sx, 0, sz), (sx, sy, sz), (0, sy, sz))))
    door_corners = np.array(
        [[dx1, 0, door_height_m], [dx0, 0, door_height_m], [dx0, 0, 0], [dx1, 0, 0]], float
    )
    parts.append((20, "Door", _quad(*door_corners)))
    window = [
        (sx, win[0], win[2]),
        (sx, win[1], win[2]),
        (sx, win[1], win[3]),
        (sx, win[0], win[3]),
    ]
    parts.append((21, "Window", _quad(*(np.array(w, float) for w in window))))
    table = _box((sx - 2.5, sy - 3.0, 0.0), (sx - 1.0, sy - 2.2, 0.75))
    parts.append((30, "BuildingFurniture", table))
    tris, ids, classes = [], [], []
    for oid, cls, faces in parts:
        tris += faces
        ids += [oid] * len(faces)
        classes += [cls] * len(faces)
    from cityar_sim.scene_dressing import default_rgba

    rgba = np.array([default_rgba(c) for c in classes], np.float32)
    room = SimRoom(2, "room-hall", np.zeros(3), np.array(size_m, float))
    door = SimDoor(20, "door-hall", door_corners, np.array([0.0, 1.0, 0.0]), room_id=2)
    return SimWorld(
        triangles_map_m=np.array(tris, np.float32),
        object_ids=np.array(ids, np.int64),
        classes=np.array(classes),
        rgba=rgba,
        doors=(door,),
        rooms=(room,),
        buildings_min_map_m=np.array([[-0.3, -0.3, -0.3]]),
        buildings_max_map_m=np.array([[sx + 0.3, sy + 0.3, sz + 0.3]]),
        footprints=(
            SimFootprint("box-room", shapely.box(-0.3, -0.3, sx + 0.3, sy + 0.3), -0.3, sz + 0.3),
        ),
        srid=25832,
        origin_crs_m=np.array([458000.0, 5438000.0, 100.0]),
        name="box-room",
    )


def load_sim_world(db: str | Path) -> SimWorld:
    """The simulator's view of a city database (read through ``cityar_store``): a SpatiaLite
    file's path or a PostGIS ``postgresql://`` URL (``cityar_store.store_backend``).

    Object ids are the indices of ``CityStore.all_triangles().object_ids``. Repeated triangles
    (xlinked geometry copied to several objects) are kept once, under the first object. A door
    that CityGML models twice — an exterior door and a room's door whose geometry is an xlink
    to it — is one physical door here: its triangles belong to the first, and the other's
    gml:id becomes ``back_gml_id``, reported when the door is seen from its back (the room).
    """
    from cityar_store.city_store import open_store
    from cityar_store.errors import StoreError
    from cityar_store.store_backend import open_database

    try:
        with open_store(db) as store:
            triangles = store.all_triangles()
            store_doors = store.doors()
            store_footprints = store.footprints()
            origin = np.asarray(store.origin_model_m, np.float64)
            srid = int(store.srid)
            vertical_srid = int(store.vertical_srid)
            name = _database_name(store.path)
        tables = open_database(db)
        try:
            room_rows = tables.query(
                "SELECT id, gml_id, min_x, min_y, min_z, max_x, max_y, max_z FROM rooms "
                "WHERE min_x IS NOT NULL ORDER BY id"
            )
            building_rows = tables.query(
                "SELECT min_x, min_y, min_z, max_x, max_y, max_z FROM buildings "
                "WHERE min_x IS NOT NULL AND parent_id IN (SELECT id FROM city_models) "
                "ORDER BY id"
            )
            heights = {
                str(r[0]): (r[1], r[2])
                for r in tables.query("SELECT gml_id, min_z, max_z FROM buildings")
            }
        finally:
            tables.close()
    except StoreError as err:
        raise SimulationError(f"cannot read the city database: {err}") from None
    if triangles.vertices_map_m.shape[0] == 0:
        raise SimulationError(f"{name} has no render triangles; import a CityGML model first")
    keep = _first_of_duplicates(triangles.vertices_map_m)
    object_ids = triangles.triangle_object_index[keep].astype(np.int64)
    present = set(np.unique(object_ids).tolist())
    index_of = {gml: i for i, gml in enumerate(triangles.object_ids) if i in present}
    classes = np.asarray(triangles.object_classes)[object_ids]
    rgba = np.asarray([m[1] for m in triangles.materials], np.float32)
    rgba = rgba[triangles.triangle_material_index[keep]]
    rooms = tuple(
        SimRoom(int(r[0]), str(r[1]), np.asarray(r[2:5]) - origin, np.asarray(r[5:8]) - origin)
        for r in room_rows
    )
    room_key = {r.gml_id: r.object_id for r in rooms}
    doors = _physical_doors(store_doors, index_of, room_key)
    if building_rows:
        boxes = np.asarray(building_rows, np.float64)
        lo, hi = boxes[:, :3] - origin, boxes[:, 3:] - origin
    else:
        lo = hi = np.zeros((0, 3))
    footprints = tuple(
        SimFootprint(f.building_id, f.polygon_map, *_height_range_m(heights, f.building_id, origin))
        for f in store_footprints
    )
    return SimWorld(
        triangles_map_m=np.ascontiguousarray(triangles.vertices_map_m[keep], np.float32),
        object_ids=object_ids,
        classes=classes,
        rgba=rgba,
        doors=doors,
        rooms=rooms,
        buildings_min_map_m=lo,
        buildings_max_map_m=hi,
        footprints=footprints,
        srid=srid,
        origin_crs_m=origin,
        name=Path(name).stem,
        vertical_srid=vertical_srid,
    )


def _database_name(path: Path | str) -> str:
    """A database's name as the store gives it: a file's path, a URL's database."""
    return str(path) if isinstance(path, Path) else str(path).split("?")[0].rsplit("/", 1)[-1]


def _height_range_m(
    heights: dict[str, tuple[float | None, float | None]], gml_id: str, origin: np.ndarray
) -> tuple[float, float]:
    """A building's lowest and highest map z (m) from its box in the model CRS; unbounded where
    the box is unknown (a building without geometry of its own)."""
    lo, hi = heights.get(gml_id, (None, None))
    return (
        -np.inf if lo is None else float(lo) - float(origin[2]),
        np.inf if hi is None else float(hi) - float(origin[2]),
    )


def _first_of_duplicates(vertices_map_m: np.ndarray) -> np.ndarray:
    """Indices (sorted) of the triangles left when repeated ones are dropped: the importer copies
    xlinked geometry to each semantic object (a room's door is the exterior door's polygon), and
    two coplanar copies would fight over the depth buffer."""
    mm = np.round(np.asarray(vertices_map_m, np.float64).reshape(-1, 3, 3) * 1000.0)
    mm = np.ascontiguousarray(mm.astype(np.int64))
    # Sorting each triangle's vertices (as (x, y, z) records) makes the key independent of the
    # vertex order and winding.
    records = np.sort(mm.view([("x", np.int64), ("y", np.int64), ("z", np.int64)])[..., 0], axis=1)
    key = records.view(np.int64).reshape(len(mm), 9)
    _, first = np.unique(key, axis=0, return_index=True)
    return np.sort(first)


def _physical_doors(store_doors, index_of: dict[str, int], room_key: dict[str, int]):
    """One SimDoor per physical door (see :func:`load_sim_world`)."""
    groups: dict[tuple, list] = {}
    for d in store_doors:
        key = tuple(sorted(map(tuple, np.round(d.corners.corners_map_m, 2).tolist())))
        groups.setdefault(key, []).append(d)
    out = []
    for members in groups.values():
        owners = [d for d in members if d.gml_id in index_of]
        if not owners:
            continue
        front = owners[0]
        n = np.asarray(front.corners.normal_map, np.float64)
        back = next(
            (d for d in members if d is not front and np.dot(d.corners.normal_map, n) < 0), None
        )
        room = front.room_id or (back.room_id if back else None)
        out.append(
            SimDoor(
                object_id=index_of[front.gml_id],
                gml_id=front.gml_id,
                corners_map_m=np.asarray(front.corners.corners_map_m, np.float64),
                normal_map=n,
                room_id=room_key.get(room) if room else None,
                back_gml_id=back.gml_id if back else None,
            )
        )
    return tuple(out)
