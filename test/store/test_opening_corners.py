"""Opening corners (thesis 4.3.2) on synthetic doors with known corners."""

from __future__ import annotations

import numpy as np
import pytest

from cityar_store.errors import StoreError
from cityar_store.opening_corners import area_weighted_normal, opening_corners, reveal_depth_m

# A 1 m × 2 m door in the plane x = 5 facing east (+x): corners as an eastern viewer sees them.
EAST_DOOR = np.array(
    [[5.0, 2.0, 2.2], [5.0, 3.0, 2.2], [5.0, 3.0, 0.2], [5.0, 2.0, 0.2]]
)  # TL, TR, BR, BL


def _with_edge_points(corners: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """The corners plus points on the edges and inside, shuffled, with duplicates."""
    extra = []
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        t = rng.uniform(0.05, 0.95, size=(n, 1))
        extra.append(a + t * (b - a))
    s, t = rng.uniform(0.1, 0.9, size=(2, n, 1))
    extra.append(corners[3] + s * (corners[2] - corners[3]) + t * (corners[0] - corners[3]))
    pts = np.vstack([corners, corners, *extra])
    return pts[rng.permutation(len(pts))]


def test_surface_door_corners_and_size() -> None:
    rng = np.random.default_rng(1)
    pts = _with_edge_points(EAST_DOOR, 50, rng)
    got = opening_corners(pts, normal_hint_map=np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(got.corners_map_m, EAST_DOOR, atol=1e-9)
    np.testing.assert_allclose(got.normal_map, [1.0, 0.0, 0.0], atol=1e-9)
    assert got.width_m == pytest.approx(1.0)
    assert got.height_m == pytest.approx(2.0)
    assert not got.is_solid


def test_camera_on_the_other_side_mirrors_the_order() -> None:
    got = opening_corners(EAST_DOOR, camera_position_map_m=np.array([0.0, 2.5, 1.6]))
    np.testing.assert_allclose(got.normal_map, [-1.0, 0.0, 0.0], atol=1e-9)
    # A western viewer sees the door's southern edge (y = 2) on the right.
    np.testing.assert_allclose(got.corners_map_m, EAST_DOOR[[1, 0, 3, 2]], atol=1e-9)


def test_solid_door_keeps_the_face_towards_the_camera() -> None:
    rng = np.random.default_rng(2)
    back = EAST_DOOR - np.array([0.06, 0.0, 0.0])
    pts = np.vstack([_with_edge_points(EAST_DOOR, 20, rng), _with_edge_points(back, 20, rng)])
    # Seen obliquely from the north-east: the nearest 4 points would mix both faces.
    front = opening_corners(pts, camera_position_map_m=np.array([9.0, 9.0, 1.6]))
    assert front.is_solid
    np.testing.assert_allclose(front.corners_map_m, EAST_DOOR, atol=1e-9)
    behind = opening_corners(pts, camera_position_map_m=np.array([-3.0, 2.5, 1.6]))
    np.testing.assert_allclose(behind.corners_map_m, back[[1, 0, 3, 2]], atol=1e-9)


def test_rotated_wide_window_order() -> None:
    yaw = np.deg2rad(30.0)
    normal = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    right = np.cross([0.0, 0.0, 1.0], normal)
    centre = np.array([10.0, 20.0, 3.0])
    w, h = 4.0, 0.5
    tl = centre - right * w / 2 + [0, 0, h / 2]
    tr = centre + right * w / 2 + [0, 0, h / 2]
    br = centre + right * w / 2 - [0, 0, h / 2]
    bl = centre - right * w / 2 - [0, 0, h / 2]
    expected = np.array([tl, tr, br, bl])
    got = opening_corners(expected[::-1], camera_position_map_m=centre + 5 * normal)
    np.testing.assert_allclose(got.corners_map_m, expected, atol=1e-9)
    assert got.width_m == pytest.approx(w)
    assert got.height_m == pytest.approx(h)


def test_area_weighted_normal_follows_winding_and_cancels_for_closed_meshes() -> None:
    tl, tr, br, bl = EAST_DOOR
    # Counter-clockwise as seen from the east: the normal points east.
    tris = np.array([[bl, br, tr], [bl, tr, tl]])
    np.testing.assert_allclose(area_weighted_normal(tris), [1.0, 0.0, 0.0], atol=1e-12)
    assert area_weighted_normal(np.vstack([tris, tris[:, ::-1]])) is None


def test_too_few_points_is_an_error() -> None:
    with pytest.raises(StoreError, match="at least 4"):
        opening_corners(np.vstack([EAST_DOOR[:3], EAST_DOOR[:3]]))


def _wall_with_hole(hole: np.ndarray) -> np.ndarray:
    """Vertices of a wall face (a 6 m × 3 m outer ring in the hole's plane) with ``hole``."""
    x = hole[0, 0]
    outer = np.array([[x, -1.0, 0.0], [x, 5.0, 0.0], [x, 5.0, 3.0], [x, -1.0, 3.0]])
    return np.vstack([outer, hole])


def test_reveal_depth_of_a_door_set_back_in_its_wall() -> None:
    east = np.array([1.0, 0.0, 0.0])
    # The wall's east face at x = 5.12, its hole the door's corners moved 12 cm east.
    wall = _wall_with_hole(EAST_DOOR + 0.12 * east)
    assert reveal_depth_m(EAST_DOOR, east, wall) == pytest.approx(0.12)
    # Seen from the west the same face is behind the door: no reveal on that side.
    assert reveal_depth_m(EAST_DOOR, -east, wall) == 0.0
    # Flush (the hole in the door's own plane) and a hole that does not match the door.
    assert reveal_depth_m(EAST_DOOR, east, _wall_with_hole(EAST_DOOR)) == 0.0
    wider = EAST_DOOR + 0.12 * east + np.array([0.0, 0.3, 0.0]) * [[-1], [1], [1], [-1]]
    assert reveal_depth_m(EAST_DOOR, east, _wall_with_hole(wider)) == 0.0
    # A door on the floor: the hole's bottom corners are not in the wall face (3 of 4 suffice).
    three = np.vstack([EAST_DOOR[:2] + 0.12 * east, EAST_DOOR[2:3] + 0.12 * east])
    assert reveal_depth_m(EAST_DOOR, east, _wall_with_hole(three)) == pytest.approx(0.12)
    assert reveal_depth_m(EAST_DOOR, east, np.empty((0, 3))) == 0.0
