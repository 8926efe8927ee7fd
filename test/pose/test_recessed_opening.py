"""A door set back in its wall: which sides the camera sees, and a pose that is exact where the
corner-only PnP is biased. The visible quadrilateral is computed independently here, as the
intersection of the projected door and the projected hole in the wall face (shapely)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import shapely

from cityar_testing.door_scenes import (
    camera_matrix,
    door_corners_map_m,
    down_in_camera,
    look_at,
    pose_errors,
)
from cityar_tracker.absolute_pose.door_association import CandidateDoor, CoarsePose, associate
from cityar_tracker.absolute_pose.door_detector import Door
from cityar_tracker.absolute_pose.pnp import solve_pnp
from cityar_tracker.absolute_pose.recessed_opening import OpeningObservation

NORMAL = np.array([0.0, 1.0, 0.0])  # the wall face is at y = REVEAL_M, the door at y = 0
REVEAL_M = 0.1
K = camera_matrix(640, 480)
DOOR = door_corners_map_m()


def _project(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    uv, _ = cv2.projectPoints(points, cv2.Rodrigues(t[:3, :3])[0], t[:3, 3], K, None)
    return uv.reshape(-1, 2)


def _visible_quad_px(t_cam_from_map: np.ndarray) -> np.ndarray:
    """Corners TL TR BR BL (px) of what the camera sees of the door through the wall's hole."""
    door = shapely.Polygon(_project(t_cam_from_map, DOOR))
    hole = shapely.Polygon(_project(t_cam_from_map, DOOR + REVEAL_M * NORMAL))
    seen = shapely.intersection(door, hole).simplify(1e-6)
    points = np.asarray(seen.exterior.coords)[:-1]
    assert len(points) == 4, "the test views show a four-sided door"
    # Order as the door's own projected corners: each visible corner is nearest to one.
    own = _project(t_cam_from_map, DOOR)
    return np.array([points[np.argmin(np.linalg.norm(points - c, axis=1))] for c in own])


def test_sides_hidden_depend_on_where_the_camera_stands() -> None:
    opening = OpeningObservation(DOOR, NORMAL, REVEAL_M, np.zeros((4, 2)))
    # In front, within the door's width and below its top: both jambs face the camera.
    assert not opening.occluded_sides(np.array([0.2, 4.0, 1.5])).any()
    # Beyond the edge at the viewer's right (−x, side 1): that jamb turns away and hides.
    assert opening.occluded_sides(np.array([-3.0, 3.0, 1.5])).tolist() == [0, 1, 0, 0]
    assert opening.occluded_sides(np.array([3.0, 3.0, 1.5])).tolist() == [0, 0, 0, 1]
    # Above the top, the lintel hides the door's top edge.
    assert opening.occluded_sides(np.array([0.0, 2.0, 3.0])).tolist() == [1, 0, 0, 0]
    flush = OpeningObservation(DOOR, NORMAL, 0.0, np.zeros((4, 2)))
    assert not flush.occluded_sides(np.array([-3.0, 3.0, 1.5])).any()


@pytest.mark.parametrize(
    "position", [[-2.5, 3.0, 1.5], [2.0, 2.5, 1.4], [-1.5, 5.0, 1.6], [3.5, 2.0, 1.3]]
)
def test_pose_from_the_visible_quad_is_exact_where_corners_alone_are_biased(position) -> None:
    truth = look_at(np.array(position, float), np.array([0.0, 0.0, 1.0]))
    quad_px = _visible_quad_px(truth)
    corners_only = solve_pnp(
        DOOR, quad_px, K, gravity_down_cam=down_in_camera(truth)
    ).t_cam_from_map
    biased_m, biased_deg = pose_errors(corners_only, truth)
    assert biased_m > 0.02 and biased_deg > 0.5
    opening = OpeningObservation(DOOR, NORMAL, REVEAL_M, quad_px)
    solved, problem = opening.solve(corners_only, K, None, 0.5, down_in_camera(truth))
    position_m, rotation_deg = pose_errors(solved, truth)
    assert position_m < 1e-4 and rotation_deg < 1e-3
    assert opening.rms_px(solved, K, None) < 1e-3
    assert np.all(np.isfinite(problem.covariance(solved)))


def test_association_picks_the_door_past_its_reveal() -> None:
    truth = look_at(np.array([-2.5, 3.0, 1.5]), np.array([0.0, 0.0, 1.0]))
    quad_px = _visible_quad_px(truth) + np.random.default_rng(2).normal(0.0, 0.3, (4, 2))
    door = CandidateDoor("d", DOOR, NORMAL, reveal_m=REVEAL_M)
    chosen = associate(
        [Door(quad_px, 0.9)], [door], K, None, CoarsePose(down_in_camera(truth)), None
    )
    position_m, rotation_deg = pose_errors(chosen.solution.t_cam_from_map, truth)
    assert position_m < 0.03 and rotation_deg < 0.5
    assert chosen.solution.rms_px < 1.0


def test_edges_seen_replace_the_hidden_side() -> None:
    opening = OpeningObservation(DOOR, NORMAL, REVEAL_M, np.zeros((4, 2)))
    door_outline = np.stack([DOOR, np.roll(DOOR, -1, axis=0)], axis=1)
    floor_line = np.array([[[-4.0, REVEAL_M, 0.0], [4.0, REVEAL_M, 0.0]]])
    seen = opening.edges_seen_with(np.concatenate([door_outline, floor_line]), [-3.0, 3.0, 1.5])
    # Four visible sides (the right one moved to the wall face), then the floor line kept whole.
    assert len(seen) == 5
    np.testing.assert_allclose(seen[1], door_outline[1] + REVEAL_M * NORMAL)
    np.testing.assert_allclose(seen[[0, 2, 3]], door_outline[[0, 2, 3]])
    np.testing.assert_allclose(seen[4], floor_line[0])


def _hole_quad_px(t_cam_from_map: np.ndarray, on_hole: list[int]) -> np.ndarray:
    """What a detector outlines when it takes the ``on_hole`` sides at the hole's edge (the wall
    against the jamb) where their jamb is in view: each corner where its two sides' projected
    lines (door edge or hole edge) meet."""
    visible = OpeningObservation(DOOR, NORMAL, REVEAL_M, np.zeros((4, 2)))
    camera = np.linalg.inv(t_cam_from_map)[:3, 3]
    hole = visible.occluded_sides(camera)
    hole[on_hole] = True
    sides = np.stack([DOOR, np.roll(DOOR, -1, axis=0)], axis=1)
    sides[hole] += REVEAL_M * NORMAL
    lines = [np.cross(*np.hstack([_project(t_cam_from_map, s), np.ones((2, 1))])) for s in sides]
    corners = [np.cross(lines[(i - 1) % 4], lines[i]) for i in range(4)]
    return np.array([c[:2] / c[2] for c in corners])


@pytest.mark.parametrize(
    ("position", "on_hole"),
    [
        ([2.0, 2.5, 1.4], [1]),  # the far jamb's outer edge taken (the sample LOD3 facade)
        ([-2.5, 3.0, 1.5], [0, 2, 3]),  # the whole hole in the wall face
    ],
)
def test_a_quad_on_the_holes_edges_is_read_so(position, on_hole) -> None:
    """Where a jamb faces the camera its side shows two edges, the door's and the hole's a
    strip further out; a quadrilateral on the hole's is read as such and the pose is exact,
    where reading it as the door's tilts the pose by degrees."""
    truth = look_at(np.array(position, float), np.array([0.0, 0.0, 1.0]))
    quad_px = _hole_quad_px(truth, on_hole)
    door = CandidateDoor("d", DOOR, NORMAL, reveal_m=REVEAL_M)
    coarse = CoarsePose(down_in_camera(truth))
    plain = OpeningObservation(DOOR, NORMAL, REVEAL_M, quad_px)
    misread, _ = plain.solve(truth, K, None, 0.7, coarse.gravity_down_cam)
    assert max(np.array(pose_errors(misread, truth)) / [0.02, 0.3]) > 1.0
    chosen = associate([Door(quad_px, 0.9)], [door], K, None, coarse)
    position_m, rotation_deg = pose_errors(chosen.solution.t_cam_from_map, truth)
    assert position_m < 0.005 and rotation_deg < 0.05
    camera = np.linalg.inv(chosen.solution.t_cam_from_map)[:3, 3]
    read = chosen.opening.hole_sides(camera)
    assert read[on_hole].all()


def test_from_in_front_the_hole_and_the_door_are_one_outline_and_the_association_says_so() -> None:
    """With every jamb in view the hole's outline is the door's moved by the reveal towards
    the camera: the corners fit either reading exactly, 10 cm apart along the normal. The
    association keeps one and hands on the other as a tie (the estimate refuses a fix where
    that puts the camera further off than a fix may be, unless the edges around tell)."""
    truth = look_at(np.array([0.2, 3.0, 1.2]), np.array([0.0, 0.0, 1.0]))
    quad_px = _hole_quad_px(truth, [0, 1, 2, 3])
    door = CandidateDoor("d", DOOR, NORMAL, reveal_m=REVEAL_M)
    chosen = associate([Door(quad_px, 0.9)], [door], K, None, CoarsePose(down_in_camera(truth)))
    position_m, _ = pose_errors(chosen.solution.t_cam_from_map, truth)
    assert position_m < 0.005 or position_m == pytest.approx(REVEAL_M, abs=0.005)
    apart_m = max(
        np.linalg.norm(tie.t_map_from_cam[:3, 3] - chosen.solution.t_map_from_cam[:3, 3])
        for tie, _ in chosen.ties
    )
    assert apart_m == pytest.approx(REVEAL_M, abs=0.01)


@pytest.mark.parametrize("position", [[-2.0, 4.0, 1.5], [1.5, 3.0, 1.4], [0.3, 5.0, 1.6]])
def test_a_flush_door_outlined_by_its_casing_is_read_so(position) -> None:
    """A quadrilateral on the outer edge of an 8 cm casing (posts and top; the frame stands on
    the floor) is read as the door grown by a casing, within the widths tried, and the pose
    comes out within a centimetre and a tenth of a degree; the door's own outline, with corner
    noise, is read plain."""
    truth = look_at(np.array(position, float), np.array([0.0, 0.0, 1.0]))
    door = CandidateDoor("d", DOOR, NORMAL)
    coarse = CoarsePose(down_in_camera(truth))
    cased = OpeningObservation(DOOR, NORMAL, 0.0, np.zeros((4, 2)), casing_m=0.08)
    quad_px = _project(truth, cased.outline_corners_map_m)
    misread = solve_pnp(DOOR, quad_px, K, gravity_down_cam=down_in_camera(truth))
    assert max(np.array(pose_errors(misread.t_cam_from_map, truth)) / [0.02, 0.3]) > 1.0
    chosen = associate([Door(quad_px, 0.9)], [door], K, None, coarse)
    position_m, rotation_deg = pose_errors(chosen.solution.t_cam_from_map, truth)
    assert position_m < 0.01 and rotation_deg < 0.1
    assert chosen.opening.casing_m == pytest.approx(0.08, abs=0.011)
    noisy = _project(truth, DOOR) + np.random.default_rng(4).normal(0.0, 0.3, (4, 2))
    assert associate([Door(noisy, 0.9)], [door], K, None, coarse).opening.casing_m == 0.0
