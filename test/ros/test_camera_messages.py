"""The bottom layer's one camera model, CameraInfo reader and image decoder, on plain messages:
what they return, and that a message that cannot be what it claims raises RosError (a node then
drops it) instead of a numpy or OpenCV exception."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from cityar_ros.camera_model import CameraModel, camera_from_info
from cityar_ros.errors import RosError
from cityar_ros.image_messages import image_from_compressed, image_from_raw
from cityar_ros.pose_covariance import position_sigma_m
from cityar_testing.overlay_scenes import DIST, K


def _info(width=640, height=480, model="plumb_bob", d=DIST, k=K) -> SimpleNamespace:
    return SimpleNamespace(
        k=np.asarray(k).ravel().tolist(),
        d=list(d),
        distortion_model=model,
        width=width,
        height=height,
    )


def test_camera_info_becomes_the_camera_model() -> None:
    camera = camera_from_info(_info())
    np.testing.assert_array_equal(camera.k, K)
    np.testing.assert_array_equal(camera.dist, DIST)
    np.testing.assert_array_equal(camera.dist_coeffs, DIST)
    assert (camera.width, camera.height) == (640, 480)
    undistorted = camera_from_info(_info(d=[]))
    assert undistorted.dist is None and not undistorted.distorted
    np.testing.assert_array_equal(undistorted.dist_coeffs, np.zeros(5))


def test_unusable_camera_info_is_refused_with_the_reason() -> None:
    with pytest.raises(RosError, match="equidistant"):
        camera_from_info(_info(model="equidistant", d=[0.1, 0, 0, 0]))
    with pytest.raises(RosError, match="not a calibration"):
        camera_from_info(_info(k=np.zeros((3, 3)), d=[]))
    nan_k = K.copy()
    nan_k[0, 2] = np.nan
    with pytest.raises(RosError, match="not a calibration"):
        camera_from_info(_info(k=nan_k))
    with pytest.raises(RosError, match="not finite"):
        camera_from_info(_info(d=[0.1, np.inf, 0, 0, 0]))
    with pytest.raises(RosError, match=r"k4\.\.k6"):
        camera_from_info(_info(model="rational_polynomial", d=[0.1, 0, 0, 0, 0, 0.2, 0, 0]))


def test_no_distortion_has_one_spelling() -> None:
    assert CameraModel(k=K, width=640, height=480, dist=np.zeros(5)).dist is None
    assert CameraModel(k=K, width=640, height=480, dist=[0.1]).dist_coeffs.tolist() == [
        0.1,
        0,
        0,
        0,
        0,
    ]
    distorted = CameraModel(k=K, width=640, height=480, dist=DIST)
    assert distorted.undistorted().dist is None
    np.testing.assert_array_equal(distorted.undistorted().k, K)
    with pytest.raises(RosError, match="3x3"):
        CameraModel(k=np.eye(4), width=640, height=480)
    with pytest.raises(RosError, match="positive"):
        CameraModel(k=K, width=0, height=480)


def test_raw_and_compressed_images_decode_to_either_channel_order() -> None:
    rgb = np.random.default_rng(2).integers(0, 255, (6, 5, 3), np.uint8)
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    padded = np.zeros((6, 16, 3), np.uint8)  # a row step larger than width * 3
    padded[:, :5] = bgr
    raw = SimpleNamespace(encoding="bgr8", height=6, width=5, step=48, data=padded.tobytes())
    np.testing.assert_array_equal(image_from_raw(raw, "rgb"), rgb)
    np.testing.assert_array_equal(image_from_raw(raw, "bgr"), bgr)
    mono = SimpleNamespace(encoding="mono8", height=6, width=5, step=5, data=rgb[..., 0].tobytes())
    assert image_from_raw(mono, "bgr").shape == (6, 5, 3)
    ok, png = cv2.imencode(".png", bgr)
    assert ok
    compressed = SimpleNamespace(format="png", data=png.tobytes())
    np.testing.assert_array_equal(image_from_compressed(compressed, "rgb"), rgb)
    np.testing.assert_array_equal(image_from_compressed(compressed, "bgr"), bgr)


@pytest.mark.parametrize(
    ("message", "match"),
    [
        (SimpleNamespace(encoding="yuv422", height=1, width=1, step=2, data=b"00"), "yuv422"),
        (
            SimpleNamespace(encoding="rgb8", height=480, width=640, step=1920, data=b"\0" * 99),
            "truncated",
        ),
        (
            SimpleNamespace(encoding="rgb8", height=4, width=4, step=6, data=b"\0" * 24),
            "cannot hold",
        ),
        (SimpleNamespace(encoding="rgb8", height=0, width=4, step=12, data=b""), "cannot hold"),
    ],
)
def test_a_raw_image_that_cannot_be_what_it_claims_raises_ros_error(message, match) -> None:
    with pytest.raises(RosError, match=match):
        image_from_raw(message, "rgb")


@pytest.mark.parametrize(("data", "match"), [(b"", "empty"), (b"nope", "decoded")])
def test_a_compressed_image_that_does_not_decode_raises_ros_error(data, match) -> None:
    with pytest.raises(RosError, match=match):
        image_from_compressed(SimpleNamespace(format="jpeg", data=data), "bgr")


def test_position_sigma_is_the_rms_of_the_three_position_sigmas() -> None:
    cov = np.zeros((6, 6))
    cov[0, 0], cov[1, 1], cov[2, 2], cov[3, 3] = 0.04, 0.09, 0.16, 1.0
    assert position_sigma_m(cov.ravel()) == pytest.approx(np.sqrt(0.29 / 3))
    assert position_sigma_m(np.zeros(36)) == 0.0
