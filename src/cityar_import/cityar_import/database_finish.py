"""After all files are in: settle what needs the whole database, in SQL (no document in memory).

Duplicate gml:ids are renamed, xlink:href geometry references counted against the polygons they
name (0 = dangling), polygons get their X3DMaterial / texture from appearance targets (directly or
through an aggregate's gml:id), city models without an envelope get their bbox from their
features, the indices are built, and the database bbox goes into metadata.
"""

from __future__ import annotations

import sqlite3
from collections import Counter

from cityar_import import schema


def _rename_duplicates(conn: sqlite3.Connection) -> list[str]:
    dups = conn.execute(
        "SELECT gml_id, group_concat(id) FROM objects GROUP BY gml_id HAVING count(*) > 1"
    ).fetchall()
    renamed: list[str] = []
    for gml_id, ids in dups:
        for n, object_id in enumerate(sorted(int(i) for i in ids.split(","))[1:], start=2):
            new_id = f"{gml_id}~dup{n}"
            table = conn.execute(
                "SELECT table_name FROM objects WHERE id = ?", (object_id,)
            ).fetchone()[0]
            conn.execute("UPDATE objects SET gml_id = ? WHERE id = ?", (new_id, object_id))
            conn.execute(f"UPDATE {table} SET gml_id = ? WHERE id = ?", (new_id, object_id))
            conn.execute(
                "UPDATE geometries SET object_gml_id = ? WHERE object_id = ?", (new_id, object_id)
            )
            for child_table in schema.OBJECT_TABLES:
                conn.execute(
                    f"UPDATE {child_table} SET parent_gml_id = ? WHERE parent_id = ?",
                    (new_id, object_id),
                )
            renamed.append(gml_id)
    return renamed


def _resolve_refs(conn: sqlite3.Connection) -> list[str]:
    conn.execute(
        "UPDATE geometry_refs SET n_polygons = "
        "(SELECT count(*) FROM geometries g WHERE g.gml_id = geometry_refs.target_gml_id) + "
        "(SELECT count(*) FROM geometry_members m "
        " WHERE m.aggregate_gml_id = geometry_refs.target_gml_id) "
        "WHERE n_polygons IS NULL"
    )
    return [
        r[0]
        for r in conn.execute(
            "SELECT DISTINCT target_gml_id FROM geometry_refs WHERE n_polygons = 0"
        )
    ]


def _resolve_appearances(conn: sqlite3.Connection) -> str | None:
    first = conn.execute("SELECT theme FROM appearances ORDER BY id LIMIT 1").fetchone()
    if first is None:
        return None
    theme = first[0]
    for column, classes in (
        ("material_id", "('X3DMaterial')"),
        ("texture_id", "('ParameterizedTexture', 'GeoreferencedTexture')"),
    ):
        conn.execute("DROP TABLE IF EXISTS temp.polygon_appearance")
        conn.execute(
            "CREATE TEMP TABLE polygon_appearance AS "
            "SELECT geometry_id, min(appearance_id) AS appearance_id FROM ("
            "  SELECT g.id AS geometry_id, t.appearance_id FROM appearance_targets t "
            "  JOIN appearances a ON a.id = t.appearance_id "
            "  JOIN geometries g ON g.gml_id = t.target_gml_id "
            f" WHERE a.class IN {classes} AND a.theme IS ? "
            "  UNION ALL "
            "  SELECT m.geometry_id, t.appearance_id FROM appearance_targets t "
            "  JOIN appearances a ON a.id = t.appearance_id "
            "  JOIN geometry_members m ON m.aggregate_gml_id = t.target_gml_id "
            f" WHERE a.class IN {classes} AND a.theme IS ?"
            ") GROUP BY geometry_id",
            (theme, theme),
        )
        conn.execute("CREATE INDEX temp.idx_pa ON polygon_appearance(geometry_id)")
        for table, key in (("geometries", "id"), ("render_triangles", "geometry_id")):
            conn.execute(
                f"UPDATE {table} SET {column} = (SELECT appearance_id FROM polygon_appearance p "
                f"WHERE p.geometry_id = {table}.{key}) "
                f"WHERE {key} IN (SELECT geometry_id FROM polygon_appearance)"
            )
        conn.execute("DROP TABLE temp.polygon_appearance")
    return theme


def _city_model_bboxes(conn: sqlite3.Connection) -> None:
    parts = " UNION ALL ".join(
        f"SELECT city_model_id, min_x, min_y, min_z, max_x, max_y, max_z FROM {t} "
        "WHERE min_x IS NOT NULL"
        for t in schema.OBJECT_TABLES
        if t != "city_models"
    )
    rows = conn.execute(
        f"SELECT city_model_id, min(min_x), min(min_y), min(min_z), max(max_x), max(max_y), "
        f"max(max_z) FROM ({parts}) GROUP BY city_model_id"
    ).fetchall()
    for model_id, *bbox in rows:
        if model_id is None:
            continue
        updated = conn.execute(
            "UPDATE city_models SET min_x = ?, min_y = ?, min_z = ?, max_x = ?, max_y = ?, "
            "max_z = ?, bbox_source = 'computed' WHERE id = ? AND bbox_source IS NULL",
            (*bbox, model_id),
        ).rowcount
        if updated:
            conn.execute("DELETE FROM object_bbox_rtree WHERE id = ?", (model_id,))
            conn.execute(
                "INSERT INTO object_bbox_rtree VALUES (?, ?, ?, ?, ?, ?, ?)",
                (model_id, bbox[0], bbox[3], bbox[1], bbox[4], bbox[2], bbox[5]),
            )


def finish_database(conn: sqlite3.Connection) -> Counter[str]:
    """Settle the whole-database steps; returns warnings by kind (with counts)."""
    warnings: Counter[str] = Counter()
    schema.create_indices(conn)
    for gml_id in _rename_duplicates(conn):
        warnings[f"duplicate gml:id {gml_id!r} (later ones renamed ~dupN)"] += 1
    dangling = _resolve_refs(conn)
    if dangling:
        warnings[
            f"dangling xlink:href to {len(dangling)} unknown gml:id(s), e.g. #{dangling[0]}"
        ] += 1
    theme = _resolve_appearances(conn)
    if theme is not None:
        schema.set_metadata(conn, "appearance_theme", theme)
    _city_model_bboxes(conn)
    bbox = conn.execute(
        "SELECT min(min_x), min(min_y), min(min_z), max(max_x), max(max_y), max(max_z) "
        "FROM city_models"
    ).fetchone()
    schema.set_metadata(conn, "bbox", list(bbox) if bbox[0] is not None else None)
    conn.execute("ANALYZE")
    return warnings
