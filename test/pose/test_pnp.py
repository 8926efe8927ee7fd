"""PnP core: planar door corners, gravity disambiguation, refinement, covariance, RANSAC."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cityar_ros.rigid_transform import invert_rigid
from cityar_testing.door_scenes import camera_matrix, door_corners_map_m, look_at
from cityar_tracker.absolute_pose.pnp import (
    gravity_error_rad,
    solve_pnp,
)
from cityar_tracker.errors import TrackerError


def _project(t_cam_from_map, points, k):
    rvec = cv2.Rodrigues(t_cam_from_map[:3, :3])[0]
    uv, _ = cv2.projectPoints(points, rvec, t_cam_from_map[:3, 3], k, None)
    return uv.reshape(-1, 2)


def _down_cam(t_cam_from_map):
    return t_cam_from_map[:3, :3] @ np.array([0.0, 0.0, -1.0])


def _pose_errors(t_est, t_true):
    p_est = invert_rigid(t_est)[:3, 3]
    p_true = invert_rigid(t_true)[:3, 3]
    r = t_est[:3, :3] @ t_true[:3, :3].T
    angle = np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
    return float(np.linalg.norm(p_est - p_true)), float(angle)


@pytest.mark.parametrize("method", ["ippe", "p3p", "ap3p", "epnp", "iterative", "sqpnp"])
def test_exact_corners_give_exact_pose(method):
    k = camera_matrix(640, 480)
    truth = look_at(np.array([1.5, 4.0, 1.5]), np.array([0.0, 0.0, 1.0]))
    corners = door_corners_map_m()
    uv = _project(truth, corners, k)
    sol = solve_pnp(corners, uv, k, method=method, gravity_down_cam=_down_cam(truth))
    pos_err, rot_err = _pose_errors(sol.t_cam_from_map, truth)
    assert pos_err < 1e-4 and rot_err < 1e-3
    assert sol.rms_px < 1e-3


def test_gravity_prior_resolves_ambiguity_and_improves_far_poses():
    """A distant door's four corners fix the camera's tilt poorly (IPPE's two solutions reproject
    about equally well): gravity as a prior picks the right branch and tightens the pose."""
    rng = np.random.default_rng(3)
    k = camera_matrix(640, 480)
    corners = door_corners_map_m()
    plain_err, guided_err, plain_tilt = [], [], []
    for _ in range(60):
        truth = look_at(
            np.array([rng.uniform(-1, 1), rng.uniform(7, 9), 1.5]), np.array([0.0, 0.0, 1.0])
        )
        uv = _project(truth, corners, k) + rng.normal(0, 0.5, (4, 2))
        noisy_down = _down_cam(truth) + rng.normal(0, np.radians(1.0), 3)
        plain = solve_pnp(corners, uv, k, method="ippe")
        guided = solve_pnp(corners, uv, k, method="ippe", gravity_down_cam=noisy_down)
        plain_err.append(_pose_errors(plain.t_cam_from_map, truth)[0])
        guided_err.append(_pose_errors(guided.t_cam_from_map, truth)[0])
        plain_tilt.append(np.degrees(gravity_error_rad(plain.t_cam_from_map, _down_cam(truth))))
        assert np.degrees(gravity_error_rad(guided.t_cam_from_map, _down_cam(truth))) < 5.0
    assert max(plain_tilt) > 5.0  # without gravity some trials take the mirrored branch
    assert np.median(guided_err) < 0.75 * np.median(plain_err)


def test_covariance_matches_monte_carlo_spread():
    rng = np.random.default_rng(5)
    k = camera_matrix(640, 480)
    truth = look_at(np.array([0.8, 4.0, 1.5]), np.array([0.0, 0.0, 1.0]))
    corners = door_corners_map_m()
    uv0 = _project(truth, corners, k)
    sigma = 0.5
    positions = []
    covs = []
    for _ in range(120):
        uv = uv0 + rng.normal(0, sigma, uv0.shape)
        sol = solve_pnp(corners, uv, k, gravity_down_cam=_down_cam(truth), pixel_sigma_px=sigma)
        positions.append(sol.t_map_from_cam[:3, 3])
        covs.append(sol.covariance)
    empirical = np.cov(np.array(positions).T)
    predicted = np.mean(covs, axis=0)[:3, :3]
    ratio = np.trace(predicted) / np.trace(empirical)
    assert 0.5 < ratio < 2.0
    assert np.all(np.linalg.eigvalsh(np.mean(covs, axis=0)) > 0)


def test_ransac_rejects_outliers():
    rng = np.random.default_rng(7)
    k = camera_matrix(3264, 2448)
    truth = look_at(np.array([0.5, -6.0, 1.0]), np.array([0.0, 0.0, 0.0]))
    points = rng.uniform([-2, -2, -2], [2, 2, 2], (200, 3))
    uv = _project(truth, points, k) + rng.normal(0, 1.0, (200, 2))
    bad = rng.choice(200, 50, replace=False)
    uv[bad] += rng.uniform(-400, 400, (50, 2))
    plain = solve_pnp(points, uv, k, method="epnp")
    robust = solve_pnp(points, uv, k, method="epnp", ransac=True, ransac_threshold_px=4.0)
    assert _pose_errors(robust.t_cam_from_map, truth)[0] < 0.02
    assert (
        _pose_errors(plain.t_cam_from_map, truth)[0]
        > 5 * _pose_errors(robust.t_cam_from_map, truth)[0]
    )
    assert set(bad).isdisjoint(set(robust.inliers.tolist()))


def test_bad_input_is_a_tracker_error():
    k = camera_matrix(640, 480)
    with pytest.raises(TrackerError, match="at least 4"):
        solve_pnp(np.zeros((3, 3)), np.zeros((3, 2)), k)
    with pytest.raises(TrackerError, match="unknown PnP method"):
        solve_pnp(np.zeros((4, 3)), np.zeros((4, 2)), k, method="magic")


def test_gravity_error_of_truth_is_zero():
    truth = look_at(np.array([0.5, 4.0, 1.5]), np.array([0.0, 0.0, 1.0]), roll_deg=10)
    assert gravity_error_rad(truth, _down_cam(truth)) < 1e-6
