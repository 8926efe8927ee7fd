"""The render_triangles table read for drawing: a selection's rows (folded into one row by
SQLite where it can), batched per material, and every triangle of the model at once."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import unquote, urlparse

import numpy as np

from cityar_store.errors import StoreError
from cityar_store.scene import DEFAULT_RGBA, FALLBACK_RGBA, MeshBatch
from cityar_store.store_backend import StoreDatabase

# Classes only seen from inside a room: left out of building hulls (thesis 4.2.1), and so of
# bridge and tunnel hulls.
INTERIOR_CLASSES = (
    "Room",
    "InteriorWallSurface",
    "CeilingSurface",
    "FloorSurface",
    "BuildingFurniture",
    "IntBuildingInstallation",
    "BridgeRoom",
    "BridgeFurniture",
    "IntBridgeInstallation",
    "HollowSpace",
    "TunnelFurniture",
    "IntTunnelInstallation",
)
# Top-level features other than buildings that a selection draws as it draws building hulls
# (their building_id is their own id): bridges, tunnels, roads and squares (their traffic
# areas lie on the ground), vegetation, city furniture, generic objects. Water bodies and land
# use are areas that would cover the ground, relief is the terrain batch.
DRAWN_FEATURE_CLASSES = (
    "Bridge",
    "Tunnel",
    "TransportationComplex",
    "Road",
    "Railway",
    "Track",
    "Square",
    "SolitaryVegetationObject",
    "PlantCover",
    "CityFurniture",
    "GenericCityObject",
    "GenericOccupiedSpace",
    "GenericUnoccupiedSpace",
    "GenericThematicSurface",
    "OtherConstruction",
)

# Render rows: (object id, gml_id, class, material id, n_triangles, float32 BLOB, lod). The
# gml_id comes by join: cheaper than a second lookup of tens of thousands of ids.
_ROW_COLUMNS = "t.object_id, o.gml_id, o.class, t.material_id, t.n_triangles, t.vertices_map, t.lod"
_ROW_FROM = "render_triangles t JOIN objects o ON o.id = t.object_id"
# Appended to the row path's rows (after a hull row's building and part): the texture and the
# polygon, whose per-vertex texture coordinates render_texture_coords holds.
_TEXTURE_COLUMNS = "t.texture_id, t.geometry_id"
# The same rows folded by the database into one row of concatenated columns (the backend's
# ``folded_render_columns``): a wide selection then builds a handful of Python objects instead
# of seven per polygon (the row path's cost is mostly that). Used when no row has a material
# and all share one LOD.


@dataclass(frozen=True)
class RenderSet:
    """Render rows column-wise: per row (polygon) its object id, gml_id, class, material key
    (None for all rows: none has a material), triangle count; all triangles' float32 map
    vertices concatenated in row order. ``lod_range``: the lowest and highest LOD of the rows
    (-1 for geometry without one; None when there are no rows). ``texture_keys`` /
    ``geometry_keys``: per row its texture (appearances id) or None, and its polygon's id
    (None for all rows: none has a texture)."""

    object_keys: np.ndarray
    gml_ids: Sequence[str]
    classes: Sequence[str]
    material_keys: Sequence[int | None] | None
    n_triangles: np.ndarray
    vertices: bytes
    lod_range: tuple[int, int] | None = None
    texture_keys: Sequence[int | None] | None = None
    geometry_keys: Sequence[int] | None = None

    @staticmethod
    def empty() -> RenderSet:
        return RenderSet(np.zeros(0, np.int64), [], [], None, np.zeros(0, np.int64), b"")

    @staticmethod
    def from_rows(rows: list[tuple]) -> RenderSet:
        """From rows (object id, gml_id, class, material id, n_triangles, BLOB, lod[, texture
        id, geometry id])."""
        if not rows:
            return RenderSet.empty()
        columns = list(zip(*rows, strict=True))
        keys, gml_ids, classes, materials, counts, blobs, lods = columns[:7]
        known = [-1 if lod is None else lod for lod in lods]
        textures = columns[7] if len(columns) > 8 else None
        if textures is not None and textures.count(None) == len(textures):
            textures = None
        return RenderSet(
            object_keys=np.asarray(keys, dtype=np.int64),
            gml_ids=gml_ids,
            classes=classes,
            material_keys=None if materials.count(None) == len(materials) else materials,
            n_triangles=np.asarray(counts, dtype=np.int64),
            vertices=b"".join(blobs),
            lod_range=(min(known), max(known)),
            texture_keys=textures,
            geometry_keys=None if textures is None else columns[8],
        )


@dataclass(frozen=True)
class TriangleSet:
    """Every render triangle of the model, map frame.

    ``vertices_map_m`` is T×3×3 float32; ``triangle_object_index`` (T,) indexes ``object_ids`` /
    ``object_classes``; ``triangle_material_index`` (T,) indexes ``materials``, a list of
    ``(material_id, diffuse_rgba)``.
    """

    vertices_map_m: np.ndarray
    triangle_object_index: np.ndarray
    object_ids: list[str]
    object_classes: list[str]
    triangle_material_index: np.ndarray
    materials: list[tuple[str, tuple[float, float, float, float]]]


def _lod_condition(max_lod: int | None) -> tuple[str, tuple[int, ...]]:
    """The SQL condition (and its parameter) keeping rows of LOD ≤ ``max_lod`` (geometry
    without an LOD always); none for None."""
    if max_lod is None:
        return "", ()
    if max_lod < 0:
        raise StoreError(f"LOD {max_lod} is no CityGML LOD (0-4): no selection")
    return " AND coalesce(t.lod, -1) <= ?", (int(max_lod),)


def hull_render_set(
    db: StoreDatabase, building_keys: Sequence[int], utf8: bool, max_lod: int | None = None
) -> RenderSet:
    """The exterior of these buildings (by row id; a bridge, road, … alike): every render row
    outside their rooms except the interior classes, at each building (part)'s highest LOD,
    or with ``max_lod`` its highest LOD up to that one. ``utf8``: the database's text is
    UTF-8."""
    if not building_keys:
        return RenderSet.empty()
    marks = ",".join("?" * len(INTERIOR_CLASSES))
    values, param = db.in_values(list(building_keys))
    lod_where, lod_params = _lod_condition(max_lod)
    where = (
        f"WHERE t.building_id IN ({values}) AND t.room_id IS NULL "
        f"AND t.object_class NOT IN ({marks}){lod_where}"
    )
    params = (param, *INTERIOR_CLASSES, *lod_params)
    folded = _folded(db, where, params, one_lod=True, utf8=utf8)
    if folded is not None:
        return folded
    rows = db.query(
        f"SELECT {_ROW_COLUMNS}, t.building_id, t.building_part_id, {_TEXTURE_COLUMNS} "
        f"FROM {_ROW_FROM} {where}",
        params,
    )
    # Several LODs: keep, per building (part), only its highest, so it is drawn once.
    return RenderSet.from_rows(highest_lod(rows))


def room_render_set(
    db: StoreDatabase, room_key: int, utf8: bool, max_lod: int | None = None
) -> RenderSet:
    """Every render row of the room: its surfaces, furniture, installations and openings, and
    the Room's own polygons (with ``max_lod`` those of LOD ≤ it). Those whose geometry is an
    xlink (the room's side of a door) have their own copy of it (the importer's xlink
    copies)."""
    # A Room has render rows of its own only where it defines polygons itself (a room given
    # by its lod4Solid alone, without boundary surfaces): a Room's solid that references its
    # surfaces by xlink stores nothing (containers get no xlink copies), so nothing is drawn
    # twice, and leaving the class out would leave such a room empty.
    lod_where, lod_params = _lod_condition(max_lod)
    where = f"WHERE t.room_id = ?{lod_where}"
    params = (room_key, *lod_params)
    folded = _folded(db, where, params, one_lod=False, utf8=utf8)
    if folded is not None:
        return folded
    return RenderSet.from_rows(
        db.query(f"SELECT {_ROW_COLUMNS}, {_TEXTURE_COLUMNS} FROM {_ROW_FROM} {where}", params)
    )


def _folded(
    db: StoreDatabase, where: str, params: Sequence[Any], one_lod: bool, utf8: bool
) -> RenderSet | None:
    """The render rows as one folded row; None when the row path is needed (materials,
    textures, or several LODs where ``one_lod`` asks for one)."""
    n, keys, gml_ids, classes, counts, blob, n_materials, low, high = db.query(
        f"SELECT {db.folded_render_columns()} FROM {_ROW_FROM} {where}", params
    )[0]
    if n == 0:
        return RenderSet.empty()
    if n_materials or (one_lod and low != high) or not utf8:
        return None
    if db.query(
        f"SELECT EXISTS (SELECT 1 FROM render_triangles t {where} AND t.texture_id > 0)", params
    )[0][0]:
        return None
    return RenderSet(
        object_keys=np.fromstring(keys, dtype=np.int64, sep=","),
        gml_ids=gml_ids.split("\x1f"),
        classes=classes.split("\x1f"),
        material_keys=None,
        n_triangles=np.fromstring(counts, dtype=np.int64, sep=","),
        vertices=blob,
        lod_range=(int(low), int(high)),
    )


def highest_lod(rows: list[tuple]) -> list[tuple]:
    """Render rows tagged with (building, part) → the rows of each group's highest LOD, the
    tag taken out (what follows it, the texture columns, kept)."""
    best: dict[tuple, int] = {}
    for r in rows:
        lod = -1 if r[6] is None else r[6]
        if lod > best.get(r[7:9], -2):
            best[r[7:9]] = lod
    return [r[:7] + r[9:] for r in rows if (-1 if r[6] is None else r[6]) == best[r[7:9]]]


def mesh_batches(
    db: StoreDatabase, rows: RenderSet
) -> tuple[list[str], list[str], list[MeshBatch]]:
    """Render rows → (object gml_ids, their classes, one batch per material); objects
    without a material are batched per class. Column-wise numpy, so that a 45k-polygon
    selection spends its time in SQLite, not in Python loops."""
    if len(rows.object_keys) == 0:
        return [], [], []
    # Objects in ascending id order; row_object maps each row to its object's index.
    _, first, row_object = np.unique(rows.object_keys, return_index=True, return_inverse=True)
    row_object = row_object.reshape(-1)
    first_rows = first.tolist()
    object_ids = [rows.gml_ids[i] for i in first_rows]
    object_classes = [rows.classes[i] for i in first_rows]

    row_keys: Sequence[Any] = rows.classes
    if rows.material_keys is not None:
        row_keys = [
            m if m is not None else c for m, c in zip(rows.material_keys, rows.classes, strict=True)
        ]
    n_tri = rows.n_triangles
    row_st = _row_texture_coords(db, rows)
    if row_st:
        # A textured row's key: (texture, its material or class), so that a batch has one image
        # and one colour to fall back on when the image cannot be read.
        row_keys = list(row_keys)
        for i in row_st:
            row_keys[i] = (rows.texture_keys[i], row_keys[i])  # type: ignore[index]
    code_of = {k: i for i, k in enumerate(dict.fromkeys(row_keys))}
    codes = np.fromiter(map(code_of.__getitem__, row_keys), np.int64, len(row_keys))
    batch_keys = list(code_of)
    triangles = np.frombuffer(rows.vertices, np.float32).reshape(-1, 9)
    tri_code = np.repeat(codes, n_tri)
    by_code = np.argsort(tri_code, kind="stable")
    triangles = triangles[by_code].reshape(-1, 3)
    tri_object = np.repeat(row_object.astype(np.uint32), n_tri)[by_code]
    tri_per_code = np.bincount(tri_code, minlength=len(batch_keys)).tolist()
    tri_st = None
    if row_st:
        first_triangle = np.concatenate([[0], np.cumsum(n_tri)])
        tri_st = np.zeros((len(triangles) // 3, 6), np.float32)
        for i, st in row_st.items():
            tri_st[first_triangle[i] : first_triangle[i + 1]] = st.reshape(-1, 6)
        tri_st = tri_st[by_code].reshape(-1, 2)
    plain_keys = [k[1] if isinstance(k, tuple) else k for k in batch_keys]
    looked_up = materials(db, [k for k in plain_keys if isinstance(k, int)])
    images = texture_images(db, [k[0] for k in batch_keys if isinstance(k, tuple)])
    out = []
    start = 0
    for key, plain, n in zip(batch_keys, plain_keys, tri_per_code, strict=True):
        if n == 0:
            continue
        end = start + n
        if isinstance(plain, int):
            material_id, rgba = looked_up.get(plain, (f"material:{plain}", FALLBACK_RGBA))
        else:
            material_id, rgba = f"default:{plain}", DEFAULT_RGBA.get(plain, FALLBACK_RGBA)
        st, image = None, None
        if isinstance(key, tuple) and tri_st is not None:
            texture_gml_id, image = images.get(key[0], (f"texture:{key[0]}", None))
            material_id = f"{material_id}+texture:{texture_gml_id}"
            st = tri_st[3 * start : 3 * end]
        out.append(
            MeshBatch(
                material_id,
                rgba,
                triangles[3 * start : 3 * end],
                tri_object[start:end],
                st=st,
                texture_path=image,
            )
        )
        start = end
    return object_ids, object_classes, out


def _row_texture_coords(db: StoreDatabase, rows: RenderSet) -> dict[int, np.ndarray]:
    """By row index, the (3·n, 2) float32 texture coordinates of the textured rows (those
    whose coordinates the import could make; the others are drawn in their colour)."""
    if rows.texture_keys is None or rows.geometry_keys is None:
        return {}
    textured = [i for i, k in enumerate(rows.texture_keys) if k is not None]
    values, param = db.in_values([int(rows.geometry_keys[i]) for i in textured])
    found = {
        geometry: (texture, blob)
        for geometry, texture, blob in db.query(
            f"SELECT geometry_id, texture_id, st FROM render_texture_coords "
            f"WHERE geometry_id IN ({values})",
            (param,),
        )
    }
    out = {}
    for i in textured:
        texture, blob = found.get(rows.geometry_keys[i], (None, b""))
        if texture == rows.texture_keys[i] and len(blob) == 24 * int(rows.n_triangles[i]):
            out[i] = np.frombuffer(blob, "<f4").reshape(-1, 2)
    return out


def texture_images(db: StoreDatabase, keys: Sequence[int]) -> dict[int, tuple[str, str | None]]:
    """appearances row id → (texture gml:id, its image's path): the imageURI relative to the
    folder of the file it came from (as CityGML and CityJSON define it), or absolute; None for
    an image not on this machine (a URL, no imageURI)."""
    if not keys:
        return {}
    values, param = db.in_values(sorted(set(keys)))
    rows = db.query(
        "SELECT a.id, a.gml_id, a.image_uri, s.path FROM appearances a "
        f"LEFT JOIN source_files s ON s.id = a.source_file_id WHERE a.id IN ({values})",
        (param,),
    )
    out: dict[int, tuple[str, str | None]] = {}
    for key, gml_id, uri, source in rows:
        out[key] = (gml_id, _image_path(uri, source))
    return out


def _image_path(uri: str | None, source_path: str | None) -> str | None:
    if not uri:
        return None
    if uri.startswith("file://"):
        return unquote(urlparse(uri).path)
    if "://" in uri:
        return None
    # CityGML writes URIs with "/" whatever the platform; "%20" for a space.
    relative = PurePosixPath(unquote(uri.replace("\\", "/")))
    if relative.is_absolute() or source_path is None:
        return str(relative)
    return str(Path(source_path).parent / relative)


def materials(db: StoreDatabase, keys: Sequence[int]) -> dict[int, tuple[str, tuple[float, ...]]]:
    """appearances row id → (material gml:id, diffuse RGBA 0..1); unset colour channels are
    the fallback's, the alpha is 1 − transparency."""
    if not keys:
        return {}
    values, param = db.in_values(list(keys))
    rows = db.query(
        "SELECT id, gml_id, diffuse_r, diffuse_g, diffuse_b, transparency FROM appearances "
        f"WHERE id IN ({values})",
        (param,),
    )
    out = {}
    for key, gml_id, r, g, b, transparency in rows:
        base = FALLBACK_RGBA
        rgba = (
            base[0] if r is None else float(r),
            base[1] if g is None else float(g),
            base[2] if b is None else float(b),
            1.0 - float(transparency or 0.0),
        )
        out[key] = (gml_id, rgba)
    return out


def all_triangles(db: StoreDatabase, include_terrain: bool = True) -> TriangleSet:
    """Every render triangle (and, by default, every terrain triangle as TINRelief)."""
    rows = db.query(
        "SELECT object_id, object_class, material_id, n_triangles, vertices_map "
        "FROM render_triangles ORDER BY geometry_id"
    )
    terrain = (
        db.query(
            "SELECT relief_id, x0_map_m, y0_map_m, z0_map_m, x1_map_m, y1_map_m, z1_map_m, "
            "x2_map_m, y2_map_m, z2_map_m FROM terrain_triangles ORDER BY id"
        )
        if include_terrain
        else []
    )
    keys = list(dict.fromkeys([r[0] for r in rows] + [r[0] for r in terrain]))
    index_of = {k: i for i, k in enumerate(keys)}
    names = db.gml_ids(keys)
    material_keys = list(dict.fromkeys(r[2] if r[2] is not None else r[1] for r in rows))
    if terrain:
        material_keys.append("TINRelief")
    looked_up = materials(db, [k for k in material_keys if isinstance(k, int)])
    material_list = [
        looked_up.get(k, (f"material:{k}", FALLBACK_RGBA))
        if isinstance(k, int)
        else (f"default:{k}", DEFAULT_RGBA.get(k, FALLBACK_RGBA))
        for k in material_keys
    ]
    material_index = {k: i for i, k in enumerate(material_keys)}
    counts = np.fromiter((r[3] for r in rows), np.int64, len(rows))
    vertices = np.frombuffer(b"".join(r[4] for r in rows), np.float32).reshape(-1, 3, 3)
    if int(counts.sum()) != len(vertices) or (counts < 0).any():
        # Counts that disagree with the BLOBs would give triangles the wrong objects silently.
        raise StoreError(
            f"{db.path} is damaged: render_triangles counts {int(counts.sum())} triangles, "
            f"its BLOBs hold {len(vertices)}"
        )
    obj = np.repeat(np.fromiter((index_of[r[0]] for r in rows), np.uint32, len(rows)), counts)
    mat = np.repeat(
        np.fromiter(
            (material_index[r[2] if r[2] is not None else r[1]] for r in rows),
            np.uint32,
            len(rows),
        ),
        counts,
    )
    if terrain:
        tv = np.asarray([t[1:] for t in terrain], dtype=np.float32).reshape(-1, 3, 3)
        vertices = np.concatenate([vertices, tv])
        obj = np.concatenate([obj, [index_of[t[0]] for t in terrain]]).astype(np.uint32)
        mat = np.concatenate([mat, np.full(len(terrain), material_index["TINRelief"], np.uint32)])
    return TriangleSet(
        vertices_map_m=vertices,
        triangle_object_index=obj,
        object_ids=[names.get(k, (str(k), ""))[0] for k in keys],
        object_classes=[names.get(k, ("", "TINRelief"))[1] for k in keys],
        triangle_material_index=mat,
        materials=material_list,
    )
