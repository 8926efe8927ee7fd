"""Textures drawn: a CityGML wall with a ParameterizedTexture, imported, selected and rendered."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cityar_render.overlay import OverlayRenderer
from cityar_render.renderer import Lighting
from cityar_ros.camera_model import CameraModel
from cityar_store.city_store import CityStore
from cityar_store.scene import DEFAULT_RGBA, Scene
from cityar_testing.overlay_scenes import K, t_cam_from_map_looking_north
from cityar_testing.textured_wall import QUADRANTS, import_textured_wall, wall_centre_model_m

FLAT = Lighting(ambient=1.0, diffuse=0.0)


def _scene(tmp_path: Path, image_uri: str) -> tuple[Scene, np.ndarray]:
    """The selection around the wall and the camera pose 6 m south of its centre."""
    db = import_textured_wall(tmp_path, image_uri)
    with CityStore(db) as store:
        centre_map = store.to_map(wall_centre_model_m())
        scene = store.select(centre_map - (0, 6, 0), radius_m=50, in_map_frame=True)
    return scene, t_cam_from_map_looking_north(tuple(centre_map - (0, 6, 0)))


def _pixel(camera: CameraModel, t_cam_from_map: np.ndarray, point_map: np.ndarray) -> tuple:
    p = t_cam_from_map[:3, :3] @ point_map + t_cam_from_map[:3, 3]
    u, v, w = camera.k @ p
    return round(v / w), round(u / w)


@pytest.fixture
def camera() -> CameraModel:
    return CameraModel(k=K, width=640, height=480)


def test_the_checkerboard_lands_on_the_wall(tmp_path: Path, camera: CameraModel) -> None:
    scene, t = _scene(tmp_path, "tex/checker.png")
    (batch,) = scene.batches
    assert batch.st is not None and batch.texture_path == str(tmp_path / "city/tex/checker.png")
    centre = t[:3, :3].T @ (np.array([0, 0, 6.0]) - t[:3, 3])
    quadrant_centres = {
        "top_left": centre + np.array((-1, 0, 1), float),
        "top_right": centre + np.array((1, 0, 1), float),
        "bottom_left": centre + np.array((-1, 0, -1), float),
        "bottom_right": centre + np.array((1, 0, -1), float),
    }
    with OverlayRenderer(camera) as textured, OverlayRenderer(camera, draw_textures=False) as plain:
        textured.set_scene(scene)
        plain.set_scene(scene)
        frame = textured.render(t, FLAT)
        untextured = plain.render(t, FLAT)
        assert textured.textures is not None and not textured.textures.missing
    for name, point in quadrant_centres.items():
        pixel = _pixel(camera, t, point)
        assert np.abs(frame.colour_rgba[pixel][:3].astype(int) - QUADRANTS[name]).max() <= 3, name
    wall_rgb = np.round(255 * np.array(DEFAULT_RGBA["WallSurface"][:3]))
    pixel = _pixel(camera, t, quadrant_centres["top_left"])
    assert np.abs(untextured.colour_rgba[pixel][:3] - wall_rgb).max() <= 2
    # The texture changes the colour only: the ids and the depth are those of the plain render.
    np.testing.assert_array_equal(frame.ids, untextured.ids)
    np.testing.assert_array_equal(frame.depth_m, untextured.depth_m)


def test_a_missing_image_falls_back_to_the_colour_and_is_named_once(
    tmp_path: Path, camera: CameraModel, caplog: pytest.LogCaptureFixture
) -> None:
    scene, t = _scene(tmp_path, "nowhere.png")
    (tmp_path / "city" / "nowhere.png").unlink()  # the image gone after the import
    with OverlayRenderer(camera) as overlay:
        overlay.set_scene(scene)
        overlay.set_scene(scene)
        frame = overlay.render(t, FLAT)
        assert overlay.textures is not None
        assert overlay.textures.missing == {str(tmp_path / "city" / "nowhere.png")}
    assert sum("nowhere.png" in r.getMessage() for r in caplog.records) == 1
    wall_rgb = np.round(255 * np.array(DEFAULT_RGBA["WallSurface"][:3]))
    assert np.abs(frame.colour_rgba[240, 318][:3] - wall_rgb).max() <= 2
