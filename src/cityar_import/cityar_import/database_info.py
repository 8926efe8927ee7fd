"""What is in a city database: the ``cityar info`` figures, read with SQL only (the same SQL on
a SpatiaLite file and, through :class:`_PostgisReader`, on a PostGIS database)."""

from __future__ import annotations

import contextlib
import sqlite3
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from cityar_import import schema
from cityar_import.database_finish import appearance_themes
from cityar_import.errors import CityImportError
from cityar_import.spatialite import connect_spatialite


class _PostgisReader:
    """A psycopg connection answering the sqlite3 calls this module makes (``execute`` with
    ``?`` marks, in schema ``cityar``), so both backends run one text of each query."""

    def __init__(self, url: str) -> None:
        import psycopg

        from cityar_import.postgis_schema import SCHEMA, public_url

        try:
            self._pg = psycopg.connect(url, connect_timeout=10, autocommit=True)
        except psycopg.Error as err:
            raise CityImportError(f"{public_url(url)}: {str(err).strip()}") from None
        self._pg.execute(f"SET search_path = {SCHEMA}, public")
        holds = self._pg.execute(
            "SELECT count(*) FROM information_schema.tables WHERE table_schema = %s AND "
            "table_name = 'metadata'",
            (SCHEMA,),
        ).fetchone()
        if not holds or not holds[0]:
            self._pg.close()
            raise CityImportError(f"{public_url(url)}: not a city database (no metadata table)")

    def execute(self, sql: str, params: Sequence[Any] = ()) -> Any:
        return self._pg.execute(sql.replace("?", "%s"), params)

    def close(self) -> None:
        self._pg.close()


@contextlib.contextmanager
def _reader(db: Path | str) -> Iterator[Any]:
    """A connection to a SpatiaLite file or a PostGIS URL, closed after the block."""
    from cityar_import.postgis_import import is_postgres_url

    if is_postgres_url(db):
        conn: Any = _PostgisReader(str(db))
    else:
        if not Path(db).is_file():
            raise CityImportError(f"{db}: no such database")
        conn = connect_spatialite(db, read_only=True)
    try:
        yield conn
    finally:
        conn.close()


def _scalar(conn: sqlite3.Connection, sql: str) -> float | int:
    value = conn.execute(sql).fetchone()[0]
    return 0 if value is None else value


def database_info(db: Path | str) -> dict[str, object]:
    """The contract dict of ``cityar info --json`` (see docs/DATABASE.md and docs/ARCHITECTURE.md).

    ``counts`` has each CityGML class as the source files hold it (objects by class, appearance
    classes, and ``Polygon`` / ``Triangle`` / ``Rectangle`` geometry elements; TIN triangles
    included in ``Triangle``); ``bbox`` is ``[min_x, min_y, min_z, max_x, max_y, max_z]`` and
    ``origin`` ``[x, y, z]`` in the model CRS (m); areas in m². ``vertical_srid``: EPSG code of
    the heights' CRS (0 not stated); ``themes``: the appearance themes in the files (first
    seen first, null for none), ``appearance_theme`` the one applied (``cityar import --theme``).
    ``db``: a SpatiaLite file or a ``postgresql://`` URL.
    """
    with _reader(db) as conn:
        return _info(conn, db)


def _info(conn: Any, db: Path | str) -> dict[str, object]:
    try:
        if schema.get_metadata(conn, "schema_version") is None:
            raise CityImportError(f"{db}: not a city database (no metadata table)")
        counts: dict[str, int] = {}
        for cls, n in conn.execute("SELECT class, count(*) FROM objects GROUP BY class"):
            counts[cls] = n
        for cls, n in conn.execute("SELECT class, count(*) FROM appearances GROUP BY class"):
            counts[cls] = n
        for kind, n in conn.execute(
            "SELECT geometry_type, count(*) FROM geometries WHERE copy_of IS NULL "
            "GROUP BY geometry_type"
        ):
            counts[kind] = n
        tin = int(_scalar(conn, "SELECT count(*) FROM terrain_triangles"))
        if tin:
            counts["Triangle"] = counts.get("Triangle", 0) + tin
        counts.setdefault("Polygon", 0)
        counts.setdefault("Triangle", 0)
        bbox = schema.get_metadata(conn, "bbox") or [0.0] * 6
        origin = schema.get_metadata(conn, "origin") or [0.0, 0.0, 0.0]
        return {
            "counts": dict(sorted(counts.items())),
            "srid": int(schema.get_metadata(conn, "srid", 0) or 0),
            "vertical_srid": int(schema.get_metadata(conn, "vertical_srid", 0) or 0),
            "themes": appearance_themes(conn),
            "appearance_theme": schema.get_metadata(conn, "appearance_theme"),
            "bbox": [float(v) for v in bbox],
            "origin": [float(v) for v in origin],
            "triangles": int(_scalar(conn, "SELECT sum(n_triangles) FROM render_triangles")),
            "polygon_area_m2": float(_scalar(conn, "SELECT sum(area_m2) FROM geometries")),
            "triangulated_area_m2": float(
                _scalar(conn, "SELECT sum(triangulated_area_m2) FROM geometries")
            ),
            "invalid_polygons": int(
                _scalar(conn, "SELECT count(*) FROM geometries WHERE valid = 0 AND copy_of IS NULL")
            ),
        }
    except sqlite3.DatabaseError as err:
        raise CityImportError(f"{db}: not a readable city database ({err})") from None


def database_messages(db: Path | str) -> list[tuple[str, int, str | None]]:
    """Import warnings and skipped elements: (kind, count, example)."""
    with _reader(db) as conn:
        return [
            (kind, int(n), example)
            for kind, n, example in conn.execute(
                "SELECT kind, sum(count), max(example) FROM import_messages GROUP BY kind "
                "ORDER BY kind"
            )
        ]
