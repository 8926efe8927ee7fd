"""World shape of a door quadrilateral: the aspect of the rectangle it images and where the
camera's eye level crosses it, against rectangles projected through a known camera."""

from __future__ import annotations

import numpy as np
import pytest

from cityar_tracker.door_shape import default_camera_matrix, eye_level_fraction, metric_aspect

K = default_camera_matrix(640, 480, 0.87)


def _image_of_wall_rectangle(
    width_m: float,
    height_m: float,
    bottom_m: float,
    eye_m: float,
    distance_m: float,
    angle_deg: float,
    pitch_deg: float = 0.0,
) -> np.ndarray:
    """Corners (TL, TR, BR, BL, px) of a vertical rectangle ``bottom_m`` above the floor seen
    by a camera at ``eye_m`` looking at its centre from ``distance_m`` and ``angle_deg`` off its
    normal, pitched by ``pitch_deg`` on top of that (world z up; camera x right, y down)."""
    a = np.radians(angle_deg)
    centre = np.array([0.0, 0.0, bottom_m + 0.5 * height_m])
    eye = np.array([distance_m * np.sin(a), -distance_m * np.cos(a), eye_m])
    forward = centre - eye
    forward /= np.linalg.norm(forward)
    p = np.radians(pitch_deg)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    forward = np.cos(p) * forward + np.sin(p) * np.cross(right, forward)
    down = np.cross(forward, right)
    r_cam_from_world = np.stack([right, down, forward])
    corners = np.array(
        [
            [-0.5 * width_m, 0.0, bottom_m + height_m],
            [0.5 * width_m, 0.0, bottom_m + height_m],
            [0.5 * width_m, 0.0, bottom_m],
            [-0.5 * width_m, 0.0, bottom_m],
        ]
    )
    cam = (corners - eye) @ r_cam_from_world.T
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:]


@pytest.mark.parametrize("angle_deg", [-65.0, -30.0, 0.0, 20.0, 70.0])
@pytest.mark.parametrize("pitch_deg", [-8.0, 0.0, 6.0])
def test_metric_aspect_of_a_door_and_a_poster_at_any_angle(angle_deg, pitch_deg):
    door = _image_of_wall_rectangle(0.9, 2.0, 0.0, 1.5, 4.0, angle_deg, pitch_deg)
    poster = _image_of_wall_rectangle(0.6, 0.85, 1.1, 1.5, 2.5, angle_deg, pitch_deg)
    aspect = metric_aspect(np.stack([door, poster]), K)
    np.testing.assert_allclose(aspect, [2.0 / 0.9, 0.85 / 0.6], rtol=1e-6)


def test_metric_aspect_with_a_wrong_focal_length_stays_near():
    """A phone whose focal length is 10 % off the assumed one: the aspect of a door at 60° is
    off by 7 %, far from a poster's."""
    door = _image_of_wall_rectangle(0.9, 2.0, 0.0, 1.5, 4.0, 60.0)
    wrong = default_camera_matrix(640, 480, 0.87 * 1.1)
    assert metric_aspect(door[None], wrong)[0] == pytest.approx(2.0 / 0.9, rel=0.08)


@pytest.mark.parametrize("eye_m", [1.2, 1.5, 1.7])
def test_eye_level_share_is_the_camera_height_on_the_posts(eye_m):
    door = _image_of_wall_rectangle(0.9, 2.0, 0.0, eye_m, 4.0, 45.0)
    window = _image_of_wall_rectangle(0.75, 1.0, 1.2, eye_m, 4.0, -45.0)
    share, convergence = eye_level_fraction(np.stack([door, window]))
    # Within 0.01: the horizon is taken across the posts, which a pitched camera tilts a little.
    np.testing.assert_allclose(share, [eye_m / 2.0, (eye_m - 1.2) / 1.0], atol=0.01)
    assert np.all(convergence > 3.0)


def test_a_frontal_view_does_not_place_the_horizon():
    door = _image_of_wall_rectangle(0.9, 2.0, 0.0, 1.5, 4.0, 0.0)
    _, convergence = eye_level_fraction(door[None])
    assert convergence[0] < 0.5
