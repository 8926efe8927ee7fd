"""The city database's schema in PostgreSQL + PostGIS: the SpatiaLite schema (schema.py) in
one PostgreSQL schema, ``cityar``, table for table and column for column (docs/DATABASE.md,
"PostGIS").

The tables and columns are read from the SpatiaLite database the import stages
(postgis_import.py), so the two cannot drift apart: SQLite's declared types map to PostgreSQL's
(INTEGER → bigint, REAL → double precision, TEXT → text, BLOB → bytea), a SpatiaLite geometry
column becomes ``geometry(<type>Z, srid)``, SQLite's R*Tree ``object_bbox_rtree`` a table of the
same columns plus ``bbox``, its 2D box as a polygon, with a GiST index.
"""

from __future__ import annotations

import sqlite3
from urllib.parse import urlsplit, urlunsplit

SCHEMA = "cityar"
OBJECT_BBOX_TABLE = "object_bbox_rtree"
OBJECT_BBOX_COLUMNS = ("id", "min_x", "max_x", "min_y", "max_y", "min_z", "max_z")
PG_TYPES = {"INTEGER": "bigint", "REAL": "double precision", "TEXT": "text", "BLOB": "bytea"}
# SpatiaLite's geometry_columns.geometry_type codes (XYZ) → PostGIS's type names.
SPATIALITE_TYPES = {1001: "PointZ", 1002: "LineStringZ", 1003: "PolygonZ", 1006: "MultiPolygonZ"}


def public_url(url: str) -> str:
    """``url`` without its password, for messages."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    netloc = parts.netloc.rsplit("@", 1)
    user = netloc[0].split(":", 1)[0]
    return urlunsplit(parts._replace(netloc=f"{user}:***@{netloc[1]}"))


def spatialite_internal_tables() -> frozenset[str]:
    """The tables SpatiaLite's own metadata makes in every database (not the city's)."""
    from cityar_import.schema import init_spatial_metadata
    from cityar_import.spatialite import connect_spatialite

    conn = connect_spatialite(":memory:")
    try:
        init_spatial_metadata(conn)
        return frozenset(
            r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
        )
    finally:
        conn.close()


def city_tables(conn: sqlite3.Connection) -> list[str]:
    """The city database's plain tables in a SpatiaLite database, in creation order (the R*Trees
    and SpatiaLite's tables left out)."""
    internal = spatialite_internal_tables()
    rtrees = {
        r[0]
        for r in conn.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND sql LIKE 'CREATE VIRTUAL%'"
        )
    }
    out = []
    for (name,) in conn.execute(
        "SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY rowid"
    ):
        shadow = any(name.startswith(f"{r}_") for r in rtrees)
        if name in internal or name in rtrees or shadow or name.startswith("sqlite_"):
            continue
        out.append(name)
    return out


def geometry_columns(conn: sqlite3.Connection) -> dict[tuple[str, str], tuple[str, int]]:
    """(table, column) → (PostGIS type, SRID) of a SpatiaLite database's geometry columns."""
    rows = conn.execute(
        "SELECT f_table_name, f_geometry_column, geometry_type, srid FROM geometry_columns"
    ).fetchall()
    return {(t, c): (SPATIALITE_TYPES[kind], max(int(srid), 0)) for t, c, kind, srid in rows}


def table_ddl(
    conn: sqlite3.Connection, table: str, geometry: dict[tuple[str, str], tuple[str, int]]
) -> tuple[str, list[str], list[str]]:
    """(CREATE TABLE without keys, its columns, its primary key columns) of a SpatiaLite table."""
    columns, ddl, keys = [], [], []
    for _, name, declared, not_null, _, pk in conn.execute(f"PRAGMA table_info({table})"):
        if (table, name) in geometry:
            kind, srid = geometry[(table, name)]
            pg_type = f"geometry({kind}, {srid})"
        else:
            pg_type = PG_TYPES[declared.upper()]
        columns.append(name)
        ddl.append(f"{name} {pg_type}" + (" NOT NULL" if not_null else ""))
        if pk:
            keys.append(name)
    return f"CREATE TABLE {table} ({', '.join(ddl)})", columns, keys


def plain_indices(conn: sqlite3.Connection, tables: list[str]) -> list[str]:
    """The SpatiaLite database's CREATE INDEX statements on ``tables`` (SQLite's spelling of
    them, partial ones included, is PostgreSQL's)."""
    wanted = set(tables)
    return [
        sql
        for table, sql in conn.execute(
            "SELECT tbl_name, sql FROM sqlite_master WHERE type = 'index' AND sql IS NOT NULL"
        )
        if table in wanted
    ]


def spatial_indices(geometry: dict[tuple[str, str], tuple[str, int]]) -> list[str]:
    """GiST indices: 2D on every geometry column and on the object bboxes (the store's windows),
    n-D (3D) on the polygons (``&&&``)."""
    out = [
        f"CREATE INDEX idx_{table}_{column} ON {table} USING gist ({column})"
        for table, column in geometry
    ]
    out.append(
        f"CREATE INDEX idx_{OBJECT_BBOX_TABLE}_bbox ON {OBJECT_BBOX_TABLE} USING gist (bbox)"
    )
    out.append(
        "CREATE INDEX idx_geometries_geom_nd ON geometries USING gist (geom gist_geometry_ops_nd)"
    )
    return out
