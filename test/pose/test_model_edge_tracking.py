"""Model-edge tracking on an exactly rendered room: from a prediction off by a degree and a few
centimetres the room's lines bring the pose back; a frame without those lines is refused."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cityar_tracker.absolute_pose.model_edge_tracking import (
    pose_prior_residuals,
    prior_from_fused,
    track_model_edges,
)

ROOM_MIN_M = np.array([0.0, 0.0, 0.0])
ROOM_MAX_M = np.array([5.0, 4.0, 2.8])
# Wall, floor and ceiling colours (BGR): the floor differs from the walls more in hue than in
# grey level, as the simulator's rooms do.
FACE_BGR = {
    ("x", 0): (150, 160, 170),
    ("x", 1): (140, 150, 160),
    ("y", 0): (160, 165, 170),
    ("y", 1): (135, 145, 150),
    ("z", 0): (60, 110, 150),
    ("z", 1): (220, 220, 220),
}
K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)


def _room_edges() -> np.ndarray:
    """The 12 edges of the box (S×2×3, map, m)."""
    corners = np.array(list(itertools.product(*zip(ROOM_MIN_M, ROOM_MAX_M, strict=True))))
    edges = [
        (a, b)
        for a, b in itertools.combinations(range(8), 2)
        if np.count_nonzero(corners[a] != corners[b]) == 1
    ]
    return np.array([[corners[a], corners[b]] for a, b in edges])


def _render(t_map_from_cam: np.ndarray, textured: bool = True) -> np.ndarray:
    """Ray-cast the room from inside: each pixel the colour of the face its ray meets first,
    with a little seeded noise and a 1 px blur like a camera's."""
    w, h = SIZE
    # OpenCV pixel convention: the centre of pixel (i, j) is at (i, j).
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    rays = rays_cam @ t_map_from_cam[:3, :3].T
    origin = t_map_from_cam[:3, 3]
    best = np.full((h, w), np.inf)
    image = np.zeros((h, w, 3))
    for (axis_name, side), colour in FACE_BGR.items():
        axis = "xyz".index(axis_name)
        plane = (ROOM_MIN_M, ROOM_MAX_M)[side][axis]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (plane - origin[axis]) / rays[..., axis]
        hit = (t > 0) & (t < best)
        best[hit] = t[hit]
        image[hit] = colour
    rng = np.random.default_rng(5)
    if textured:
        image += rng.normal(0.0, 2.0, image.shape)
    image = cv2.GaussianBlur(image, (0, 0), 0.8)
    return np.clip(image, 0, 255).astype(np.float32)


def _t_map_from_cam(yaw_deg: float, position_m: np.ndarray) -> np.ndarray:
    """A camera looking horizontally (optical z along map's yaw direction), slightly down."""
    # camera_optical: x right, y down, z forward; map z up.
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    turn = Rotation.from_euler("z", yaw_deg, degrees=True) * Rotation.from_euler(
        "y", 8.0, degrees=True
    )
    t = np.eye(4)
    t[:3, :3] = turn.as_matrix() @ base
    t[:3, 3] = position_m
    return t


def _corner_error_px(t_cam_from_map: np.ndarray, truth_cam_from_map: np.ndarray) -> float:
    """Mean distance (px) between the room corners in the image as projected by the two poses."""
    corners = np.unique(_room_edges().reshape(-1, 3), axis=0)

    def project(t: np.ndarray) -> np.ndarray:
        uv, _ = cv2.projectPoints(corners, cv2.Rodrigues(t[:3, :3])[0], t[:3, 3], K, None)
        return uv.reshape(-1, 2)

    depth = (corners @ truth_cam_from_map[:3, :3].T + truth_cam_from_map[:3, 3])[:, 2]
    truth_uv = project(truth_cam_from_map)
    seen = (depth > 0.5) & np.all((truth_uv >= 0) & (truth_uv < SIZE), axis=1)
    assert seen.sum() >= 1
    return float(np.mean(np.linalg.norm(project(t_cam_from_map)[seen] - truth_uv[seen], axis=1)))


@pytest.mark.parametrize(
    ("yaw_deg", "position_m"),
    [(35.0, (0.8, 0.8, 1.5)), (135.0, (4.2, 0.8, 1.6)), (210.0, (4.2, 3.2, 1.4))],
)
def test_tracks_back_from_a_degree_and_a_few_centimetres(yaw_deg, position_m) -> None:
    """Standing in a corner looking across the room (the far corner's three lines in view)."""
    truth_map_from_cam = _t_map_from_cam(yaw_deg, np.array(position_m))
    truth = np.linalg.inv(truth_map_from_cam)
    image = _render(truth_map_from_cam)
    prior_map_from_cam = truth_map_from_cam.copy()
    prior_map_from_cam[:3, :3] = (
        Rotation.from_euler("zx", [0.9, -0.4], degrees=True).as_matrix()
        @ truth_map_from_cam[:3, :3]
    )
    prior_map_from_cam[:3, 3] += [0.03, -0.02, 0.01]
    prior = np.linalg.inv(prior_map_from_cam)
    before = _corner_error_px(prior, truth)
    gravity = truth[:3, :3] @ np.array([0.0, 0.0, -1.0])
    track = track_model_edges(
        image, K, None, prior, _room_edges(), np.radians(1.0), 0.05, gravity, np.radians(1.0)
    )
    assert track.success, track.message
    after = _corner_error_px(track.t_cam_from_map, truth)
    assert before > 4.0
    assert after < 0.5, (before, after)
    assert track.edge_rms_px < 0.6 and track.match_share > 0.7
    # The covariance is a usable 6×6 (positive definite, rotation σ below the prior's).
    assert np.all(np.linalg.eigvalsh(track.covariance) > 0)
    assert np.sqrt(np.max(np.diag(track.covariance)[3:])) < np.radians(1.0)


def test_a_frame_without_the_room_is_refused_and_keeps_the_prior() -> None:
    truth_map_from_cam = _t_map_from_cam(35.0, np.array([0.8, 0.8, 1.5]))
    prior = np.linalg.inv(truth_map_from_cam)
    blank = np.full((SIZE[1], SIZE[0], 3), 128.0, np.float32)
    track = track_model_edges(blank, K, None, prior, _room_edges(), np.radians(1.0), 0.05)
    assert not track.success and "matched" in track.message
    np.testing.assert_array_equal(track.t_cam_from_map, prior)
    assert track.covariance is None


def test_prior_residuals_have_the_jacobian_they_claim() -> None:
    rng = np.random.default_rng(2)
    prior = _t_map_from_cam(60.0, np.array([1.0, 2.0, 1.4]))
    block = pose_prior_residuals(np.linalg.inv(prior), np.radians(1.0), 0.05)
    x = np.concatenate([cv2.Rodrigues(np.linalg.inv(prior)[:3, :3])[0].ravel(), [0.1, -0.2, 0.3]])
    x += rng.normal(0.0, 0.01, 6)
    residual, jacobian = block(x[:3], x[3:])
    numeric = np.empty((6, 6))
    for i in range(6):
        step = np.zeros(6)
        step[i] = 1e-7
        numeric[:, i] = (block(*np.split(x + step, 2))[0] - block(*np.split(x - step, 2))[0]) / 2e-7
    np.testing.assert_allclose(jacobian, numeric, rtol=1e-4, atol=1e-3)
    assert residual.shape == (6,)


def test_the_fused_pose_as_prior_is_turned_on_and_its_sigma_clipped():
    fused = _t_map_from_cam(35.0, np.array([0.8, 0.8, 1.5]))
    turn = Rotation.from_euler("y", 2.0, degrees=True).as_matrix()  # camera axes: a pan
    fresh = np.diag([1e-6] * 3 + [np.radians(0.05) ** 2] * 3)
    prior = prior_from_fused(fused, fresh, turn)
    turned = np.linalg.inv(prior.t_cam_from_map)
    np.testing.assert_allclose(turned[:3, 3], fused[:3, 3])
    np.testing.assert_allclose(turned[:3, :3], fused[:3, :3] @ turn, atol=1e-12)
    assert prior.rotation_sigma_rad == pytest.approx(np.radians(0.3))
    assert prior.position_sigma_m == pytest.approx(0.05)
    loose = prior_from_fused(fused, np.diag([4.0] * 3 + [0.5] * 3))
    assert loose.rotation_sigma_rad == pytest.approx(np.radians(3.0))
    assert loose.position_sigma_m == pytest.approx(0.15)


def _tilt_deg(t_cam_from_map: np.ndarray, truth_cam_from_map: np.ndarray) -> float:
    down = t_cam_from_map[:3, :3] @ np.array([0.0, 0.0, -1.0])
    true_down = truth_cam_from_map[:3, :3] @ np.array([0.0, 0.0, -1.0])
    return float(np.degrees(np.arccos(np.clip(down @ true_down, -1.0, 1.0))))


def test_the_filters_gravity_holds_the_tilt_a_far_wall_leaves_free() -> None:
    """Facing the far wall (its floor and ceiling lines in view, no corner), pitch fits the
    lines as well as height does (0.5° ≈ 3 cm at 3.8 m): tracked from a pitched prior with the
    prior's own down most of the pitch stays (0.34°); with the orientation filter's down
    (through prior_from_fused) it comes back (0.07°)."""
    truth_map_from_cam = _t_map_from_cam(90.0, np.array([2.5, 0.2, 1.7]))
    truth = np.linalg.inv(truth_map_from_cam)
    image = _render(truth_map_from_cam)
    pitched = truth_map_from_cam.copy()
    pitched[:3, :3] = (
        truth_map_from_cam[:3, :3] @ Rotation.from_euler("x", 0.5, degrees=True).as_matrix()
    )
    covariance = np.diag([0.05**2] * 3 + [np.radians(1.0) ** 2] * 3)
    tilts = {}
    for name, filter_pose in (("own", None), ("filter", truth_map_from_cam[:3, :3])):
        prior = prior_from_fused(pitched, covariance, None, filter_pose)
        track = track_model_edges(
            image,
            K,
            None,
            prior.t_cam_from_map,
            _room_edges(),
            prior.rotation_sigma_rad,
            prior.position_sigma_m,
            prior.gravity_down_cam,
            np.radians(0.5),
        )
        assert track.success, track.message
        tilts[name] = _tilt_deg(track.t_cam_from_map, truth)
    assert tilts["own"] > 0.25 and tilts["filter"] < 0.12, tilts
