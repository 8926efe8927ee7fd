"""Reader records -> rows of the city database (schema.py).

Objects and polygons are buffered and flushed in batches of a few thousand polygons: the rows of
``objects`` and ``geometry_refs`` go to a sink as ``(INSERT statement, rows)`` pairs, which the
importer runs with executemany; the polygons as one PolygonBatch, their coordinates mostly still
gml:posList texts, with the objects' own rows, whose bboxes need those coordinates: the importer
parses and triangulates them into rows (polygon_rows.py, object_bboxes.py) — in this process, or
after they came over a pipe from a worker process (row_stream.py), so the writer never touches
the database itself. Things that need the whole file — xlink:href geometry references, appearance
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

from cityar_import import schema
from cityar_import.citygml_model import AppearanceRecord, CityObjectRecord
from cityar_import.object_bboxes import PendingObjects
from cityar_import.polygon_rows import PolygonBatch

# Polygons a flush gathers: 4000 cost both processes 6-11 MB more peak RSS (×50 tiles) for no
# measurable CPU time.
FLUSH_POLYGONS = 2000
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
_DATED_TYPED = {
    **_CODED_TYPED,
    **{k: _BUILDING_TYPED[k] for k in ("yearOfConstruction", "yearOfDemolition")},
}
_BRIDGE_TYPED = {**_DATED_TYPED, "isMovable": ("is_movable", bool)}
# Tables whose typed columns are just class, function and usage.
_CODED_TABLES = (
    "building_installations",
    "building_furniture",
    "rooms",
    "bridge_installations",
    "bridge_construction_elements",
    "bridge_furniture",
    "bridge_rooms",
    "tunnel_installations",
    "tunnel_furniture",
    "hollow_spaces",
    "transportation_complexes",
    "transportation_spaces",
    "city_furniture",
    "water_bodies",
    "land_uses",
    "generic_city_objects",
    "other_constructions",
    "city_object_groups",
)
_TYPED_BY_TABLE = {
    "buildings": _BUILDING_TYPED,
    "building_parts": _BUILDING_TYPED,
    **dict.fromkeys(_CODED_TABLES, _CODED_TYPED),
    "bridges": _BRIDGE_TYPED,
    "bridge_parts": _BRIDGE_TYPED,
    "tunnels": _DATED_TYPED,
    "tunnel_parts": _DATED_TYPED,
    "traffic_areas": {**_CODED_TYPED, "surfaceMaterial": ("surface_material", str)},
    "solitary_vegetation_objects": {
        **_CODED_TYPED,
        "species": ("species", str),
        "height": ("height_m", float),
        "trunkDiameter": ("trunk_diameter_m", float),
        "crownDiameter": ("crown_diameter_m", float),
    },
    "plant_covers": {**_CODED_TYPED, "averageHeight": ("average_height_m", float)},
    "water_surfaces": {"waterLevel": ("water_level", str)},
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


# The JSON of attribute dicts of one name with one text value, by (name, value): most objects of a
# file carry the same one (an NRW tile's surfaces: 99 % {"creationDate": [day]}). One string
# instead of one an object also pickles once a message (the reader, 4 tiles: -2.5 % instructions).
_ONE_VALUE_JSON: dict[tuple[str, str], str] = {}


def _attributes_json(attributes: dict[str, list[object]]) -> str:
    if len(attributes) == 1:
        ((name, values),) = attributes.items()
        if len(values) == 1 and type(values[0]) is str:
            key = (name, values[0])
            text = _ONE_VALUE_JSON.get(key)
            if text is None:
                text = _to_json(attributes)
                if len(_ONE_VALUE_JSON) < 10_000:
                    _ONE_VALUE_JSON[key] = text
            return text
    return _to_json(attributes)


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
            if kind is bool:
                out[column] = int(_plain(values[0]).strip().lower() in ("1", "true"))
            elif kind is int:
                out[column] = int(float(_plain(values[0])))
            else:
                out[column] = kind(_plain(values[0]))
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
    elif cls in schema.FEATURE_ROOT_CLASSES and building is None:
        building = obj.id
    elif cls in schema.PART_CLASSES:
        part = obj.id
    elif cls in schema.ROOM_CLASSES:
        room = obj.id
    return model, building, part, room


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
        self._generator_rows: list[tuple] = []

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
            for target, matrix in app.generators:
                blob = np.ascontiguousarray(matrix, "<f8").tobytes()
                self._generator_rows.append((aid, target, blob))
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
        if self._generator_rows:
            self._sink(
                "INSERT INTO texture_coord_generators VALUES (?, ?, ?)", self._generator_rows
            )
            self._generator_rows = []

    def _write_objects(self, objects: list[CityObjectRecord]) -> None:
        # One tuple a polygon (see PolygonBatch); its owner's ids are in the owner's row.
        meta: list[tuple] = []
        rings_per_polygon: list[int] = []
        point_arrays: list[np.ndarray] = []
        ring_sizes: list[int] = []
        ring_texts: list[str] = []
        for obj in objects:
            if not obj.polygons:
                continue
            for poly in obj.polygons:
                texts = poly.ring_texts
                if texts is None:
                    rings = poly.rings
                    rings_per_polygon.append(len(rings))
                    point_arrays.extend(rings)
                    ring_sizes.extend([len(ring) for ring in rings])
                else:
                    rings_per_polygon.append(len(texts))
                    ring_texts.extend(texts)
                    ring_sizes.extend([-1] * len(texts))
                meta.append(
                    (poly.gml_id, poly.lod, poly.property, poly.geometry_type, poly.reversed,
                     poly.parse_error, poly.aggregates)
                )  # fmt: skip
        pending = self._object_rows(objects)
        self._polygon_sink(
            PolygonBatch(
                np.concatenate(point_arrays) if point_arrays else np.zeros((0, 3)),
                np.array(ring_sizes, dtype=np.intp),
                np.array(rings_per_polygon, dtype=np.intp),
                meta,
                pending,
                ring_texts,
            )
        )

    def _object_rows(self, objects: list[CityObjectRecord]) -> PendingObjects:
        """The objects' rows: those of their tables (bboxes to come, object_bboxes.py), and
        ``objects`` and ``geometry_refs`` to the sink."""
        pending = PendingObjects()
        index_of: dict[int, int] = {}
        object_rows = []
        source_file_id = self.source_file_id
        for k, obj in enumerate(objects):
            cls = obj.cls
            table = schema.TABLE_OF_CLASS[cls]
            parent = obj.parent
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
                " | ".join(obj.names) if obj.names else None,
                obj.description,
                _attributes_json(attributes) if attributes else "{}",
                _to_json(generic) if generic else "{}",
                source_file_id,
            )
            extra_columns = schema.EXTRA_COLUMNS[table]
            if extra_columns:
                typed = _typed(table, obj)
                row += tuple(typed.get(name) for name, _ in extra_columns)
            index_of[obj.id] = k
            pending.tables.append(table)
            pending.rows.append(row)
            pending.parents.append(
                -1 if parent is None or parent.cls == "CityModel" else index_of.get(parent.id, -1)
            )
            pending.envelopes.append(obj.envelope)
            pending.polygon_counts.append(len(obj.polygons))
            object_rows.append((obj.id, obj.gml_id, cls, table))
            obj.attributes = {}
        self._sink("INSERT INTO objects VALUES (?, ?, ?, ?)", object_rows)
        ref_rows = [
            (obj.id, ref.lod, ref.property, ref.target_gml_id, int(ref.reversed))
            for obj in objects
            for ref in obj.refs
        ]
        member_rows = [(obj.id, member, role) for obj in objects for member, role in obj.members]
        if member_rows:
            self._sink("INSERT INTO group_members VALUES (?, ?, ?)", member_rows)
        if ref_rows:
            self._sink(
                "INSERT INTO geometry_refs(object_id, lod, property, target_gml_id, reversed) "
                "VALUES (?, ?, ?, ?, ?)",
                ref_rows,
            )
        return pending
