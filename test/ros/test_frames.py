"""The bottom layer's frame conventions: the camera's mounting, rigid inverses, quaternions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cityar_ros.errors import RosError
from cityar_ros.phone_frames import t_cam_from_imu
from cityar_ros.quaternion import multiply_wxyz
from cityar_ros.rigid_transform import invert_rigid, rigid_from_rt


@pytest.mark.parametrize("screen", ["portrait", "landscape"])
def test_rear_camera_looks_out_of_the_back(screen):
    t = t_cam_from_imu(screen)
    r = t[:3, :3]
    assert np.allclose(r @ r.T, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
    assert np.allclose(r @ [0, 0, -1.0], [0, 0, 1.0])  # -z_imu is forward
    top_of_phone_in_image = r @ [0, 1.0, 0]
    expected = [0, -1.0, 0] if screen == "portrait" else [-1.0, 0, 0]
    assert np.allclose(top_of_phone_in_image, expected)


def test_an_unknown_screen_orientation_is_refused():
    with pytest.raises(RosError, match="portrait or landscape"):
        t_cam_from_imu("upside-down")


def test_the_rigid_inverse_undoes_the_transform():
    rng = np.random.default_rng(4)
    for _ in range(20):
        t = rigid_from_rt(Rotation.random(random_state=rng).as_matrix(), rng.normal(size=3) * 10)
        np.testing.assert_allclose(invert_rigid(t) @ t, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(invert_rigid(t), np.linalg.inv(t), atol=1e-12)


def test_the_quaternion_product_composes_like_the_matrices():
    rng = np.random.default_rng(5)
    a, b = Rotation.random(2, random_state=rng)
    qa = a.as_quat(scalar_first=True)
    qb = b.as_quat(scalar_first=True)
    product = Rotation.from_quat(multiply_wxyz(qa, qb), scalar_first=True)
    np.testing.assert_allclose(product.as_matrix(), a.as_matrix() @ b.as_matrix(), atol=1e-12)
