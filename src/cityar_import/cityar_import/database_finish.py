"""After all files are in: settle what needs the whole database, in SQL (no document in memory).

Duplicate gml:ids are renamed, xlink:href geometry references counted against the polygons they
name (0 = dangling), polygons get their X3DMaterial / texture from appearance targets (directly or
through an aggregate's gml:id), city models' bboxes are widened to their features' (gathered
during the load), the dense plain indices are built (schema.create_indices: not kept up during
the load), and the database bbox goes into metadata.

An append's finish (``NewRows``) reads only the rows it added, where that gives the answer a pass
over the whole database gives: the database's earlier rows were settled by its earlier finishes
(no duplicate gml:id among them, their references counted and copied, their texture coordinates
made). So the duplicate gml:ids are those a new row shares, the references counted and copied
are the new ones, the texture coordinates made are those of the new polygons and of the polygons
whose texture this append changed. Warnings count what the append found (a dangling reference of
an earlier file was reported by its import).
"""

from __future__ import annotations

import sqlite3
from collections import Counter
from dataclasses import dataclass

import numpy as np
import shapely

from cityar_import import schema
from cityar_import.citygml_model import SURFACE_DATA_REFERENCE
from cityar_import.errors import CityImportError
from cityar_import.object_bboxes import union
from cityar_import.texture_coordinates import generated_st, ring_st_pairs, vertex_st

# What a surfaceDataMember xlink:href copies from the surface data it names.
_SURFACE_DATA_COLUMNS = (
    "class, is_front, ambient_intensity, diffuse_r, diffuse_g, diffuse_b, emissive_r, "
    "emissive_g, emissive_b, specular_r, specular_g, specular_b, shininess, transparency, "
    "is_smooth, image_uri, mime_type, texture_type, wrap_mode, border_color"
)

# Objects whose xlink:href'd geometry is copied to them: semantic leaves (the interior side of a
# door referencing the exterior door's polygon, reversed). Containers (Building, BuildingPart,
# Room) reference their own surfaces' polygons in their solids; copying those would draw twice.
_MATERIALISED = (
    "RoofSurface", "WallSurface", "GroundSurface", "ClosureSurface", "CeilingSurface",
    "InteriorWallSurface", "FloorSurface", "OuterCeilingSurface", "OuterFloorSurface", "Door",
    "Window", "BuildingInstallation", "IntBuildingInstallation", "BuildingConstructiveElement",
    "BuildingFurniture",
)  # fmt: skip
_GEOMETRY_COPY_COLUMNS = (
    "lod, property, geometry_type, reversed, n_rings, n_points, area_m2, valid, invalid_reason, "
    "n_triangles, triangulated_area_m2, material_id, texture_id, source_file_id"
)


@dataclass(frozen=True)
class NewRows:
    """Where an append's rows start: the first object, polygon (geometries) and appearance id
    and the first ``geometry_refs`` rowid past the database's before it."""

    object_id: int
    geometry_id: int
    appearance_id: int
    ref_id: int


def new_rows_from(conn: sqlite3.Connection) -> NewRows:
    """Where the rows written to ``conn``'s database from now on start."""
    return NewRows(
        *(
            conn.execute(f"SELECT coalesce(max(id), 0) + 1 FROM {table}").fetchone()[0]
            for table in ("objects", "geometries", "appearances", "geometry_refs")
        )
    )


def _rename_duplicates(conn: sqlite3.Connection, new: NewRows | None) -> list[str]:
    if new is None:
        # The gml:ids first, their ids after: group_concat over every gml:id cost twice the scan.
        dups = conn.execute(
            "SELECT gml_id FROM objects GROUP BY gml_id HAVING count(*) > 1"
        ).fetchall()
    else:
        dups = conn.execute(
            "SELECT DISTINCT n.gml_id FROM objects n WHERE n.id >= ? AND EXISTS (SELECT 1 FROM "
            "objects o WHERE o.gml_id = n.gml_id AND o.id != n.id) ORDER BY n.gml_id",
            (new.object_id,),
        ).fetchall()
    renamed: list[str] = []
    for (gml_id,) in dups:
        ids = conn.execute("SELECT id FROM objects WHERE gml_id = ? ORDER BY id", (gml_id,))
        for n, (object_id,) in enumerate(ids.fetchall()[1:], start=2):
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


def _resolve_refs(conn: sqlite3.Connection, new: NewRows | None) -> list[str]:
    # Copies (_materialise_refs) carry no gml:id of their own, so the polygons a gml:id names are
    # counted from the gml:id index alone, unless a copy with a gml:id exists: reading each
    # polygon's row for copy_of was a fifth of this step (x150 tiles: 0.77 -> 0.61 s).
    copies_named = conn.execute(
        "SELECT 1 FROM geometries INDEXED BY idx_geometries_copy_of "
        "WHERE copy_of IS NOT NULL AND gml_id IS NOT NULL LIMIT 1"
    ).fetchone()
    originals = " AND g.copy_of IS NULL" if copies_named else ""
    count = (
        "SET n_polygons = (SELECT count(*) FROM geometries g "
        f"WHERE g.gml_id = geometry_refs.target_gml_id{originals}) + "
        "(SELECT count(*) FROM geometry_members m "
        " WHERE m.aggregate_gml_id = geometry_refs.target_gml_id) "
    )
    if new is not None:
        # An append's references are the rowids past the database's: walking the whole target
        # index for them read every reference of the city.
        conn.execute(
            f"UPDATE geometry_refs {count}WHERE id >= ? AND n_polygons IS NULL", (new.ref_id,)
        )
        return [
            r[0]
            for r in conn.execute(
                "SELECT DISTINCT target_gml_id FROM geometry_refs WHERE id >= ? "
                "AND n_polygons = 0 ORDER BY target_gml_id",
                (new.ref_id,),
            )
        ]
    # The references in the order of their targets (their index), so that the lookups walk the
    # two gml:id indices in order, not at random: the page cache holds what they need next
    # (x150 tiles: 0.39 -> 0.29 s).
    conn.execute(
        f"UPDATE geometry_refs INDEXED BY idx_geometry_refs_target_gml_id {count}"
        "WHERE n_polygons IS NULL AND target_gml_id >= ''"
    )
    # A scan of the table, not of the target index (the planner's choice for DISTINCT), which
    # looked up every reference's row at random for its count: x300 tiles 0.5 -> 0.03 s.
    return [
        r[0]
        for r in conn.execute(
            "SELECT DISTINCT target_gml_id FROM geometry_refs NOT INDEXED WHERE n_polygons = 0 "
            "ORDER BY target_gml_id"
        )
    ]


def _materialise_refs(conn: sqlite3.Connection, new: NewRows | None) -> int:
    marks = ", ".join("?" * len(_MATERIALISED))
    # An earlier finish copied the earlier references' polygons.
    since = "" if new is None else f" AND r.id >= {int(new.ref_id)}"
    refs = conn.execute(
        "SELECT r.object_id, r.lod, r.property, r.reversed, r.target_gml_id, o.table_name "
        "FROM geometry_refs r JOIN objects o ON o.id = r.object_id "
        f"WHERE o.class IN ({marks}) AND r.n_polygons > 0{since}",
        _MATERIALISED,
    ).fetchall()
    copies = 0
    for object_id, lod, prop, reversed_, target, table in refs:
        owner = conn.execute(
            f"SELECT gml_id, class, city_model_id, building_id, building_part_id, room_id "
            f"FROM {table} WHERE id = ?",
            (object_id,),
        ).fetchone()
        targets = conn.execute(
            "SELECT id FROM geometries WHERE gml_id = ? AND copy_of IS NULL AND object_id != ? "
            "UNION SELECT m.geometry_id FROM geometry_members m JOIN geometries g "
            "ON g.id = m.geometry_id WHERE m.aggregate_gml_id = ? AND g.object_id != ?",
            (target, object_id, target, object_id),
        ).fetchall()
        for (source_id,) in targets:
            done = conn.execute(
                "SELECT 1 FROM geometries WHERE copy_of = ? AND object_id = ?",
                (source_id, object_id),
            ).fetchone()
            if done:  # copied by an earlier import into this database
                continue
            geom = "ST_Reverse(geom)" if reversed_ else "geom"
            cur = conn.execute(
                f"INSERT INTO geometries (object_id, object_gml_id, object_class, city_model_id, "
                f"building_id, building_part_id, room_id, {_GEOMETRY_COPY_COLUMNS}, copy_of, geom) "
                f"SELECT ?, ?, ?, ?, ?, ?, ?, {_GEOMETRY_COPY_COLUMNS.replace('lod, property', '?, ?')}"
                f", id, {geom} FROM geometries WHERE id = ?",
                (object_id, *owner, lod, prop, source_id),
            )
            if reversed_:
                conn.execute(
                    "UPDATE geometries SET reversed = 1 - reversed WHERE id = ?", (cur.lastrowid,)
                )
            row = conn.execute(
                "SELECT n_triangles, vertices_map FROM render_triangles WHERE geometry_id = ?",
                (source_id,),
            ).fetchone()
            if row is not None:
                blob = row[1]
                if reversed_:
                    tris = np.frombuffer(blob, "<f4").reshape(-1, 3, 3)
                    blob = np.ascontiguousarray(tris[:, [0, 2, 1]]).tobytes()
                conn.execute(
                    "INSERT INTO render_triangles VALUES (?, ?, ?, ?, ?, ?, ?, ?, NULL, NULL, ?, ?)",
                    (cur.lastrowid, object_id, owner[1], *owner[2:], lod, row[0], blob),
                )
            copies += 1
    return copies


def _resolve_surface_data_references(conn: sqlite3.Connection) -> list[str]:
    """Fill each ``surfaceDataMember xlink:href`` row (theme and owner its own) with the
    surface data it names, the first of that gml:id, and its targets; the ids of those naming
    none are returned (and the rows deleted: an append meets only its own)."""
    source = "(SELECT min(d.id) FROM appearances d WHERE d.gml_id = r.gml_id AND d.class != :ref)"
    conn.execute(
        "INSERT INTO appearance_targets(appearance_id, target_gml_id, ring_gml_id, tex_coords) "
        "SELECT r.id, t.target_gml_id, t.ring_gml_id, t.tex_coords FROM appearances r "
        f"JOIN appearance_targets t ON t.appearance_id = {source} WHERE r.class = :ref "
        "ORDER BY r.id, t.rowid",
        {"ref": SURFACE_DATA_REFERENCE},
    )
    conn.execute(
        f"UPDATE appearances AS r SET ({_SURFACE_DATA_COLUMNS}) = "
        f"(SELECT {_SURFACE_DATA_COLUMNS} FROM appearances d WHERE d.id = {source}) "
        f"WHERE r.class = :ref AND {source} IS NOT NULL",
        {"ref": SURFACE_DATA_REFERENCE},
    )
    dangling = [
        row[0]
        for row in conn.execute(
            "SELECT DISTINCT gml_id FROM appearances WHERE class = ? ORDER BY gml_id",
            (SURFACE_DATA_REFERENCE,),
        )
    ]
    conn.execute("DELETE FROM appearances WHERE class = ?", (SURFACE_DATA_REFERENCE,))
    return dangling


def appearance_themes(conn: sqlite3.Connection) -> list[str | None]:
    """The themes of the appearances, in the order they first appear (None: no theme)."""
    rows = conn.execute("SELECT theme FROM appearances GROUP BY theme ORDER BY min(id)")
    return [row[0] for row in rows]


def _resolve_appearances(
    conn: sqlite3.Connection, wanted: str | None, new: NewRows | None
) -> str | None:
    """The polygons' materials and textures from the theme ``wanted`` (None: the first); with
    ``new``, the polygons whose texture changes are noted in ``temp.retextured``."""
    themes = appearance_themes(conn)
    if wanted is not None and wanted not in themes:
        found = ", ".join(repr(t) for t in themes) or "none"
        raise CityImportError(f"appearance theme {wanted!r} is not in the files (themes: {found})")
    if not themes:
        return None
    theme = themes[0] if wanted is None else wanted
    for column, classes in (
        ("material_id", "('X3DMaterial')"),
        ("texture_id", "('ParameterizedTexture', 'GeoreferencedTexture')"),
    ):
        # A theme without this kind (CityJSON keeps materials and textures in separate themes)
        # leaves it to the first theme that has it.
        having = [
            row[0]
            for row in conn.execute(
                f"SELECT theme FROM appearances WHERE class IN {classes} GROUP BY theme "
                "ORDER BY min(id)"
            )
        ]
        if not having:
            continue
        kind_theme = theme if theme in having else having[0]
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
            (kind_theme, kind_theme),
        )
        conn.execute("CREATE INDEX temp.idx_pa ON polygon_appearance(geometry_id)")
        if new is not None and column == "texture_id":
            conn.execute(
                "INSERT OR IGNORE INTO temp.retextured SELECT p.geometry_id FROM "
                "polygon_appearance p JOIN render_triangles r ON r.geometry_id = p.geometry_id "
                "WHERE r.texture_id IS NOT p.appearance_id"
            )
        # Only the rows whose appearance changes: an append in place (importer.py) would
        # otherwise rewrite, and journal, every textured row of the database again.
        for table, key in (("geometries", "id"), ("render_triangles", "geometry_id")):
            conn.execute(
                f"UPDATE {table} SET {column} = (SELECT appearance_id FROM polygon_appearance p "
                f"WHERE p.geometry_id = {table}.{key}) "
                f"WHERE {key} IN (SELECT geometry_id FROM polygon_appearance) AND {column} IS NOT "
                f"(SELECT appearance_id FROM polygon_appearance p WHERE p.geometry_id = "
                f"{table}.{key})"
            )
        conn.execute("DROP TABLE temp.polygon_appearance")
    return theme


def _polygon_rings(wkb: bytes | None, reversed_: int) -> list[np.ndarray]:
    """The rings (K, 3) of a stored polygon (model CRS) in the file's point order: a reversed
    polygon is stored flipped, its texture coordinates are not."""
    if wkb is None:
        return []
    polygon = shapely.from_wkb(wkb)
    rings = [polygon.exterior, *polygon.interiors]
    points = [np.asarray(r.coords, np.float64).reshape(-1, 3) for r in rings]
    return [p[::-1] for p in points] if reversed_ else points


def _generate_texture_coordinates(conn: sqlite3.Connection) -> None:
    """Each TexCoordGen naming a polygon becomes that polygon's per-ring coordinates in
    appearance_targets, as a TexCoordList would have given them (the placeholder target row
    without coordinates replaced); one naming an aggregate is applied per vertex later."""
    generators = conn.execute(
        "SELECT k.rowid, k.appearance_id, k.target_gml_id, k.world_to_texture "
        "FROM texture_coord_generators k WHERE EXISTS (SELECT 1 FROM appearance_targets t "
        "WHERE t.appearance_id = k.appearance_id AND t.target_gml_id = k.target_gml_id "
        "AND t.tex_coords IS NULL) AND EXISTS (SELECT 1 FROM geometries g "
        "WHERE g.gml_id = k.target_gml_id AND g.copy_of IS NULL)"
    ).fetchall()
    for _, appearance_id, target, blob in generators:
        matrix = np.frombuffer(blob, "<f8").reshape(3, 4)
        wkb, reversed_ = conn.execute(
            "SELECT AsBinary(geom), reversed FROM geometries WHERE gml_id = ? AND copy_of IS NULL",
            (target,),
        ).fetchone()
        conn.execute(
            "DELETE FROM appearance_targets WHERE appearance_id = ? AND target_gml_id = ? "
            "AND tex_coords IS NULL",
            (appearance_id, target),
        )
        conn.executemany(
            "INSERT INTO appearance_targets VALUES (?, ?, NULL, ?)",
            [
                (appearance_id, target, generated_st(matrix, ring).astype("<f4").tobytes())
                for ring in _polygon_rings(wkb, reversed_)
            ],
        )


def _render_texture_coords(conn: sqlite3.Connection, new: NewRows | None) -> int:
    """Per-vertex (s, t) of every textured polygon's render triangles into
    render_texture_coords (those not done by an earlier import; with ``new`` only the new
    polygons and those in ``temp.retextured`` are looked at: render_triangles has no index on
    its texture, and scanning it read every triangle of the city); returns how many of them
    have no usable coordinates (drawn in their material's colour)."""
    origin = np.asarray(schema.get_metadata(conn, "origin", [0.0, 0.0, 0.0]), np.float64)
    since = (
        ""
        if new is None
        else f" AND (r.geometry_id >= {int(new.geometry_id)} OR r.geometry_id IN "
        "(SELECT geometry_id FROM temp.retextured))"
    )
    rows = conn.execute(
        "SELECT r.geometry_id, r.texture_id, r.vertices_map, g.gml_id, g.reversed, "
        "AsBinary(g.geom) FROM render_triangles r JOIN geometries g ON g.id = r.geometry_id "
        "WHERE r.texture_id IS NOT NULL AND r.n_triangles > 0 AND NOT EXISTS (SELECT 1 FROM "
        "render_texture_coords c WHERE c.geometry_id = r.geometry_id "
        f"AND c.texture_id = r.texture_id){since}"
    ).fetchall()
    missing = 0
    for geometry_id, texture_id, blob, gml_id, reversed_, wkb in rows:
        vertices_model_m = np.frombuffer(blob, "<f4").reshape(-1, 3) + origin
        st = None
        lists = [
            np.frombuffer(c[0], "<f4").reshape(-1, 2)
            for c in conn.execute(
                "SELECT tex_coords FROM appearance_targets WHERE appearance_id = ? AND "
                "target_gml_id = ? AND tex_coords IS NOT NULL ORDER BY rowid",
                (texture_id, gml_id),
            )
        ]
        pairs = ring_st_pairs(_polygon_rings(wkb, reversed_), lists) if lists else None
        if pairs is not None:
            st = vertex_st(vertices_model_m, *pairs)
        else:
            generator = conn.execute(
                "SELECT world_to_texture FROM texture_coord_generators WHERE appearance_id = ? "
                "AND (target_gml_id = ? OR target_gml_id IN (SELECT aggregate_gml_id FROM "
                "geometry_members WHERE geometry_id = ?)) LIMIT 1",
                (texture_id, gml_id, geometry_id),
            ).fetchone()
            if generator is not None:
                st = generated_st(np.frombuffer(generator[0], "<f8"), vertices_model_m)
        if st is None or not np.all(np.isfinite(st)):
            missing += 1
            continue
        conn.execute(
            "INSERT OR REPLACE INTO render_texture_coords VALUES (?, ?, ?)",
            (geometry_id, texture_id, st.astype("<f4").tobytes()),
        )
    return missing


def _copies_since(new: NewRows | None) -> str:
    """The polygons copied by xlink:href (by this finish, with ``new``), as a subquery of
    their objects' ids."""
    # "copy_of > 0", not "IS NOT NULL": that the planner answered with a scan of every polygon,
    # once a table (LOD4 x120: 0.15 s -> 0.006 s).
    since = "" if new is None else f" AND id >= {int(new.geometry_id)}"
    return f"SELECT object_id FROM geometries WHERE copy_of > 0{since}"


def _bboxes_from_copies(conn: sqlite3.Connection, new: NewRows | None) -> None:
    """Objects whose only geometry came by xlink:href get their bbox from the copied polygons
    (those of an earlier import got theirs then)."""
    for table in schema.OBJECT_TABLES:
        if table == "city_models":
            continue
        conn.execute(
            f"UPDATE {table} SET (min_x, min_y, min_z, max_x, max_y, max_z, bbox_source) = "
            "(SELECT min(MbrMinX(geom)), min(MbrMinY(geom)), min(ST_MinZ(geom)), "
            " max(MbrMaxX(geom)), max(MbrMaxY(geom)), max(ST_MaxZ(geom)), 'computed' "
            f" FROM geometries g WHERE g.object_id = {table}.id) "
            f"WHERE min_x IS NULL AND id IN ({_copies_since(new)})"
        )


def _city_model_bboxes(
    conn: sqlite3.Connection,
    loaded: dict[int, tuple[float, ...]],
    *,
    copies: bool,
    new: NewRows | None,
) -> None:
    """Widen the city models' bboxes to their objects': ``loaded`` by model id (the union of the
    bboxes of the objects this import loaded, as the importer made them), and, with ``copies``,
    those of the objects that got xlink:href'd polygons (_bboxes_from_copies). A model of an
    earlier import holds them already: scanning every object table for them was most of an
    append's finish (×150 tiles: 0.15 s)."""
    content = dict(loaded)
    if copies:
        parts = " UNION ALL ".join(
            f"SELECT city_model_id, min_x, min_y, min_z, max_x, max_y, max_z FROM {t} "
            f"WHERE min_x IS NOT NULL AND id IN ({_copies_since(new)})"
            for t in schema.OBJECT_TABLES
            if t != "city_models"
        )
        for model_id, *box in conn.execute(
            f"SELECT city_model_id, min(min_x), min(min_y), min(min_z), max(max_x), max(max_y), "
            f"max(max_z) FROM ({parts}) WHERE city_model_id IS NOT NULL GROUP BY city_model_id"
        ):
            known = content.get(model_id)
            content[model_id] = tuple(box) if known is None else union(known, tuple(box))
    for model_id, content_box in sorted(content.items()):
        row = conn.execute(
            "SELECT min_x, min_y, min_z, max_x, max_y, max_z, bbox_source FROM city_models "
            "WHERE id = ?",
            (model_id,),
        ).fetchone()
        if row is None:
            continue
        *own, source = row
        if source is None:
            bbox, source = list(content_box), "computed"
        else:
            # An envelope that does not hold all features (a tile's buildings reaching over its
            # edge, a wrong envelope) is widened so "which model holds P" still finds them.
            bbox = list(union(tuple(own), content_box))
            if bbox != own:
                source = "envelope+computed"
        conn.execute(
            "UPDATE city_models SET min_x = ?, min_y = ?, min_z = ?, max_x = ?, max_y = ?, "
            "max_z = ?, bbox_source = ? WHERE id = ?",
            (*bbox, source, model_id),
        )
        conn.execute("DELETE FROM object_bbox_rtree WHERE id = ?", (model_id,))
        conn.execute(
            "INSERT INTO object_bbox_rtree VALUES (?, ?, ?, ?, ?, ?, ?)",
            (model_id, bbox[0], bbox[3], bbox[1], bbox[4], bbox[2], bbox[5]),
        )


def finish_database(
    conn: sqlite3.Connection,
    model_content: dict[int, tuple[float, ...]],
    theme: str | None = None,
    new: NewRows | None = None,
) -> Counter[str]:
    """Settle the whole-database steps; returns warnings by kind (with counts).
    ``model_content``: by city model id, the union of the bboxes of the objects loaded;
    ``theme``: the appearance theme that becomes the polygons' materials and textures (None:
    the first in the files; CityImportError for one no file has); ``new``: where an append's
    rows start (the module docstring; None: a new database, every row is new)."""
    warnings: Counter[str] = Counter()
    schema.create_indices(conn)
    if new is not None:
        conn.execute("CREATE TEMP TABLE IF NOT EXISTS retextured(geometry_id INTEGER PRIMARY KEY)")
        conn.execute("DELETE FROM temp.retextured")
    duplicates = _rename_duplicates(conn, new)
    if duplicates:
        warnings[
            f"{len(duplicates)} duplicate gml:id(s) renamed with a ~dupN suffix, "
            f"e.g. {duplicates[0]!r}"
        ] += 1
    dangling = _resolve_refs(conn, new)
    if dangling:
        warnings[
            f"dangling xlink:href to {len(dangling)} unknown gml:id(s), e.g. #{dangling[0]}"
        ] += 1
    unresolved = _resolve_surface_data_references(conn)
    if unresolved:
        warnings[
            f"dangling surfaceDataMember xlink:href to {len(unresolved)} unknown surface "
            f"data, e.g. #{unresolved[0]}"
        ] += 1
    theme = _resolve_appearances(conn, theme, new)
    if theme is not None:
        schema.set_metadata(conn, "appearance_theme", theme)
    _generate_texture_coordinates(conn)
    untextured = _render_texture_coords(conn, new)
    if untextured:
        warnings[
            f"{untextured} textured polygon(s) without usable texture coordinates, drawn in "
            "their material's colour"
        ] += 1
    # After the appearances, so the copies inherit their source polygon's material.
    copies = _materialise_refs(conn, new) > 0
    if copies:
        _bboxes_from_copies(conn, new)
    _city_model_bboxes(conn, model_content, copies=copies, new=new)
    bbox = conn.execute(
        "SELECT min(min_x), min(min_y), min(min_z), max(max_x), max(max_y), max(max_z) "
        "FROM city_models"
    ).fetchone()
    schema.set_metadata(conn, "bbox", list(bbox) if bbox[0] is not None else None)
    return warnings


def analyze(conn: sqlite3.Connection) -> None:
    """Statistics for the query planner, last (the R*Tree's included), from a sample of each
    index: enough to choose indices, and it keeps ANALYZE from reading the whole database."""
    conn.execute("PRAGMA analysis_limit = 1000")
    conn.execute("ANALYZE")
