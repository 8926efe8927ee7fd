"""The render node's ROS-free parts: pose matching, message conversions, the session flow."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from cityar_render.errors import RenderError
from cityar_render.overlay import OverlayStyle
from cityar_render.render_node import (
    FrameWait,
    OverlaySession,
    PoseBuffer,
)
from cityar_render.rerun_logger import ENTITY_AUGMENTED, ENTITY_IMAGE, RerunLogger, rrd_row_counts
from cityar_ros.camera_model import CameraModel
from cityar_testing.overlay_scenes import DIST, K, scene_of_boxes, t_cam_from_map_looking_north

COLOURS = {"m": (0.8, 0.2, 0.2, 1.0)}


def test_pose_buffer_nearest_in_time() -> None:
    poses = PoseBuffer(horizon_ns=1_000)
    for stamp in (100, 200, 300):
        poses.add(stamp, np.full((4, 4), stamp))
    assert poses.nearest(240, 50)[0] == 200
    assert poses.nearest(260, 50)[0] == 300
    assert poses.nearest(10, 50) is None and poses.nearest(400, 50) is None
    poses.add(2_000, np.eye(4))  # older than the horizon falls out
    assert poses.nearest(300, 100) is None and poses.latest()[0] == 2_000
    poses.add(50, np.eye(4))  # a replay restarted
    assert poses.nearest(2_000, 10) is None and poses.nearest(50, 0)[0] == 50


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
        scene = scene_of_boxes([("B", "Building", "m", (0.0, 0.0, 1.5), (3, 1, 3))], COLOURS)
        scene.selected_at_map_m = t_map_from_cam[:3, 3]
        assert session.set_scene(scene)
        assert not session.wants_scene(t_map_from_cam[:3, 3] + [3.0, 0.0, 0.0])
        assert session.wants_scene(t_map_from_cam[:3, 3] + [6.0, 0.0, 0.0])
        # The same objects again: nothing re-uploaded, only the selection point moves.
        again = scene_of_boxes([("B", "Building", "m", (0.0, 0.0, 1.5), (3, 1, 3))], COLOURS)
        again.selected_at_map_m = t_map_from_cam[:3, 3] + [6.0, 0.0, 0.0]
        assert not session.set_scene(again)
        assert not session.wants_scene(t_map_from_cam[:3, 3] + [6.0, 0.0, 0.0])
        again.selected_at_map_m = t_map_from_cam[:3, 3]
        session.set_scene(again)
        # Inside a building the scene is asked for again after a metre.
        session.scene.selection_case = "in_room"
        assert session.wants_scene(t_map_from_cam[:3, 3] + [1.5, 0.0, 0.0])
        session.scene.selection_case = "outside"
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
