"""``cityar import … --db postgresql://…``: the city database in PostgreSQL + PostGIS.

The files are imported as into SpatiaLite (the same reader, rows, triangulation and finish, so
the same ids, SRID and answers) into a staging file in a temporary folder, whose tables are then
streamed into the server with COPY, table by table in creation order, row by row from a SQLite
cursor (memory stays flat, as in the SpatiaLite import); the keys and indices (the SpatiaLite
database's own, GiST on every geometry and on the object bboxes, 3D GiST on the polygons) are
built after the load. All of it is one transaction: a failed import leaves the server's
database as it was. Appending to a PostGIS city database is not done yet: ``--replace`` (or an
empty database) is required.
"""

from __future__ import annotations

import sqlite3
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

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
    ``url`` (schema ``cityar``); atomic. CityImportError when the server cannot be reached, the
    database already holds a city database and ``replace`` is not given, or the import fails."""
    import psycopg

    name = public_url(url)
    start = time.perf_counter()
    try:
        with psycopg.connect(url, connect_timeout=10) as pg:
            if not replace and _holds_city_database(pg):
                raise CityImportError(
                    f"{name} already holds a city database; appending to PostGIS is not "
                    "supported yet: import all its files at once with --replace"
                )
            pg.rollback()
            with tempfile.TemporaryDirectory(prefix="cityar-staging-") as folder:
                staging = Path(folder) / "staging.sqlite"
                summary = import_files(
                    citygml,
                    staging,
                    terrain=terrain,
                    replace=True,
                    progress=progress,
                    on_file=on_file,
                    worker=worker,
                )
                copy_into_postgis(staging, pg)
    except psycopg.Error as err:
        raise CityImportError(f"{name}: {str(err).strip()}") from None
    summary.db = name
    summary.seconds = time.perf_counter() - start
    return summary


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
