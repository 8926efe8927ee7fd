"""The geometries R*Tree built after the load: its entries gathered in a scratch database, then
packed into full nodes (sort-tile-recursive) and written into the R*Tree's shadow tables.

Why by hand: SQLite's R*Tree has no bulk load, and an insert costs ~9 µs (it runs several
statements to rewrite nodes up the tree) — a fifth of the importer's CPU time, on a machine whose
two cores the import shares. Here an entry costs a plain insert during the load; the packing runs
in a thread beside the finish (database_finish.py, SQLite lets go of the GIL), on the core the
finish leaves idle, reading and writing only the scratch file, with SQLite's sorter for the x
order and one vertical slice (~√n entries) in memory at a time for the y order, so memory stays
flat; the main connection then copies the three shadow tables over. The tree
holds exactly the entries SQLite's inserts would make (the float32 bounds rounded outwards as
rtree.c rounds them; ``rtreecheck`` passes); only the node layout differs, and SQLite reads and
updates any valid layout.

Node format (SQLite's rtree.c): a BLOB of the tree's node size; 2 bytes tree depth (node 1, the
root, only), 2 bytes cell count, then cells of an 8-byte id (a row's id in a leaf, a child node's
number above) and the bounds as 4-byte floats (min x, max x, min y, max y), all big-endian.
"""

from __future__ import annotations

import contextlib
import json
import math
import sqlite3
import threading
from pathlib import Path

import numpy as np

# SQLite's R*Tree: at most this many cells a node (RTREE_MAXCELLS in rtree.c).
_MAX_CELLS = 51
# rtree.c's factors for rounding a double outwards to a float32 (RNDTOWARDS, RNDAWAY).
_TOWARDS = 1.0 - 1.0 / 8388608.0
_AWAY = 1.0 + 1.0 / 8388608.0
_CELL = np.dtype([("id", ">i8"), ("bounds", ">f4", (4,))])
# The scratch database's page cache, which also bounds its sorter's memory (KiB).
_SCRATCH_CACHE_KIB = 2000
_SCHEMA = (
    "CREATE TABLE entries(id INTEGER PRIMARY KEY, xmin REAL, xmax REAL, ymin REAL, ymax REAL)",
    # As the R*Tree's shadow tables, so the copy into them is SQLite's plain transfer.
    "CREATE TABLE tree_node(nodeno INTEGER PRIMARY KEY, data)",
    "CREATE TABLE tree_rowid(rowid INTEGER PRIMARY KEY, nodeno)",
    "CREATE TABLE tree_parent(nodeno INTEGER PRIMARY KEY, parentnode)",
)


def round_down(d: np.ndarray) -> np.ndarray:
    """Doubles -> the float32 rtree.c stores for a lower bound (never above ``d``)."""
    f = d.astype(np.float32)
    up = f > d
    f[up] = (d[up] * np.where(d[up] < 0, _AWAY, _TOWARDS)).astype(np.float32)
    return f


def round_up(d: np.ndarray) -> np.ndarray:
    """Doubles -> the float32 rtree.c stores for an upper bound (never below ``d``)."""
    f = d.astype(np.float32)
    down = f < d
    f[down] = (d[down] * np.where(d[down] < 0, _TOWARDS, _AWAY)).astype(np.float32)
    return f


def _str_order(bounds: np.ndarray) -> np.ndarray:
    """Sort-tile-recursive order of boxes: vertical slices by centre x, each sorted by centre y."""
    n = len(bounds)
    slices = math.ceil(math.sqrt(math.ceil(n / _MAX_CELLS)))
    slice_of = np.empty(n, np.int64)
    slice_of[np.argsort(bounds[:, 0] + bounds[:, 1], kind="stable")] = np.arange(n) // (
        slices * _MAX_CELLS
    )
    return np.lexsort((bounds[:, 2] + bounds[:, 3], slice_of))


def _run_bounds(bounds: np.ndarray) -> np.ndarray:
    """Bounds of each run of _MAX_CELLS consecutive boxes."""
    starts = np.arange(0, len(bounds), _MAX_CELLS)
    return np.column_stack(
        [np.minimum.reduceat(bounds[:, 0], starts), np.maximum.reduceat(bounds[:, 1], starts),
         np.minimum.reduceat(bounds[:, 2], starts), np.maximum.reduceat(bounds[:, 3], starts)]
    )  # fmt: skip


def _nodes(
    first: int, ids: np.ndarray, bounds: np.ndarray, depth: int, node_size: int
) -> list[tuple[int, bytes]]:
    """(node number, BLOB) of consecutive runs of _MAX_CELLS cells, numbered from ``first``."""
    cells = np.empty(len(ids), _CELL)
    cells["id"] = ids
    cells["bounds"] = bounds
    raw = cells.tobytes()
    out = []
    for k, start in enumerate(range(0, len(ids), _MAX_CELLS)):
        count = min(_MAX_CELLS, len(ids) - start)
        body = raw[start * _CELL.itemsize : (start + count) * _CELL.itemsize]
        blob = b"".join((depth.to_bytes(2, "big"), count.to_bytes(2, "big"), body))
        out.append((first + k, blob + bytes(node_size - len(blob))))
    return out


class PackedRTree:
    """The entries of a 2D SQLite R*Tree (``name`` in the import's database) gathered during a
    load, and the tree rebuilt from them, packed, afterwards (see the module docstring).

    Use: :meth:`add` during the load; :meth:`start` when the load is done (the packing begins in
    a thread); :meth:`install` after the finish; :meth:`close` always.
    """

    def __init__(self, scratch: Path, name: str) -> None:
        self.scratch = scratch
        self.name = name
        scratch.unlink(missing_ok=True)
        # Used by the load's thread, then the packing thread, never by both at once.
        self._conn = sqlite3.connect(scratch, check_same_thread=False)
        for pragma in (
            "journal_mode = OFF",
            "synchronous = OFF",
            f"cache_size = -{_SCRATCH_CACHE_KIB}",
        ):
            self._conn.execute(f"PRAGMA {pragma}")
        for ddl in _SCHEMA:
            self._conn.execute(ddl)
        self._n_new = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: BaseException | None = None

    def add(self, ids: np.ndarray, mbr: np.ndarray) -> None:
        """``ids`` (k,) row ids (not yet in the tree); ``mbr`` (k, 4) float64 min x, min y,
        max x, max y."""
        if len(ids) == 0:
            return
        lo, hi = round_down(mbr[:, :2]), round_up(mbr[:, 2:])
        self._conn.executemany(
            "INSERT INTO entries VALUES (?, ?, ?, ?, ?)",
            zip(np.asarray(ids).tolist(), lo[:, 0].tolist(), hi[:, 0].tolist(),
                lo[:, 1].tolist(), hi[:, 1].tolist(), strict=True),
        )  # fmt: skip
        self._n_new += len(ids)

    def start(self, conn: sqlite3.Connection) -> None:
        """The load is done: rebuild the tree in a thread, with the entries it already holds
        (an append), unless it holds more than came (then :meth:`install` inserts them)."""
        if self._n_new == 0:
            return
        existing = conn.execute(f'SELECT count(*) FROM "{self.name}_rowid"').fetchone()[0]
        if existing > self._n_new:
            return
        node_size = conn.execute(
            f'SELECT length(data) FROM "{self.name}_node" WHERE nodeno = 1'
        ).fetchone()[0]
        if existing:
            rows = conn.execute(f'SELECT * FROM "{self.name}"')
            while chunk := rows.fetchmany(50_000):
                self._conn.executemany("INSERT INTO entries VALUES (?, ?, ?, ?, ?)", chunk)
        self._conn.commit()
        self._thread = threading.Thread(target=self._pack_safely, args=(node_size,), daemon=True)
        self._thread.start()

    def _pack_safely(self, node_size: int) -> None:
        try:
            self._pack(node_size)
        except BaseException as err:  # re-raised by install()
            self._error = err

    def _pack(self, node_size: int) -> None:
        """Write the packed tree into the scratch's tree_* tables: built bottom-up, each level's
        items (the entries, then the nodes below) in sort-tile-recursive order and cut into runs
        of _MAX_CELLS, one node each; numbered top-down, the root 1."""
        conn = self._conn
        n = conn.execute("SELECT count(*) FROM entries").fetchone()[0]
        sizes = [math.ceil(n / _MAX_CELLS)]
        while sizes[-1] > 1:
            sizes.append(math.ceil(sizes[-1] / _MAX_CELLS))
        first = [1 + sum(sizes[level + 1 :]) for level in range(len(sizes))]
        depth = len(sizes) - 1
        # The leaves: the entries from SQLite's sorter by centre x, one vertical slice (a whole
        # number of leaves; ~sqrt(n) entries in memory) at a time, each sorted here by centre y.
        slice_entries = math.ceil(math.sqrt(sizes[0])) * _MAX_CELLS
        leaf_bounds = []
        rows = conn.execute(
            "SELECT id, xmin, xmax, ymin, ymax FROM entries ORDER BY xmin + xmax, id"
        )
        node = first[0]
        while not self._stop.is_set() and (chunk := rows.fetchmany(slice_entries)):
            ids = np.array([r[0] for r in chunk], np.int64)
            bounds = np.array([r[1:] for r in chunk], np.float64)
            order = np.lexsort((ids, bounds[:, 2] + bounds[:, 3]))
            ids, bounds = ids[order], bounds[order].astype(np.float32)
            conn.executemany(
                "INSERT INTO tree_node VALUES (?, ?)", _nodes(node, ids, bounds, 0, node_size)
            )
            # One statement a slice: json_each's loop in C, not a bound insert an entry (3x).
            conn.execute(
                f"INSERT INTO tree_rowid SELECT value, ? + key / {_MAX_CELLS} FROM json_each(?)",
                (node, json.dumps(ids.tolist())),
            )
            leaf_bounds.append(_run_bounds(bounds))
            node += math.ceil(len(chunk) / _MAX_CELLS)
        if self._stop.is_set():
            return
        # The levels above: a 51st of the one below each, held in memory.
        bounds = np.concatenate(leaf_bounds)
        for level in range(1, len(sizes)):
            order = _str_order(bounds) if len(bounds) > _MAX_CELLS else np.arange(len(bounds))
            children = first[level - 1] + order
            conn.executemany(
                "INSERT INTO tree_node VALUES (?, ?)",
                _nodes(first[level], children, bounds[order],
                       depth if level == depth else 0, node_size),
            )  # fmt: skip
            parents = first[level] + np.arange(len(order)) // _MAX_CELLS
            conn.executemany(
                "INSERT INTO tree_parent VALUES (?, ?)",
                zip(children.tolist(), parents.tolist(), strict=True),
            )
            bounds = _run_bounds(bounds[order])
        conn.commit()

    def install(self, conn: sqlite3.Connection) -> None:
        """Put the gathered entries into the tree: the packed tree in place of the old one, or
        (into a tree holding more) one insert each. Inside ``conn``'s open transaction (an append
        is one transaction: rtree.c's shadow tables roll back with the rows); the rows go through
        here, as an attached scratch database cannot be detached before that transaction ends."""
        if self._n_new == 0:
            return
        if self._thread is not None:
            self._thread.join()
            if self._error is not None:
                raise self._error
        self._conn.commit()
        if self._thread is not None:  # packed: it replaces the tree
            for table in ("node", "rowid", "parent"):
                conn.execute(f'DELETE FROM "{self.name}_{table}"')
                self._transfer(conn, f"tree_{table}", f'"{self.name}_{table}"', 2)
        else:
            self._transfer(conn, "entries", f'"{self.name}"', 5)

    def _transfer(self, conn: sqlite3.Connection, source: str, target: str, width: int) -> None:
        """Every row of the scratch table ``source`` into ``target`` of ``conn``, in chunks."""
        rows = self._conn.execute(f"SELECT * FROM {source}")
        marks = ", ".join("?" * width)
        while chunk := rows.fetchmany(50_000):
            conn.executemany(f"INSERT INTO {target} VALUES ({marks})", chunk)

    def close(self) -> None:
        """Close and delete the scratch database (stopping a packing thread still running)."""
        if self._thread is not None:
            self._stop.set()
            self._conn.interrupt()
            self._thread.join()
        self._conn.close()
        with contextlib.suppress(FileNotFoundError):
            self.scratch.unlink()
