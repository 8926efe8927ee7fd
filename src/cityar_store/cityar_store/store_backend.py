"""The storage interface in front of the store's queries, and the backends behind it, chosen by
the ``db`` string's URL scheme.

Every query module (scene_selection, render_triangles, typical_queries, object_info, openings,
terrain_tables, room_edges, floor_plan, store_metadata) asks a :class:`StoreDatabase`: rows of
SQL written once, in the subset both SQL dialects share (``?`` parameters, ``ST_AsBinary``),
plus the few fragments where they differ (a list parameter, a window on a spatial index, the
folded render row), which the backend supplies. Backends, registered by scheme
(:func:`register_backend`):

- SpatiaLite (a plain path, ``sqlite:PATH`` or ``file:PATH``): the embedded default,
  :class:`~cityar_store.store_connection.StoreConnection`;
- PostgreSQL + PostGIS (``postgresql://…``, ``postgres://…``):
  :class:`~cityar_store.postgis_connection.PostgisConnection`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, Protocol

from cityar_store.errors import StoreError


class StoreDatabase(Protocol):
    """One city database, read-only, shared by threads. Parameters are ``?``; a spatial window's
    four parameters are always (xmin, ymin, xmax, ymax), model CRS (m). A failed query raises
    StoreError naming the database."""

    @property
    def path(self) -> Path | str:
        """The database as messages name it (a file path, or a URL without its password)."""
        ...

    def close(self) -> None:
        """Close every connection."""
        ...

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple]:
        """All rows of ``sql`` as tuples."""
        ...

    def query_dicts(self, sql: str, params: Sequence[Any] = ()) -> list[dict[str, Any]]:
        """Rows as {column: value}."""
        ...

    def object_row(self, gml_id: str) -> tuple[int, str, str]:
        """(id, class, table) of a gml:id; StoreError when unknown."""
        ...

    def gml_ids(self, ids: Iterable[int]) -> dict[int, tuple[str, str]]:
        """object id → (gml_id, class)."""
        ...

    def metadata_rows(self) -> list[tuple[str, str]]:
        """The ``metadata`` table's (key, JSON value) rows; StoreError for a database that is
        no city database (or a damaged one)."""
        ...

    def text_is_utf8(self) -> bool:
        """Whether the database's text is UTF-8 (the folded render rows rely on it)."""
        ...

    def in_values(self, values: Sequence[int] | Sequence[str]) -> tuple[str, Any]:
        """A subquery over a list of ids (ints) or gml:ids (str) bound to one ``?``, and that
        parameter: ``x IN ({sql})`` with ``(param,)``."""
        ...

    def bbox_window(self, alias: str) -> str:
        """The condition that ``object_bbox_rtree`` row ``alias`` meets a 2D window."""
        ...

    def spatial_ids(self, table: str) -> str:
        """A subquery of the ids of ``table`` (terrain_points, terrain_triangles) whose
        ``geom``'s bbox meets a 2D window, through its spatial index."""
        ...

    def geom_in_window(self, column: str) -> str:
        """The condition that geometry ``column``'s bbox meets a 2D window."""
        ...

    def folded_render_columns(self) -> str:
        """The render rows folded into one row (render_triangles.py): count, object ids (a
        comma list), gml_ids and classes (U+001F lists), triangle counts (a comma list), all
        BLOBs concatenated, count of materials, min and max LOD (-1 for NULL)."""
        ...


class SqlDatabase:
    """The lookups every backend answers with the same SQL (through its own ``query``)."""

    path: Path | str

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple]:
        raise NotImplementedError

    def in_values(self, values: Sequence[int] | Sequence[str]) -> tuple[str, Any]:
        raise NotImplementedError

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
        values, param = self.in_values(wanted)
        rows = self.query(f"SELECT id, gml_id, class FROM objects WHERE id IN ({values})", (param,))
        return {r[0]: (r[1], r[2]) for r in rows}


# scheme → (module, class): imported only when a database of that scheme is opened, so the
# SpatiaLite path never needs the PostgreSQL driver.
_BACKENDS: dict[str, tuple[str, str]] = {
    "postgresql": ("cityar_store.postgis_connection", "PostgisConnection"),
    "postgres": ("cityar_store.postgis_connection", "PostgisConnection"),
}
# Schemes naming a SpatiaLite file (as does a string with no scheme).
FILE_SCHEMES = ("sqlite", "file")


def register_backend(scheme: str, module: str, class_name: str) -> None:
    """Open ``scheme://…`` databases with ``module.class_name(db_string)``."""
    _BACKENDS[scheme] = (module, class_name)


def url_scheme(db: str | Path) -> str | None:
    """The scheme of a ``scheme://`` or ``scheme:`` database string; None for a plain path."""
    text = str(db)
    scheme, colon, _ = text.partition(":")
    if not colon or isinstance(db, Path) or len(scheme) < 2 or not scheme.isidentifier():
        return None  # a plain path (a one-letter "scheme" is a Windows drive)
    return scheme.lower()


def is_database_url(db: str | Path) -> bool:
    """Whether ``db`` names a server database (any registered scheme but a file's)."""
    return url_scheme(db) in _BACKENDS


def open_database(db: str | Path) -> StoreDatabase:
    """The backend for ``db``: a SpatiaLite file (a path, ``sqlite:PATH``, ``file:PATH``) or a
    registered server scheme; StoreError for an unknown scheme or an unreachable database."""
    from cityar_store.store_connection import StoreConnection

    scheme = url_scheme(db)
    if scheme is None:
        return StoreConnection(Path(db))
    if scheme in FILE_SCHEMES:
        rest = str(db).split(":", 1)[1]
        return StoreConnection(Path(rest[2:] if rest.startswith("//") else rest))
    if scheme not in _BACKENDS:
        known = ", ".join(f"{s}://" for s in _BACKENDS)
        raise StoreError(
            f"{db}: unknown database scheme {scheme!r} (a SpatiaLite file's path, or {known})"
        )
    module, class_name = _BACKENDS[scheme]
    backend: Callable[[str], StoreDatabase] = getattr(importlib.import_module(module), class_name)
    return backend(str(db))
