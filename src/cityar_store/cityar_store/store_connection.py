"""The store's SQLite connections to one city database (the SpatiaLite backend of
:class:`~cityar_store.store_backend.StoreDatabase`): opened read-only with SpatiaLite, kept idle
between queries for any thread to take.
"""

from __future__ import annotations

import contextlib
import json
import os
import sqlite3
from collections.abc import Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

from cityar_import.errors import CityImportError
from cityar_import.spatialite import connect_spatialite
from cityar_store.connection_pool import ConnectionPool
from cityar_store.damaged_database import is_damage, sqlite_failure
from cityar_store.errors import StoreError
from cityar_store.store_backend import SqlDatabase

MMAP_BYTES = 256 * 2**20
# The bbox columns (model CRS, m) of the city_models, buildings and rooms tables.
BOX_COLUMNS = "min_x, min_y, min_z, max_x, max_y, max_z"


def connect_read_only(path: str | Path) -> sqlite3.Connection:
    """Open a city database read-only with mod_spatialite loaded; StoreError when impossible."""
    db = Path(path)
    if not db.is_file():
        raise StoreError(
            f"no city database at {db} (create one with `cityar import FILE --db {db}`)"
        )
    _roll_back_killed_append(db)
    try:
        # Each connection is used by one thread only; close() may run on another. Wide
        # selections read tens of MB of rows: memory-mapped reads skip a copy per page.
        return connect_spatialite(
            db, read_only=True, check_same_thread=False, mmap_bytes=MMAP_BYTES
        )
    except CityImportError as err:
        raise StoreError(
            f"could not open city database {db}: {err.__cause__} "
            "(is libsqlite3-mod-spatialite installed?)"
        ) from None


def _roll_back_killed_append(db: Path) -> None:
    """A killed append (importer.py) leaves a hot rollback journal, which a read-only
    connection cannot roll back (SQLite answers every read "attempt to write a readonly
    database"): one read-write open lets SQLite restore the database as it was before the
    append. An append still running holds its lock, so SQLite leaves its journal alone."""
    journal = db.with_name(f"{db.name}-journal")
    if not (journal.is_file() and journal.stat().st_size and os.access(db, os.W_OK)):
        return
    with contextlib.suppress(sqlite3.Error), contextlib.closing(sqlite3.connect(db)) as conn:
        conn.execute("PRAGMA schema_version").fetchone()


class StoreConnection(SqlDatabase):
    """Read-only connections to the city database at ``path``, shared by threads.

    Each query takes an idle connection (opening one when none is idle) and gives it back, so
    the threads of a multi-threaded executor share the ones already open (opening one loads
    SpatiaLite: tens of ms). A failed query raises StoreError naming the database.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pool: ConnectionPool[sqlite3.Connection] = ConnectionPool(
            lambda: connect_read_only(self.path)
        )

    def close(self) -> None:
        """Close every connection."""
        self._pool.close()

    def connection(self) -> AbstractContextManager[sqlite3.Connection]:
        """An idle connection for the duration of the block (sqlite3 errors pass through)."""
        return self._pool.connection()

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple]:
        """All rows of ``sql`` as tuples."""
        try:
            with self.connection() as conn:
                return conn.execute(sql, params).fetchall()
        except sqlite3.Error as err:
            raise sqlite_failure(self.path, "query", err) from None

    def query_dicts(self, sql: str, params: Sequence[Any] = ()) -> list[dict[str, Any]]:
        """Rows as {column: value}."""
        try:
            with self.connection() as conn:
                cur = conn.execute(sql, params)
                names = [c[0] for c in cur.description]
                return [dict(zip(names, r, strict=True)) for r in cur.fetchall()]
        except sqlite3.Error as err:
            raise sqlite_failure(self.path, "query", err) from None

    def metadata_rows(self) -> list[tuple[str, str]]:
        """The metadata table's rows; StoreError for a file that is no city database."""
        try:
            with self.connection() as conn:
                return conn.execute("SELECT key, value FROM metadata").fetchall()
        except sqlite3.DatabaseError as err:
            if is_damage(err):  # a city database, or any SQLite file, damaged
                raise sqlite_failure(self.path, "reading the metadata", err) from None
            raise StoreError(
                f"{self.path} is not a city database ({err}); create one with `cityar import`"
            ) from None

    def text_is_utf8(self) -> bool:
        return self.query("PRAGMA encoding")[0][0] == "UTF-8"

    # ---- SpatiaLite's spelling of what the dialects spell differently ----------------------------
    def in_values(self, values: Sequence[int] | Sequence[str]) -> tuple[str, Any]:
        return "SELECT value FROM json_each(?)", json.dumps(list(values))

    def bbox_window(self, alias: str) -> str:
        # The R*Tree's own columns: SQLite answers these constraints from its nodes.
        return f"{alias}.max_x >= ? AND {alias}.max_y >= ? AND {alias}.min_x <= ? AND {alias}.min_y <= ?"

    def spatial_ids(self, table: str) -> str:
        return (
            f"SELECT pkid FROM idx_{table}_geom WHERE xmax >= ? AND ymax >= ? AND xmin <= ? "
            "AND ymin <= ?"
        )

    def geom_in_window(self, column: str) -> str:
        return f"MbrIntersects({column}, BuildMbr(?, ?, ?, ?))"

    def folded_render_columns(self) -> str:
        # group_concat keeps the scan order in every column and, in a UTF-8 database, appends
        # a BLOB's bytes as they are (CAST back to BLOB); gml:ids cannot hold the separator
        # (XML forbids U+001F).
        return (
            "count(*), group_concat(t.object_id), group_concat(o.gml_id, char(31)), "
            "group_concat(o.class, char(31)), group_concat(t.n_triangles), "
            "CAST(group_concat(t.vertices_map, '') AS BLOB), count(t.material_id), "
            "min(coalesce(t.lod, -1)), max(coalesce(t.lod, -1))"
        )
