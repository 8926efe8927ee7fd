"""Reader records -> rows of the city database (schema.py).

Objects and polygons are buffered and flushed in batches of a few thousand polygons: the objects'
rows go to a sink as ``(INSERT statement, rows)`` pairs, which the importer runs with executemany,
their polygons as one PolygonBatch, which the importer triangulates into rows (polygon_rows.py) —
in this process, or after they came over a pipe from a worker process (row_stream.py), so the
writer never touches the database itself. Things that need the whole file — xlink:href geometry references, appearance
targets, duplicate gml:ids, the city model's computed bbox — are settled afterwards with SQL
(database_finish.py), so nothing of the document is held in memory.
"""

from __future__ import annotations

import json
import sqlite3
import struct
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cityar_import import schema, segments
from cityar_import.citygml_model import AppearanceRecord, CityObjectRecord
from cityar_import.polygon_rows import PolygonBatch

# Polygons a flush gathers: 4000 cost both processes 6-11 MB more peak RSS (×50 tiles) for no
# measurable CPU time.
FLUSH_POLYGONS = 2000
# Classes whose bboxes go into object_bbox_rtree: what the selection searches spatially. Surfaces,
# openings and furniture are reached through their building / room ids instead (an R*Tree insert
# costs ~20 µs, as much as the rest of an object's row).
RTREE_CLASSES = frozenset({"CityModel", "Building", "BuildingPart", "Room", "ReliefFeature"})

_BUILDING_TYPED = {
    "class": ("class_code", str),
    "function": ("function", str),
    "usage": ("usage", str),
    "yearOfConstruction": ("year_of_construction", int),
    "yearOfDemolition": ("year_of_demolition", int),
    "roofType": ("roof_type", str),
    "measuredHeight": ("measured_height_m", float),
    "storeysAboveGround": ("storeys_above_ground", int),
    "storeysBelowGround": ("storeys_below_ground", int),
    "storeyHeightsAboveGround": ("storey_heights_above_ground_m", str),
    "storeyHeightsBelowGround": ("storey_heights_below_ground_m", str),
}
_CODED_TYPED = {k: _BUILDING_TYPED[k] for k in ("class", "function", "usage")}
_TYPED_BY_TABLE = {
    "buildings": _BUILDING_TYPED,
    "building_parts": _BUILDING_TYPED,
    "building_installations": _CODED_TYPED,
    "building_furniture": _CODED_TYPED,
    "rooms": _CODED_TYPED,
}
# json.dumps(value, ensure_ascii=False), made once: JSONEncoder.encode builds a new C encoder (and
# a closure) on every call, which costs twice what encoding a small attribute dict does. No
# circular check: the values come from parsed XML.
_JSON = json.JSONEncoder(ensure_ascii=False)
_C_ENCODER = (
    None
    if json.encoder.c_make_encoder is None
    else json.encoder.c_make_encoder(
        None, _JSON.default, json.encoder.encode_basestring, None, ": ", ", ", False, False, True
    )
)


def _to_json(value: object) -> str:
    if _C_ENCODER is None:
        return _JSON.encode(value)
    return "".join(_C_ENCODER(value, 0))


_COLOURS = ("diffuseColor", "emissiveColor", "specularColor")


def _plain(value: object) -> str:
    return str(value["value"]) if isinstance(value, dict) else str(value)


def _typed(table: str, obj: CityObjectRecord) -> dict[str, object]:
    out: dict[str, object] = {}
    for attr, (column, kind) in _TYPED_BY_TABLE.get(table, {}).items():
        values = obj.attributes.get(attr)
        if not values:
            continue
        if kind is str:
            out[column] = " | ".join(_plain(v) for v in values)
            continue
        try:
            out[column] = kind(float(_plain(values[0]))) if kind is int else kind(_plain(values[0]))
        except ValueError:
            out[column] = None
    if table == "addresses":
        out.update(obj.address)
        out["formatted"] = ", ".join(
            p
            for p in (
                " ".join(
                    x
                    for x in (obj.address.get("thoroughfare"), obj.address.get("house_number"))
                    if x
                ),
                " ".join(
                    x for x in (obj.address.get("postal_code"), obj.address.get("locality")) if x
                ),
                obj.address.get("country"),
            )
            if p
        )
    return out


def _context(obj: CityObjectRecord) -> tuple[int | None, int | None, int | None, int | None]:
    """(city model, building, building part, room) ids from the parent's context and obj's class."""
    parent = obj.parent
    model, building, part, room = parent.context if parent is not None else (None,) * 4
    cls = obj.cls
    if cls == "CityModel":
        model = obj.id
    elif cls == "Building" and building is None:
        building = obj.id
    elif cls == "BuildingPart":
        part = obj.id
    elif cls == "Room":
        room = obj.id
    return model, building, part, room


def _union(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, ...]:
    """Union of two ``(min_x, min_y, min_z, max_x, max_y, max_z)`` boxes."""
    return (
        min(a[0], b[0]), min(a[1], b[1]), min(a[2], b[2]),
        max(a[3], b[3]), max(a[4], b[4]), max(a[5], b[5]),
    )  # fmt: skip


def _rgb(text: str) -> tuple[float | None, float | None, float | None]:
    values = text.split()
    try:
        r, g, b = (float(v) for v in values[:3])
    except ValueError:
        return (None, None, None)
    return (r, g, b)


def _number(fields: dict[str, object], key: str) -> float | None:
    try:
        return float(str(fields[key]))
    except (KeyError, ValueError):
        return None


def _flag(fields: dict[str, object], key: str) -> int | None:
    value = fields.get(key)
    return None if value is None else int(str(value).strip() in ("1", "true"))


def point_wkb(xyz: np.ndarray) -> bytes:
    """ISO WKB POINT Z (type 1001)."""
    return struct.pack("<BI3d", 1, 1001, *xyz)


# Where the writer's rows go: (INSERT statement, its rows); and its polygons, to be triangulated
# (polygon_rows.py).
RowSink = Callable[[str, list[tuple]], None]
PolygonSink = Callable[[PolygonBatch], None]


@dataclass(frozen=True)
class FirstIds:
    """The next free object, geometry and appearance ids of a database."""

    object: int
    geometry: int
    appearance: int


def first_free_ids(conn: sqlite3.Connection) -> FirstIds:
    """The ids a writer appending to ``conn``'s database starts from."""
    return FirstIds(
        *(
            conn.execute(f"SELECT coalesce(max(id), 0) + 1 FROM {table}").fetchone()[0]
            for table in ("objects", "geometries", "appearances")
        )
    )


class DatabaseWriter:
    """Turns one source file's records into rows of a schema-initialised city database."""

    def __init__(
        self,
        sink: RowSink,
        polygon_sink: PolygonSink,
        *,
        srid: int,
        origin: np.ndarray,
        source_file_id: int,
        first_ids: FirstIds,
    ) -> None:
        self._sink = sink
        self._polygon_sink = polygon_sink
        self.srid = srid
        self.origin = np.asarray(origin, dtype=np.float64)
        self.source_file_id = source_file_id
        # Objects and appearances by CityGML class.
        self.classes: Counter[str] = Counter()
        self._next_id = first_ids.object
        self._next_appearance_id = first_ids.appearance
        self._generated = 0
        self._objects: list[CityObjectRecord] = []
        self._n_pending_polygons = 0
        self._app_rows: list[tuple] = []
        self._target_rows: list[tuple] = []

    # -- objects -------------------------------------------------------------------------------

    def add_objects(self, objects: list[CityObjectRecord]) -> None:
        """Queue one feature tree (parents before children); flushes when enough has gathered."""
        for obj in objects:
            obj.id = self._next_id
            self._next_id += 1
            obj.context = _context(obj)
            if not obj.gml_id:
                self._generated += 1
                obj.gml_id = f"cityar-f{self.source_file_id}-{self._generated}"
            self._objects.append(obj)
            self._n_pending_polygons += len(obj.polygons)
            self.classes[obj.cls] += 1
        if self._n_pending_polygons >= FLUSH_POLYGONS:
            self.flush()

    def add_appearances(self, appearances: list[AppearanceRecord]) -> None:
        """Queue X3DMaterial / texture rows (owners must have been added already)."""
        for app in appearances:
            aid = self._next_appearance_id
            self._next_appearance_id += 1
            f = app.fields
            colours: list[float | None] = []
            for key in _COLOURS:
                colours.extend(_rgb(str(f.get(key, ""))))

            self._app_rows.append(
                (
                    aid,
                    app.gml_id or f"cityar-f{self.source_file_id}-app{aid}",
                    app.cls,
                    app.theme,
                    app.owner.id if app.owner is not None and app.owner.id else None,
                    _flag(f, "isFront"),
                    _number(f, "ambientIntensity"),
                    *colours,
                    _number(f, "shininess"),
                    _number(f, "transparency"),
                    _flag(f, "isSmooth"),
                    f.get("imageURI"),
                    f.get("mimeType"),
                    f.get("textureType"),
                    f.get("wrapMode"),
                    f.get("borderColor"),
                    self.source_file_id,
                )
            )
            for target, ring, st in app.targets:
                blob = None if st is None else np.ascontiguousarray(st, "<f4").tobytes()
                self._target_rows.append((aid, target, ring, blob))
            self.classes[app.cls] += 1

    # -- flushing ------------------------------------------------------------------------------

    def flush(self) -> None:
        """Hand the rows of everything queued to the sinks."""
        objects, self._objects = self._objects, []
        self._n_pending_polygons = 0
        if objects:
            self._write_objects(objects)
        if self._app_rows:
            self._sink(
                f"INSERT INTO appearances VALUES ({', '.join('?' * len(self._app_rows[0]))})",
                self._app_rows,
            )
            self._app_rows = []
        if self._target_rows:
            self._sink("INSERT INTO appearance_targets VALUES (?, ?, ?, ?)", self._target_rows)
            self._target_rows = []

    def _write_objects(self, objects: list[CityObjectRecord]) -> None:
        # One tuple a polygon (see PolygonBatch): the owner's ids (set by add_objects) and its own.
        meta: list[tuple] = []
        rings_per_polygon: list[int] = []
        point_arrays: list[np.ndarray] = []
        for obj in objects:
            if not obj.polygons:
                continue
            owner_columns = (obj.id, obj.gml_id, obj.cls, *obj.context)
            for poly in obj.polygons:
                rings = poly.rings
                rings_per_polygon.append(len(rings))
                point_arrays.extend(rings)
                meta.append(
                    (*owner_columns, poly.gml_id, poly.lod, poly.property, poly.geometry_type,
                     poly.reversed, poly.parse_error, poly.aggregates)
                )  # fmt: skip
        ring_sizes = [len(ring) for ring in point_arrays]
        points = np.concatenate(point_arrays) if point_arrays else np.zeros((0, 3))

        # Per-polygon bbox (finite points only) for the objects' computed bboxes.
        ring_sizes_arr = np.array(ring_sizes, dtype=np.intp)
        finite = points.copy()
        finite[~np.isfinite(points).all(axis=1)] = np.nan
        poly_sizes = (
            np.add.reduceat(ring_sizes_arr, segments.starts(np.array(rings_per_polygon)))
            if meta
            else np.zeros(0, np.intp)
        )
        poly_first = segments.starts(poly_sizes)
        poly_min = segments.segment_min(finite, poly_first, poly_first + poly_sizes)
        poly_max = segments.segment_max(finite, poly_first, poly_first + poly_sizes)
        # Each object's own polygons' bbox (owners are in object order).
        counts = np.array([len(obj.polygons) for obj in objects], dtype=np.intp)
        first = segments.starts(counts)
        own_box = np.hstack(
            [segments.segment_min(poly_min, first, first + counts),
             segments.segment_max(poly_max, first, first + counts)]
        )  # fmt: skip
        own = {
            objects[k].id: tuple(box)
            for k, box in zip(np.flatnonzero(own_box[:, 0] != np.inf).tolist(),
                              own_box[own_box[:, 0] != np.inf].tolist(), strict=True)
        }  # fmt: skip
        self._bboxes(objects, own)
        self._insert_objects(objects)
        self._polygon_sink(
            PolygonBatch(
                points,
                ring_sizes_arr,
                np.array(rings_per_polygon, dtype=np.intp),
                meta,
            )
        )

    @staticmethod
    def _bboxes(objects: list[CityObjectRecord], own: dict[int, tuple[float, ...]]) -> None:
        """Each object's bbox: its envelope, else its own polygons' and its children's bboxes."""
        below: dict[int, tuple[float, ...]] = {}
        for obj in reversed(objects):
            box = own.get(obj.id)
            child = below.get(obj.id)
            if child is not None:
                box = child if box is None else _union(box, child)
            if obj.envelope is not None:
                obj.bbox = obj.envelope
                obj.bbox_source = "envelope"
            elif box is not None:
                obj.bbox = box  # type: ignore[assignment]
                obj.bbox_source = "computed"
            parent = obj.parent
            if parent is not None and obj.bbox is not None and parent.cls != "CityModel":
                prev = below.get(parent.id)
                below[parent.id] = obj.bbox if prev is None else _union(prev, obj.bbox)

    def _insert_objects(self, objects: list[CityObjectRecord]) -> None:
        rows_by_table: dict[str, list[tuple]] = {}
        object_rows = []
        rtree_rows = []
        source_file_id = self.source_file_id
        no_bbox = (None,) * 6
        for obj in objects:
            cls = obj.cls
            table = schema.TABLE_OF_CLASS[cls]
            parent = obj.parent
            bbox = obj.bbox
            attributes = obj.attributes
            generic = obj.generic_attributes
            row = (
                obj.id,
                obj.gml_id,
                cls,
                None if parent is None else parent.id,
                None if parent is None else parent.gml_id,
                *obj.context,
                obj.lod,
                *(bbox or no_bbox),
                obj.bbox_source,
                " | ".join(obj.names) if obj.names else None,
                obj.description,
                _to_json(attributes) if attributes else "{}",
                _to_json(generic) if generic else "{}",
                source_file_id,
            )
            extra_columns = schema.EXTRA_COLUMNS[table]
            if extra_columns:
                typed = _typed(table, obj)
                row += tuple(typed.get(name) for name, _ in extra_columns)
            rows = rows_by_table.get(table)
            if rows is None:
                rows = rows_by_table[table] = []
            rows.append(row)
            object_rows.append((obj.id, obj.gml_id, cls, table))
            if bbox is not None and cls in RTREE_CLASSES:
                rtree_rows.append((obj.id, bbox[0], bbox[3], bbox[1], bbox[4], bbox[2], bbox[5]))
            obj.attributes = {}
        for table, rows in rows_by_table.items():
            marks = ", ".join("?" * len(rows[0]))
            self._sink(f"INSERT INTO {table} VALUES ({marks})", rows)
        self._sink("INSERT INTO objects VALUES (?, ?, ?, ?)", object_rows)
        self._sink("INSERT INTO object_bbox_rtree VALUES (?, ?, ?, ?, ?, ?, ?)", rtree_rows)
        ref_rows = [
            (obj.id, ref.lod, ref.property, ref.target_gml_id, int(ref.reversed))
            for obj in objects
            for ref in obj.refs
        ]
        if ref_rows:
            self._sink(
                "INSERT INTO geometry_refs(object_id, lod, property, target_gml_id, reversed) "
                "VALUES (?, ?, ?, ?, ?)",
                ref_rows,
            )
