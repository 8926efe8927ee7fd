"""One CityGML or CityJSON file -> a stream of database rows, made here or in a worker process.

Reading (lxml, the Python walk over the elements) and the object rows are :func:`citygml_rows`, a
generator of messages; the importer runs the statements it yields, parses the coordinates of the
polygon batches among them, completes their objects' bboxes, triangulates them into rows
(polygon_rows.py) and runs the SQLite inserts. The reader bounds the import: what can wait for the
importer does (the coordinates: ×150 tiles, reader CPU −1.7 s, the importer's +0.9 s).
:func:`worker_rows` runs the same generator in a forked worker process and passes its messages over
a pipe, from a sending thread with a short queue, so the two parts use two cores (the rows pickle
at ~2 µs a row, the records with their numpy rings would cost 10×). While the importer is behind
(messages wait in the queue) the worker triangulates the batches itself: the work splits evenly
whichever side the file or the machine makes slower.

The protocol, identical in both: first a :class:`Header` (the file's srsNames and first point),
answered with a :class:`WriterStart` (SRID, origin, ids — what only the database knows); then
:class:`Rows` messages; last a :class:`Done`. The worker does not wait idle for the answer (the
importer creates the database's tables meanwhile, ~0.15 s): it answers the Header with None
itself and reads on, holding the batches, asking with :class:`AwaitingStart` after each whether
the answer has come (never when the Header was answered at once). An error in the worker is
re-raised in the importer with its type and message (CityImportError and its subclass), so a
worker changes no failure mode.
"""

from __future__ import annotations

import contextlib
import gc
import multiprocessing
import queue
import threading
import traceback
from collections import Counter
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from pathlib import Path

import numpy as np

from cityar_import.citygml_reader import CityGMLReader, FeatureBatch
from cityar_import.cityjson_reader import CityJSONReader, is_cityjson
from cityar_import.database_writer import DatabaseWriter, FirstIds, PolygonSink, RowSink
from cityar_import.errors import CityImportError
from cityar_import.gml_geometry import polygon_rings
from cityar_import.polygon_rows import PolygonBatch

# Batches held back until the origin can be fixed (an envelope or a first polygon is seen).
MAX_HELD_BATCHES = 1000
# Bytes of the file a worker reads on after its Header while the importer prepares the database.
READ_AHEAD_BYTES = 2 << 20
# Messages the worker queues for sending while the importer is busy (each ~1 MB pickled).
OUTBOX_MESSAGES = 3
# A Rows message goes out at least this often (bytes of the file), for the progress bar.
_PROGRESS_BYTES = 1 << 20
# The youngest-generation collection threshold during an import (CPython's default is 700): reader
# and writer allocate millions of short-lived, acyclic objects (elements, records, arrays, rows)
# that reference counting frees; collecting every 700 of them cost ~5 % of the worker's time and
# ~10 % of the importer's.
IMPORT_GC_THRESHOLD = 20_000


@dataclass
class Header:
    """What the importer needs before rows can be made: the CRS spellings and the first point."""

    srs_names: Counter[str]
    first_point: np.ndarray | None


@dataclass(frozen=True)
class WriterStart:
    """The importer's answer to a Header."""

    srid: int
    origin: np.ndarray
    source_file_id: int
    first_ids: FirstIds


# An INSERT statement with its rows, or polygons for the importer to triangulate into rows.
Statement = tuple[str, list[tuple]] | PolygonBatch


@dataclass(frozen=True)
class AwaitingStart:
    """Asked after a Header answered with None: the WriterStart if it has come, else None (reads
    on); with ``block`` it must be the WriterStart."""

    block: bool


@dataclass
class Rows:
    """Statements in the order to run them; ``bytes_read`` / ``n_objects`` so far (progress)."""

    statements: list[Statement]
    bytes_read: int
    n_objects: int


@dataclass
class Done:
    """The file is through: objects by class and the reader's findings."""

    classes: Counter[str]
    version: str | None
    skipped: Counter[str]
    bytes_read: int
    n_objects: int


@dataclass
class _Failed:
    error: BaseException
    details: str = field(default="")


RowStream = Generator[Header | AwaitingStart | Rows | Done, WriterStart | None, None]


def _first_point(batches: list[FeatureBatch]) -> np.ndarray | None:
    """The first envelope corner or finite polygon point of the batches (model CRS), if any."""
    for batch in batches:
        for obj in batch.objects:
            if obj.envelope is not None:
                return np.array(obj.envelope[:3])
            for poly in obj.polygons:
                for ring in polygon_rings(poly)[0]:
                    finite = ring[np.isfinite(ring).all(axis=1)]
                    if len(finite):
                        return finite[0]
    return None


def citygml_rows(path: Path, triangulate_here: Callable[[], bool] | None = None) -> RowStream:
    """Read ``path`` and yield its rows (see the module docstring for the protocol).

    ``triangulate_here``: asked for each PolygonBatch whether to triangulate it here (in a worker:
    while the importer is behind) rather than leave that to the importer.
    """
    read = [0]

    def on_chunk(data: bytes) -> None:
        read[0] += len(data)

    # CityJSON / CityJSONSeq (by name or content) or CityGML: the same batches either way.
    reader = (CityJSONReader if is_cityjson(path) else CityGMLReader)(path, on_chunk=on_chunk)
    statements: list[Statement] = []

    def sink(sql: str, rows: list[tuple]) -> None:
        if rows:
            statements.append((sql, rows))

    def polygon_sink(polygons: PolygonBatch) -> None:
        if polygons.polygons or polygons.objects.rows:
            if triangulate_here is not None and triangulate_here():
                polygons.triangulate()
            statements.append(polygons)

    writer: DatabaseWriter | None = None
    held: list[FeatureBatch] = []
    header_at: int | None = None  # bytes read when the Header went out
    start: WriterStart | None = None
    n_objects = 0
    reported = 0
    for batch in reader:
        n_objects += len(batch.objects)
        if writer is None:
            held.append(batch)
            if header_at is None:
                if _first_point(held[-1:]) is None and len(held) < MAX_HELD_BATCHES:
                    continue
                header_at = read[0]
                start = yield Header(reader.srs_names, _first_point(held))
            else:
                block = read[0] - header_at >= READ_AHEAD_BYTES or len(held) >= MAX_HELD_BATCHES
                start = yield AwaitingStart(block)
            if start is None:
                continue
            writer = _writer(start, held, sink, polygon_sink)
            held = []
        else:
            writer.add_objects(batch.objects)
            writer.add_appearances(batch.appearances)
        if statements or read[0] - reported >= _PROGRESS_BYTES:
            yield Rows(statements[:], read[0], n_objects)
            statements.clear()
            reported = read[0]
    if writer is None:
        if header_at is None:
            start = yield Header(reader.srs_names, _first_point(held))
        if start is None:
            start = yield AwaitingStart(True)
        if start is None:
            raise RuntimeError("the importer did not answer the row stream's header")
        writer = _writer(start, held, sink, polygon_sink)
    writer.flush()
    yield Rows(statements[:], read[0], n_objects)
    yield Done(writer.classes, reader.version, reader.skipped, read[0], n_objects)


def _writer(
    start: WriterStart, held: list[FeatureBatch], sink: RowSink, polygon_sink: PolygonSink
) -> DatabaseWriter:
    """The file's writer, given the importer's answer, with the batches held until then added."""
    writer = DatabaseWriter(
        sink,
        polygon_sink,
        srid=start.srid,
        origin=start.origin,
        source_file_id=start.source_file_id,
        first_ids=start.first_ids,
    )
    for b in held:
        writer.add_objects(b.objects)
        writer.add_appearances(b.appearances)
    return writer


class _Outbox:
    """Sends the worker's messages from a thread: the reader goes on with the next rows while the
    importer is still busy with the last ones (a plain send blocks until the importer reads)."""

    def __init__(self, pipe: Connection) -> None:
        self._pipe = pipe
        self._queue: queue.Queue[object] = queue.Queue(maxsize=OUTBOX_MESSAGES)
        self._broken = False
        self._thread = threading.Thread(target=self._send_all, daemon=True)
        self._thread.start()

    def _send_all(self) -> None:
        while (message := self._queue.get()) is not None:
            try:
                self._pipe.send(message)
            except OSError:
                self._broken = True  # the importer went away
                return

    def put(self, message: object) -> None:
        """Queue ``message``; BrokenPipeError once the importer has gone away."""
        while True:
            if self._broken or not self._thread.is_alive():
                raise BrokenPipeError("the importer closed the pipe")
            try:
                self._queue.put(message, timeout=0.1)
                return
            except queue.Full:
                continue

    def behind(self) -> bool:
        """Whether the importer has not yet taken every message sent."""
        return self._queue.qsize() > 0

    def close(self) -> None:
        """Send what is queued, then stop the thread."""
        with contextlib.suppress(BrokenPipeError):
            self.put(None)
        self._thread.join()


def _worker(path: Path, pipe: Connection, importers_end: Connection) -> None:
    # The fork copied the importer's end of the pipe too: closed here, so that when the importer
    # dies the pipe has no reader left and the next send fails instead of blocking forever.
    importers_end.close()
    # What the fork inherited stays as it is: never traversed by the collector, nor copied by it
    # touching the pages. And the collector is off: the reader makes no reference cycles (records
    # point to their parents, not back; the NRW tile x50, the Berlin sample x1 and x40 each leave
    # the same ~700 unreachable objects, from start-up), and collecting was 2 % of its work.
    gc.freeze()
    gc.disable()
    outbox = _Outbox(pipe)
    try:
        rows = citygml_rows(path, triangulate_here=outbox.behind)
        message = next(rows)
        while True:
            if isinstance(message, AwaitingStart):
                answer = pipe.recv() if message.block or pipe.poll() else None
                message = rows.send(answer)
                continue
            outbox.put(message)
            if isinstance(message, Done):
                break
            message = rows.send(None)
    except (EOFError, BrokenPipeError):
        return  # the importer went away (it failed or was interrupted)
    except BaseException as err:
        details = traceback.format_exc()
        if not isinstance(err, CityImportError):
            err = RuntimeError(f"{type(err).__name__}: {err}")
        with contextlib.suppress(BrokenPipeError):
            outbox.put(_Failed(err, details))
    finally:
        outbox.close()
        pipe.close()


def worker_rows(path: Path) -> RowStream:
    """:func:`citygml_rows` run in a forked worker process; the same messages, the same errors.

    The worker starts reading now, before the first message is asked for. Fork, not spawn: the
    worker needs nothing but the reader's modules, already imported, and starts in milliseconds
    instead of re-importing numpy, lxml and shapely (~0.3 s).
    """
    context = multiprocessing.get_context("fork")
    ours, theirs = context.Pipe()
    process = context.Process(target=_worker, args=(path, theirs, ours), daemon=True)
    process.start()
    theirs.close()
    return _relay(path, process, ours)


def _relay(path: Path, process: BaseProcess, ours: Connection) -> RowStream:
    """The worker's messages, and the importer's answer to its Header back to it."""
    done = False
    try:
        while True:
            try:
                message = ours.recv()
            except EOFError:
                raise CityImportError(
                    f"{path}: the import worker process died (exit code {process.exitcode})"
                ) from None
            if isinstance(message, _Failed):
                if isinstance(message.error, CityImportError):
                    raise message.error
                raise RuntimeError(f"import worker failed:\n{message.details}")
            answer = yield message
            if isinstance(message, Header):
                try:
                    ours.send(answer)
                except (BrokenPipeError, ConnectionResetError):
                    # The worker failed right after its header and is gone: its error is the
                    # next message still in the pipe (else EOF: it died).
                    continue
            elif isinstance(message, Done):
                done = True
                return
    finally:
        ours.close()
        if not done:
            process.terminate()
        process.join()
