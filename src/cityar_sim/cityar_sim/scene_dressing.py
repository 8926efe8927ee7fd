"""Turns a :class:`SimWorld` into renderer batches that look like a real place.

The model's own triangles get procedural textures by CityGML class (walls, floors, ceilings,
roofs, terrain, furniture, windows, one texture per door). Around each door it adds what a real
door has and the model does not: a dark gap and a frame on both sides, and handles. On the walls
it adds distractors (posters, pictures, cupboards and shelves, some of them door-sized; on
request also tall posters, framed pictures and whiteboards).

Truth is kept exact: the door polygon itself is never moved or covered, and its edge is where
the image shows an edge. The leaf texture fills the polygon to its edge; the dark gap lies
outside it, as a strip that starts on the polygon's edge in the door's plane and rises toward
the viewer to ``GAP_OUTER_STANDOFF_M`` under the frame. Its slope (stand-off / width) is below
``1 / tan 70°``, so a ray to any point of the door at up to 70° from its normal passes above it
and the strip cannot hide the door's corners; it touches the door's edge, so no bright sliver of
wall shows between leaf and gap. Where it meets a wall coplanar with the door, the two are closer
than the depth buffer resolves only within ``Δz / slope`` of the edge (24-bit depth, near plane
5 cm: Δz ≈ z² / (0.05 m · 2²⁴) ≈ 0.1 mm at 9 m, i.e. < 0.5 mm, a few hundredths of a pixel).
The frame stands off further (``FRAME_STANDOFF_M``) and starts ``stand-off × tan 70°`` outside
the edge, over the gap, so it cannot hide the corners either. A door set in a wall's thickness
(the sample LOD4 model: mid-wall in a 20 cm wall) hides gap and frame inside the wall; there the
reveal meets the leaf at the polygon's edge, and at an angle the near reveal hides the near post
(as a real reveal does; simulate.py marks such corners as not visible).

Ids: model triangles keep their object ids; added geometry gets ids from ``DressedScene.
first_added_id`` upward, listed in ``added`` with its kind.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cityar_render.renderer import Batch
from cityar_sim import procedural_textures as tex
from cityar_sim.sim_world import SimDoor, SimWorld

# Largest angle between the view direction and a door's normal the scenarios use (thesis: 70°).
MAX_VIEW_ANGLE_DEG = 70.0
_TAN_MAX = float(np.tan(np.radians(MAX_VIEW_ANGLE_DEG)))
# The gap strip's stand-off at its outer end, under the frame (its inner end lies on the door).
GAP_OUTER_STANDOFF_M = 0.004
FRAME_STANDOFF_M = 0.005
FRAME_WIDTH_M = 0.07
HANDLE_HEIGHT_M = 1.02
# What ``_distractors`` draws from by default (the door scenes and the bags; a kind listed twice
# is drawn twice as often). Other kinds: ``tall_poster`` (a door-sized banner or mirror hung
# low), ``framed_picture`` (a picture in a frame that stands off the wall), ``whiteboard``.
DEFAULT_DISTRACTOR_KINDS = ("poster", "picture", "cupboard", "shelf", "poster")
# Flat distractors drawn as one textured rectangle on the wall, and their sizes (m): width,
# height and the centre's height above the floor, each a uniform range; None: h / 2 (on the
# floor) or, for a tall poster, its bottom 0.25-0.8 m above the floor.
FLAT_KINDS: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float] | None]]
FLAT_KINDS = {
    "poster": ((0.4, 1.0), (0.55, 1.2), (1.2, 1.7)),
    "picture": ((0.3, 0.8), (0.25, 0.6), (1.2, 1.7)),
    "tall_poster": ((0.5, 1.0), (1.4, 2.0), None),
    "framed_picture": ((0.4, 0.9), (0.5, 1.3), (1.25, 1.7)),
    "whiteboard": ((1.0, 1.8), (0.8, 1.2), (1.35, 1.6)),
}

# Classes that are not drawn: ClosureSurfaces close a volume virtually, nothing is there.
HIDDEN_CLASSES = {"ClosureSurface"}

# Surface texture kind per CityGML class; classes not listed get plaster.
CLASS_TEXTURE = {
    "InteriorWallSurface": "plaster",
    "WallSurface": "exterior",
    "OuterCeilingSurface": "exterior_plaster",
    "OuterFloorSurface": "exterior_plaster",
    "FloorSurface": "floor",
    "GroundSurface": "floor",
    "CeilingSurface": "ceiling",
    "RoofSurface": "roof",
    "TINRelief": "grass",
    "ReliefFeature": "grass",
    "BuildingFurniture": "furniture_wood",
    "BuildingInstallation": "metal",
    "IntBuildingInstallation": "metal",
}


def default_rgba(cityg_class: str) -> tuple[float, float, float, float]:
    """The store's per-class default colour (the material of an unstyled model)."""
    from cityar_store.scene import DEFAULT_RGBA, FALLBACK_RGBA

    return DEFAULT_RGBA.get(cityg_class, FALLBACK_RGBA)


@dataclass(frozen=True)
class AddedObject:
    """Geometry the dressing added: ``kind`` (frame, gap, handle, poster, picture, cupboard,
    shelf), its id in the id buffer, and its corners in map for flat ones (4×3) or None."""

    object_id: int
    kind: str
    door_like: bool
    corners_map_m: np.ndarray | None = None


@dataclass
class DressedScene:
    """Batches to upload plus what was added (see the module docstring)."""

    batches: list[Batch]
    first_added_id: int
    added: list[AddedObject] = field(default_factory=list)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


def _normals(tri: np.ndarray) -> np.ndarray:
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def planar_uv(tri: np.ndarray, tile_m: float) -> np.ndarray:
    """uv (3T×2) of triangles (T, 3, 3): horizontal faces by (x, y), others along the wall and
    down (v grows downward like image rows), in repeats of ``tile_m`` metres."""
    n = _normals(tri)
    up = np.array([0.0, 0.0, 1.0])
    tangent = np.cross(up, n)
    tn = np.linalg.norm(tangent, axis=1, keepdims=True)
    tangent = np.where(tn > 1e-6, tangent / np.maximum(tn, 1e-12), [1.0, 0.0, 0.0])
    horizontal = np.abs(n[:, 2]) > 0.7
    u = np.einsum("tvk,tk->tv", tri, tangent)
    v = -tri[:, :, 2]
    u = np.where(horizontal[:, None], tri[:, :, 0], u)
    v = np.where(horizontal[:, None], tri[:, :, 1], v)
    return (np.stack([u, v], axis=2) / tile_m).reshape(-1, 2)


def _door_frame_axes(door: SimDoor) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    c = door.corners_map_m
    right = _unit(c[1] - c[0])
    up = _unit(c[0] - c[3])
    return c[3], right, up, door.width_m, door.height_m


def door_uv(door: SimDoor, points_map_m: np.ndarray) -> np.ndarray:
    """uv of points on a door: u 0..1 left→right, v 0..1 top→bottom as seen from the normal."""
    bl, right, up, w, h = _door_frame_axes(door)
    d = np.asarray(points_map_m, np.float64) - bl
    return np.stack([d @ right / w, 1.0 - d @ up / h], axis=1)


def _rect(origin, ax_u, ax_v, u0, u1, v0, v1) -> np.ndarray:
    """Two triangles of the rectangle origin + [u0,u1]·ax_u + [v0,v1]·ax_v (6×3)."""
    p = [origin + u * ax_u + v * ax_v for u, v in ((u0, v0), (u1, v0), (u1, v1), (u0, v1))]
    return np.array([p[0], p[1], p[2], p[0], p[2], p[3]])


def _gap_strips(bl, right, up, rise, w: float, h: float, width: float) -> np.ndarray:
    """Triangles (18×3) of the gap around a door's posts and head: three mitred strips whose
    inner edge is the door's edge (in its plane) and whose outer edge, ``width`` out, is raised
    by the vector ``rise``."""
    tl, tr = bl + h * up, bl + w * right + h * up
    br = bl + w * right
    out_bl = bl - width * right + rise
    out_br = br + width * right + rise
    out_tl = tl - width * right + width * up + rise
    out_tr = tr + width * right + width * up + rise
    quads = ((bl, tl, out_tl, out_bl), (tl, tr, out_tr, out_tl), (tr, br, out_br, out_tr))
    return np.array([p for q in quads for p in (q[0], q[1], q[2], q[0], q[2], q[3])])


def _box(centre, ax_u, ax_v, ax_w, size) -> np.ndarray:
    """12 triangles (36×3) of a box around centre with half-sizes along three unit axes."""
    a, b, c = (np.asarray(s) / 2.0 for s in size)
    out = []
    for ax, other1, other2, half, h1, h2 in (
        (ax_w, ax_u, ax_v, c, a, b),
        (ax_u, ax_v, ax_w, a, b, c),
        (ax_v, ax_w, ax_u, b, c, a),
    ):
        for s in (-1.0, 1.0):
            out.append(_rect(centre + s * half * ax, other1, other2, -h1, h1, -h2, h2))
    return np.concatenate(out)


class _Ids:
    def __init__(self, start: int) -> None:
        self.next = start

    def take(self) -> int:
        self.next += 1
        return self.next - 1


def _door_extras(door: SimDoor, ids: _Ids, rng: np.random.Generator, out: DressedScene):
    """Frames, gap strips and handles of one door, both sides."""
    bl, right, up, w, h = _door_frame_axes(door)
    n = _unit(door.normal_map)
    frame_in = FRAME_STANDOFF_M * _TAN_MAX + 0.002
    frame_out = frame_in + FRAME_WIDTH_M
    gap_out = frame_in + 0.001
    frames, gaps, handles = [], [], []
    lock_left = bool(rng.random() < 0.5)
    for side in (1.0, -1.0):
        o = bl + side * FRAME_STANDOFF_M * n
        frames.append(_rect(o, right, up, -frame_out, -frame_in, 0.0, h + frame_in))
        frames.append(_rect(o, right, up, w + frame_in, w + frame_out, 0.0, h + frame_in))
        frames.append(_rect(o, right, up, -frame_out, w + frame_out, h + frame_in, h + frame_out))
        gaps.append(_gap_strips(bl, right, up, side * GAP_OUTER_STANDOFF_M * n, w, h, gap_out))
        u_handle = 0.08 if lock_left else w - 0.08
        lever_dir = right if lock_left else -right
        centre = bl + u_handle * right + HANDLE_HEIGHT_M * up + side * 0.055 * n
        handles.append(_box(centre + 0.05 * lever_dir, right, up, n, (0.12, 0.022, 0.022)))
        handles.append(
            _box(bl + u_handle * right + HANDLE_HEIGHT_M * up, right, up, n, (0.02, 0.02, 0.11))
        )
        handles.append(
            _box(
                bl + u_handle * right + (HANDLE_HEIGHT_M - 0.12) * up + side * 0.004 * n,
                right,
                up,
                n,
                (0.03, 0.05, 0.008),
            )
        )
    frame_rgb = tex.plaster(rng, tex.paint(rng, 150, 250), size=64)
    for kind, parts, batch_rgb, rgba in (
        ("frame", frames, frame_rgb, (1.0, 1.0, 1.0, 1.0)),
        ("gap", gaps, None, (0.08, 0.08, 0.08, 1.0)),
        ("handle", handles, tex.metal(rng), (1.0, 1.0, 1.0, 1.0)),
    ):
        oid = ids.take()
        pos = np.concatenate(parts)
        uv = planar_uv(pos.reshape(-1, 3, 3), 0.5) if batch_rgb is not None else None
        out.batches.append(
            Batch(pos, np.full(len(pos) // 3, oid), rgba, uv=uv, texture_rgb=batch_rgb, name=kind)
        )
        out.added.append(AddedObject(oid, kind, door_like=False))


def _wall_candidates(world: SimWorld, wall_ids: set[int]) -> tuple[np.ndarray, np.ndarray]:
    """Vertical wall triangles (T,3,3) of the given objects and their areas."""
    keep = np.isin(world.object_ids, list(wall_ids))
    tri = world.triangles_map_m[keep].astype(np.float64)
    n = _normals(tri)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    vertical = np.abs(n[:, 2]) < 0.1
    return tri[vertical & (area > 0.3)], area[vertical & (area > 0.3)]


def _on_wall(tri: np.ndarray, points: np.ndarray) -> bool:
    """All points lie inside some triangle of ``tri`` (they are in its plane already)."""
    for p in points:
        e0, e1 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        d = p - tri[:, 0]
        d00, d01, d11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
        d20, d21 = (d * e0).sum(1), (d * e1).sum(1)
        den = d00 * d11 - d01 * d01
        v = (d11 * d20 - d01 * d21) / np.where(den == 0, 1, den)
        w = (d00 * d21 - d01 * d20) / np.where(den == 0, 1, den)
        plane = np.abs((d * _normals(tri)).sum(1)) < 0.02
        if not np.any(plane & (v >= -1e-6) & (w >= -1e-6) & (v + w <= 1 + 1e-6)):
            return False
    return True


def _distractors(
    world: SimWorld,
    facing_map_m: np.ndarray,
    region: tuple[np.ndarray, np.ndarray] | None,
    count: int,
    ids: _Ids,
    rng: np.random.Generator,
    out: DressedScene,
    kinds: tuple[str, ...] = DEFAULT_DISTRACTOR_KINDS,
    floor_of_wall: bool = False,
) -> None:
    """Distractors of ``kinds`` (flat ones in ``FLAT_KINDS``, cupboards, shelves) on walls
    facing ``facing_map_m``. Heights are above the bottom of the wall each one is on
    (``floor_of_wall``) or above the lowest point of all walls in its orientation, outside
    ones included: below a raised room's floor, so that nothing standing fits on an inside
    wall there (what the door scenes and the shipped bag were made with)."""
    wall_classes = {"InteriorWallSurface", "WallSurface"}
    wall_ids = {
        int(i) for i, c in zip(world.object_ids, world.classes, strict=True) if c in wall_classes
    }
    tri, area = _wall_candidates(world, wall_ids)
    if len(tri) == 0:
        return
    keep_out = [(o.centre_map_m, 0.5 * o.width_m + 0.35) for o in world.doors]
    windows = world.triangles_map_m[world.classes == "Window"].astype(np.float64)
    keep_out += [(t.mean(axis=0), 0.8) for t in windows]
    placed: list[tuple[np.ndarray, float]] = []
    for _ in range(count * 8):
        if len(placed) >= count:
            break
        i = int(rng.choice(len(tri), p=area / area.sum()))
        a, b = rng.random(2)
        if a + b > 1:
            a, b = 1 - a, 1 - b
        p = tri[i, 0] + a * (tri[i, 1] - tri[i, 0]) + b * (tri[i, 2] - tri[i, 0])
        if region is not None and not np.all((p > region[0] - 0.05) & (p < region[1] + 0.05)):
            continue
        n = _normals(tri[i : i + 1])[0]
        if np.dot(n, facing_map_m - p) < 0:
            n = -n
        along = _unit(np.cross([0.0, 0.0, 1.0], n))
        up = np.array([0.0, 0.0, 1.0])
        parallel = np.abs(_normals(tri) @ n) > 0.99
        if floor_of_wall:
            parallel &= np.abs(((tri[:, 0] - p) * n).sum(axis=1)) < 0.02
        floor_z = float(tri[parallel][:, :, 2].min())
        kind = str(rng.choice(list(kinds)))
        if kind in FLAT_KINDS:
            w_range, h_range, z_range = FLAT_KINDS[kind]
            w, h = rng.uniform(*w_range), rng.uniform(*h_range)
            z = rng.uniform(*z_range) if z_range else h / 2 + rng.uniform(0.25, 0.8)
            centre = np.array([p[0], p[1], floor_z + z])
        else:
            w = rng.uniform(0.7, 1.2)
            h = rng.uniform(1.7, 2.1)
            centre = np.array([p[0], p[1], floor_z + h / 2])
        radius = 0.5 * w + 0.1
        if any(np.linalg.norm(centre[:2] - c[:2]) < r + radius for c, r in keep_out + placed):
            continue
        corners = np.array(
            [
                centre + s * 0.5 * w * along + t * 0.5 * h * up
                for s, t in ((-1, 1), (1, 1), (1, -1), (-1, -1))
            ]
        )
        if not _on_wall(tri, corners):
            continue
        oid = ids.take()
        if kind in FLAT_KINDS:
            # A framed picture's frame is a box 2-4 cm deep around it; the picture sits in it.
            stand_off = 0.004 if kind != "framed_picture" else rng.uniform(0.02, 0.04)
            o = centre + stand_off * n
            pos = _rect(o, along, -up, -w / 2, w / 2, -h / 2, h / 2)
            uv = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]], float)
            img = tex.whiteboard(rng, w, h) if kind == "whiteboard" else tex.poster(rng, w, h)
            out.batches.append(Batch(pos, [oid, oid], uv=uv, texture_rgb=img, name=kind))
            if kind in ("framed_picture", "whiteboard"):
                _frame_bars(centre, along, up, n, w, h, stand_off, kind, oid, rng, out)
            out.added.append(AddedObject(oid, kind, False, corners + stand_off * n))
        else:
            depth = rng.uniform(0.35, 0.55)
            body_centre = centre + (depth / 2 + 0.01) * n
            wood = tex.furniture_wood(rng)
            body = _box(body_centre, along, up, n, (w, h, depth))
            uv = planar_uv(body.reshape(-1, 3, 3), 1.0)
            out.batches.append(
                Batch(body, np.full(len(body) // 3, oid), uv=uv, texture_rgb=wood, name=kind)
            )
            front = body_centre + (depth / 2 + 0.003) * n
            if kind == "cupboard":
                pos = _rect(front, along, -up, -w / 2, w / 2, -h / 2, h / 2)
                uv = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]], float)
                img = tex.cupboard_front(rng, w, h)
                out.batches.append(Batch(pos, [oid, oid], uv=uv, texture_rgb=img, name=kind))
            else:
                boards = [
                    _box(front - (0.5 * depth) * n + z * up, along, up, n, (w - 0.04, 0.025, depth))
                    for z in np.linspace(-h / 2 + 0.1, h / 2 - 0.05, int(rng.integers(4, 7)))
                ]
                books = []
                for z in np.linspace(-h / 2 + 0.1, h / 2 - 0.05, 5)[:-1]:
                    x = -w / 2 + 0.05
                    while x < w / 2 - 0.1:
                        bw, bh = rng.uniform(0.02, 0.06), rng.uniform(0.15, 0.3)
                        c = (
                            front
                            - 0.3 * depth * n
                            + (x + bw / 2) * along
                            + (z + bh / 2 + 0.013) * up
                        )
                        books.append(_box(c, along, up, n, (bw, bh, 0.2)))
                        x += bw + rng.uniform(0.0, 0.05)
                dark = np.concatenate(boards)
                out.batches.append(
                    Batch(dark, np.full(len(dark) // 3, oid), (0.35, 0.25, 0.18, 1.0), name="shelf")
                )
                if books:
                    bk = np.concatenate(books)
                    out.batches.append(
                        Batch(
                            bk,
                            np.full(len(bk) // 3, oid),
                            (*rng.uniform(0.2, 0.8, 3), 1.0),
                            name="books",
                        )
                    )
            out.added.append(
                AddedObject(oid, kind, kind == "cupboard", front_corners(front, along, up, w, h))
            )
        placed.append((centre, radius))


def _frame_bars(centre, along, up, n, w, h, depth, kind, oid, rng, out: DressedScene) -> None:
    """Four boxes around a ``w`` × ``h`` picture or board (m) standing ``depth`` off the wall:
    a picture's wooden or painted frame 3-9 cm wide, a whiteboard's aluminium rim of 2 cm."""
    bar = 0.02 if kind == "whiteboard" else rng.uniform(0.03, 0.09)
    d = max(depth, 0.015) + 0.003
    mid = centre + 0.5 * d * n
    half_w, half_h = 0.5 * w + 0.5 * bar, 0.5 * h + 0.5 * bar
    bars = [
        _box(mid + s * half_h * up, along, up, n, (w + 2 * bar, bar, d)) for s in (-1.0, 1.0)
    ] + [_box(mid + s * half_w * along, along, up, n, (bar, h, d)) for s in (-1.0, 1.0)]
    pos = np.concatenate(bars)
    texture = tex.metal(rng) if kind == "whiteboard" else tex.furniture_wood(rng)
    out.batches.append(
        Batch(
            pos,
            np.full(len(pos) // 3, oid),
            uv=planar_uv(pos.reshape(-1, 3, 3), 1.0),
            texture_rgb=texture,
            name=f"{kind}_frame",
        )
    )


def front_corners(centre, along, up, w, h) -> np.ndarray:
    """Corners TL, TR, BR, BL of a w×h rectangle around ``centre`` (4×3)."""
    return np.array(
        [
            centre + s * 0.5 * w * along + t * 0.5 * h * up
            for s, t in ((-1, 1), (1, 1), (1, -1), (-1, -1))
        ]
    )


def dress_world(
    world: SimWorld,
    rng: np.random.Generator,
    facing_map_m: np.ndarray | None = None,
    region: tuple[np.ndarray, np.ndarray] | None = None,
    distractors: int = 6,
    distractor_kinds: tuple[str, ...] = DEFAULT_DISTRACTOR_KINDS,
    floor_of_wall: bool = False,
) -> DressedScene:
    """Textured batches of ``world`` plus door details and ``distractors`` objects of
    ``distractor_kinds`` (heights: ``floor_of_wall``, see ``_distractors``)
    on walls that face ``facing_map_m`` inside the box ``region`` (min, max in map; None:
    anywhere)."""
    first = int(world.object_ids.max(initial=0)) + 1000
    ids = _Ids(first)
    out = DressedScene(batches=[], first_added_id=first)
    exterior = str(rng.choice(["exterior_plaster", "brick"]))
    floor = str(rng.choice(["wood_floor", "tiles"]))
    kinds = {"exterior": exterior, "floor": floor}
    textures: dict[str, np.ndarray] = {}
    classes = world.classes
    door_ids = {d.object_id for d in world.doors}
    drawn = ~np.isin(classes, list(HIDDEN_CLASSES))
    surface = drawn & ~np.isin(world.object_ids, list(door_ids)) & (classes != "Window")
    for kind in sorted(
        {
            kinds.get(CLASS_TEXTURE.get(str(c), "plaster"), CLASS_TEXTURE.get(str(c), "plaster"))
            for c in np.unique(classes[surface])
        }
    ):
        textures[kind] = tex.SURFACE_TEXTURES[kind](rng)
    kind_of = np.array(
        [
            kinds.get(CLASS_TEXTURE.get(str(c), "plaster"), CLASS_TEXTURE.get(str(c), "plaster"))
            for c in classes
        ]
    )
    for kind in sorted(textures):
        sel = surface & (kind_of == kind)
        if not np.any(sel):
            continue
        tri = world.triangles_map_m[sel].astype(np.float64)
        rgba = world.rgba[sel].mean(axis=0)
        # The model's material tints the texture; the textures already carry the class colour,
        # so only the hue of a real X3DMaterial is kept, not the default's.
        tint = tuple(float(x) for x in np.clip(rgba / max(rgba[:3].max(), 1e-6), 0.6, 1.0))
        out.batches.append(
            Batch(
                tri.reshape(-1, 3),
                world.object_ids[sel],
                (*tint[:3], 1.0),
                uv=planar_uv(tri, tex.TILE_M.get(kind, 2.0)),
                texture_rgb=textures[kind],
                name=kind,
            )
        )
    window_sel = drawn & (classes == "Window")
    if np.any(window_sel):
        img = tex.window_view(rng)
        for oid in np.unique(world.object_ids[window_sel]):
            sel = window_sel & (world.object_ids == oid)
            tri = world.triangles_map_m[sel].astype(np.float64)
            out.batches.append(
                Batch(
                    tri.reshape(-1, 3),
                    world.object_ids[sel],
                    uv=_extent_uv(tri),
                    texture_rgb=img,
                    name="window",
                )
            )
    for door in world.doors:
        sel = world.object_ids == door.object_id
        tri = world.triangles_map_m[sel].astype(np.float64).reshape(-1, 3)
        img = tex.door_leaf(rng, door.width_m, door.height_m)
        out.batches.append(
            Batch(tri, world.object_ids[sel], uv=door_uv(door, tri), texture_rgb=img, name="door")
        )
        _door_extras(door, ids, rng, out)
    if facing_map_m is not None and distractors > 0:
        facing = np.asarray(facing_map_m, float)
        _distractors(
            world, facing, region, distractors, ids, rng, out, distractor_kinds, floor_of_wall
        )
    return out


def _extent_uv(tri: np.ndarray) -> np.ndarray:
    """uv 0..1 over the extent of one flat object's triangles (T, 3, 3), v downward."""
    pts = tri.reshape(-1, 3)
    n = _normals(tri).mean(axis=0)
    along = np.cross([0.0, 0.0, 1.0], n)
    along = _unit(along) if np.linalg.norm(along) > 1e-6 else np.array([1.0, 0.0, 0.0])
    u = pts @ along
    v = -pts[:, 2] if abs(_unit(n)[2]) < 0.7 else pts[:, 1]
    return np.stack([(u - u.min()) / max(np.ptp(u), 1e-6), (v - v.min()) / max(np.ptp(v), 1e-6)], 1)
