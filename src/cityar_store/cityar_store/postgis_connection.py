"""The store's connections to a city database in PostgreSQL + PostGIS (the server backend of
:class:`~cityar_store.store_backend.StoreDatabase`): read-only sessions in the database's
``cityar`` schema (docs/DATABASE.md, "PostGIS"), kept idle between queries for any thread to
take, as :class:`~cityar_store.store_connection.StoreConnection` keeps SQLite's.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from contextlib import AbstractContextManager
from typing import Any

import psycopg

from cityar_import.postgis_schema import SCHEMA, public_url
from cityar_store.connection_pool import ConnectionPool
from cityar_store.errors import StoreError
from cityar_store.store_backend import SqlDatabase

CONNECT_TIMEOUT_S = 10
# sqlite3's ``?`` parameters in psycopg's spelling; a literal ``%`` doubled.
_PLACEHOLDER = re.compile(r"[?%]")


def to_psycopg(sql: str) -> str:
    """``?`` parameters → ``%s`` (the store's SQL has no ``?`` or ``%`` inside literals)."""
    return _PLACEHOLDER.sub(lambda m: "%s" if m.group() == "?" else "%%", sql)


class PostgisConnection(SqlDatabase):
    """Read-only connections to the city database at ``url`` (``postgresql://…``), shared by
    threads: each query takes an idle connection (opening one when none is idle). A failed
    query raises StoreError naming the database (the URL without its password)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.path = public_url(url)
        self._pool: ConnectionPool[psycopg.Connection] = ConnectionPool(
            self._connect, lambda conn: conn.closed or conn.broken
        )
        self._srid: int | None = None

    def _connect(self) -> psycopg.Connection:
        try:
            conn = psycopg.connect(
                self.url,
                autocommit=True,
                connect_timeout=CONNECT_TIMEOUT_S,
                options=f"-c search_path={SCHEMA},public -c default_transaction_read_only=on",
            )
            # Prepared at the first use, not psycopg's fifth: planning a query on the PostGIS
            # tables costs 1-4 ms, its prepared execution ~0.2 ms, and the store repeats a
            # handful of statements.
            conn.prepare_threshold = 0
            return conn
        except psycopg.Error as err:
            raise StoreError(
                f"could not connect to the city database {self.path}: {str(err).strip()} "
                "(is the server running? `cityar db-server FOLDER` starts one)"
            ) from None

    def close(self) -> None:
        """Close every connection."""
        self._pool.close()

    def connection(self) -> AbstractContextManager[psycopg.Connection]:
        """An idle connection for the duration of the block; one the server closed is dropped."""
        return self._pool.connection()

    def _execute(self, sql: str, params: Sequence[Any]) -> tuple[list[str], list[tuple]]:
        try:
            with self.connection() as conn, conn.cursor() as cur:
                cur.execute(to_psycopg(sql), tuple(params))
                names = [c.name for c in cur.description or ()]
                return names, cur.fetchall()
        except psycopg.Error as err:
            raise StoreError(f"query on {self.path} failed: {str(err).strip()}") from None

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple]:
        """All rows of ``sql`` as tuples."""
        return self._execute(sql, params)[1]

    def query_dicts(self, sql: str, params: Sequence[Any] = ()) -> list[dict[str, Any]]:
        """Rows as {column: value}."""
        names, rows = self._execute(sql, params)
        return [dict(zip(names, r, strict=True)) for r in rows]

    def metadata_rows(self) -> list[tuple[str, str]]:
        """The metadata table's rows; StoreError for a database without a city schema."""
        rows = self.query(
            "SELECT count(*) FROM information_schema.tables WHERE table_schema = ? "
            "AND table_name = 'metadata'",
            (SCHEMA,),
        )
        if rows[0][0] == 0:
            raise StoreError(
                f"{self.path} holds no city database (no table {SCHEMA}.metadata); create one "
                f"with `cityar import FILE --db {self.path}`"
            )
        return self.query("SELECT key, value FROM metadata")

    def text_is_utf8(self) -> bool:
        return self.query("SHOW server_encoding")[0][0] == "UTF8"

    def _model_srid(self) -> int:
        """The SRID of the geometry columns (PostGIS compares a window only in its own SRID)."""
        if self._srid is None:
            rows = self.query(
                "SELECT srid FROM geometry_columns WHERE f_table_schema = ? "
                "AND f_table_name = 'geometries'",
                (SCHEMA,),
            )
            self._srid = int(rows[0][0]) if rows else 0
        return self._srid

    # ---- PostGIS's spelling of what the dialects spell differently ------------------------------
    def in_values(self, values: Sequence[int] | Sequence[str]) -> tuple[str, Any]:
        kind = "text" if values and isinstance(values[0], str) else "bigint"
        return f"SELECT unnest(?::{kind}[])", list(values)

    def _envelope(self) -> str:
        return f"ST_MakeEnvelope(?, ?, ?, ?, {self._model_srid()})"

    def bbox_window(self, alias: str) -> str:
        return f"{alias}.bbox && {self._envelope()}"

    def spatial_ids(self, table: str) -> str:
        return f"SELECT id FROM {table} WHERE geom && {self._envelope()}"

    def geom_in_window(self, column: str) -> str:
        return f"{column} && {self._envelope()}"

    def folded_render_columns(self) -> str:
        # All aggregates of one query read the rows in the same order, so the lists line up.
        return (
            "count(*), string_agg(t.object_id::text, ','), string_agg(o.gml_id, chr(31)), "
            "string_agg(o.class, chr(31)), string_agg(t.n_triangles::text, ','), "
            "string_agg(t.vertices_map, ''::bytea), count(t.material_id), "
            "min(coalesce(t.lod, -1)), max(coalesce(t.lod, -1))"
        )
