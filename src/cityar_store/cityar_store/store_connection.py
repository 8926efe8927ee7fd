"""The store's SQLite connections to one city database: opened read-only with SpatiaLite, kept
idle between queries for any thread to take, and the gml:id lookups every query family shares.
"""

from __future__ import annotations

import json
import queue
import sqlite3
import threading
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from cityar_import.errors import CityImportError
from cityar_import.spatialite import connect_spatialite
from cityar_store.damaged_database import sqlite_failure
from cityar_store.errors import StoreError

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


class StoreConnection:
    """Read-only connections to the city database at ``path``, shared by threads.

    Each query takes an idle connection (opening one when none is idle) and gives it back, so
    the threads of a multi-threaded executor share the ones already open (opening one loads
    SpatiaLite: tens of ms). A failed query raises StoreError naming the database.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._idle: queue.SimpleQueue[sqlite3.Connection] = queue.SimpleQueue()
        self._all_connections: list[sqlite3.Connection] = []
        self._lock = threading.Lock()

    def close(self) -> None:
        """Close every connection."""
        with self._lock:
            for conn in self._all_connections:
                conn.close()
            self._all_connections.clear()
            self._idle = queue.SimpleQueue()

    @contextmanager
    def connection(self) -> Iterator[sqlite3.Connection]:
        """An idle connection for the duration of the block (sqlite3 errors pass through)."""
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

    def object_row(self, gml_id: str) -> tuple[int, str, str]:
        """(id, class, table) of a gml:id; StoreError when unknown."""
        rows = self.query("SELECT id, class, table_name FROM objects WHERE gml_id = ?", (gml_id,))
        if not rows:
            raise StoreError(f"no object with gml:id {gml_id!r} in {self.path}")
        return rows[0]

    def gml_ids(self, ids: Iterable[int]) -> dict[int, tuple[str, str]]:
        """object id → (gml_id, class)."""
        wanted = sorted({int(i) for i in ids})
        if not wanted:
            return {}
        rows = self.query(
            "SELECT id, gml_id, class FROM objects WHERE id IN (SELECT value FROM json_each(?))",
            (json.dumps(wanted),),
        )
        return {r[0]: (r[1], r[2]) for r in rows}
