"""Import CityGML / CityJSON files and terrain points into a city database, atomically.

A new database (or ``replace``) is written into a temporary file beside the target and moved over
it with ``os.replace`` only when everything succeeded. An append writes into the target itself,
in one SQLite transaction with a rollback journal: the file is never copied (an append costs what
it adds, not the database's size), and a failed or interrupted (killed) append is rolled back, by
this process or by the next one that opens the file, to the target byte-identical as before. The
geometries R*Tree's entries wait in a scratch file beside it during the load (rtree_pack.py),
deleted either way.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import datetime as dt
import gc
import hashlib
import json
import os
import sqlite3
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyproj
from tqdm import tqdm

from cityar_import import schema
from cityar_import.cityjson_reader import is_cityjson
from cityar_import.database_finish import NewRows, analyze, finish_database, new_rows_from
from cityar_import.database_writer import FirstIds, first_free_ids, point_wkb
from cityar_import.errors import CityImportError
from cityar_import.polygon_rows import PolygonBatch, PolygonStats, PolygonWriter
from cityar_import.row_stream import (
    IMPORT_GC_THRESHOLD,
    Done,
    Header,
    WriterStart,
    citygml_rows,
    worker_rows,
)
from cityar_import.rtree_pack import PackedRTree
from cityar_import.spatialite import connect_spatialite
from cityar_import.srs import horizontal_epsg, vertical_epsg
from cityar_import.terrain_reader import read_terrain_points

# Files at least this large are read in a worker process (row_stream.py): a fork costs ~10 ms, and
# below a few MB the two cores have too little to share.
WORKER_MIN_BYTES = 4 << 20


def _unchanged(value: object) -> object:
    return value


# sqlite3 binds int, float and str directly but looks every other parameter up for an adapter,
# which for None and bytes ends in a failed attribute lookup that raises and clears an
# AttributeError: 0.6 µs a None, more than the rest of its binding, in rows that are a third None.
# A registered adapter is found by a dict lookup instead (×50 tiles: importer CPU in the load
# -11 to -13 %). Binding the value unchanged, it changes nothing else.
sqlite3.register_adapter(type(None), _unchanged)
sqlite3.register_adapter(bytes, _unchanged)


@dataclass
class FileSummary:
    """What one source file contributed."""

    path: Path
    kind: str
    size_bytes: int
    seconds: float = 0.0
    version: str | None = None
    srs_name: str | None = None
    classes: Counter[str] = field(default_factory=Counter)
    polygons: int = 0
    invalid_polygons: int = 0
    triangles: int = 0
    terrain_triangles: int = 0
    terrain_points: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    warnings: Counter[str] = field(default_factory=Counter)
    invalid_reasons: Counter[str] = field(default_factory=Counter)


@dataclass
class ImportSummary:
    """The whole import: per-file summaries, database-wide warnings, wall time."""

    db: Path | str
    files: list[FileSummary] = field(default_factory=list)
    warnings: Counter[str] = field(default_factory=Counter)
    seconds: float = 0.0
    srid: int = 0
    origin: list[float] = field(default_factory=list)


# Said plainly with the SRID-0 warning: not an error, but the tracker cannot use GNSS there.
_LOCAL_CRS = " (taken as a local CRS in metres: GNSS positions cannot be placed in this model)"


class _Session:
    """One import run over an open temporary database."""

    def __init__(
        self,
        conn: sqlite3.Connection,
        summary: ImportSummary,
        progress: bool,
        scratch: Path,
        id_floor: FirstIds | None = None,
    ) -> None:
        self.conn = conn
        self.id_floor = id_floor
        self.summary = summary
        self.progress = progress
        self.srid: int | None = schema.get_metadata(conn, "srid")  # type: ignore[assignment]
        origin = schema.get_metadata(conn, "origin")
        self.origin = None if origin is None else np.array(origin, dtype=np.float64)
        self.suspended_triggers: dict[str, str] = {}
        self.spatial_index = PackedRTree(scratch, schema.GEOMETRIES_RTREE)
        # Checksums in a thread, started once a file is read: hashlib lets go of the GIL, so they
        # run beside the finish (SQLite lets go of it too), which leaves the second core idle.
        self._hashing = concurrent.futures.ThreadPoolExecutor(max_workers=1)
        self._stop_hashing = threading.Event()
        self._checksums: list[tuple[int, concurrent.futures.Future[str]]] = []
        # By city model id, the union of the bboxes of the objects loaded (database_finish.py).
        self._model_content: dict[int, tuple[float, ...]] = {}
        # An append's finish reads only the rows past these (database_finish.py).
        self.new_rows: NewRows | None = None
        if self.srid is not None:
            self.new_rows = new_rows_from(conn)
            # An append: tables this importer has and the database (an older one) lacks.
            schema.create_tables(conn, self.srid)
            self._tables_ready()

    def _tables_ready(self) -> None:
        # Indices first: creating the spatial index (re)creates the triggers suspended here.
        schema.create_indices(self.conn, dense=False)
        self.suspended_triggers = schema.suspend_geometry_triggers(self.conn)

    def _source_file(self, path: Path, kind: str) -> int:
        cur = self.conn.execute(
            "INSERT INTO source_files(path, size_bytes, sha256, kind, imported_at) "
            "VALUES (?, ?, '', ?, ?)",
            (
                str(path.resolve()),
                path.stat().st_size,
                kind,
                dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            ),
        )
        return int(cur.lastrowid)

    def _fix_crs(self, path: Path, srs_names: Counter[str], fs: FileSummary) -> int:
        names = [n for n, _ in srs_names.most_common()]
        fs.srs_name = names[0] if names else None
        srid = None
        for name in names:
            srid = horizontal_epsg(name)
            if srid is not None:
                break
        if srid is None:
            srid = 0
            fs.warnings[
                f"unknown CRS {fs.srs_name!r}: kept verbatim, SRID 0{_LOCAL_CRS}"
                if fs.srs_name
                else f"no srsName in the file: SRID 0 (CRS unknown){_LOCAL_CRS}"
            ] += 1
        if srid and pyproj.CRS.from_epsg(srid).is_geographic:
            fs.warnings[
                f"EPSG:{srid} is geographic: the map frame and areas are in degrees, not metres"
            ] += 1
        if len({horizontal_epsg(n) for n in names}) > 1:
            fs.warnings[f"several CRS spellings in one file: {names}; using SRID {srid}"] += 1
        if self.srid is None:
            self.srid = srid
            schema.create_tables(self.conn, srid)
            self._tables_ready()
            schema.set_metadata(self.conn, "srid", srid)
            schema.set_metadata(self.conn, "srs_name", fs.srs_name)
            verticals = (vertical_epsg(n) for n in names)
            schema.set_metadata(self.conn, "vertical_srid", next(filter(None, verticals), 0))
        elif srid != self.srid:
            raise CityImportError(
                f"{path}: its CRS (SRID {srid}, {fs.srs_name!r}) differs from the "
                f"database's (SRID {self.srid}); import it into a separate database"
            )
        return srid

    def citygml(self, path: Path, worker: bool) -> FileSummary:
        kind = "cityjson" if is_cityjson(path) else "citygml"
        fs = FileSummary(path=path, kind=kind, size_bytes=path.stat().st_size)
        start = time.perf_counter()
        bar = tqdm(
            total=fs.size_bytes,
            unit="B",
            unit_scale=True,
            desc=path.name,
            disable=not self.progress,
            file=sys.stderr,
            mininterval=0.5,
        )
        stream = worker_rows(path) if worker else citygml_rows(path)
        if self.srid is None:
            # While the worker reads the first features: the SRID has to wait for them, this not.
            schema.init_spatial_metadata(self.conn)
        source_file_id = 0
        polygon_writer: PolygonWriter | None = None
        try:
            message = next(stream)
            while not isinstance(message, Done):
                if isinstance(message, Header):
                    answer = self._writer_start(path, message, fs)
                    source_file_id = answer.source_file_id
                    polygon_writer = PolygonWriter(
                        self.conn.executemany,
                        self.spatial_index.add,
                        srid=answer.srid,
                        origin=answer.origin,
                        source_file_id=source_file_id,
                        first_geometry_id=answer.first_ids.geometry,
                    )
                    message = stream.send(answer)
                    continue
                for statement in message.statements:
                    if isinstance(statement, PolygonBatch):
                        assert polygon_writer is not None  # the header came first
                        polygon_writer.write(statement)
                    else:
                        self.conn.executemany(*statement)
                bar.update(message.bytes_read - bar.n)
                bar.set_postfix(objects=message.n_objects, refresh=False)
                message = next(stream)
        finally:
            stream.close()
            bar.close()
        self._checksum(source_file_id, path)
        stats = polygon_writer.stats if polygon_writer is not None else PolygonStats()
        if polygon_writer is not None:
            self._model_content.update(polygon_writer.model_content)
        fs.version = message.version
        fs.classes = message.classes
        fs.polygons = stats.polygons
        fs.invalid_polygons = stats.invalid_polygons
        fs.triangles = stats.triangles
        fs.terrain_triangles = stats.terrain_triangles
        fs.skipped = message.skipped
        fs.invalid_reasons = stats.invalid_reasons
        self._bookkeeping(source_file_id, fs, stats.invalid_example)
        fs.seconds = time.perf_counter() - start
        return fs

    def _writer_start(self, path: Path, header: Header, fs: FileSummary) -> WriterStart:
        srid = self._fix_crs(path, header.srs_names, fs)
        if self.origin is None:
            first = header.first_point
            self.origin = np.zeros(3) if first is None else np.floor(first)
            schema.set_metadata(self.conn, "origin", [float(v) for v in self.origin])
        return WriterStart(
            srid=srid,
            origin=self.origin,
            source_file_id=self._source_file(path, fs.kind),
            first_ids=self._first_ids(),
        )

    def _first_ids(self) -> FirstIds:
        free = first_free_ids(self.conn)
        if self.id_floor is None:
            return free
        floor = self.id_floor
        return FirstIds(
            max(free.object, floor.object),
            max(free.geometry, floor.geometry),
            max(free.appearance, floor.appearance),
        )

    def _checksum(self, file_id: int, path: Path) -> None:
        self._checksums.append((file_id, self._hashing.submit(_sha256, path, self._stop_hashing)))

    def _store_checksums(self) -> None:
        """Wait for the files' checksums and store them in ``source_files``."""
        self.conn.executemany(
            "UPDATE source_files SET sha256 = ? WHERE id = ?",
            [(future.result(), file_id) for file_id, future in self._checksums],
        )

    def finish(self, theme: str | None = None) -> Counter[str]:
        """Settle the whole database once every file is in (``theme``: the appearance theme
        to apply, None the first); returns database-wide warnings."""
        conn = self.conn
        last_loaded = conn.execute("SELECT coalesce(max(id), 0) FROM geometries").fetchone()[0]
        self.spatial_index.start(conn)
        rtree_trigger = self.suspended_triggers.pop(schema.GEOMETRIES_RTREE_TRIGGER, None)
        schema.restore_triggers(conn, self.suspended_triggers.values())
        warnings = finish_database(conn, self._model_content, theme, self.new_rows)
        self.spatial_index.install(conn)
        # The polygons the finish copied (xlink:href), indexed as SpatiaLite's trigger does.
        conn.execute(
            "SELECT RTreeAlign(?, id, geom) FROM geometries WHERE id > ?",
            (schema.GEOMETRIES_RTREE, last_loaded),
        ).fetchall()
        if rtree_trigger is not None:
            schema.restore_triggers(conn, [rtree_trigger])
        self._store_checksums()
        analyze(conn)
        return warnings

    def close(self) -> None:
        """Stop the checksum and packing threads, drop the scratch file (the import is over, or
        failed)."""
        self._stop_hashing.set()
        self._hashing.shutdown(wait=False)
        self.spatial_index.close()

    def _bookkeeping(self, file_id: int, fs: FileSummary, examples: dict[str, str]) -> None:
        versions = schema.get_metadata(self.conn, "citygml_versions", []) or []
        if fs.version and fs.version not in versions:
            schema.set_metadata(self.conn, "citygml_versions", [*versions, fs.version])
        summary = {
            "classes": dict(fs.classes),
            "polygons": fs.polygons,
            "invalid_polygons": fs.invalid_polygons,
            "triangles": fs.triangles,
            "terrain_triangles": fs.terrain_triangles,
            "skipped": dict(fs.skipped),
        }
        self.conn.execute(
            "UPDATE source_files SET citygml_version = ?, srs_name = ?, summary = ? WHERE id = ?",
            (fs.version, fs.srs_name, json.dumps(summary), file_id),
        )
        rows = [(file_id, f"skipped {name}", n, None) for name, n in fs.skipped.items()]
        rows += [
            (file_id, f"invalid polygon: {reason}", n, examples.get(reason))
            for reason, n in fs.invalid_reasons.items()
        ]
        rows += [(file_id, w, n, None) for w, n in fs.warnings.items()]
        self.conn.executemany("INSERT INTO import_messages VALUES (?, ?, ?, ?)", rows)

    def terrain(self, path: Path) -> FileSummary:
        fs = FileSummary(path=path, kind="terrain", size_bytes=path.stat().st_size)
        start = time.perf_counter()
        if self.srid is None:
            self.srid = 0
            schema.create_tables(self.conn, 0)
            self._tables_ready()
            schema.set_metadata(self.conn, "srid", 0)
            fs.warnings["terrain imported before any CityGML: SRID 0 (CRS unknown)"] += 1
        file_id = self._source_file(path, "terrain")
        for chunk in read_terrain_points(path):
            if self.origin is None:
                self.origin = np.floor(chunk[0])
                schema.set_metadata(self.conn, "origin", [float(v) for v in self.origin])
            local = chunk - self.origin
            self.conn.executemany(
                "INSERT INTO terrain_points(source_file_id, x_map_m, y_map_m, z_map_m, geom) "
                "VALUES (?, ?, ?, ?, GeomFromWKB(?, ?))",
                [
                    (file_id, *m, point_wkb(p), self.srid)
                    for m, p in zip(local.tolist(), chunk, strict=True)
                ],
            )
            fs.terrain_points += len(chunk)
        self.conn.execute(
            "UPDATE source_files SET summary = ? WHERE id = ?",
            (json.dumps({"terrain_points": fs.terrain_points}), file_id),
        )
        self._checksum(file_id, path)
        fs.seconds = time.perf_counter() - start
        return fs


def _sha256(path: Path, stop: threading.Event) -> str:
    """The file's SHA-256 (hex), or a partial one once ``stop`` is set (the import failed)."""
    digest = hashlib.sha256()
    with path.open("rb") as f:
        while not stop.is_set() and (chunk := f.read(1 << 20)):
            digest.update(chunk)
    return digest.hexdigest()


def import_files(
    citygml: list[Path],
    db: Path,
    *,
    terrain: list[Path] | None = None,
    replace: bool = False,
    progress: bool = True,
    on_file: Callable[[FileSummary], None] | None = None,
    worker: bool | None = None,
    theme: str | None = None,
    id_floor: FirstIds | None = None,
) -> ImportSummary:
    """Import ``citygml`` files (and ``terrain`` point files) into ``db``; atomic.

    Without ``replace`` an existing database is appended to (same CRS required); with it the
    database is rebuilt from these files. Raises CityImportError (the target is then unchanged).
    ``worker``: read CityGML in a worker process (None: files of at least WORKER_MIN_BYTES); the
    database comes out the same either way. ``theme``: the appearance theme that becomes the
    polygons' materials and textures (None: the first in the files). ``id_floor``: the
    object, polygon and appearance ids start at least there (a staging database of rows to be
    appended elsewhere: postgis_import.py).
    """
    terrain = terrain or []
    for path in [*citygml, *terrain]:
        if not path.is_file():
            raise CityImportError(f"{path}: no such file")
    if not citygml and not terrain:
        raise CityImportError("nothing to import: give CityGML files and/or --terrain files")
    db = Path(db)
    if not db.parent.is_dir():
        raise CityImportError(f"{db}: the folder {db.parent} does not exist")
    start = time.perf_counter()
    append = db.exists() and not replace
    tmp = db.with_name(f".{db.name}.{os.getpid()}.importing")
    target = db if append else tmp
    summary = ImportSummary(db=db)
    gc_threshold = gc.get_threshold()
    gc.set_threshold(IMPORT_GC_THRESHOLD, *gc_threshold[1:])
    try:
        conn = connect_spatialite(target)
        try:
            if append:
                _begin_append(conn, db)
            else:
                # The temporary file is thrown away on any failure, so it needs neither a
                # rollback journal nor syncing.
                conn.execute("PRAGMA synchronous = OFF")
                conn.execute("PRAGMA journal_mode = OFF")
            conn.execute("PRAGMA cache_size = -8000")
            scratch = db.with_name(f".{db.name}.{os.getpid()}.rtree")
            session = _Session(conn, summary, progress, scratch, id_floor)
            with contextlib.closing(session):
                for path in citygml:
                    use_worker = (
                        path.stat().st_size >= WORKER_MIN_BYTES if worker is None else worker
                    )
                    fs = session.citygml(path, use_worker)
                    summary.files.append(fs)
                    if on_file is not None:
                        on_file(fs)
                for path in terrain:
                    fs = session.terrain(path)
                    summary.files.append(fs)
                    if on_file is not None:
                        on_file(fs)
                summary.warnings = session.finish(theme)
                conn.executemany(
                    "INSERT INTO import_messages VALUES (NULL, ?, ?, NULL)",
                    list(summary.warnings.items()),
                )
                summary.srid = int(session.srid or 0)
                summary.origin = [
                    float(v) for v in (session.origin if session.origin is not None else [])
                ]
            conn.commit()
        finally:
            # An append not committed is rolled back here (or, killed, by the next opener).
            conn.close()
        if not append:
            os.replace(tmp, db)
    except sqlite3.Error as err:
        _discard(tmp, append)
        raise CityImportError(f"{db}: database error during the import: {err}") from None
    except OSError as err:
        _discard(tmp, append)
        raise CityImportError(f"{db}: {err.strerror or err} during the import") from None
    except BaseException:
        _discard(tmp, append)
        raise
    finally:
        gc.set_threshold(*gc_threshold)
    summary.seconds = time.perf_counter() - start
    return summary


# How long an append waits for readers of the database (store nodes) to let go of it (ms).
APPEND_BUSY_TIMEOUT_MS = 60_000


def _begin_append(conn: sqlite3.Connection, db: Path) -> None:
    """Open the append's one transaction on the target itself (see the module docstring)."""
    mode = conn.execute("PRAGMA journal_mode").fetchone()[0].lower()
    if mode in ("off", "memory"):
        # A journal off would leave a killed append half-written.
        conn.execute("PRAGMA journal_mode = DELETE")
    conn.execute(f"PRAGMA busy_timeout = {APPEND_BUSY_TIMEOUT_MS}")
    # Explicit: sqlite3 opens no transaction before DDL, and the append drops and recreates the
    # geometry triggers, which must roll back with the rows.
    conn.execute("BEGIN IMMEDIATE")
    if schema.get_metadata(conn, "schema_version") is None:
        raise CityImportError(
            f"{db} exists but is not a city database; use --replace to overwrite it"
        )


def _discard(tmp: Path, append: bool) -> None:
    """Remove the temporary file of a failed new import (an append has none)."""
    if not append:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
