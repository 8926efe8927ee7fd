"""Textures through a SelectScene response: the store node's fill, the render node's rebuild, the
overlay drawn from it, and a texture image the render side cannot read."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from cityar_render.overlay import OverlayRenderer, OverlayStyle
from cityar_render.render_node import OverlaySession, scene_from_response
from cityar_render.renderer import Lighting
from cityar_render.rerun_logger import RerunLogger
from cityar_ros.camera_model import CameraModel
from cityar_ros.errors import RosError
from cityar_ros.ros_conversions import mesh_batch_from_msg
from cityar_store.city_store import CityStore
from cityar_store.scene import Scene
from cityar_store.store_node import fill_select_response
from cityar_testing.overlay_scenes import K, t_cam_from_map_looking_north
from cityar_testing.textured_wall import (
    QUADRANT_OFFSETS_M,
    QUADRANTS,
    import_textured_wall,
    wall_centre_model_m,
)

FLAT = Lighting(ambient=1.0, diffuse=0.0)


def _wall_scene(db: Path) -> tuple[Scene, np.ndarray, np.ndarray]:
    """The selection 6 m south of the wall, the camera pose there, the wall's centre (map)."""
    with CityStore(db) as store:
        centre_map = store.to_map(wall_centre_model_m())
        at = centre_map - (0.0, 6.0, 0.0)
        scene = store.select(at, radius_m=50, in_map_frame=True)
    return scene, t_cam_from_map_looking_north(tuple(at)), centre_map


def _through_response(scene: Scene) -> Scene:
    from cityar_msgs.srv import SelectScene

    response = fill_select_response(scene, SelectScene.Response())
    return scene_from_response(response, scene.selected_at_map_m)


def _pixel(t_cam_from_map: np.ndarray, point_map: np.ndarray) -> tuple[int, int]:
    u, v, w = K @ (t_cam_from_map[:3, :3] @ point_map + t_cam_from_map[:3, 3])
    return round(v / w), round(u / w)


def test_a_textured_scene_draws_the_same_after_the_response(tmp_path: Path) -> None:
    scene, t, centre = _wall_scene(import_textured_wall(tmp_path))
    got = _through_response(scene)
    (sent_batch,), (got_batch,) = scene.batches, got.batches
    assert sent_batch.st is not None and got_batch.st is not None
    np.testing.assert_array_equal(got_batch.st, sent_batch.st)
    assert got_batch.texture_path == str(tmp_path / "city" / "tex" / "checker.png")
    camera = CameraModel(k=K, width=640, height=480)
    with OverlayRenderer(camera) as direct, OverlayRenderer(camera) as rebuilt:
        direct.set_scene(scene)
        rebuilt.set_scene(got)
        want, frame = direct.render(t, FLAT), rebuilt.render(t, FLAT)
    np.testing.assert_array_equal(frame.colour_rgba, want.colour_rgba)
    for name, (east_m, up_m) in QUADRANT_OFFSETS_M.items():
        pixel = _pixel(t, centre + np.array((east_m, 0.0, up_m)))
        assert np.abs(frame.colour_rgba[pixel][:3].astype(int) - QUADRANTS[name]).max() <= 3, name


def test_an_untextured_batch_goes_without_texture_fields(tmp_path: Path) -> None:
    from cityar_msgs.srv import SelectScene

    scene, _, _ = _wall_scene(import_textured_wall(tmp_path))
    plain = dataclasses.replace(
        scene, batches=[dataclasses.replace(b, st=None, texture_path=None) for b in scene.batches]
    )
    response = fill_select_response(plain, SelectScene.Response())
    assert len(response.batches[0].st) == 0 and response.batches[0].texture_path == ""
    (batch,) = scene_from_response(response, plain.selected_at_map_m).batches
    assert batch.st is None and batch.texture_path is None


def test_a_relative_texture_path_goes_out_absolute(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scene, _, _ = _wall_scene(import_textured_wall(tmp_path))
    monkeypatch.chdir(tmp_path)
    relative = dataclasses.replace(
        scene,
        batches=[
            dataclasses.replace(b, texture_path="city/tex/checker.png") for b in scene.batches
        ],
    )
    (batch,) = _through_response(relative).batches
    assert batch.texture_path == str(tmp_path / "city" / "tex" / "checker.png")


def test_texture_coordinates_that_do_not_fit_the_vertices_are_refused(tmp_path: Path) -> None:
    from cityar_msgs.srv import SelectScene

    scene, _, _ = _wall_scene(import_textured_wall(tmp_path))
    response = fill_select_response(scene, SelectScene.Response())
    msg = response.batches[0]
    msg.st = msg.st[:-2]
    with pytest.raises(RosError, match="texture coordinates for 6 vertices"):
        mesh_batch_from_msg(msg)


def test_an_image_the_render_side_cannot_read_is_drawn_in_colour_and_named_once(
    tmp_path: Path,
) -> None:
    db = import_textured_wall(tmp_path)
    scene, t, centre = _wall_scene(db)
    (tmp_path / "city" / "tex" / "checker.png").unlink()
    session = OverlaySession(RerunLogger(), OverlayStyle.SHADED, use_sun=False)
    try:
        session.set_camera(CameraModel(k=K, width=640, height=480))
        session.set_scene(_through_response(scene))
        assert session.missing_textures() == [str(tmp_path / "city" / "tex" / "checker.png")]
        assert session.missing_textures() == []
        # Another camera uploads the scene again: the image is not named a second time.
        session.set_camera(CameraModel(k=K * [[1.1], [1.1], [1]], width=640, height=480))
        assert session.missing_textures() == []
        session.add_pose(1, np.linalg.inv(t))
        camera_rgb = np.zeros((480, 640, 3), np.uint8)
        augmented = session.augment(1, camera_rgb, None, 0)
    finally:
        session.close()
    assert augmented is not None
    wall = augmented[_pixel(t, centre + np.array((-1.0, 0.0, 1.0)))].astype(int)
    # The wall's colour (a light grey), not the texture's red quadrant.
    assert wall.min() > 40 and wall.max() - wall.min() < 30
