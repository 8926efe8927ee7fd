"""``cityar import … --db postgresql://…``: the city database in PostgreSQL + PostGIS.

The files are imported as into SpatiaLite (the same reader, rows, triangulation and finish, so
the same ids, SRID and answers) into a staging file in a temporary folder, whose tables are then
streamed into the server with COPY, table by table in creation order, row by row from a SQLite
cursor (memory stays flat, as in the SpatiaLite import); the keys and indices (the SpatiaLite
database's own, GiST on every geometry and on the object bboxes, 3D GiST on the polygons) are
built after the load. All of it is one transaction: a failed import leaves the server's
database as it was.

An append stages only the new files, into a SpatiaLite skeleton of the server's database (its
metadata: SRID, origin, versions, theme; ids starting past the server's), and COPYs the new rows
into the existing tables, whose keys and indices PostgreSQL keeps up; one transaction again. What
a SpatiaLite append resolves across files (a gml:id already in the database, an xlink:href or
appearance target naming a polygon of the other side, another first appearance theme) the
staging cannot see: such an append is refused, and the database left as it was.
"""

from __future__ import annotations

import json
import sqlite3
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cityar_import import schema
from cityar_import.database_writer import FirstIds
from cityar_import.errors import CityImportError
from cityar_import.importer import FileSummary, ImportSummary, import_files
from cityar_import.postgis_schema import (
    OBJECT_BBOX_COLUMNS,
    OBJECT_BBOX_TABLE,
    SCHEMA,
    city_tables,
    geometry_columns,
    plain_indices,
    public_url,
    spatial_indices,
    table_ddl,
)
from cityar_import.spatialite import connect_spatialite

if TYPE_CHECKING:
    import psycopg

POSTGRES_SCHEMES = ("postgresql", "postgres")


def is_postgres_url(db: str | Path) -> bool:
    """Whether ``db`` is a ``postgresql://`` (or ``postgres://``) URL."""
    return isinstance(db, str) and db.split(":", 1)[0].lower() in POSTGRES_SCHEMES


def import_into_postgis(
    citygml: list[Path],
    url: str,
    *,
    terrain: list[Path] | None = None,
    replace: bool = False,
    progress: bool = True,
    on_file: Callable[[FileSummary], None] | None = None,
    worker: bool | None = None,
) -> ImportSummary:
    """Import ``citygml`` files (and ``terrain`` point files) into the PostGIS database at
    ``url`` (schema ``cityar``); atomic. Without ``replace`` a city database already there is
    appended to (see the module docstring). CityImportError when the server cannot be reached,
    the append is refused, or the import fails."""
    import psycopg

    name = public_url(url)
    start = time.perf_counter()
    try:
        with psycopg.connect(url, connect_timeout=10) as pg:
            append = not replace and _holds_city_database(pg)
            pg.rollback()
            with tempfile.TemporaryDirectory(prefix="cityar-staging-") as folder:
                staging = Path(folder) / "staging.sqlite"
                floor = _stage_skeleton(pg, staging) if append else None
                summary = import_files(
                    citygml,
                    staging,
                    terrain=terrain,
                    replace=not append,
                    progress=progress,
                    on_file=on_file,
                    worker=worker,
                    id_floor=floor.first_ids if floor is not None else None,
                )
                if floor is None:
                    copy_into_postgis(staging, pg)
                else:
                    append_into_postgis(staging, pg, floor, name)
    except psycopg.Error as err:
        raise CityImportError(f"{name}: {str(err).strip()}") from None
    summary.db = name
    summary.seconds = time.perf_counter() - start
    return summary


# Tables whose rows get ids by SQLite's rowid (not the writer's counters): the skeleton holds a
# placeholder row at the server's largest id, so the staged ones follow it; never copied.
_ROWID_TABLES = ("source_files", "geometry_refs", "terrain_points", "terrain_triangles")


@dataclass(frozen=True)
class StagingFloor:
    """Where the staged rows' ids start (past the server's), and the server's metadata."""

    first_ids: FirstIds
    rowid_floors: dict[str, int]
    metadata: dict[str, Any]


def _stage_skeleton(pg: psycopg.Connection, staging: Path) -> StagingFloor:
    """A SpatiaLite city database at ``staging`` with the server's metadata and no rows, but
    a placeholder in each of _ROWID_TABLES; the ids the staged rows start from."""
    with pg.transaction(), pg.cursor() as cur:
        cur.execute(f"SET LOCAL search_path = {SCHEMA}, public")
        metadata = {k: json.loads(v) for k, v in cur.execute("SELECT key, value FROM metadata")}
        maxima = {
            table: int(cur.execute(f"SELECT coalesce(max(id), 0) FROM {table}").fetchone()[0])
            for table in ("objects", "geometries", "appearances", *_ROWID_TABLES)
        }
    if metadata.get("schema_version") != schema.SCHEMA_VERSION:
        raise CityImportError(
            f"the server's city database has schema version {metadata.get('schema_version')}, "
            f"this importer writes {schema.SCHEMA_VERSION}: import all its files with --replace"
        )
    lite = connect_spatialite(staging)
    try:
        schema.create_tables(lite, int(metadata["srid"]))
        for key, value in metadata.items():
            schema.set_metadata(lite, key, value)
        placeholders = {
            "source_files": "INSERT INTO source_files(id, path, size_bytes, sha256, kind, "
            "imported_at) VALUES (?, '', 0, '', 'placeholder', '')",
            # n_polygons -1: neither resolved again nor counted dangling by the finish.
            "geometry_refs": "INSERT INTO geometry_refs(id, object_id, property, target_gml_id, "
            "n_polygons) VALUES (?, 0, '', '', -1)",
            "terrain_points": "INSERT INTO terrain_points(id, x_map_m, y_map_m, z_map_m) "
            "VALUES (?, 0, 0, 0)",
            "terrain_triangles": "INSERT INTO terrain_triangles(id, "
            + ", ".join(f"{a}{k}_map_m" for k in range(3) for a in "xyz")
            + ") VALUES (?"
            + ", 0" * 9
            + ")",
        }
        for table in _ROWID_TABLES:
            if maxima[table]:
                lite.execute(placeholders[table], (maxima[table],))
        lite.commit()
    finally:
        lite.close()
    return StagingFloor(
        FirstIds(maxima["objects"] + 1, maxima["geometries"] + 1, maxima["appearances"] + 1),
        {table: maxima[table] for table in _ROWID_TABLES},
        metadata,
    )


def append_into_postgis(
    staging: Path, pg: psycopg.Connection, floor: StagingFloor, name: str
) -> dict[str, int]:
    """The rows of the staged SpatiaLite database ``staging`` (made on :func:`_stage_skeleton`)
    appended into schema ``cityar`` with COPY, in one transaction; rows per table.
    CityImportError (nothing changed) for what only a whole-database import resolves."""
    lite = connect_spatialite(staging, read_only=True)
    try:
        staged = {k: json.loads(v) for k, v in lite.execute("SELECT key, value FROM metadata")}
        old_theme = floor.metadata.get("appearance_theme")
        if old_theme is not None and staged.get("appearance_theme") != old_theme:
            raise CityImportError(
                f"{name}: the files' first appearance theme is {staged['appearance_theme']!r}, "
                f"the database's {old_theme!r}; import all its files at once with --replace"
            )
        tables = city_tables(lite)
        geometry = geometry_columns(lite)
        srid = int(floor.metadata["srid"])
        counts: dict[str, int] = {}
        with pg.transaction(), pg.cursor() as cur:
            cur.execute(f"SET LOCAL search_path = {SCHEMA}, public")
            present = {
                r[0]
                for r in cur.execute(
                    "SELECT table_name FROM information_schema.tables WHERE table_schema = %s",
                    (SCHEMA,),
                )
            }
            for table in tables:
                ddl, columns, keys = table_ddl(lite, table, geometry)
                if table not in present:
                    # A table this importer has and the database (an older one) lacks.
                    cur.execute(ddl)
                    if keys:
                        cur.execute(f"ALTER TABLE {table} ADD PRIMARY KEY ({', '.join(keys)})")
                    for index in plain_indices(lite, [table]):
                        cur.execute(index)
                select = ", ".join(f"AsEWKB({c})" if (table, c) in geometry else c for c in columns)
                where = f" WHERE id > {floor.rowid_floors[table]}" if table in _ROWID_TABLES else ""
                if table == "metadata":
                    cur.execute("DELETE FROM metadata")
                    staged["bbox"] = _union_bbox(floor.metadata.get("bbox"), staged.get("bbox"))
                    rows: Iterable[Sequence[Any]] = ((k, json.dumps(v)) for k, v in staged.items())
                else:
                    rows = lite.execute(f"SELECT {select} FROM {table}{where}")
                counts[table] = _copy_rows(
                    cur, f"COPY {table} ({', '.join(columns)}) FROM STDIN", rows
                )
            counts[OBJECT_BBOX_TABLE] = _copy_rows(
                cur,
                f"COPY {OBJECT_BBOX_TABLE} ({', '.join(OBJECT_BBOX_COLUMNS)}, bbox) FROM STDIN",
                (
                    (*r, _box_ewkt(srid, *r[1:5]))
                    for r in lite.execute(
                        f"SELECT {', '.join(OBJECT_BBOX_COLUMNS)} FROM {OBJECT_BBOX_TABLE}"
                    )
                ),
            )
            conflict = _cross_file_conflict(cur, floor.first_ids)
            if conflict:
                raise CityImportError(
                    f"{name}: {conflict}; a PostGIS append cannot resolve that: import all its "
                    "files at once with --replace"
                )
            for table in _tables_to_analyze(cur, counts):
                cur.execute(f"ANALYZE {table}")
        return counts
    finally:
        lite.close()


# An append that adds more than this fraction of a table's rows analyzes it (autovacuum's
# default analyze_scale_factor); a smaller one leaves its statistics to autovacuum: ANALYZE
# samples 30 000 rows of every table, at random across a city's, whatever the append adds.
ANALYZE_FRACTION = 0.1


def _tables_to_analyze(cur: psycopg.Cursor, appended: dict[str, int]) -> list[str]:
    """The tables whose statistics an append of ``appended`` rows (by table) changes: those it
    adds over ``ANALYZE_FRACTION`` of their rows to, and those never analyzed."""
    estimated = dict(
        cur.execute(
            "SELECT c.relname, c.reltuples FROM pg_class c JOIN pg_namespace n "
            "ON n.oid = c.relnamespace WHERE n.nspname = %s AND c.relkind = 'r'",
            (SCHEMA,),
        ).fetchall()
    )
    return [
        table
        for table, rows in appended.items()
        if rows > 0 and (estimated.get(table, -1) < 0 or rows > ANALYZE_FRACTION * estimated[table])
    ]


def _cross_file_conflict(cur: psycopg.Cursor, first: FirstIds) -> str | None:
    """What ties the appended rows (ids from ``first`` on) to the database's earlier ones in a
    way the staging import could not resolve, in words; None when nothing does."""
    checks = (
        (
            "SELECT n.gml_id FROM objects n JOIN objects o ON o.gml_id = n.gml_id "
            "WHERE n.id >= %(obj)s AND o.id < %(obj)s LIMIT 1",
            "gml:id {!r} is in the database already",
        ),
        (
            "SELECT r.target_gml_id FROM geometry_refs r WHERE r.object_id >= %(obj)s "
            "AND r.n_polygons = 0 AND (EXISTS (SELECT 1 FROM geometries g WHERE g.gml_id = "
            "r.target_gml_id) OR EXISTS (SELECT 1 FROM geometry_members m WHERE "
            "m.aggregate_gml_id = r.target_gml_id)) LIMIT 1",
            "an xlink:href of the files names {!r}, a geometry already in the database",
        ),
        # An appearance across the two, one side at a time: from the appended rows, not a
        # join of every target with every polygon of the city.
        (
            "SELECT t.target_gml_id FROM appearance_targets t JOIN geometries g "
            "ON g.gml_id = t.target_gml_id WHERE t.appearance_id >= %(app)s "
            "AND g.id < %(geo)s LIMIT 1",
            "an appearance targets {!r} across the database and the files",
        ),
        (
            "SELECT g.gml_id FROM geometries g JOIN appearance_targets t "
            "ON t.target_gml_id = g.gml_id WHERE g.id >= %(geo)s AND g.gml_id IS NOT NULL "
            "AND t.appearance_id < %(app)s LIMIT 1",
            "an appearance targets {!r} across the database and the files",
        ),
    )
    params = {"obj": first.object, "geo": first.geometry, "app": first.appearance}
    for sql, message in checks:
        row = cur.execute(sql, params).fetchone()
        if row is not None:
            return message.format(row[0])
    return None


def _union_bbox(a: list[float] | None, b: list[float] | None) -> list[float] | None:
    """The union of two metadata bboxes ``[min_x, min_y, min_z, max_x, max_y, max_z]``."""
    if a is None or b is None:
        return a if b is None else b
    return [*map(min, a[:3], b[:3]), *map(max, a[3:], b[3:])]


def _holds_city_database(pg: psycopg.Connection) -> bool:
    rows = pg.execute(
        "SELECT count(*) FROM information_schema.tables WHERE table_schema = %s "
        "AND table_name = 'metadata'",
        (SCHEMA,),
    ).fetchall()
    return bool(rows[0][0])


def copy_into_postgis(staging: Path, pg: psycopg.Connection) -> dict[str, int]:
    """Every city table of the SpatiaLite database ``staging`` into schema ``cityar`` of the
    psycopg connection ``pg`` (replacing the schema), with COPY, keys and indices after the
    load, in one transaction; rows per table."""
    lite = connect_spatialite(staging, read_only=True)
    try:
        return _copy(lite, pg)
    finally:
        lite.close()


def _copy(lite: sqlite3.Connection, pg: psycopg.Connection) -> dict[str, int]:
    tables = city_tables(lite)
    geometry = geometry_columns(lite)
    srid = next((s for (t, _), (_, s) in geometry.items() if t == "geometries"), 0)
    counts: dict[str, int] = {}
    keys_ddl: list[str] = []
    with pg.transaction(), pg.cursor() as cur:
        cur.execute(f"DROP SCHEMA IF EXISTS {SCHEMA} CASCADE")
        cur.execute(f"CREATE SCHEMA {SCHEMA}")
        cur.execute(f"SET LOCAL search_path = {SCHEMA}, public")
        for table in tables:
            ddl, columns, keys = table_ddl(lite, table, geometry)
            cur.execute(ddl)
            # SpatiaLite writes PostGIS's EWKB (hex, with the SRID): the geometry type reads it.
            select = ", ".join(f"AsEWKB({c})" if (table, c) in geometry else c for c in columns)
            counts[table] = _copy_rows(
                cur, f"COPY {table} ({', '.join(columns)}) FROM STDIN",
                lite.execute(f"SELECT {select} FROM {table}"),
            )  # fmt: skip
            if keys:
                keys_ddl.append(f"ALTER TABLE {table} ADD PRIMARY KEY ({', '.join(keys)})")
        box_columns = ", ".join(f"{c} {'bigint' if c == 'id' else 'double precision'}"
                                for c in OBJECT_BBOX_COLUMNS)  # fmt: skip
        cur.execute(
            f"CREATE TABLE {OBJECT_BBOX_TABLE} ({box_columns}, bbox geometry(Polygon, {srid}))"
        )
        counts[OBJECT_BBOX_TABLE] = _copy_rows(
            cur,
            f"COPY {OBJECT_BBOX_TABLE} ({', '.join(OBJECT_BBOX_COLUMNS)}, bbox) FROM STDIN",
            (
                (*r, _box_ewkt(srid, *r[1:5]))
                for r in lite.execute(
                    f"SELECT {', '.join(OBJECT_BBOX_COLUMNS)} FROM {OBJECT_BBOX_TABLE}"
                )
            ),
        )
        keys_ddl.append(f"ALTER TABLE {OBJECT_BBOX_TABLE} ADD PRIMARY KEY (id)")
        for ddl in [*keys_ddl, *plain_indices(lite, tables), *spatial_indices(geometry)]:
            cur.execute(ddl)
        for table in [*tables, OBJECT_BBOX_TABLE]:
            cur.execute(f"ANALYZE {table}")
    return counts


def _copy_rows(cur: psycopg.Cursor, statement: str, rows: Iterable[Sequence[Any]]) -> int:
    n = 0
    with cur.copy(statement) as copy:
        for row in rows:
            copy.write_row(row)
            n += 1
    return n


def _box_ewkt(srid: int, min_x: float, max_x: float, min_y: float, max_y: float) -> str:
    """The 2D box as an EWKT polygon (model CRS, m)."""
    ring = f"{min_x!r} {min_y!r},{max_x!r} {min_y!r},{max_x!r} {max_y!r},{min_x!r} {max_y!r}"
    return f"SRID={srid};POLYGON(({ring},{min_x!r} {min_y!r}))"
