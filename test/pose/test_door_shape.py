"""World shape of a door quadrilateral: the aspect of the rectangle it images and where the
camera's eye level crosses it, against rectangles projected through a known camera."""

from __future__ import annotations

import numpy as np
import pytest

from cityar_testing.door_scenes import image_of_wall_rectangle
from cityar_tracker.absolute_pose.door_shape import (
    default_camera_matrix,
    eye_level_fraction,
    metric_aspect,
)

K = default_camera_matrix(640, 480, 0.87)


@pytest.mark.parametrize("angle_deg", [-65.0, -30.0, 0.0, 20.0, 70.0])
@pytest.mark.parametrize("pitch_deg", [-8.0, 0.0, 6.0])
def test_metric_aspect_of_a_door_and_a_poster_at_any_angle(angle_deg, pitch_deg):
    door = image_of_wall_rectangle(K, 0.9, 2.0, 0.0, 1.5, 4.0, angle_deg, pitch_deg)
    poster = image_of_wall_rectangle(K, 0.6, 0.85, 1.1, 1.5, 2.5, angle_deg, pitch_deg)
    aspect = metric_aspect(np.stack([door, poster]), K)
    np.testing.assert_allclose(aspect, [2.0 / 0.9, 0.85 / 0.6], rtol=1e-6)


def test_metric_aspect_with_a_wrong_focal_length_stays_near():
    """A phone whose focal length is 10 % off the assumed one: the aspect of a door at 60° is
    off by 7 %, far from a poster's."""
    door = image_of_wall_rectangle(K, 0.9, 2.0, 0.0, 1.5, 4.0, 60.0)
    wrong = default_camera_matrix(640, 480, 0.87 * 1.1)
    assert metric_aspect(door[None], wrong)[0] == pytest.approx(2.0 / 0.9, rel=0.08)


@pytest.mark.parametrize("eye_m", [1.2, 1.5, 1.7])
def test_eye_level_share_is_the_camera_height_on_the_posts(eye_m):
    door = image_of_wall_rectangle(K, 0.9, 2.0, 0.0, eye_m, 4.0, 45.0)
    window = image_of_wall_rectangle(K, 0.75, 1.0, 1.2, eye_m, 4.0, -45.0)
    share, convergence = eye_level_fraction(np.stack([door, window]))
    # Within 0.01: the horizon is taken across the posts, which a pitched camera tilts a little.
    np.testing.assert_allclose(share, [eye_m / 2.0, (eye_m - 1.2) / 1.0], atol=0.01)
    assert np.all(convergence > 3.0)


def test_a_frontal_view_does_not_place_the_horizon():
    door = image_of_wall_rectangle(K, 0.9, 2.0, 0.0, 1.5, 4.0, 0.0)
    _, convergence = eye_level_fraction(door[None])
    assert convergence[0] < 0.5
