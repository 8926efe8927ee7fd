"""The render node's ROS-free parts: the scene from a response, frame waiting, the session flow."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from cityar_render.errors import RenderError
from cityar_render.overlay import OverlayStyle
from cityar_render.render_node import FrameWait, OverlaySession, scene_from_response
from cityar_render.rerun_logger import ENTITY_AUGMENTED, ENTITY_IMAGE, RerunLogger, rrd_row_counts
from cityar_ros.camera_model import CameraModel
from cityar_store.store_node import fill_select_response
from cityar_testing.overlay_scenes import DIST, K, scene_of_boxes, t_cam_from_map_looking_north

COLOURS = {"m": (0.8, 0.2, 0.2, 1.0)}


def test_a_scene_comes_back_whole_through_a_select_scene_response() -> None:
    from cityar_msgs.srv import SelectScene

    boxes = [
        ("B", "Building", "m", (0.0, 0.0, 1.5), (3, 1, 3)),
        ("D", "Door", "n", (2.0, 0.0, 1.0), (1, 1, 2)),
    ]
    sent = dataclasses.replace(
        scene_of_boxes(boxes, {**COLOURS, "n": (0.1, 0.2, 0.3, 0.5)}, meshes_per_box=2),
        case="in_building",
        building_id="BLDG",
        origin_model_m=np.array([458_000.0, 5_438_000.0, 100.0]),
        srid=25832,
        query_ms=12.5,
    )
    response = fill_select_response(sent, SelectScene.Response())
    got = scene_from_response(response, np.array([1.0, -2.0, 1.6]))
    assert (got.case, got.building_id, got.room_id, got.srid) == ("in_building", "BLDG", "", 25832)
    assert (got.object_ids, got.object_classes) == (sent.object_ids, sent.object_classes)
    assert (got.polygon_count, got.query_ms) == (12, 12.5)
    np.testing.assert_array_equal(got.origin_model_m, sent.origin_model_m)
    np.testing.assert_array_equal(got.selected_at_map_m, [1.0, -2.0, 1.6])
    assert got.terrain_points_map_m.shape == (0, 3)
    assert len(got.batches) == len(sent.batches) == 4
    for a, b in zip(got.batches, sent.batches, strict=True):
        assert a.material_id == b.material_id
        np.testing.assert_allclose(a.diffuse_rgba, b.diffuse_rgba, rtol=1e-6)
        np.testing.assert_array_equal(a.vertices_map_m, b.vertices_map_m)
        np.testing.assert_array_equal(a.triangle_object_index, b.triangle_object_index)


def test_session_logs_frames_and_augments_once_pose_and_scene_are_there(tmp_path: Path) -> None:
    rrd = tmp_path / "s.rrd"
    session = OverlaySession(RerunLogger(rrd_path=rrd), OverlayStyle.EDGES, reselect_distance_m=5.0)
    camera_rgb = np.full((480, 640, 3), 30, np.uint8)
    stamp = 1_700_000_000_000_000_000
    step = 33_000_000
    t_map_from_cam = np.linalg.inv(t_cam_from_map_looking_north((0.0, -10.0, 1.5)))
    try:
        assert session.augment(stamp, camera_rgb, None, time.monotonic_ns()) is None  # no camera
        session.set_camera(CameraModel(k=K, width=640, height=480, dist=DIST))
        assert not session.set_camera(CameraModel(k=K, width=640, height=480, dist=DIST))
        session.add_pose(stamp + step, t_map_from_cam)
        assert session.wants_scene(t_map_from_cam[:3, 3])
        assert (
            session.augment(stamp + step, camera_rgb, None, time.monotonic_ns()) is None
        )  # no scene
        at = t_map_from_cam[:3, 3]
        box = [("B", "Building", "m", (0.0, 0.0, 1.5), (3, 1, 3))]
        assert session.set_scene(scene_of_boxes(box, COLOURS, selected_at_map_m=at))
        assert not session.wants_scene(t_map_from_cam[:3, 3] + [3.0, 0.0, 0.0])
        assert session.wants_scene(t_map_from_cam[:3, 3] + [6.0, 0.0, 0.0])
        # The same objects again: nothing re-uploaded, only the selection point moves.
        again = scene_of_boxes(
            box, COLOURS, selected_at_map_m=t_map_from_cam[:3, 3] + [6.0, 0.0, 0.0]
        )
        assert not session.set_scene(again)
        assert not session.wants_scene(t_map_from_cam[:3, 3] + [6.0, 0.0, 0.0])
        session.set_scene(dataclasses.replace(again, selected_at_map_m=at))
        # Inside a building the scene is asked for again after a metre.
        session.scene = dataclasses.replace(session.scene, case="in_room")
        assert session.wants_scene(t_map_from_cam[:3, 3] + [1.5, 0.0, 0.0])
        session.scene = dataclasses.replace(session.scene, case="outside")
        with pytest.raises(RenderError, match="nothing rendered yet"):
            session.pick(320, 240)
        augmented = []
        for i in range(2, 6):
            session.add_pose(stamp + i * step, t_map_from_cam)
            augmented.append(
                session.augment(stamp + i * step, camera_rgb, None, time.monotonic_ns())
            )
        # A frame far from every pose is logged but not augmented.
        assert session.augment(stamp + 10**9, camera_rgb, None, time.monotonic_ns()) is None
        assert all(a is not None and (a != camera_rgb).any() for a in augmented)
        hit, _ = session.pick(318, 242)
        assert hit is not None and hit.object_id == "B"
        with pytest.raises(RenderError, match="does not match camera_info"):
            session.augment(stamp, np.zeros((10, 10, 3), np.uint8), None, time.monotonic_ns())
    finally:
        session.close()
    stats = session.stats
    assert (stats.frames, stats.augmented, stats.without_pose) == (7, 4, 1)
    assert "4 augmented" in stats.summary()
    counts = rrd_row_counts(rrd)
    assert counts["/" + ENTITY_AUGMENTED] == 4
    assert counts["/" + ENTITY_IMAGE] == 7


def test_pose_timeline_is_thinned_to_50_hz(tmp_path: Path) -> None:
    rrd = tmp_path / "p.rrd"
    session = OverlaySession(RerunLogger(rrd_path=rrd), OverlayStyle.SHADED)
    try:
        for i in range(200):  # 1 s of poses at 200 Hz
            session.add_pose(1_000_000_000 + i * 5_000_000, np.eye(4))
        assert session.poses.nearest(1_000_000_000 + 995_000_000, 0) is not None
    finally:
        session.close()
    assert rrd_row_counts(rrd)["/pose/position/x"] == 50


def test_frames_wait_for_the_poses_to_reach_their_stamp() -> None:
    """A frame goes out once a pose at or past its stamp is in, once it waited its time, when
    too many wait, or at a flush — oldest first."""
    wait = FrameWait(max_wait_ns=1_000, depth=3)
    for stamp in (10, 20, 30):
        wait.add(stamp, received_ns=stamp, frame=f"f{stamp}")
    assert wait.ready(pose_reached_ns=None, now_ns=100) == []
    assert wait.ready(pose_reached_ns=19, now_ns=100) == ["f10"]
    assert wait.ready(pose_reached_ns=25, now_ns=100) == ["f20"]
    assert wait.ready(pose_reached_ns=25, now_ns=1_031) == ["f30"]  # waited past 1000 ns
    for stamp in (40, 50, 60, 70):
        wait.add(stamp, received_ns=2_000, frame=f"f{stamp}")
    assert wait.ready(pose_reached_ns=25, now_ns=2_000) == ["f40"]  # four wait, depth 3
    assert wait.ready(pose_reached_ns=None, now_ns=2_000, flush=True) == ["f50", "f60", "f70"]
    assert len(wait) == 0
