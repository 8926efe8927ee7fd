"""Polygons (outer ring + holes, 3D) -> checked, render-ready triangles (thesis 3.4, 4.2.2).

Each polygon is mapped to its local 2D basis (thesis eq 4.1-4.3): z = the outer ring's normal
(Newell's method, robust for concave and slightly non-planar rings), x = the standard x-axis
projected into the plane (the y-axis when the normal is nearly parallel to x), y = z × x. Points
are centred on the polygon's first vertex before projecting so UTM-size coordinates lose no
precision. mapbox-earcut triangulates the 2D rings with the holes kept; the triangles index the
original 3D vertices and are wound counter-clockwise seen from the normal (the polygon's front).

Checks: NaN/inf, too few points, zero area, repeated points (removed), planarity, and
self-intersection / hole placement (GEOS via shapely). GEOS costs ~30 µs a polygon, so it runs
only where earcut's triangle area disagrees with the ring area or the polygon has holes; a valid
simple polygon always triangulates to exactly its ring area, so nothing invalid passes unseen.

Everything except the earcut call is vectorised over a batch of polygons (one feature's polygons),
because per-polygon numpy overhead would dominate the import.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from itertools import repeat

import mapbox_earcut
import numpy as np
import shapely

from cityar_import import segments

# A polygon deviating more than this from its plane (m) is flagged non-planar (still triangulated).
PLANARITY_TOLERANCE_M = 0.01
_AREA_RELATIVE_TOLERANCE = 1e-6
_TOUCH_TOLERANCE_M = 1e-6
# What earcut returns for a triangle and for a strictly convex quadrilateral, by winding (True:
# counter-clockwise), whichever vertex comes first: the polygons of most LoD2 models (85 % of an
# NRW tile's, 60 % of the Berlin sample's), given without the call (~3 µs each). Only where no
# corner's sine is below _CONVEX_MIN_SINE, so that earcut's own collinearity tests cannot see them
# otherwise; test_triangulation compares the two.
_EARCUT_OF_CONVEX = {
    (3, True): np.array([1, 2, 0], np.uint32),
    (3, False): np.array([1, 0, 2], np.uint32),
    (4, True): np.array([2, 3, 0, 2, 0, 1], np.uint32),
    (4, False): np.array([1, 0, 3, 1, 3, 2], np.uint32),
}
_CONVEX_MIN_SINE = 1e-6


@dataclass(frozen=True, slots=True)
class TriangulatedBatch:
    """Triangulation of P polygons.

    ``triangles`` (T, 3, 3) float64 in the input frame; ``triangle_counts`` (P,) so polygon i owns
    ``triangles[offsets[i]:offsets[i + 1]]``; areas (P,) in m² (polygon: outer minus holes, in its
    plane; triangulated: summed 3D triangle areas); ``valid`` (P,) bool, ``reasons`` (P,) str|None,
    ``n_points`` (P,) points after removing closing and repeated points.
    """

    triangles: np.ndarray
    triangle_counts: np.ndarray
    area_m2: np.ndarray
    triangulated_area_m2: np.ndarray
    valid: np.ndarray
    reasons: list[str | None]
    n_points: np.ndarray

    @property
    def offsets(self) -> np.ndarray:
        return np.concatenate([[0], np.cumsum(self.triangle_counts)])


def local_bases(normals: np.ndarray) -> np.ndarray:
    """(P, 3, 3) rows x, y, z of each polygon's local frame for unit ``normals`` (eq 4.1-4.3)."""
    axis = np.zeros_like(normals)
    use_y = np.abs(normals[:, 0]) >= 0.9
    axis[~use_y, 0] = 1.0
    axis[use_y, 1] = 1.0
    x = axis - np.sum(axis * normals, axis=1, keepdims=True) * normals
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(normals, x)
    return np.stack([x, y, normals], axis=1)


def _geos_reason(xy: np.ndarray, ring_ends: np.ndarray) -> str | None:
    """GEOS's verdict, except that a "self-intersection" at (within 1 µm of) one of the polygon's
    own vertices is a hole touching the outer ring or another hole at a point, which OGC allows;
    it only looks like a crossing because projecting into the plane moves it by ~1e-12 m.
    """
    rings = np.split(xy, ring_ends[:-1])
    reason = shapely.is_valid_reason(shapely.Polygon(rings[0], rings[1:]))
    if reason == "Valid Geometry":
        return None
    where = re.search(r"\[([-+\d.eE]+) ([-+\d.eE]+)\]", reason)
    if "self-intersection" in reason.lower() and where:
        point = np.array([float(where.group(1)), float(where.group(2))])
        if np.min(np.linalg.norm(xy - point, axis=1)) < _TOUCH_TOLERANCE_M:
            return None
    return reason.split("[")[0].strip().lower()


def _assemble(
    parts: dict[int, np.ndarray], starts: np.ndarray, xy: np.ndarray, n_poly: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-polygon index triples (local to the polygon's first point ``starts[p]``) ->
    (T, 3) counter-clockwise index into ``xy``, counts (P,), 2D areas (P,)."""
    counts = np.zeros(n_poly, np.intp)
    order = sorted(parts)
    if not order:
        return np.zeros((0, 3), np.intp), counts, np.zeros(n_poly)
    arrays = list(map(parts.__getitem__, order))
    lengths = np.fromiter(map(len, arrays), np.intp, len(arrays))
    counts[order] = lengths // 3
    index = np.concatenate(arrays).astype(np.intp)
    index += np.repeat(starts[order], lengths)
    index = index.reshape(-1, 3)
    t2 = xy[index]
    signed = (t2[:, 1, 0] - t2[:, 0, 0]) * (t2[:, 2, 1] - t2[:, 0, 1]) - (
        t2[:, 2, 0] - t2[:, 0, 0]
    ) * (t2[:, 1, 1] - t2[:, 0, 1])
    flip = signed < 0
    index[flip] = index[flip][:, [0, 2, 1]]
    tri_poly = np.repeat(np.arange(n_poly), counts)
    area_2d = np.bincount(tri_poly, weights=0.5 * np.abs(signed), minlength=n_poly)
    return index, counts, area_2d


def _repaired_triangles(xy: np.ndarray, ring_ends: np.ndarray) -> np.ndarray | None:
    """(K, 3, 2) triangles of the GEOS-repaired polygon (make_valid, then earcut per part)."""
    rings = np.split(xy, ring_ends[:-1])
    try:
        fixed = shapely.make_valid(shapely.Polygon(rings[0], rings[1:]))
    except shapely.errors.GEOSException:
        return None
    out = []
    for part in shapely.get_parts(fixed):
        if part.geom_type != "Polygon" or part.is_empty:
            continue
        part_rings = [np.asarray(part.exterior.coords)[:-1]]
        part_rings += [np.asarray(r.coords)[:-1] for r in part.interiors]
        pts = np.concatenate(part_rings)
        ends = np.cumsum([len(r) for r in part_rings]).astype(np.uint32)
        out.append(pts[mapbox_earcut.triangulate_float64(pts, ends).reshape(-1, 3)])
    return np.concatenate(out) if out else None


def _ccw_area(tri2d: np.ndarray) -> tuple[np.ndarray, float]:
    signed = (tri2d[:, 1, 0] - tri2d[:, 0, 0]) * (tri2d[:, 2, 1] - tri2d[:, 0, 1]) - (
        tri2d[:, 2, 0] - tri2d[:, 0, 0]
    ) * (tri2d[:, 1, 1] - tri2d[:, 0, 1])
    flip = signed < 0
    tri2d = tri2d.copy()
    tri2d[flip] = tri2d[flip][:, [0, 2, 1]]
    return tri2d, 0.5 * float(np.abs(signed).sum())


def _convex_parts(
    xy: np.ndarray, start: np.ndarray, n_points: np.ndarray, n_rings: np.ndarray, poly: np.ndarray
) -> dict[int, np.ndarray]:
    """earcut's triangles (_EARCUT_OF_CONVEX) of those polygons ``poly`` that are triangles or
    quadrilaterals of one ring, strictly convex; ``start`` / ``n_points`` their points in ``xy``."""
    parts: dict[int, np.ndarray] = {}
    for size in (3, 4):
        pick = (n_rings == 1) & (n_points == size)
        if not pick.any():
            continue
        corners = xy[start[pick, None] + np.arange(size)]  # (F, size, 2)
        edges = np.roll(corners, -1, axis=1) - corners
        following = np.roll(edges, -1, axis=1)
        cross = edges[..., 0] * following[..., 1] - edges[..., 1] * following[..., 0]
        bound = _CONVEX_MIN_SINE * np.linalg.norm(edges, axis=2) * np.linalg.norm(following, axis=2)
        ccw = np.all(cross > bound, axis=1)
        cw = np.all(cross < -bound, axis=1)
        for winding, is_ccw in ((ccw, True), (cw, False)):
            parts.update(zip(poly[pick][winding].tolist(), repeat(_EARCUT_OF_CONVEX[size, is_ccw])))
    return parts


def triangulate_polygons(
    points: np.ndarray, ring_sizes: np.ndarray, rings_per_polygon: np.ndarray
) -> TriangulatedBatch:
    """Triangulate polygons given as concatenated rings.

    ``points`` (N, 3) float64 (any frame, metres), ``ring_sizes`` (R,) points per ring (the
    closing point may be included or not), ``rings_per_polygon`` (P,) ≥ 1, outer ring first.
    """
    points = np.asarray(points, dtype=np.float64)
    ring_sizes = np.asarray(ring_sizes, dtype=np.intp)
    rings_per_polygon = np.asarray(rings_per_polygon, dtype=np.intp)
    n_poly = len(rings_per_polygon)
    n_ring = len(ring_sizes)
    reasons: dict[int, list[str]] = {}
    if n_poly == 0 or len(points) == 0:
        return TriangulatedBatch(
            np.zeros((0, 3, 3)), np.zeros(n_poly, np.intp), np.zeros(n_poly), np.zeros(n_poly),
            np.zeros(n_poly, bool), ["too few points"] * n_poly, np.zeros(n_poly, np.intp),
        )  # fmt: skip
    ring_poly = np.repeat(np.arange(n_poly), rings_per_polygon)
    poly_first_ring = segments.starts(rings_per_polygon)

    # Drop the closing point and repeated points: a point equal to its cyclic successor.
    ring_start = segments.starts(ring_sizes)
    point_ring = np.repeat(np.arange(n_ring), ring_sizes)
    nxt = np.arange(len(points)) + 1
    ring_last = ring_start + ring_sizes - 1
    nxt[ring_last[ring_sizes > 0]] = ring_start[ring_sizes > 0]
    keep = ~np.all(points == points[nxt], axis=1)
    kept_per_ring = np.bincount(point_ring[keep], minlength=n_ring)
    emptied = (kept_per_ring == 0) & (ring_sizes > 0)
    keep[ring_start[emptied]] = True
    points = points[keep]
    point_ring = point_ring[keep]
    ring_sizes = np.bincount(point_ring, minlength=n_ring)
    ring_start = segments.starts(ring_sizes)
    n_points = np.bincount(ring_poly, weights=ring_sizes, minlength=n_poly).astype(np.intp)

    finite_point = np.isfinite(points).all(axis=1)
    point_poly = ring_poly[point_ring]
    bad_poly = np.bincount(point_poly[~finite_point], minlength=n_poly) > 0
    points = np.where(finite_point[:, None], points, 0.0)
    outer_sizes = ring_sizes[poly_first_ring]
    too_few = outer_sizes < 3
    small_hole = ring_sizes < 3
    small_hole[poly_first_ring] = False

    # Newell normal of each outer ring, centred on the polygon's first vertex.
    poly_point_start = ring_start[poly_first_ring]
    origin = points[np.minimum(poly_point_start, max(len(points) - 1, 0))]
    centred = points - origin[point_poly]
    nxt = np.arange(len(points)) + 1
    ring_last = ring_start + ring_sizes - 1
    nonempty = ring_sizes > 0
    nxt[ring_last[nonempty]] = ring_start[nonempty]
    after = centred[nxt]
    terms = np.stack(
        [
            (centred[:, 1] - after[:, 1]) * (centred[:, 2] + after[:, 2]),
            (centred[:, 2] - after[:, 2]) * (centred[:, 0] + after[:, 0]),
            (centred[:, 0] - after[:, 0]) * (centred[:, 1] + after[:, 1]),
        ],
        axis=1,
    )
    is_outer = point_ring == poly_first_ring[point_poly]
    normals = np.zeros((n_poly, 3))
    np.add.at(normals, point_poly[is_outer], terms[is_outer])
    norm = np.linalg.norm(normals, axis=1)
    extent = np.zeros(n_poly)
    np.maximum.at(extent, point_poly, np.abs(centred).max(axis=1))
    degenerate = norm <= 1e-12 * np.maximum(extent, 1.0) ** 2
    normals = np.where(
        degenerate[:, None], [0.0, 0.0, 1.0], normals / np.maximum(norm, 1e-300)[:, None]
    )
    bases = local_bases(normals)
    local = np.einsum("nij,nj->ni", bases[point_poly], centred)
    xy = np.ascontiguousarray(local[:, :2])

    deviation = np.zeros(n_poly)
    np.maximum.at(deviation, point_poly, np.abs(local[:, 2]))
    xy_next = xy[nxt]
    cross = xy[:, 0] * xy_next[:, 1] - xy_next[:, 0] * xy[:, 1]
    ring_area = 0.5 * np.abs(np.bincount(point_ring, weights=cross, minlength=n_ring))
    ring_sign = np.where(np.arange(n_ring) == poly_first_ring[ring_poly], 1.0, -1.0)
    area = np.bincount(ring_poly, weights=ring_sign * ring_area, minlength=n_poly)

    skip = bad_poly | too_few | degenerate
    poly_point_end = poly_point_start + n_points
    ring_ends_local = (
        np.cumsum(ring_sizes) - np.repeat(poly_point_start, rings_per_polygon)
    ).astype(np.uint32)
    # An empty hole (its coordinates unreadable) is no ring to earcut or GEOS, which want each
    # ring to end after the one before.
    empty_hole = np.bincount(ring_poly[ring_sizes == 0], minlength=n_poly) > 0

    def ring_ends(p: int, r0: int, nr: int) -> np.ndarray:
        ends = ring_ends_local[r0 : r0 + nr]
        return np.unique(ends) if empty_hole[p] else ends

    todo = np.flatnonzero(~skip)
    parts = _convex_parts(xy, poly_point_start[todo], n_points[todo], rings_per_polygon[todo], todo)
    todo = todo[~np.isin(todo, np.fromiter(parts, np.intp, len(parts)))] if parts else todo
    for p, a, b, r0, nr in zip(
        todo.tolist(),
        poly_point_start[todo].tolist(),
        poly_point_end[todo].tolist(),
        poly_first_ring[todo].tolist(),
        rings_per_polygon[todo].tolist(),
        strict=True,
    ):
        parts[p] = mapbox_earcut.triangulate_float64(xy[a:b], ring_ends(p, r0, nr))
    index, counts, area_2d = _assemble(parts, poly_point_start, xy, n_poly)
    mismatch = np.abs(area_2d - area) > _AREA_RELATIVE_TOLERANCE * np.maximum(area, 1e-12)
    # earcut can lose a hole that touches the outer ring or another hole once projection has
    # moved the touching point by ~1e-12 m off the edge; such polygons are repaired by GEOS
    # (make_valid) and triangulated again, their triangles lifted back into the plane.
    repaired: dict[int, np.ndarray] = {}
    for p in np.flatnonzero(mismatch & ~skip & (rings_per_polygon > 1)).tolist():
        a, b = poly_point_start[p], poly_point_end[p]
        tri2d = _repaired_triangles(xy[a:b], ring_ends(p, poly_first_ring[p], rings_per_polygon[p]))
        if tri2d is None:
            continue
        tri2d, tri2d_area = _ccw_area(tri2d)
        if abs(tri2d_area - area[p]) <= _AREA_RELATIVE_TOLERANCE * max(area[p], 1e-12):
            repaired[p] = tri2d[..., 0, None] * bases[p, 0] + tri2d[..., 1, None] * bases[p, 1]
            parts[p] = np.zeros(0, np.intp)
            area_2d[p] = tri2d_area
            mismatch[p] = False
    if repaired:
        index, counts, _ = _assemble(parts, poly_point_start, xy, n_poly)
    tris_centred = centred[index]
    if repaired:
        chunks = np.split(tris_centred, np.cumsum(counts)[:-1])
        for p, tri3d in repaired.items():
            chunks[p] = tri3d
            counts[p] = len(tri3d)
        tris_centred = np.concatenate(chunks)
    tri_poly = np.repeat(np.arange(n_poly), counts)
    u = tris_centred[:, 1] - tris_centred[:, 0]
    v = tris_centred[:, 2] - tris_centred[:, 0]
    area_3d = 0.5 * np.linalg.norm(np.cross(u, v), axis=1) if len(u) else np.zeros(0)
    tri_area = np.bincount(tri_poly, weights=area_3d, minlength=n_poly)

    has_holes = rings_per_polygon > 1
    non_planar = deviation > PLANARITY_TOLERANCE_M
    hole_defect = np.bincount(ring_poly[small_hole], minlength=n_poly) > 0
    attention = skip | non_planar | hole_defect | has_holes | mismatch
    for p in np.flatnonzero(attention).tolist():
        if bad_poly[p]:
            reasons.setdefault(p, []).append("NaN or infinite coordinate")
        elif too_few[p]:
            reasons.setdefault(p, []).append("too few points")
        elif degenerate[p]:
            reasons.setdefault(p, []).append("zero area")
        else:
            if non_planar[p]:
                reasons.setdefault(p, []).append(f"non-planar ({deviation[p] * 1000:.0f} mm)")
            if hole_defect[p]:
                reasons.setdefault(p, []).append("hole with fewer than 3 points")
            elif has_holes[p] or mismatch[p]:
                r0, r1 = poly_first_ring[p], poly_first_ring[p] + rings_per_polygon[p]
                a, b = poly_point_start[p], poly_point_end[p]
                reason = _geos_reason(xy[a:b], ring_ends_local[r0:r1])
                if reason is not None:
                    reasons.setdefault(p, []).append(reason)
    triangles = (
        tris_centred + origin[tri_poly][:, None, :] if len(tri_poly) else np.zeros((0, 3, 3))
    )
    joined: list[str | None] = [None] * n_poly
    for p, found in reasons.items():
        joined[p] = "; ".join(found)
    return TriangulatedBatch(
        triangles=triangles,
        triangle_counts=counts,
        area_m2=np.where(skip, 0.0, area),
        triangulated_area_m2=tri_area,
        valid=np.array([r is None for r in joined], dtype=bool),
        reasons=joined,
        n_points=n_points,
    )
