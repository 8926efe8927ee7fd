"""The geometries R*Tree written in one go after the load: entries gathered per batch, then packed
into nodes (sort-tile-recursive) and written straight into the R*Tree's shadow tables.

Inserting row by row cost ~15 µs a polygon (each insert rewrites a node and walks the tree), a
fifth of the importer's time at 300 NRW tiles. The packed tree holds exactly the entries those
inserts would have made (the same float32 bounds, rounded outwards as SQLite's R*Tree rounds
them); only its node layout differs, and SQLite's R*Tree reads and updates any valid layout (later
inserts, the spatial index triggers, ``rtreecheck`` passes). Node format, from SQLite's rtree.c:
a node is a BLOB of the tree's node size; 2 bytes tree depth (root node 1 only), 2 bytes cell
count, then cells of an 8-byte id (a row's id in a leaf, a child node's number above) and the
bounds as 4-byte floats (min x, max x, min y, max y), all big-endian.
"""

from __future__ import annotations

import math
import sqlite3
from collections.abc import Iterator

import numpy as np

# SQLite's R*Tree: at most this many cells a node (RTREE_MAXCELLS in rtree.c).
_MAX_CELLS = 51
# rtree.c's factors for rounding a double outwards to a float32 (RNDTOWARDS, RNDAWAY).
_TOWARDS = 1.0 - 1.0 / 8388608.0
_AWAY = 1.0 + 1.0 / 8388608.0
_CELL = np.dtype([("id", ">i8"), ("bounds", ">f4", (4,))])


def _round_down(d: np.ndarray) -> np.ndarray:
    f = d.astype(np.float32)
    up = f > d
    f[up] = (d[up] * np.where(d[up] < 0, _AWAY, _TOWARDS)).astype(np.float32)
    return f


def _round_up(d: np.ndarray) -> np.ndarray:
    f = d.astype(np.float32)
    down = f < d
    f[down] = (d[down] * np.where(d[down] < 0, _TOWARDS, _AWAY)).astype(np.float32)
    return f


class RTreeEntries:
    """Entries of a 2D R*Tree gathered batch by batch (24 bytes each), in insertion order."""

    def __init__(self) -> None:
        self._ids: list[np.ndarray] = []
        self._bounds: list[np.ndarray] = []

    def add(self, ids: np.ndarray, mbr: np.ndarray) -> None:
        """``ids`` (k,) row ids; ``mbr`` (k, 4) float64 min x, min y, max x, max y."""
        if len(ids) == 0:
            return
        self._ids.append(np.asarray(ids, dtype=np.int64))
        lo, hi = _round_down(mbr[:, :2]), _round_up(mbr[:, 2:])
        self._bounds.append(np.column_stack([lo[:, 0], hi[:, 0], lo[:, 1], hi[:, 1]]))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(n,) int64 ids and (n, 4) float32 bounds (min x, max x, min y, max y)."""
        if not self._ids:
            return np.zeros(0, np.int64), np.zeros((0, 4), np.float32)
        return np.concatenate(self._ids), np.concatenate(self._bounds)

    def take(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`arrays`, each list of batches let go of once joined (less memory at once)."""
        if not self._ids:
            return self.arrays()
        ids = np.concatenate(self._ids)
        self._ids = []
        bounds = np.concatenate(self._bounds)
        self._bounds = []
        return ids, bounds


def _str_order(bounds: np.ndarray) -> np.ndarray:
    """Sort-tile-recursive order of boxes: vertical slices by centre x, each sorted by centre y."""
    n = len(bounds)
    slices = math.ceil(math.sqrt(math.ceil(n / _MAX_CELLS)))
    slice_of = np.empty(n, np.int32)
    slice_of[np.argsort(bounds[:, 0] + bounds[:, 1], kind="stable")] = np.arange(
        n, dtype=np.int32
    ) // (slices * _MAX_CELLS)
    return np.lexsort((bounds[:, 2] + bounds[:, 3], slice_of))


def _group_bounds(bounds: np.ndarray) -> np.ndarray:
    """Bounds of each run of _MAX_CELLS consecutive boxes."""
    starts = np.arange(0, len(bounds), _MAX_CELLS)
    return np.column_stack(
        [np.minimum.reduceat(bounds[:, 0], starts), np.maximum.reduceat(bounds[:, 1], starts),
         np.minimum.reduceat(bounds[:, 2], starts), np.maximum.reduceat(bounds[:, 3], starts)]
    )  # fmt: skip


def _rows(*columns: np.ndarray, chunk: int = 50_000) -> Iterator[tuple]:
    """Rows of numpy columns as Python values, converted a chunk at a time (flat memory)."""
    for start in range(0, len(columns[0]), chunk):
        yield from zip(*(c[start : start + chunk].tolist() for c in columns), strict=True)


def _write_packed(
    conn: sqlite3.Connection, name: str, ids: np.ndarray, bounds: np.ndarray, node_size: int
) -> None:
    """Write the shadow tables of an R*Tree of these entries (ids ascending; the tables emptied).

    Built bottom-up, each level's items (the entries, then the nodes below) in sort-tile-recursive
    order and cut into runs of _MAX_CELLS, one node each; numbered top-down, the root 1.
    """
    orders: list[np.ndarray] = []
    item_bounds = bounds
    while True:
        many = len(item_bounds) > _MAX_CELLS
        orders.append(_str_order(item_bounds) if many else np.arange(len(item_bounds)))
        if not many:
            break
        item_bounds = _group_bounds(item_bounds[orders[-1]])
    n_nodes = [math.ceil(len(order) / _MAX_CELLS) for order in orders]
    first_node = [1 + sum(n_nodes[level + 1 :]) for level in range(len(orders))]
    item_bounds = bounds
    for level, order in enumerate(orders):
        item_ids = ids if level == 0 else first_node[level - 1] + np.arange(len(order))
        depth = (len(orders) - 1 if level == len(orders) - 1 else 0).to_bytes(2, "big")

        def node(
            k: int,
            order: np.ndarray = order,
            item_ids: np.ndarray = item_ids,
            item_bounds: np.ndarray = item_bounds,
            depth: bytes = depth,
        ) -> bytes:
            run = order[k * _MAX_CELLS : (k + 1) * _MAX_CELLS]
            cells = np.empty(len(run), _CELL)
            cells["id"] = item_ids[run]
            cells["bounds"] = item_bounds[run]
            blob = b"".join((depth, len(run).to_bytes(2, "big"), cells.tobytes()))
            return blob + bytes(node_size - len(blob))

        conn.executemany(
            f'INSERT INTO "{name}_node" VALUES (?, ?)',
            ((first_node[level] + k, node(k)) for k in range(n_nodes[level])),
        )
        # Each item's node, in item order (for the entries: ascending ids, appended in order).
        node_of = np.empty(len(order), np.int64)
        node_of[order] = first_node[level] + np.arange(len(order)) // _MAX_CELLS
        table = '_rowid"(rowid, nodeno)' if level == 0 else '_parent"(nodeno, parentnode)'
        conn.executemany(f'INSERT INTO "{name}{table} VALUES (?, ?)', _rows(item_ids, node_of))
        item_bounds = _group_bounds(item_bounds[order])


def write_rtree(conn: sqlite3.Connection, name: str, entries: RTreeEntries) -> None:
    """Add ``entries`` to the 2D R*Tree ``name`` (ids not yet in it); ``entries`` is emptied.

    Into an R*Tree holding more entries than come, they are inserted one by one (an append);
    otherwise the tree is rebuilt, its entries and the new ones packed into full nodes.
    """
    ids, bounds = entries.take()
    if len(ids) == 0:
        return
    existing = conn.execute(f'SELECT count(*) FROM "{name}_rowid"').fetchone()[0]
    if existing > len(ids):
        conn.executemany(f'INSERT INTO "{name}" VALUES (?, ?, ?, ?, ?)', _rows(ids, *bounds.T))
        return
    if existing:
        old = conn.execute(f'SELECT * FROM "{name}"').fetchall()
        ids = np.concatenate([np.array([r[0] for r in old], np.int64), ids])
        bounds = np.concatenate([np.array([r[1:] for r in old], np.float32), bounds])
    if not (np.diff(ids) > 0).all():
        by_id = np.argsort(ids, kind="stable")
        ids, bounds = ids[by_id], bounds[by_id]
    node_size = conn.execute(f'SELECT length(data) FROM "{name}_node" WHERE nodeno = 1')
    size = node_size.fetchone()[0]
    for table in ("node", "rowid", "parent"):
        conn.execute(f'DELETE FROM "{name}_{table}"')
    _write_packed(conn, name, ids, bounds, size)
