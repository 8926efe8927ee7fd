"""The city database schema: thesis Table 4.1 in snake case, plus render-ready triangles.

Layout, units and frames of every table and column are documented in docs/DATABASE.md; this module
is the one place the DDL lives. Object ids (``id``) are unique across *all* object tables (one
counter, registered in ``objects``) so a triangle's object id resolves to its table and gml:id with
one lookup. Coordinates are in the model CRS (SRID in ``metadata``) except columns and BLOBs whose
name says ``map``: those are the model CRS minus the per-database origin (float64 in ``metadata``).

History: version 1 — first schema (CityGML 1.0/2.0 buildings, appearance, relief, terrain);
its tables for every other feature class (bridges, tunnels, transportation, vegetation, city
furniture, water bodies, land use, generic objects, groups) were added without changing a column.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterable

from cityar_import.srs import spatial_ref_sys_row

SCHEMA_VERSION = 1

# CityGML class name -> object table. The class column of each row keeps the exact CityGML name.
TABLE_OF_CLASS: dict[str, str] = {
    "CityModel": "city_models",
    "Building": "buildings",
    "BuildingPart": "building_parts",
    "BuildingInstallation": "building_installations",
    "IntBuildingInstallation": "building_installations",
    "BuildingConstructiveElement": "building_installations",  # CityGML 3.0, CityJSON 2.0
    "BuildingFurniture": "building_furniture",
    "Room": "rooms",
    "RoofSurface": "boundary_surfaces",
    "WallSurface": "boundary_surfaces",
    "GroundSurface": "boundary_surfaces",
    "ClosureSurface": "boundary_surfaces",
    "CeilingSurface": "boundary_surfaces",
    "InteriorWallSurface": "boundary_surfaces",
    "FloorSurface": "boundary_surfaces",
    "OuterCeilingSurface": "boundary_surfaces",
    "OuterFloorSurface": "boundary_surfaces",
    "Door": "openings",
    "Window": "openings",
    "Address": "addresses",
    "ReliefFeature": "relief_features",
    "TINRelief": "relief_features",
    "MassPointRelief": "relief_features",
    "BreaklineRelief": "relief_features",
    "RasterRelief": "relief_features",
    # Bridges (CityGML brid); boundary surfaces and openings share the building's tables.
    "Bridge": "bridges",
    "BridgePart": "bridge_parts",
    "BridgeInstallation": "bridge_installations",
    "IntBridgeInstallation": "bridge_installations",
    "BridgeConstructionElement": "bridge_construction_elements",
    "BridgeConstructiveElement": "bridge_construction_elements",  # CityGML 3.0, CityJSON 2.0
    "BridgeFurniture": "bridge_furniture",
    "BridgeRoom": "bridge_rooms",
    # Tunnels (tun).
    "Tunnel": "tunnels",
    "TunnelPart": "tunnel_parts",
    "TunnelInstallation": "tunnel_installations",
    "IntTunnelInstallation": "tunnel_installations",
    "TunnelConstructiveElement": "tunnel_installations",  # CityGML 3.0, CityJSON 2.0
    "TunnelFurniture": "tunnel_furniture",
    "HollowSpace": "hollow_spaces",
    # Transportation (tran): complexes and 3.0's spaces, then their surfaces.
    "TransportationComplex": "transportation_complexes",
    "Road": "transportation_complexes",
    "Railway": "transportation_complexes",
    "Track": "transportation_complexes",
    "Square": "transportation_complexes",
    "Waterway": "transportation_complexes",  # CityGML 3.0, CityJSON
    "Section": "transportation_spaces",  # CityGML 3.0 from here
    "Intersection": "transportation_spaces",
    "TrafficSpace": "transportation_spaces",
    "AuxiliaryTrafficSpace": "transportation_spaces",
    "ClearanceSpace": "transportation_spaces",
    "Hole": "transportation_spaces",
    "TrafficArea": "traffic_areas",
    "AuxiliaryTrafficArea": "traffic_areas",
    "HoleSurface": "traffic_areas",  # CityGML 3.0, CityJSON's TransportationHole
    "Marking": "traffic_areas",  # CityGML 3.0, CityJSON's TransportationMarking
    # Vegetation (veg), city furniture (frn), water bodies (wtr), land use (luse).
    "SolitaryVegetationObject": "solitary_vegetation_objects",
    "PlantCover": "plant_covers",
    "CityFurniture": "city_furniture",
    "WaterBody": "water_bodies",
    "WaterSurface": "water_surfaces",
    "WaterGroundSurface": "water_surfaces",
    "WaterClosureSurface": "water_surfaces",
    "LandUse": "land_uses",
    # Generic objects (gen; 3.0 splits them into spaces and a surface), other constructions (con).
    "GenericCityObject": "generic_city_objects",
    "GenericOccupiedSpace": "generic_city_objects",
    "GenericUnoccupiedSpace": "generic_city_objects",
    "GenericLogicalSpace": "generic_city_objects",
    "GenericThematicSurface": "generic_city_objects",
    "OtherConstruction": "other_constructions",
    # Groups (grp): the members in group_members.
    "CityObjectGroup": "city_object_groups",
}

# Top-level features of their own: the ``building_id`` of every object below one (and of
# itself) is its id, so a bridge, a road or a tree is selected and drawn as a building is.
FEATURE_ROOT_CLASSES: frozenset[str] = frozenset(
    {
        "Building",
        "Bridge",
        "Tunnel",
        "TransportationComplex",
        "Road",
        "Railway",
        "Track",
        "Square",
        "Waterway",
        "SolitaryVegetationObject",
        "PlantCover",
        "CityFurniture",
        "WaterBody",
        "LandUse",
        "GenericCityObject",
        "GenericOccupiedSpace",
        "GenericUnoccupiedSpace",
        "GenericLogicalSpace",
        "GenericThematicSurface",
        "OtherConstruction",
    }
)
# The parts (``building_part_id``) and rooms (``room_id``) of the other features.
PART_CLASSES: frozenset[str] = frozenset({"BuildingPart", "BridgePart", "TunnelPart"})
ROOM_CLASSES: frozenset[str] = frozenset({"Room", "BridgeRoom", "HollowSpace"})

OBJECT_TABLES: tuple[str, ...] = tuple(dict.fromkeys(TABLE_OF_CLASS.values()))

# Columns every object table has, in this order (see docs/DATABASE.md).
COMMON_COLUMNS: tuple[tuple[str, str], ...] = (
    ("id", "INTEGER PRIMARY KEY"),
    ("gml_id", "TEXT NOT NULL"),
    ("class", "TEXT NOT NULL"),
    ("parent_id", "INTEGER"),
    ("parent_gml_id", "TEXT"),
    ("city_model_id", "INTEGER"),
    ("building_id", "INTEGER"),
    ("building_part_id", "INTEGER"),
    ("room_id", "INTEGER"),
    ("lod", "INTEGER"),
    ("min_x", "REAL"),
    ("min_y", "REAL"),
    ("min_z", "REAL"),
    ("max_x", "REAL"),
    ("max_y", "REAL"),
    ("max_z", "REAL"),
    ("bbox_source", "TEXT"),
    ("name", "TEXT"),
    ("description", "TEXT"),
    ("attributes", "TEXT NOT NULL DEFAULT '{}'"),
    ("generic_attributes", "TEXT NOT NULL DEFAULT '{}'"),
    ("source_file_id", "INTEGER"),
)

_BUILDING_COLUMNS: tuple[tuple[str, str], ...] = (
    ("class_code", "TEXT"),
    ("function", "TEXT"),
    ("usage", "TEXT"),
    ("year_of_construction", "INTEGER"),
    ("year_of_demolition", "INTEGER"),
    ("roof_type", "TEXT"),
    ("measured_height_m", "REAL"),
    ("storeys_above_ground", "INTEGER"),
    ("storeys_below_ground", "INTEGER"),
    ("storey_heights_above_ground_m", "TEXT"),
    ("storey_heights_below_ground_m", "TEXT"),
)
_CODED_COLUMNS: tuple[tuple[str, str], ...] = (
    ("class_code", "TEXT"),
    ("function", "TEXT"),
    ("usage", "TEXT"),
)
_DATED_COLUMNS: tuple[tuple[str, str], ...] = (
    *_CODED_COLUMNS,
    ("year_of_construction", "INTEGER"),
    ("year_of_demolition", "INTEGER"),
)
_BRIDGE_COLUMNS: tuple[tuple[str, str], ...] = (*_DATED_COLUMNS, ("is_movable", "INTEGER"))

# Table -> its columns beyond COMMON_COLUMNS.
EXTRA_COLUMNS: dict[str, tuple[tuple[str, str], ...]] = {
    "city_models": (),
    "buildings": _BUILDING_COLUMNS,
    "building_parts": _BUILDING_COLUMNS,
    "building_installations": _CODED_COLUMNS,
    "building_furniture": _CODED_COLUMNS,
    "rooms": _CODED_COLUMNS,
    "boundary_surfaces": (),
    "openings": (),
    "addresses": (
        ("country", "TEXT"),
        ("locality", "TEXT"),
        ("thoroughfare", "TEXT"),
        ("house_number", "TEXT"),
        ("postal_code", "TEXT"),
        ("formatted", "TEXT"),
    ),
    "relief_features": (),
    "bridges": _BRIDGE_COLUMNS,
    "bridge_parts": _BRIDGE_COLUMNS,
    "bridge_installations": _CODED_COLUMNS,
    "bridge_construction_elements": _CODED_COLUMNS,
    "bridge_furniture": _CODED_COLUMNS,
    "bridge_rooms": _CODED_COLUMNS,
    "tunnels": _DATED_COLUMNS,
    "tunnel_parts": _DATED_COLUMNS,
    "tunnel_installations": _CODED_COLUMNS,
    "tunnel_furniture": _CODED_COLUMNS,
    "hollow_spaces": _CODED_COLUMNS,
    "transportation_complexes": _CODED_COLUMNS,
    "transportation_spaces": _CODED_COLUMNS,
    "traffic_areas": (*_CODED_COLUMNS, ("surface_material", "TEXT")),
    "solitary_vegetation_objects": (
        *_CODED_COLUMNS,
        ("species", "TEXT"),
        ("height_m", "REAL"),
        ("trunk_diameter_m", "REAL"),
        ("crown_diameter_m", "REAL"),
    ),
    "plant_covers": (*_CODED_COLUMNS, ("average_height_m", "REAL")),
    "city_furniture": _CODED_COLUMNS,
    "water_bodies": _CODED_COLUMNS,
    "water_surfaces": (("water_level", "TEXT"),),
    "land_uses": _CODED_COLUMNS,
    "generic_city_objects": _CODED_COLUMNS,
    "other_constructions": _CODED_COLUMNS,
    "city_object_groups": _CODED_COLUMNS,
}


def object_columns(table: str) -> tuple[str, ...]:
    """Column names of an object table, in DDL order."""
    return tuple(name for name, _ in COMMON_COLUMNS + EXTRA_COLUMNS[table])


def _object_table_ddl(table: str) -> str:
    cols = ",\n  ".join(f"{name} {kind}" for name, kind in COMMON_COLUMNS + EXTRA_COLUMNS[table])
    return f"CREATE TABLE IF NOT EXISTS {table} (\n  {cols}\n)"


_PLAIN_DDL: tuple[str, ...] = (
    """CREATE TABLE IF NOT EXISTS metadata (
  key TEXT PRIMARY KEY,
  value TEXT NOT NULL
)""",
    """CREATE TABLE IF NOT EXISTS source_files (
  id INTEGER PRIMARY KEY,
  path TEXT NOT NULL,
  size_bytes INTEGER NOT NULL,
  sha256 TEXT NOT NULL,
  kind TEXT NOT NULL,
  citygml_version TEXT,
  srs_name TEXT,
  imported_at TEXT NOT NULL,
  summary TEXT NOT NULL DEFAULT '{}'
)""",
    """CREATE TABLE IF NOT EXISTS objects (
  id INTEGER PRIMARY KEY,
  gml_id TEXT NOT NULL,
  class TEXT NOT NULL,
  table_name TEXT NOT NULL
)""",
    """CREATE VIRTUAL TABLE IF NOT EXISTS object_bbox_rtree USING rtree(
  id, min_x, max_x, min_y, max_y, min_z, max_z
)""",
    """CREATE TABLE IF NOT EXISTS geometries (
  id INTEGER PRIMARY KEY,
  gml_id TEXT,
  object_id INTEGER NOT NULL,
  object_gml_id TEXT NOT NULL,
  object_class TEXT NOT NULL,
  city_model_id INTEGER,
  building_id INTEGER,
  building_part_id INTEGER,
  room_id INTEGER,
  lod INTEGER,
  property TEXT NOT NULL,
  geometry_type TEXT NOT NULL,
  reversed INTEGER NOT NULL DEFAULT 0,
  n_rings INTEGER NOT NULL,
  n_points INTEGER NOT NULL,
  area_m2 REAL,
  valid INTEGER NOT NULL,
  invalid_reason TEXT,
  n_triangles INTEGER NOT NULL DEFAULT 0,
  triangulated_area_m2 REAL NOT NULL DEFAULT 0,
  material_id INTEGER,
  texture_id INTEGER,
  source_file_id INTEGER,
  copy_of INTEGER
)""",
    """CREATE TABLE IF NOT EXISTS geometry_members (
  aggregate_gml_id TEXT NOT NULL,
  geometry_id INTEGER NOT NULL
)""",
    """CREATE TABLE IF NOT EXISTS geometry_refs (
  id INTEGER PRIMARY KEY,
  object_id INTEGER NOT NULL,
  lod INTEGER,
  property TEXT NOT NULL,
  target_gml_id TEXT NOT NULL,
  n_polygons INTEGER,
  reversed INTEGER NOT NULL DEFAULT 0
)""",
    """CREATE TABLE IF NOT EXISTS render_triangles (
  geometry_id INTEGER PRIMARY KEY,
  object_id INTEGER NOT NULL,
  object_class TEXT NOT NULL,
  city_model_id INTEGER,
  building_id INTEGER,
  building_part_id INTEGER,
  room_id INTEGER,
  lod INTEGER,
  material_id INTEGER,
  texture_id INTEGER,
  n_triangles INTEGER NOT NULL,
  vertices_map BLOB NOT NULL
)""",
    """CREATE TABLE IF NOT EXISTS appearances (
  id INTEGER PRIMARY KEY,
  gml_id TEXT NOT NULL,
  class TEXT NOT NULL,
  theme TEXT,
  owner_id INTEGER,
  is_front INTEGER,
  ambient_intensity REAL,
  diffuse_r REAL, diffuse_g REAL, diffuse_b REAL,
  emissive_r REAL, emissive_g REAL, emissive_b REAL,
  specular_r REAL, specular_g REAL, specular_b REAL,
  shininess REAL,
  transparency REAL,
  is_smooth INTEGER,
  image_uri TEXT,
  mime_type TEXT,
  texture_type TEXT,
  wrap_mode TEXT,
  border_color TEXT,
  source_file_id INTEGER
)""",
    """CREATE TABLE IF NOT EXISTS appearance_targets (
  appearance_id INTEGER NOT NULL,
  target_gml_id TEXT NOT NULL,
  ring_gml_id TEXT,
  tex_coords BLOB
)""",
    """CREATE TABLE IF NOT EXISTS texture_coord_generators (
  appearance_id INTEGER NOT NULL,
  target_gml_id TEXT NOT NULL,
  world_to_texture BLOB NOT NULL
)""",
    """CREATE TABLE IF NOT EXISTS render_texture_coords (
  geometry_id INTEGER PRIMARY KEY,
  texture_id INTEGER NOT NULL,
  st BLOB NOT NULL
)""",
    """CREATE TABLE IF NOT EXISTS terrain_points (
  id INTEGER PRIMARY KEY,
  source_file_id INTEGER,
  x_map_m REAL NOT NULL,
  y_map_m REAL NOT NULL,
  z_map_m REAL NOT NULL
)""",
    """CREATE TABLE IF NOT EXISTS terrain_triangles (
  id INTEGER PRIMARY KEY,
  relief_id INTEGER,
  source_file_id INTEGER,
  x0_map_m REAL NOT NULL, y0_map_m REAL NOT NULL, z0_map_m REAL NOT NULL,
  x1_map_m REAL NOT NULL, y1_map_m REAL NOT NULL, z1_map_m REAL NOT NULL,
  x2_map_m REAL NOT NULL, y2_map_m REAL NOT NULL, z2_map_m REAL NOT NULL
)""",
    """CREATE TABLE IF NOT EXISTS group_members (
  group_id INTEGER NOT NULL,
  member_gml_id TEXT NOT NULL,
  role TEXT
)""",
    """CREATE TABLE IF NOT EXISTS import_messages (
  source_file_id INTEGER,
  kind TEXT NOT NULL,
  count INTEGER NOT NULL,
  example TEXT
)""",
)

# (table, geometry column, SpatiaLite type): SRID-carrying geometry in the model CRS, R*Tree index.
GEOMETRY_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("geometries", "geom", "POLYGON"),
    ("terrain_points", "geom", "POINT"),
    ("terrain_triangles", "geom", "POLYGON"),
)

# The SpatiaLite R*Tree of geometries.geom and its insert trigger, which the bulk load suspends:
# the importer builds the R*Tree after the load (rtree_pack.py).
GEOMETRIES_RTREE = "idx_geometries_geom"
GEOMETRIES_RTREE_TRIGGER = "gii_geometries_geom"

_COMMON_INDEXED = ("gml_id", "parent_id", "parent_gml_id", "building_id", "room_id")
# Columns NULL in most rows (outside LOD4 interiors, xlink:href copies, appearances): their
# single-column indices are partial, "WHERE column IS NOT NULL". An equality or IN lookup uses them
# all the same; a build skips the NULL rows instead of sorting them (x150 tiles: 0.05 s an index).
_SPARSE_COLUMNS = frozenset({"room_id", "copy_of", "material_id"})

_PLAIN_INDICES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("objects", ("gml_id",)),
    ("geometries", ("object_id",)),
    ("geometries", ("gml_id",)),
    ("geometries", ("copy_of",)),
    ("geometries", ("building_id",)),
    ("geometries", ("room_id",)),
    ("geometry_members", ("aggregate_gml_id",)),
    ("geometry_refs", ("object_id",)),
    ("geometry_refs", ("target_gml_id",)),
    ("render_triangles", ("object_id",)),
    ("render_triangles", ("building_id", "room_id")),
    ("render_triangles", ("room_id",)),
    ("render_triangles", ("material_id",)),
    ("appearances", ("gml_id",)),
    ("appearance_targets", ("target_gml_id",)),
    ("appearance_targets", ("appearance_id",)),
    ("terrain_triangles", ("relief_id",)),
    ("group_members", ("group_id",)),
    ("group_members", ("member_gml_id",)),
)


def init_spatial_metadata(conn: sqlite3.Connection) -> None:
    """SpatiaLite's metadata tables (idempotent; the importer runs it while its worker reads the
    first features). ``spatial_ref_sys`` starts with WGS84 (EPSG:4326 and its UTM zones) and the
    undefined SRIDs; :func:`create_tables` adds the model's. The full EPSG list was 6 MB in every
    database and 0.05 s of every import; ``SELECT InsertEpsgSrid(n)`` adds any other."""
    has_spatial = conn.execute(
        "SELECT count(*) FROM sqlite_master WHERE name = 'spatial_ref_sys'"
    ).fetchone()[0]
    if not has_spatial:
        conn.execute("SELECT InitSpatialMetadata(1, 'WGS84')")


def create_tables(conn: sqlite3.Connection, srid: int) -> None:
    """Create every table (idempotent) with SpatiaLite metadata and geometry columns in ``srid``.

    ``srid`` 0 means "CRS unknown" (kept verbatim in metadata ``srs_name``). Indices are created
    separately by :func:`create_indices`.
    """
    init_spatial_metadata(conn)
    known = conn.execute("SELECT count(*) FROM spatial_ref_sys WHERE srid = ?", (srid,))
    if (
        not known.fetchone()[0]
        and not conn.execute("SELECT InsertEpsgSrid(?)", (srid,)).fetchone()[0]
    ):
        conn.execute(
            "INSERT INTO spatial_ref_sys(srid, auth_name, auth_srid, ref_sys_name, proj4text, srtext) "
            "VALUES (?, ?, ?, ?, ?, ?)",
            (srid, *spatial_ref_sys_row(srid)),
        )
    for ddl in _PLAIN_DDL:
        conn.execute(ddl)
    for table in OBJECT_TABLES:
        conn.execute(_object_table_ddl(table))
    for table, column, kind in GEOMETRY_COLUMNS:
        exists = conn.execute(
            "SELECT count(*) FROM geometry_columns "
            "WHERE f_table_name = ? AND f_geometry_column = ?",
            (table, column),
        ).fetchone()[0]
        if not exists:
            ok = conn.execute(
                "SELECT AddGeometryColumn(?, ?, ?, ?, 'XYZ')", (table, column, srid, kind)
            ).fetchone()[0]
            if not ok:
                raise sqlite3.OperationalError(f"AddGeometryColumn({table}.{column}) failed")
    set_metadata(conn, "schema_version", SCHEMA_VERSION)


def _plain_indices() -> list[tuple[str, str, tuple[str, ...]]]:
    """(index name, table, columns) of every plain index."""
    out = [(f"idx_{t}_{c}", t, (c,)) for t in OBJECT_TABLES for c in _COMMON_INDEXED]
    out += [
        ("idx_buildings_name", "buildings", ("name",)),
        ("idx_buildings_height", "buildings", ("measured_height_m",)),
        ("idx_city_models_name", "city_models", ("name",)),
    ]
    out += [(f"idx_{t}_{'_'.join(c)}", t, c) for t, c in _PLAIN_INDICES]
    return out


def _partial(columns: tuple[str, ...]) -> bool:
    return len(columns) == 1 and columns[0] in _SPARSE_COLUMNS


def _index_ddl(name: str, table: str, columns: tuple[str, ...]) -> str:
    """CREATE INDEX for a plain index; one on a single column of _SPARSE_COLUMNS is partial."""
    ddl = f"CREATE INDEX IF NOT EXISTS {name} ON {table}({', '.join(columns)})"
    if _partial(columns):
        ddl += f" WHERE {columns[0]} IS NOT NULL"
    return ddl


def create_indices(conn: sqlite3.Connection, *, dense: bool = True) -> None:
    """Create the SpatiaLite R*Tree indices, the partial plain indices (of _SPARSE_COLUMNS) and,
    with ``dense``, the other plain indices (ids, parent ids, selection).

    The importer creates all but the dense ones before the bulk load (it builds the R*Tree of
    ``geometries`` after it: rtree_pack.py): a row NULL in a partial index's column is not in it,
    so keeping it up costs the load next to nothing, while building it at the end scans its whole
    table (×150 tiles: 0.12 s for the 14). The dense ones after the load: built from the finished
    tables they cost a third of what keeping them up row by row does (measured at ×50 tiles:
    0.8 s of inserts less, 0.25 s more at the end), and the load is what the two cores share
    while the end runs on one.
    """
    for name, table, columns in _plain_indices():
        if dense or _partial(columns):
            conn.execute(_index_ddl(name, table, columns))
    for table, column, _ in GEOMETRY_COLUMNS:
        has_index = conn.execute(
            "SELECT spatial_index_enabled FROM geometry_columns "
            "WHERE f_table_name = ? AND f_geometry_column = ?",
            (table, column),
        ).fetchone()
        if not has_index or not has_index[0]:
            conn.execute("SELECT CreateSpatialIndex(?, ?)", (table, column))


def set_metadata(conn: sqlite3.Connection, key: str, value: object) -> None:
    """Store one metadata value as JSON (floats round-trip exactly as float64)."""
    conn.execute(
        "INSERT INTO metadata(key, value) VALUES (?, ?) "
        "ON CONFLICT(key) DO UPDATE SET value = excluded.value",
        (key, json.dumps(value)),
    )


def get_metadata(conn: sqlite3.Connection, key: str, default: object = None) -> object:
    """One metadata value decoded from JSON, or ``default`` when absent."""
    try:
        row = conn.execute("SELECT value FROM metadata WHERE key = ?", (key,)).fetchone()
    except sqlite3.OperationalError:
        return default
    return default if row is None else json.loads(row[0])


def suspend_geometry_triggers(conn: sqlite3.Connection) -> dict[str, str]:
    """Drop SpatiaLite's per-row geometry triggers for a bulk load; returns their DDL by name.

    Each insert otherwise re-checks the geometry constraint and rewrites
    ``geometry_columns_time`` (3× the insert's cost). The importer builds the WKB itself with the
    column's type and SRID, inside a temporary file, and restores the triggers at the end. The
    trigger that fills the R*Tree of ``geometries`` goes too: the importer builds it after the
    load.
    """
    tables = [t for t, _, _ in GEOMETRY_COLUMNS]
    marks = ", ".join("?" * len(tables))
    rows = conn.execute(
        f"SELECT name, sql FROM sqlite_master WHERE type = 'trigger' AND tbl_name IN ({marks}) "
        "AND (name LIKE 'ggi_%' OR name LIKE 'ggu_%' OR name LIKE 'tmi_%' OR name LIKE 'tmu_%' "
        "OR name LIKE 'tmd_%' OR name = ?)",
        (*tables, GEOMETRIES_RTREE_TRIGGER),
    ).fetchall()
    for name, _ in rows:
        conn.execute(f'DROP TRIGGER "{name}"')
    return dict(rows)


def restore_triggers(conn: sqlite3.Connection, ddl: Iterable[str]) -> None:
    """Recreate triggers dropped by :func:`suspend_geometry_triggers`."""
    for sql in ddl:
        conn.execute(sql)
