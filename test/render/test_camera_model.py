"""Camera calibration scaling, mounting, sensor effects and the scene dressing's truth."""

from __future__ import annotations

import numpy as np
import pytest

from cityar_render.errors import RenderError
from cityar_render.renderer import Renderer
from cityar_sim import camera_effects as fx
from cityar_sim.phone_camera import NEXUS5_C1_K, nexus5_camera
from cityar_sim.scene_dressing import dress_world
from cityar_sim.sim_trajectories import look_rotation
from cityar_sim.sim_world import box_room_world
from cityar_testing.render_truth_check import misclassified_far_from_edge


def test_calibration_scales_with_the_image():
    full = nexus5_camera(3264, 2448)
    assert np.allclose(full.k, NEXUS5_C1_K)
    small = nexus5_camera(640, 480)
    s = 640 / 3264
    assert small.k[0, 0] == pytest.approx(2841.648444 * s)
    # Pixel centres scale about the image corner: (c + 0.5)·s − 0.5.
    assert small.k[0, 2] == pytest.approx((1648.266667 + 0.5) * s - 0.5)
    assert np.allclose(small.dist, full.dist)
    with pytest.raises(RenderError, match="4:3"):
        nexus5_camera(640, 360)


def test_blur_kernel_and_exposure():
    assert fx.blur_kernel(np.array([0.2, 0.1])) is None
    k = fx.blur_kernel(np.array([8.0, 0.0]))
    assert k.sum() == pytest.approx(1.0) and k.shape[1] >= 9
    assert np.count_nonzero(k.sum(axis=0) > 0.01) >= 8  # spread along u
    img = np.full((120, 160, 3), 150, np.uint8)
    img[:, ::8] = 40
    good = fx.expose(img, np.random.default_rng(1), fx.GOOD_LIGHT)
    again = fx.expose(img, np.random.default_rng(1), fx.GOOD_LIGHT)
    poor = fx.expose(img, np.random.default_rng(1), fx.POOR_LIGHT)
    assert np.array_equal(good, again)
    assert poor.mean() < 0.7 * good.mean()
    assert good[60, 84].astype(int).mean() > good[2, 4].astype(int).mean()  # vignetting
    blurred = fx.expose(img, np.random.default_rng(1), fx.GOOD_LIGHT, flow_px=np.array([8.0, 0]))
    assert blurred[40:80, 40:120].std() < 0.5 * good[40:80, 40:120].std()
    jpeg = fx.encode_jpeg(good, 85)
    assert jpeg[:2] == b"\xff\xd8" and len(jpeg) < good.nbytes / 4


def test_dressing_never_hides_the_door_outline():
    """Frames, gaps and handles are added around the model's door; seen at up to 70° the door
    polygon's outline is still where the camera model puts it (a handle may stick out past the
    outline at grazing angles, as real ones do, but hides no corner)."""
    world = box_room_world()
    door = world.doors[0]
    dressed = dress_world(
        world,
        np.random.default_rng(0),
        facing_map_m=[4, 5, 1.5],
        region=(world.rooms[0].min_map_m, world.rooms[0].max_map_m),
    )
    handle = next(a.object_id for a in dressed.added if a.kind == "handle")
    assert {a.kind for a in dressed.added} >= {"frame", "gap", "handle"}
    camera = nexus5_camera(640, 480)
    with Renderer(camera) as renderer:
        scene = renderer.upload(dressed.batches)
        for angle_deg in (-68.0, 0.0, 68.0):
            a = np.radians(angle_deg)
            eye = door.centre_map_m + 3.2 * np.array([np.sin(a), np.cos(a), 0.0])
            eye[2] = 1.5
            rot = look_rotation((door.centre_map_m - eye)[None], np.zeros(1)).as_matrix()[0]
            t_cam_from_map = np.eye(4)
            t_cam_from_map[:3, :3] = rot.T
            t_cam_from_map[:3, 3] = -rot.T @ eye
            frame = renderer.render(scene, t_cam_from_map)
            # Nothing but the door's own handle covers the door ...
            covered = np.isin(frame.ids, [door.object_id + 1, handle + 1])
            hidden, area = misclassified_far_from_edge(
                covered, camera, t_cam_from_map, door.corners_map_m, count="missing"
            )
            # ... and the door shows nowhere outside its true outline.
            extra, _ = misclassified_far_from_edge(
                frame.ids == door.object_id + 1,
                camera,
                t_cam_from_map,
                door.corners_map_m,
                count="extra",
            )
            assert area > 3000 and hidden == 0 and extra == 0, (angle_deg, hidden, extra)
