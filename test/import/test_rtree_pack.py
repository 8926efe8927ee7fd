"""The packed R*Tree (rtree_pack.py) holds what SQLite's own inserts make and answers alike."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest

from cityar_import.rtree_pack import PackedRTree


def _mbrs(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4) min x, min y, max x, max y at UTM size and around zero (float32 rounding both ways),
    a few of them points."""
    lo = rng.uniform(-1000.0, 1000.0, (n, 2)) + np.where(rng.uniform(size=(n, 1)) < 0.7, 3e5, 0.0)
    hi = lo + rng.exponential(20.0, (n, 2)) * (rng.uniform(size=(n, 2)) < 0.95)
    return np.column_stack([lo, hi])


def _tree(conn: sqlite3.Connection, name: str) -> None:
    conn.execute(f"CREATE VIRTUAL TABLE {name} USING rtree(pkid, xmin, xmax, ymin, ymax)")


def _insert(conn: sqlite3.Connection, name: str, ids: np.ndarray, mbr: np.ndarray) -> None:
    conn.executemany(
        f"INSERT INTO {name} VALUES (?, ?, ?, ?, ?)",
        zip(ids.tolist(), mbr[:, 0].tolist(), mbr[:, 2].tolist(), mbr[:, 1].tolist(),
            mbr[:, 3].tolist(), strict=True),
    )  # fmt: skip


def _window_ids(conn: sqlite3.Connection, name: str, box: np.ndarray) -> list[int]:
    return sorted(
        r[0]
        for r in conn.execute(
            f"SELECT pkid FROM {name} WHERE xmin <= ? AND xmax >= ? AND ymin <= ? AND ymax >= ?",
            (box[2], box[0], box[3], box[1]),
        )
    )


# Sizes around the node capacity (51) and its square (a third level), appends either way.
@pytest.mark.parametrize(
    ("n_before", "n_new"),
    [(0, 1), (0, 51), (0, 52), (0, 2601), (0, 2602), (0, 9000), (500, 2000), (2000, 300)],
)
def test_packed_tree_holds_what_inserts_make(n_before: int, n_new: int, tmp_path: Path) -> None:
    rng = np.random.default_rng(n_before + n_new)
    conn = sqlite3.connect(tmp_path / "db.sqlite")
    _tree(conn, "ours")
    _tree(conn, "theirs")
    mbr = _mbrs(rng, n_before + n_new)
    ids = rng.permutation(np.arange(1, 4 * len(mbr)))[: len(mbr)].astype(np.int64)
    _insert(conn, "theirs", ids, mbr)
    _insert(conn, "ours", ids[:n_before], mbr[:n_before])  # an earlier import's entries
    tree = PackedRTree(tmp_path / "scratch.sqlite", "ours")
    try:
        for part in np.array_split(np.arange(n_before, len(mbr)), 7):  # batch by batch
            tree.add(ids[part], mbr[part])
        tree.start(conn)
        tree.install(conn)
    finally:
        tree.close()
    assert not (tmp_path / "scratch.sqlite").exists()
    ours = conn.execute("SELECT * FROM ours ORDER BY pkid").fetchall()
    assert ours == conn.execute("SELECT * FROM theirs ORDER BY pkid").fetchall()
    assert len(ours) == len(mbr)
    assert conn.execute("SELECT rtreecheck('ours')").fetchone()[0] == "ok"
    windows = _mbrs(rng, 30)
    windows[:, 2:] += 50.0
    for box in windows:
        assert _window_ids(conn, "ours", box) == _window_ids(conn, "theirs", box)
    # Still an R*Tree SQLite maintains: inserts and deletes after the packing.
    more = _mbrs(rng, 200)
    _insert(conn, "ours", np.arange(10**6, 10**6 + 200), more)
    conn.execute("DELETE FROM ours WHERE pkid % 3 = 0")
    assert conn.execute("SELECT rtreecheck('ours')").fetchone()[0] == "ok"


def test_nodes_are_full(tmp_path: Path) -> None:
    conn = sqlite3.connect(tmp_path / "db.sqlite")
    _tree(conn, "t")
    tree = PackedRTree(tmp_path / "scratch.sqlite", "t")
    n = 51 * 51 * 3
    tree.add(np.arange(1, n + 1), _mbrs(np.random.default_rng(1), n))
    tree.start(conn)
    tree.install(conn)
    tree.close()
    # 153 leaves of 51 entries, 3 nodes above them, the root: three levels (depth 2).
    assert conn.execute("SELECT count(*) FROM t_node").fetchone()[0] == 153 + 3 + 1
    root = conn.execute("SELECT data FROM t_node WHERE nodeno = 1").fetchone()[0]
    assert int.from_bytes(root[:2], "big") == 2 and int.from_bytes(root[2:4], "big") == 3


def test_nothing_to_add_leaves_the_tree_as_it_is(tmp_path: Path) -> None:
    conn = sqlite3.connect(tmp_path / "db.sqlite")
    _tree(conn, "t")
    _insert(conn, "t", np.arange(1, 4), _mbrs(np.random.default_rng(2), 3))
    before = conn.execute("SELECT * FROM t_node").fetchall()
    tree = PackedRTree(tmp_path / "scratch.sqlite", "t")
    tree.start(conn)
    tree.install(conn)
    tree.close()
    assert conn.execute("SELECT * FROM t_node").fetchall() == before


def test_closing_midway_stops_the_packing_and_drops_the_scratch(tmp_path: Path) -> None:
    conn = sqlite3.connect(tmp_path / "db.sqlite")
    _tree(conn, "t")
    tree = PackedRTree(tmp_path / "scratch.sqlite", "t")
    tree.add(np.arange(1, 20_001), _mbrs(np.random.default_rng(3), 20_000))
    tree.start(conn)
    tree.close()  # as when the finish fails while the tree is being packed
    assert not (tmp_path / "scratch.sqlite").exists()
    assert conn.execute("SELECT count(*) FROM t").fetchone()[0] == 0
