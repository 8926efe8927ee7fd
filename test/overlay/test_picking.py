"""Picking returns the object at projected object centres, with the surface point hit."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cityar_render.errors import RenderError
from cityar_render.overlay import OverlayRenderer
from cityar_render.picking import pick
from cityar_ros.camera_model import CameraModel
from cityar_testing.overlay_scenes import scene_of_boxes, t_cam_from_map_looking_north

COLOURS = {"m_red": (0.8, 0.1, 0.1, 1.0), "m_grey": (0.6, 0.6, 0.6, 1.0)}
CAMERA_AT = (0.0, -12.0, 1.6)


def _boxes(seed: int) -> list:
    rng = np.random.default_rng(seed)
    boxes = []
    for i, x in enumerate(np.linspace(-6.0, 6.0, 5)):
        y = rng.uniform(0.0, 8.0)
        z = rng.uniform(0.5, 3.0)
        material = "m_red" if i % 2 else "m_grey"
        boxes.append((f"BLDG_{i}", "Building", material, (x, y, z), (1.6, 1.0, 1.4)))
    return boxes


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("camera_name", ["pinhole_camera", "distorted_camera"])
def test_pick_at_projected_face_centres(seed: int, camera_name: str, request) -> None:
    camera: CameraModel = request.getfixturevalue(camera_name)
    boxes = _boxes(seed)
    scene = scene_of_boxes(boxes, COLOURS)
    t_cam_from_map = t_cam_from_map_looking_north(CAMERA_AT)
    with OverlayRenderer(camera) as overlay:
        overlay.set_scene(scene)
        frame = overlay.render(t_cam_from_map)
    rvec, _ = cv2.Rodrigues(t_cam_from_map[:3, :3])
    dist = np.zeros(5) if camera.dist is None else camera.dist
    for index, (gml_id, _, _, centre, size) in enumerate(boxes):
        # The face towards the camera (south face), at its centre.
        face_centre = np.array([centre[0], centre[1] - size[1] / 2.0, centre[2]])
        uv, _ = cv2.projectPoints(
            face_centre.reshape(1, 3), rvec, t_cam_from_map[:3, 3], camera.k, dist
        )
        u, v = uv.ravel()
        hit = pick(frame, u, v, scene.object_ids, camera, t_cam_from_map)
        assert hit is not None, gml_id
        assert hit.object_id == gml_id and hit.object_index == index
        np.testing.assert_allclose(hit.point_map_m, face_centre, atol=0.03)


def test_background_and_outside_pixels(pinhole_camera: CameraModel) -> None:
    scene = scene_of_boxes([("B", "Building", "m_red", (0.0, 5.0, 1.0), (1.0, 1.0, 1.0))], COLOURS)
    t_cam_from_map = t_cam_from_map_looking_north(CAMERA_AT)
    with OverlayRenderer(pinhole_camera) as overlay:
        overlay.set_scene(scene)
        frame = overlay.render(t_cam_from_map)
    assert pick(frame, 5.0, 5.0, scene.object_ids, pinhole_camera, t_cam_from_map) is None
    with pytest.raises(RenderError, match="outside"):
        pick(frame, 640.0, 10.0, scene.object_ids, pinhole_camera, t_cam_from_map)
