"""Association without touching, edge refinement and the whole absolute-pose estimate on
synthetic scenes (door_scenes) with known camera poses."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
import shapely

from cityar_ros.camera_model import CameraModel
from cityar_ros.rigid_transform import invert_rigid
from cityar_testing.door_scenes import (
    camera_matrix,
    door_corners_map_m,
    down_in_camera,
    look_at,
    pose_errors,
    render_scene,
)
from cityar_tracker.absolute_pose.absolute_pose import (
    EDGE_TIE_MARGIN,
    AbsolutePoseConfig,
    AbsolutePoseEstimator,
    within_image,
)
from cityar_tracker.absolute_pose.door_association import CandidateDoor, CoarsePose, associate
from cityar_tracker.absolute_pose.door_detector import Door
from cityar_tracker.absolute_pose.edge_refinement import (
    edge_support,
    edges_chi2,
    refine_with_edges,
    sample_segments,
    visible_samples,
)
from cityar_tracker.absolute_pose.pnp import solve_pnp
from cityar_tracker.absolute_pose.recessed_opening import OpeningObservation
from cityar_tracker.errors import TrackerError

NORMAL = np.array([0.0, 1.0, 0.0])  # the scene's wall faces +y, where the camera is


def _outline(corners: np.ndarray) -> np.ndarray:
    return np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)


def _project(t, points, k):
    uv, _ = cv2.projectPoints(points, cv2.Rodrigues(t[:3, :3])[0], t[:3, 3], k, None)
    return uv.reshape(-1, 2)


DOOR_A = CandidateDoor("a", door_corners_map_m(0.0), NORMAL)
DOOR_B = CandidateDoor("b", door_corners_map_m(2.5), NORMAL)


@pytest.fixture
def view():
    k = camera_matrix(640, 480)
    truth = look_at(np.array([1.0, 5.0, 1.5]), np.array([0.0, 0.0, 1.0]))
    rng = np.random.default_rng(1)
    corners_px = _project(truth, DOOR_A.corners_map_m, k) + rng.normal(0, 0.3, (4, 2))
    return k, truth, [Door(corners_px, 0.9)]


def test_coarse_position_picks_the_right_one_of_two_like_doors(view):
    k, truth, detections = view
    position = invert_rigid(truth)[:3, 3] + np.array([0.7, -0.5, 0.2])
    coarse = CoarsePose(
        gravity_down_cam=down_in_camera(truth), position_map_m=position, position_sigma_m=1.5
    )
    chosen = associate(detections, [DOOR_B, DOOR_A], k, None, coarse)
    assert chosen.door.door_id == "a"
    assert pose_errors(chosen.solution.t_cam_from_map, truth)[0] < 0.15
    # Near door b's hypothetical camera instead, b wins: the position prior decides.
    coarse_b = CoarsePose(
        gravity_down_cam=down_in_camera(truth),
        position_map_m=position + np.array([2.5, 0.0, 0.0]),
        position_sigma_m=1.5,
    )
    assert associate(detections, [DOOR_A, DOOR_B], k, None, coarse_b).door.door_id == "b"


def test_the_neighbourhood_support_ranks_two_like_doors_and_is_spared_for_one(view):
    """Without a coarse position two like doors both fit the corners: the support (the model
    neighbourhood in the image) decides; a single plausible hypothesis is not searched."""
    k, truth, detections = view
    coarse = CoarsePose(gravity_down_cam=down_in_camera(truth))
    asked: list[str] = []

    def support(door: CandidateDoor, t_cam_from_map: np.ndarray) -> float:
        asked.append(door.door_id)
        return 1.0 if door.door_id == "b" else 0.0

    chosen = associate(detections, [DOOR_A, DOOR_B], k, None, coarse, support=support)
    assert sorted(asked) == ["a", "b"] and chosen.door.door_id == "b"
    assert chosen.terms["support"] == -4.0
    asked.clear()
    alone = associate(detections, [DOOR_A], k, None, coarse, support=support)
    assert alone.door.door_id == "a" and not asked and "support" not in alone.terms


def test_explicit_door_id_and_itspose_errors(view):
    k, truth, detections = view
    coarse = CoarsePose(gravity_down_cam=down_in_camera(truth))
    assert associate(detections, [DOOR_A, DOOR_B], k, None, coarse, door_id="b").door.door_id == "b"
    with pytest.raises(TrackerError, match="not among the candidate doors"):
        associate(detections, [DOOR_A], k, None, coarse, door_id="zzz")
    with pytest.raises(TrackerError, match="no door detected"):
        associate([], [DOOR_A], k, None, coarse)


def test_a_learned_box_is_no_pnp_target(view):
    """A door only the learned stage saw is an axis-aligned box, not the door's corners: the
    association tries the doors outlined by edges and, with none, says why."""
    k, _, detections = view
    box = Door(detections[0].corners_px, 0.95, from_edges=False)
    with pytest.raises(TrackerError, match="learned stage only"):
        associate([box], [DOOR_A], k, None, CoarsePose())
    assert associate([box, detections[0]], [DOOR_A], k, None, CoarsePose()).detection_index == 1


def test_a_door_in_the_inner_corner_of_an_l_shaped_building_is_seen_from_its_yard(view):
    """The free-space test reads the building's footprint, not its bounding box: from the yard
    of an L (inside the box, outside the building) its exterior door is seen; from inside the
    building it is not."""
    k, truth, detections = view
    # The building lies behind the door's wall (y < 0) and, east of the door, a wing runs
    # north past the camera (x 3–8 m, y 0–8 m).
    footprint = shapely.Polygon([(-6, -8), (8, -8), (8, 8), (3, 8), (3, 0), (-6, 0)])
    door = CandidateDoor("a", DOOR_A.corners_map_m, NORMAL, footprint, camera_in_space=False)
    coarse = CoarsePose(gravity_down_cam=down_in_camera(truth))
    assert associate(detections, [door], k, None, coarse).door.door_id == "a"
    boxed = replace(door, space_map_xy=shapely.box(*footprint.bounds))
    with pytest.raises(TrackerError, match="free space"):
        associate(detections, [boxed], k, None, coarse)


def test_door_seen_from_behind_is_rejected(view):
    k, truth, detections = view
    flipped = CandidateDoor("back", DOOR_A.corners_map_m, -NORMAL)
    with pytest.raises(TrackerError, match="behind the door"):
        associate(
            detections, [flipped], k, None, CoarsePose(gravity_down_cam=down_in_camera(truth))
        )


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(8)
    return render_scene(rng, kind="metal", distance_m=5.0, angle_deg=30.0)


def _scene_edges() -> np.ndarray:
    floor_line = np.array([[[-4.0, 0, 0], [-0.55, 0, 0]], [[0.55, 0, 0], [4.0, 0, 0]]])
    return np.concatenate([_outline(door_corners_map_m()), floor_line])


def test_edges_refine_a_corner_pose(scene):
    """From the PnP pose of noisy corners (σ 0.7 px), the door outline and the floor line pull
    the pose closer to the truth than the four corners alone."""
    rng = np.random.default_rng(12)
    truth = scene.t_cam_from_map
    gains = []
    for _ in range(5):
        corners_px = _project(truth, scene.corners_map_m, scene.k) + rng.normal(0, 0.7, (4, 2))
        start = solve_pnp(
            scene.corners_map_m, corners_px, scene.k, gravity_down_cam=down_in_camera(truth)
        ).t_cam_from_map
        refined = refine_with_edges(
            scene.image,
            scene.k,
            None,
            start,
            OpeningObservation(scene.corners_map_m, NORMAL, 0.0, corners_px),
            _scene_edges(),
            gravity_down_cam=down_in_camera(truth),
        )
        assert refined.n_edge_points > 50
        gains.append((pose_errors(start, truth)[0], pose_errors(refined.t_cam_from_map, truth)[0]))
    before, after = np.mean(gains, axis=0)
    assert after < 0.7 * before and after < 0.04
    support_truth = edge_support(scene.image, _scene_edges(), truth, scene.k, None)
    far = look_at(np.array([2.0, 4.0, 1.4]), np.array([1.5, 0.0, 1.0]))
    assert support_truth > 0.8 > edge_support(scene.image, _scene_edges(), far, scene.k, None)


def test_the_edges_chi2_tells_the_true_pose_from_one_a_reveal_away(scene):
    """The model edges laid on the image by the true pose and by one 10 cm nearer the wall
    (a door read as its wall hole): the true one's χ² is lower by far more than the tie margin,
    and a pose compared with itself ties exactly."""
    truth = scene.t_cam_from_map
    nearer = truth.copy()
    nearer[:3, 3] += truth[:3, :3] @ np.array([0.0, 0.0, -0.10])
    chi2 = edges_chi2(scene.image, _scene_edges(), [truth, nearer, truth], scene.k, None)
    assert chi2[1] - chi2[0] > 4.0 * EDGE_TIE_MARGIN
    assert chi2[2] == chi2[0]


def test_visible_samples_without_distortion_match_opencv(scene):
    """The pinhole projection taken by hand (no distortion) puts the samples, their normals and
    depths where cv2.projectPoints does, and drops the same ones: behind the camera, outside."""
    segments = np.concatenate([_scene_edges(), [[[0.0, 9.0, 1.0], [0.0, 7.0, 1.0]]]])
    points, directions = sample_segments(segments)
    truth = scene.t_cam_from_map
    by_hand = visible_samples(points, directions, truth, scene.k, np.zeros(5), (480, 640), 5.0)
    # A distortion too small to move a pixel sends the projection through OpenCV.
    opencv = visible_samples(points, directions, truth, scene.k, np.full(5, 1e-15), (480, 640), 5.0)
    assert 50 < len(by_hand[0]) < len(points)
    for a, b in zip(by_hand, opencv, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_whole_estimate_from_an_image(scene):
    truth = scene.t_cam_from_map
    camera = CameraModel(k=scene.k, width=640, height=480)
    position = invert_rigid(truth)[:3, 3] + np.array([0.5, 0.8, -0.2])
    coarse = CoarsePose(
        gravity_down_cam=down_in_camera(truth), position_map_m=position, position_sigma_m=2.0
    )
    doors = [replace(DOOR_A, edges_map_m=_scene_edges()), DOOR_B]
    unlimited = AbsolutePoseConfig(max_position_sigma_m=0.0, max_rotation_sigma_deg=0.0)
    result = AbsolutePoseEstimator(config=unlimited).estimate(scene.image, camera, doors, coarse)
    assert result.success, result.message
    assert result.door_id == "a" and result.n_points > 4
    position_err, rotation_err = pose_errors(invert_rigid(result.t_map_from_cam), truth)
    # The detector's bottom corners are ~3 px off here (the door meets a textured floor); the
    # issue's 5 cm goal is not reached in this scene yet.
    assert position_err < 0.35 and rotation_err < 4.0
    sigma = np.sqrt(np.diag(result.covariance))
    assert np.all(sigma > 0) and sigma[:3].max() < 0.5
    # Its covariance says so: within the accuracy contract's limits it is no fix.
    rotation_sigma_deg = np.degrees(np.sqrt(np.sum(sigma[3:] ** 2)))
    published = AbsolutePoseEstimator().estimate(scene.image, camera, doors, coarse)
    assert published.success == (rotation_sigma_deg <= AbsolutePoseConfig().max_rotation_sigma_deg)


@pytest.mark.parametrize(
    ("limits", "is_fix"),
    [((0.0, 0.0), True), ((10.0, 1e-3), False), ((1e-4, 90.0), False), ((10.0, 90.0), True)],
)
def test_a_pose_more_uncertain_than_the_accuracy_contract_is_not_a_fix(scene, limits, is_fix):
    truth = scene.t_cam_from_map
    camera = CameraModel(k=scene.k, width=640, height=480)
    coarse = CoarsePose(gravity_down_cam=down_in_camera(truth))
    config = AbsolutePoseConfig(max_position_sigma_m=limits[0], max_rotation_sigma_deg=limits[1])
    result = AbsolutePoseEstimator(config=config).estimate(
        scene.image, camera, [replace(DOOR_A, edges_map_m=_scene_edges())], coarse
    )
    assert result.success is is_fix, result.message
    if not is_fix:
        assert "too uncertain" in result.message and result.t_map_from_cam is None


def test_no_door_in_the_image_is_a_clear_failure():
    rng = np.random.default_rng(9)
    empty = render_scene(rng, kind=None, distance_m=5.0, angle_deg=10.0)
    camera = CameraModel(k=empty.k, width=640, height=480)
    result = AbsolutePoseEstimator().estimate(empty.image, camera, [DOOR_A])
    assert not result.success
    # The learned stage may still see a door-like region there: a box, no pose either way.
    assert "no door detected" in result.message or "learned stage only" in result.message


def test_a_quadrilateral_cut_by_the_image_border_is_no_pnp_target():
    """A corner on the image's border is where the image ends: such a quadrilateral is dropped,
    its door's other quadrilaterals kept (the first whole one leads), a door with none dropped."""
    whole = np.array([[100.0, 50.0], [180.0, 50.0], [180.0, 300.0], [100.0, 300.0]])
    cut = whole.copy()
    cut[:2, 1] = 0.5
    door = within_image(Door(cut, 0.9, (whole,)), (480, 640, 3))
    assert door is not None and np.array_equal(door.corners_px, whole) and not door.alternatives
    assert within_image(Door(cut, 0.9), (480, 640)) is None
    edge = whole + np.array([539.0, 0.0])  # right posts at u = 719 > 639 - 2
    assert within_image(Door(edge, 0.9), (480, 640)) is None
    assert within_image(Door(whole, 0.9), (480, 640)) is not None


def _wall_rectangles(xs_m: tuple[float, ...]) -> np.ndarray:
    """Outlines (S×2×3, map) of 0.8 × 1.0 m rectangles on the wall (y = 0) at 0.9–1.9 m high."""
    rectangles = [
        np.array([[x, 0.0, 1.9], [x + 0.8, 0.0, 1.9], [x + 0.8, 0.0, 0.9], [x, 0.0, 0.9]])
        for x in xs_m
    ]
    return np.concatenate([_outline(r) for r in rectangles])


def test_the_edges_in_sight_join_the_neighbourhood_a_fix_must_lay_on_the_image(scene):
    """Openings the model has beside the door where the image shows plain wall refuse the fix;
    the door's own outline offered again changes nothing; the callback is asked where the fix
    puts the camera."""
    truth = scene.t_cam_from_map
    camera = CameraModel(k=scene.k, width=640, height=480)
    coarse = CoarsePose(gravity_down_cam=down_in_camera(truth))
    doors = [replace(DOOR_A, edges_map_m=_scene_edges())]
    estimator = AbsolutePoseEstimator(
        config=AbsolutePoseConfig(max_position_sigma_m=0.0, max_rotation_sigma_deg=0.0)
    )
    alone = estimator.estimate(scene.image, camera, doors, coarse)
    assert alone.success, alone.message

    asked: list[np.ndarray] = []

    def phantom_windows(camera_map_m: np.ndarray) -> np.ndarray:
        asked.append(np.asarray(camera_map_m))
        return _wall_rectangles((-2.6, -1.7, 0.9, 1.8))

    refused = estimator.estimate(scene.image, camera, doors, coarse, edges_at=phantom_windows)
    assert not refused.success
    assert "does not lie on the image" in refused.message
    assert asked and min(np.linalg.norm(a - invert_rigid(truth)[:3, 3]) for a in asked) < 0.5

    own = estimator.estimate(
        scene.image, camera, doors, coarse, edges_at=lambda _: _outline(door_corners_map_m())
    )
    assert own.success, own.message
    np.testing.assert_allclose(own.t_map_from_cam, alone.t_map_from_cam, atol=1e-9)
