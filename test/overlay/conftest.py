"""Cameras for the overlay tests."""

from __future__ import annotations

import pytest

from cityar_ros.camera_model import CameraModel
from cityar_testing.overlay_scenes import DIST, K


@pytest.fixture
def distorted_camera() -> CameraModel:
    return CameraModel(k=K, width=640, height=480, dist=DIST)


@pytest.fixture
def pinhole_camera() -> CameraModel:
    return CameraModel(k=K, width=640, height=480)
