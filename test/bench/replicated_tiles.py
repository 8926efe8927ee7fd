"""A city database of many tiles made from one imported tile by replicating its rows in SQL,
for the scale bench: importing 16 GB of GML is hours here, replicating rows minutes.

Copy k of the tile (k = 1 … n-1; copy 0 is the tile as imported) sits on a grid of ``spacing_m``
cells (as the real 1 km tiles do): every x bbox column, polygon and triangle moved by
``dx = (k mod g) · spacing_m``, y by ``dy = (k div g) · spacing_m`` (g = ⌈√n⌉); object ids offset
by k × the tile's largest object id, polygon ids by k × its largest polygon id (likewise
``geometry_refs``), every gml:id suffixed ``~t<k>`` and the city model named ``<name>~t<k>``. The
triangles (float32, map) are shifted in numpy. What is not replicated: ``source_files`` and
``import_messages`` (one import), appearances (the tile has none: refused otherwise). Both
backends get the same rows; the indices are built after the rows, as an import builds them.
"""

from __future__ import annotations

import math
import shutil
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cityar_import import schema
from cityar_import.database_finish import analyze
from cityar_import.postgis_schema import SCHEMA, city_tables
from cityar_import.rtree_pack import PackedRTree
from cityar_import.spatialite import connect_spatialite

_OBJECT_ID_COLUMNS = frozenset(
    {"parent_id", "city_model_id", "building_id", "building_part_id", "room_id", "object_id",
     "relief_id", "group_id", "owner_id"}
)  # fmt: skip
_GML_ID_COLUMNS = frozenset(
    {"gml_id", "parent_gml_id", "object_gml_id", "aggregate_gml_id", "target_gml_id",
     "member_gml_id"}
)  # fmt: skip
_NOT_REPLICATED = frozenset({"metadata", "source_files", "import_messages"})
# PostGIS: the copies a statement makes (a batch), as columns named as the offsets.
_PG_BATCH = 1000
_PG_COPIES = (
    "SELECT k, mod(k, %(grid)s::bigint) * %(spacing)s::float8 AS dx, "
    "(k / %(grid)s::bigint) * %(spacing)s::float8 "
    "AS dy, k * %(objects)s::bigint AS obj, k * %(geometries)s::bigint AS geo, "
    "k * %(geometry_refs)s::bigint AS ref, '~t' || k AS suffix "
    "FROM generate_series(%(first)s::bigint, %(last)s::bigint) k"
)


@dataclass(frozen=True)
class Copy:
    """One copy of the tile: its offsets (m, ids) and gml:id suffix."""

    k: int
    dx_m: float
    dy_m: float
    object_offset: int
    geometry_offset: int
    ref_offset: int

    @property
    def suffix(self) -> str:
        return f"~t{self.k}"

    def params(self) -> dict[str, Any]:
        return {
            "dx": self.dx_m, "dy": self.dy_m, "obj": self.object_offset,
            "geo": self.geometry_offset, "ref": self.ref_offset, "suffix": self.suffix,
        }  # fmt: skip


def copies_of(n: int, spacing_m: float, maxima: dict[str, int]) -> Iterator[Copy]:
    """Copies 1 … n-1 (``maxima``: the tile's largest object, polygon and reference ids)."""
    grid = math.ceil(math.sqrt(n))
    for k in range(1, n):
        yield Copy(
            k, (k % grid) * spacing_m, (k // grid) * spacing_m,
            k * maxima["objects"], k * maxima["geometries"], k * maxima["geometry_refs"],
        )  # fmt: skip


def _expression(table: str, column: str, mark: Any) -> str:
    """The SELECT expression of ``column`` in a copy (``mark(name)``: the dialect's parameter)."""
    if (table == "geometries" and column == "id") or column in ("copy_of", "geometry_id"):
        return f"t.{column} + {mark('geo')}"
    if table == "geometry_refs" and column == "id":
        return f"t.{column} + {mark('ref')}"
    if column == "id" or column in _OBJECT_ID_COLUMNS:
        return f"t.{column} + {mark('obj')}"
    if column in _GML_ID_COLUMNS or (table == "city_models" and column == "name"):
        return f"t.{column} || CAST({mark('suffix')} AS text)"
    if column in ("min_x", "max_x"):
        return f"t.{column} + {mark('dx')}"
    if column in ("min_y", "max_y"):
        return f"t.{column} + {mark('dy')}"
    if column == "geom":
        return f"ST_Translate(t.geom, {mark('dx')}, {mark('dy')}, 0)"
    return f"t.{column}"


def shift_triangles(blob: bytes, dx_m: float, dy_m: float) -> bytes:
    """float32 (x, y, z) triples (map, m) moved by (dx, dy)."""
    xyz = np.frombuffer(blob, "<f4").reshape(-1, 3).astype(np.float64)
    xyz[:, 0] += dx_m
    xyz[:, 1] += dy_m
    return xyz.astype("<f4").tobytes()


class _TileTriangles:
    """The tile's ``render_triangles`` rows, inserted again per copy with their triangles
    shifted in one numpy operation (a SQL function a row cost 4× as much)."""

    def __init__(self, conn: sqlite3.Connection) -> None:
        self.columns = [r[1] for r in conn.execute("PRAGMA table_info(render_triangles)")]
        self.rows = conn.execute(
            f"SELECT {', '.join(self.columns)} FROM render_triangles ORDER BY geometry_id"
        ).fetchall()
        blob = self.columns.index("vertices_map")
        self.xyz = np.frombuffer(b"".join(r[blob] for r in self.rows), "<f4").reshape(-1, 3)
        self.ends = np.cumsum([len(r[blob]) for r in self.rows])
        self.marks = ", ".join("?" * len(self.columns))

    def insert(self, conn: sqlite3.Connection, copy: Copy) -> None:
        shifted = self.xyz.astype(np.float64) + np.array([copy.dx_m, copy.dy_m, 0.0])
        raw = shifted.astype("<f4").tobytes()
        starts = np.concatenate([[0], self.ends[:-1]])
        offsets = [
            copy.geometry_offset if c == "geometry_id"
            else copy.object_offset if c in _OBJECT_ID_COLUMNS else None
            for c in self.columns
        ]  # fmt: skip
        rows = []
        for row, a, b in zip(self.rows, starts.tolist(), self.ends.tolist(), strict=True):
            values = [
                raw[a:b] if c == "vertices_map"
                else v + off if off is not None and v is not None else v
                for c, v, off in zip(self.columns, row, offsets, strict=True)
            ]  # fmt: skip
            rows.append(values)
        conn.executemany(f"INSERT INTO render_triangles VALUES ({self.marks})", rows)


def _tile_maxima(query: Any) -> dict[str, int]:
    return {
        t: int(query(f"SELECT coalesce(max(id), 0) FROM {t}")) for t in
        ("objects", "geometries", "geometry_refs")
    }  # fmt: skip


def replicate_spatialite(tile_db: Path, out: Path, n: int, spacing_m: float = 1000.0) -> None:
    """``out``: the SpatiaLite city database ``tile_db`` replicated into ``n`` copies."""
    tmp = out.with_name(out.name + ".building")
    shutil.copyfile(tile_db, tmp)
    conn = connect_spatialite(tmp)
    try:
        for pragma in ("journal_mode = OFF", "synchronous = OFF", "cache_size = -400000"):
            conn.execute(f"PRAGMA {pragma}")
        if conn.execute("SELECT count(*) FROM appearances").fetchone()[0]:
            raise ValueError(f"{tile_db}: a tile with appearances is not replicated here")
        maxima = _tile_maxima(lambda sql: conn.execute(sql).fetchone()[0])
        tables = [
            t for t in city_tables(conn)
            if t not in _NOT_REPLICATED and conn.execute(f"SELECT 1 FROM {t} LIMIT 1").fetchone()
        ]  # fmt: skip
        indices = [
            (name, sql) for name, sql in conn.execute(
                "SELECT name, sql FROM sqlite_master WHERE type = 'index' AND sql IS NOT NULL"
            )
        ]  # fmt: skip
        for name, _ in indices:
            conn.execute(f'DROP INDEX "{name}"')
        triggers = schema.suspend_geometry_triggers(conn)
        statements = []
        for table in tables:
            if table == "render_triangles":
                continue
            columns = [r[1] for r in conn.execute(f"PRAGMA table_info({table})")]
            exprs = [_expression(table, c, lambda name: f":{name}") for c in columns]
            # The tile's rows are the first rowids: a range scan, whatever the copies added.
            top = conn.execute(f"SELECT max(rowid) FROM {table}").fetchone()[0]
            statements.append(
                f"INSERT INTO {table} ({', '.join(columns)}) SELECT {', '.join(exprs)} "
                f"FROM {table} t WHERE t.rowid <= {top}"
            )
        boxes = conn.execute("SELECT * FROM object_bbox_rtree").fetchall()
        mbr = conn.execute(
            "SELECT id, MbrMinX(geom), MbrMinY(geom), MbrMaxX(geom), MbrMaxY(geom) "
            "FROM geometries WHERE geom IS NOT NULL ORDER BY id"
        ).fetchall()
        ids = np.array([r[0] for r in mbr], np.int64)
        bounds = np.array([r[1:] for r in mbr], np.float64)
        render = _TileTriangles(conn)
        spatial_index = PackedRTree(out.with_name(out.name + ".rtree"), schema.GEOMETRIES_RTREE)
        try:
            for copy in copies_of(n, spacing_m, maxima):
                params = copy.params()
                for statement in statements:
                    conn.execute(statement, params)
                conn.executemany(
                    "INSERT INTO object_bbox_rtree VALUES (?, ?, ?, ?, ?, ?, ?)",
                    [(i + copy.object_offset, x0 + copy.dx_m, x1 + copy.dx_m, y0 + copy.dy_m,
                      y1 + copy.dy_m, z0, z1) for i, x0, x1, y0, y1, z0, z1 in boxes],
                )  # fmt: skip
                render.insert(conn, copy)
                shift = np.array([copy.dx_m, copy.dy_m, copy.dx_m, copy.dy_m])
                spatial_index.add(ids + copy.geometry_offset, bounds + shift)
            spatial_index.start(conn)
            spatial_index.install(conn)
        finally:
            spatial_index.close()
        for _, sql in indices:
            conn.execute(sql)
        schema.restore_triggers(conn, triggers.values())
        bbox = conn.execute(
            "SELECT min(min_x), min(min_y), min(min_z), max(max_x), max(max_y), max(max_z) "
            "FROM city_models"
        ).fetchone()
        schema.set_metadata(conn, "bbox", list(bbox))
        analyze(conn)
        conn.commit()
    finally:
        conn.close()
    tmp.replace(out)


def replicate_postgis(url: str, n: int, spacing_m: float = 1000.0) -> None:
    """The PostGIS city database at ``url`` (one tile, imported) replicated into ``n`` copies,
    server-side (one INSERT … SELECT a table and copy; the triangles streamed with COPY)."""
    import psycopg

    with psycopg.connect(url) as pg, pg.cursor() as cur:
        cur.execute(f"SET search_path = {SCHEMA}, public")
        tables = [
            r[0] for r in cur.execute(
                "SELECT table_name FROM information_schema.tables WHERE table_schema = %s "
                "ORDER BY table_name", (SCHEMA,),
            ).fetchall()
        ]  # fmt: skip
        if cur.execute("SELECT count(*) FROM appearances").fetchone()[0]:
            raise ValueError("a tile with appearances is not replicated here")
        maxima = _tile_maxima(lambda sql: cur.execute(sql).fetchone()[0])
        indices = cur.execute(
            "SELECT i.indexname, i.indexdef FROM pg_indexes i WHERE i.schemaname = %s AND NOT "
            "EXISTS (SELECT 1 FROM pg_constraint c WHERE c.conname = i.indexname)",
            (SCHEMA,),
        ).fetchall()
        for name, _ in indices:
            cur.execute(f'DROP INDEX "{name}"')
        statements = []
        for table in tables:
            if table in _NOT_REPLICATED or table == "render_triangles":
                continue
            if cur.execute(f"SELECT 1 FROM {table} LIMIT 1").fetchone() is None:
                continue
            columns = [
                r[0] for r in cur.execute(
                    "SELECT column_name FROM information_schema.columns WHERE table_schema = %s "
                    "AND table_name = %s ORDER BY ordinal_position", (SCHEMA, table),
                ).fetchall()
            ]  # fmt: skip
            exprs = [
                "ST_Translate(t.bbox, c.dx, c.dy)" if c == "bbox"
                else _expression(table, c, lambda name: f"c.{name}")
                for c in columns
            ]  # fmt: skip
            # The tile's rows (by their largest id), each joined to a batch of copies.
            bound = next(c for c in ("id", "geometry_id", "object_id") if c in columns)
            top = cur.execute(f"SELECT max({bound}) FROM {table}").fetchone()[0]
            statements.append(
                f"INSERT INTO {table} ({', '.join(columns)}) SELECT {', '.join(exprs)} "
                f"FROM ({_PG_COPIES}) c CROSS JOIN {table} t WHERE t.{bound} <= {top}"
            )
        render_columns = [
            r[0] for r in cur.execute(
                "SELECT column_name FROM information_schema.columns WHERE table_schema = %s "
                "AND table_name = 'render_triangles' ORDER BY ordinal_position", (SCHEMA,),
            ).fetchall()
        ]  # fmt: skip
        render = cur.execute(f"SELECT {', '.join(render_columns)} FROM render_triangles").fetchall()
        pg.commit()
        grid = math.ceil(math.sqrt(n))
        for first in range(1, n, _PG_BATCH):
            params = {"first": first, "last": min(n - 1, first + _PG_BATCH - 1), "grid": grid,
                      "spacing": spacing_m, **maxima}  # fmt: skip
            for statement in statements:
                cur.execute(statement, params)
            pg.commit()
        for copy in copies_of(n, spacing_m, maxima):
            with cur.copy(f"COPY render_triangles ({', '.join(render_columns)}) FROM STDIN") as cp:
                for row in render:
                    cp.write_row([
                        _render_value(c, v, copy) for c, v in zip(render_columns, row, strict=True)
                    ])  # fmt: skip
            if copy.k % 500 == 0:
                pg.commit()
        pg.commit()
        for _, sql in indices:
            cur.execute(sql)
        cur.execute(
            "UPDATE metadata SET value = (SELECT json_build_array(min(min_x), min(min_y), "
            "min(min_z), max(max_x), max(max_y), max(max_z))::text FROM city_models) "
            "WHERE key = 'bbox'"
        )
        pg.commit()
        for table in tables:
            cur.execute(f"ANALYZE {table}")
        pg.commit()


def _render_value(column: str, value: Any, copy: Copy) -> Any:
    if column == "vertices_map":
        return shift_triangles(bytes(value), copy.dx_m, copy.dy_m)
    if column == "geometry_id":
        return value + copy.geometry_offset
    if column in _OBJECT_ID_COLUMNS and value is not None:
        return value + copy.object_offset
    return value


def sqlite_rows(conn: sqlite3.Connection, table: str) -> int:
    """Rows of a table (for the bench's report)."""
    return int(conn.execute(f"SELECT count(*) FROM {table}").fetchone()[0])
