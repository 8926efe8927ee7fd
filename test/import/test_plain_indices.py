"""The plain indices the finish builds: the sparse columns' ones (room_id, copy_of, material_id)
are partial and still serve the equality lookups the store makes on them."""

from __future__ import annotations

from pathlib import Path

import pytest

from cityar_import.spatialite import connect_spatialite

SPARSE = [
    ("geometries", "room_id"),
    ("geometries", "copy_of"),
    ("render_triangles", "room_id"),
    ("boundary_surfaces", "room_id"),
    ("openings", "room_id"),
]


@pytest.mark.parametrize(("table", "column"), SPARSE)
def test_sparse_column_index_is_partial_and_used(lod4_db: Path, table: str, column: str) -> None:
    conn = connect_spatialite(lod4_db, read_only=True)
    name = f"idx_{table}_{column}"
    sql = conn.execute("SELECT sql FROM sqlite_master WHERE name = ?", (name,)).fetchone()[0]
    assert sql.endswith(f"WHERE {column} IS NOT NULL"), sql
    values = conn.execute(f"SELECT DISTINCT {column} FROM {table} WHERE {column} NOT NULL")
    values = [v for (v,) in values.fetchall()]
    assert values, "the LOD4 sample has rooms and xlink:href copies"
    for value in values:
        expected = conn.execute(f"SELECT count(*) FROM {table} WHERE {column} + 0 = ?", (value,))
        # INDEXED BY fails ("no query solution") when the planner cannot use the index.
        got = conn.execute(
            f"SELECT count(*) FROM {table} INDEXED BY {name} WHERE {column} = ?", (value,)
        )
        assert got.fetchone() == expected.fetchone()
        listed = conn.execute(
            f"SELECT count(*) FROM {table} INDEXED BY {name} WHERE {column} IN (?, -1)", (value,)
        )
        assert listed.fetchone()[0] > 0


def test_dense_column_indices_are_full(lod4_db: Path) -> None:
    conn = connect_spatialite(lod4_db, read_only=True)
    rows = conn.execute(
        "SELECT name, sql FROM sqlite_master WHERE type = 'index' AND name LIKE 'idx_%' "
        "AND sql LIKE '%WHERE%'"
    ).fetchall()
    partial = {name for name, _ in rows}
    assert "idx_geometries_gml_id" not in partial and "idx_objects_gml_id" not in partial
    assert all(name.endswith(("_room_id", "_copy_of", "_material_id")) for name in partial), rows
