"""Pose scoring: interpolation, errors and pixel reprojection against hand-computed values."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from cityar_tracker.graph.pose_scoring import PoseTrack, pose_errors, reprojection_px, stats

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
LOOK_NORTH = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # camera z = map +y, camera y = map -z


def _track(stamps_s, yaw_deg, x_m) -> PoseTrack:
    rs = [Rotation.from_euler("z", y, degrees=True).as_matrix() @ LOOK_NORTH for y in yaw_deg]
    ps = [np.array([x, 0.0, 1.5]) for x in x_m]
    return PoseTrack.from_lists([int(s * 1e9) for s in stamps_s], rs, ps)


def test_errors_against_interpolated_truth() -> None:
    truth = _track([0, 1, 2], [0, 10, 20], [0, 1, 2])
    est = _track([0.5, 1.5, 5.0], [5 + 1, 15 + 1, 0], [0.5 + 0.1, 1.5 + 0.1, 0])
    pos, rot = pose_errors(truth, est, max_gap_ns=int(1.5e9))
    np.testing.assert_allclose(pos, [0.1, 0.1], atol=1e-9)  # t = 5 s is outside the truth
    np.testing.assert_allclose(rot, [1.0, 1.0], atol=1e-6)
    s = stats(pos)
    np.testing.assert_allclose([s["mean"], s["median"], s["p95"], s["max"]], 0.1, atol=1e-9)
    assert np.isnan(stats(np.zeros(0))["mean"])


def test_gap_too_large_is_not_interpolated() -> None:
    truth = _track([0, 10], [0, 0], [0, 0])
    pos, _ = pose_errors(truth, _track([5], [0], [0]), max_gap_ns=int(1e9))
    assert pos.size == 0


def test_reprojection_of_a_lateral_offset() -> None:
    truth = _track([0, 1], [0, 0], [0, 0])
    est = _track([0, 1], [0, 0], [0.1, 0.1])
    points = np.array(
        [[0.0, 5.0, 1.5], [0.5, 5.0, 2.0], [0.0, -5.0, 1.5]]
    )  # the last one is behind
    px = reprojection_px(truth, est, points, K, np.zeros(5), (640, 480), max_gap_ns=int(1e9))
    np.testing.assert_allclose(px, [10.0, 10.0], rtol=1e-6)  # 0.1 m at 5 m depth, f = 500 px


def test_points_folded_into_the_image_by_the_distortion_do_not_count() -> None:
    """With strong barrel distortion a point 50° off the axis projects inside the image (the
    polynomial turns back); it is out of view and must not be scored."""
    dist = np.array([-0.5, 0.0, 0.0, 0.0, 0.0])
    truth = _track([0, 1], [0, 0], [0, 0])
    est = _track([0, 1], [1, 1], [0, 0])
    off_axis = np.array([[5.0 * np.tan(np.radians(50.0)), 5.0, 1.5]])
    folded = cv2.projectPoints(
        np.array([[np.tan(np.radians(50.0)), 0.0, 1.0]]), np.zeros(3), np.zeros(3), K, dist
    )[0].ravel()
    assert 0 <= folded[0] < 640  # the fold-back this test is about
    assert reprojection_px(truth, est, off_axis, K, dist, (640, 480), int(1e9)).size == 0
    on_axis = np.array([[0.0, 5.0, 1.5]])
    assert reprojection_px(truth, est, on_axis, K, dist, (640, 480), int(1e9)).size == 2
