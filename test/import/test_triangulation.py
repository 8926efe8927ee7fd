"""Triangulation properties: areas, holes (also touching ones), orientation, checks."""

from __future__ import annotations

import numpy as np
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from cityar_import.triangulation import triangulate_polygons

UTM = np.array([512_345.678, 5_612_345.678, 123.4])


def _star(n: int, radii: list[float], phase: float) -> np.ndarray:
    """A star-shaped (generally concave) simple polygon around 0, counter-clockwise, 2D."""
    angles = phase + np.arange(n) * 2 * np.pi / n
    r = np.array(radii[:n])
    return np.column_stack([r * np.cos(angles), r * np.sin(angles)])


def _place(xy: np.ndarray, rot: Rotation) -> np.ndarray:
    return rot.apply(np.column_stack([xy, np.zeros(len(xy))])) + UTM


def _one(rings: list[np.ndarray]):
    return triangulate_polygons(np.concatenate(rings), [len(r) for r in rings], [len(rings)])


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    n=st.integers(5, 24),
    radii=st.lists(st.floats(4.0, 40.0), min_size=24, max_size=24),
    phase=st.floats(0, 2 * np.pi),
    hole_scale=st.floats(0.2, 0.9),
    quat=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
        lambda q: np.linalg.norm(q) > 0.1
    ),
    reverse_outer=st.booleans(),
    close_rings=st.booleans(),
)
def test_area_is_kept_with_holes_at_any_orientation_at_utm_size(
    n: int,
    radii: list[float],
    phase: float,
    hole_scale: float,
    quat: list[float],
    reverse_outer: bool,
    close_rings: bool,
) -> None:
    outer = _star(n, radii, phase)
    # The hole: a square well inside the star's inner radius, so the polygon is valid.
    h = hole_scale * min(radii[:n]) * np.cos(np.pi / n) / np.sqrt(2) * 0.9
    hole = np.array([[-h, -h], [-h, h], [h, h], [h, -h]])
    expected = shapely.Polygon(outer, [hole]).area
    assert shapely.Polygon(outer, [hole]).is_valid
    if reverse_outer:
        outer = outer[::-1]
    rot = Rotation.from_quat(quat)
    rings = [_place(outer, rot), _place(hole, rot)]
    if close_rings:
        rings = [np.vstack([r, r[:1]]) for r in rings]
    result = _one(rings)
    assert result.valid[0], result.reasons[0]
    assert abs(result.triangulated_area_m2[0] - expected) <= 1e-6 * expected
    assert abs(result.area_m2[0] - expected) <= 1e-6 * expected
    # Triangles wind like the outer ring: their normals all point the same way as its normal.
    tris = result.triangles - UTM
    normals = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    ring_normal = rot.apply([0, 0, -1.0 if reverse_outer else 1.0])
    assert (normals @ ring_normal > -1e-9).all()


def test_hole_touching_the_outer_ring_and_holes_touching_each_other() -> None:
    outer = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    touching_outer = np.array([[0, 5], [3, 6], [3, 4]], float)  # one vertex on the outer edge
    hole_a = np.array([[5, 2], [7, 2], [6, 4]], float)
    hole_b = np.array([[6, 4], [8, 6], [5, 6]], float)  # shares a vertex with hole_a
    rot = Rotation.from_euler("xyz", [30, 40, 50], degrees=True)
    rings = [_place(r, rot) for r in (outer, touching_outer, hole_a, hole_b)]
    expected = shapely.Polygon(outer, [touching_outer, hole_a, hole_b]).area
    result = _one(rings)
    assert result.valid[0], result.reasons[0]
    assert abs(result.triangulated_area_m2[0] - expected) <= 1e-6 * expected


def test_an_empty_hole_is_flagged_and_the_rest_triangulated() -> None:
    # An unreadable interior ring comes as an empty one (gml_geometry.py); holes on either side.
    outer = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    hole = np.array([[2, 2], [2, 4], [4, 4], [4, 2]], float)
    outer_m, hole_m = (_place(r, Rotation.identity()) for r in (outer, hole))
    # Polygon 0: outer, empty hole, hole; polygon 1: outer, empty hole.
    result = triangulate_polygons(
        np.concatenate([outer_m, hole_m, outer_m]), [4, 0, 4, 4, 0], [3, 2]
    )
    assert result.reasons == ["hole with fewer than 3 points"] * 2
    assert abs(result.triangulated_area_m2[0] - 96) < 1e-6 and result.triangle_counts[1] == 2


def test_invalid_polygons_are_flagged_not_dropped() -> None:
    square = np.array([[0, 0, 0], [4, 0, 0], [4, 4, 0], [0, 4, 0]], float) + UTM
    bowtie = np.array([[0, 0, 0], [4, 4, 0], [4, 0, 0], [0, 4, 0.0]]) + UTM
    spike = np.array([[0, 0, 0], [4, 0, 0], [4, 4, 0], [2, -3, 0], [0, 4, 0]], float) + UTM
    non_planar = np.array([[0, 0, 0], [4, 0, 0], [4, 4, 0.5], [0, 4, 0]], float) + UTM
    line = np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2]], float) + UTM
    two = np.array([[0, 0, 0], [1, 0, 0]], float) + UTM
    hole_outside = np.array([[10, 10, 0], [11, 10, 0], [11, 11, 0]], float) + UTM
    repeated = np.array([[0, 0, 0], [4, 0, 0], [4, 0, 0], [4, 4, 0], [0, 4, 0], [0, 0, 0]]) + UTM
    rings = [square, bowtie, spike, non_planar, line, two, square, hole_outside, repeated]
    result = triangulate_polygons(
        np.concatenate(rings), [len(r) for r in rings], [1, 1, 1, 1, 1, 1, 2, 1]
    )
    assert result.valid.tolist() == [True, False, False, False, False, False, False, True]
    reasons = result.reasons
    assert reasons[1] in ("zero area", "self-intersection")
    assert "self-intersection" in reasons[2]
    assert "non-planar" in reasons[3]
    assert reasons[4] == "zero area" and reasons[5] == "too few points"
    assert "hole" in reasons[6]
    assert result.n_points[7] == 4 and abs(result.triangulated_area_m2[7] - 16) < 1e-9
    # The non-planar one is still triangulated so it can be drawn.
    assert result.triangle_counts[3] == 2


def test_convex_shortcut_is_what_earcut_returns(monkeypatch) -> None:
    """Triangles and strictly convex quadrilaterals skip the earcut call: the same triangles, in
    the same vertex order, as earcut's — either winding, any first vertex, near-degenerate ones
    (left to earcut) included."""
    import mapbox_earcut

    from cityar_import import triangulation

    rng = np.random.default_rng(7)
    rings, flat = [], []
    for k in range(600):
        size = 3 + k % 2
        angles = np.sort(rng.uniform(0, 2 * np.pi, size))
        xy = np.column_stack([np.cos(angles), np.sin(angles)]) * rng.uniform(0.5, 30.0, (size, 1))
        if k % 7 == 0:  # a corner within ~1e-9 rad of straight
            xy[1] = 0.5 * (xy[0] + xy[2]) + 1e-9 * rng.standard_normal(2)
        if k % 2:
            xy = xy[::-1]
        flat.append(xy)
        rings.append(_place(xy, Rotation.from_quat(rng.standard_normal(4))))
    sizes = [len(r) for r in rings]
    fast = triangulate_polygons(np.concatenate(rings), sizes, [1] * len(rings))

    xy_local = np.concatenate(flat)
    starts = np.cumsum([0, *sizes[:-1]])
    parts = triangulation._convex_parts(
        xy_local, starts, np.array(sizes), np.ones(len(rings), np.intp), np.arange(len(rings))
    )
    # Convex quadrilaterals and triangles take the shortcut; concave and near-straight ones not.
    assert 0.5 * len(rings) < len(parts) < 0.95 * len(rings)
    for p, triangles in parts.items():
        ring = xy_local[starts[p] : starts[p] + sizes[p]]
        assert np.array_equal(
            triangles, mapbox_earcut.triangulate_float64(ring, np.array([sizes[p]], np.uint32))
        )

    monkeypatch.setattr(triangulation, "_convex_parts", lambda *args: {})
    slow = triangulate_polygons(np.concatenate(rings), sizes, [1] * len(rings))
    assert np.array_equal(fast.triangle_counts, slow.triangle_counts)
    assert np.array_equal(fast.triangles, slow.triangles)
    assert fast.reasons == slow.reasons
