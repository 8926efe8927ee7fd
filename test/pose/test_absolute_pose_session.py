"""The absolute pose node's pose work without ROS, on the shipped LOD4 building: the coarse pose a
fix starts from, the nearest fused pose as the tracking prior, and the refusals."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cityar_ros.camera_model import CameraModel
from cityar_ros.phone_frames import t_cam_from_imu
from cityar_tracker.absolute_pose.door_candidates import DoorCandidates
from cityar_tracker.absolute_pose.pose_session import (
    AbsolutePoseSession,
    PoseSessionConfig,
    StampedQueue,
)
from cityar_tracker.orientation.orientation_buffer import OrientationBuffer

MS = 1_000_000  # ns
# Screen up, top to grid north: phone_imu is map.
FLAT = np.array([1.0, 0.0, 0.0, 0.0])
K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def candidates(lod4_db: Path) -> DoorCandidates:
    return DoorCandidates(str(lod4_db), 30.0, 6.0)


def _session(
    candidates: DoorCandidates, config: PoseSessionConfig | None = None
) -> AbsolutePoseSession:
    orientations = OrientationBuffer()
    orientations.add(0, FLAT)
    r_imu_from_cam = t_cam_from_imu("portrait")[:3, :3].T
    return AbsolutePoseSession(
        config or PoseSessionConfig(), candidates, orientations, r_imu_from_cam
    )


def test_the_coarse_pose_takes_gravity_from_the_orientation_near_the_frames_stamp(
    candidates: DoorCandidates,
) -> None:
    session = _session(candidates)
    # The phone flat, screen up: its rear camera looks down, gravity along its optical axis.
    coarse = session.coarse_pose(40 * MS)
    np.testing.assert_allclose(coarse.gravity_down_cam, [0.0, 0.0, 1.0], atol=1e-12)
    assert coarse.gravity_sigma_rad == pytest.approx(math.radians(2.0))
    assert coarse.r_map_from_cam is None  # the heading only with use_heading
    assert session.coarse_pose(60 * MS).gravity_down_cam is None
    heading = _session(candidates, PoseSessionConfig(use_heading=True)).coarse_pose(0)
    np.testing.assert_allclose(heading.r_map_from_cam, np.diag([1.0, -1.0, -1.0]), atol=1e-12)


def test_a_position_without_covariance_takes_the_configured_sigma(
    candidates: DoorCandidates,
) -> None:
    session = _session(candidates, PoseSessionConfig(position_sigma_m=4.0))
    assert session.coarse_pose(0).position_map_m is None
    session.set_position(np.array([12.0, 9.5, 1.6]), 0.0)
    coarse = session.coarse_pose(0)
    np.testing.assert_allclose(coarse.position_map_m, [12.0, 9.5, 1.6])
    assert coarse.position_sigma_m == 4.0
    session.set_position(np.array([12.0, 9.5, 1.6]), 1.5)
    assert session.coarse_pose(0).position_sigma_m == 1.5


def test_the_nearest_stamped_item_within_the_gap_is_found() -> None:
    queue: StampedQueue[str] = StampedQueue(maxlen=3)
    assert queue.nearest(0, 10**9) is None
    for t_ms in (0, 100, 200, 300):  # the first falls out
        queue.add(t_ms * MS, f"{t_ms} ms")
    assert queue.nearest(140 * MS, 50 * MS) == (100 * MS, "100 ms")
    assert queue.nearest(160 * MS, 50 * MS) == (200 * MS, "200 ms")
    assert queue.nearest(0, 50 * MS) is None


def test_outside_the_rooms_the_facades_are_tracked_and_a_blank_frame_refused(
    candidates: DoorCandidates,
) -> None:
    session = _session(candidates)
    t_map_from_cam = np.eye(4)
    t_map_from_cam[:3, 3] = [30.0, 9.5, 1.6]  # east of the building
    camera = CameraModel(k=K, width=640, height=480)
    image = np.zeros((480, 640, 3), np.uint8)
    track = session.track(image, camera, 0, 0, t_map_from_cam, np.eye(6) * 0.01)
    assert track is not None and not track.success and track.message


def test_a_frame_without_a_door_gives_no_fix(candidates: DoorCandidates) -> None:
    session = _session(candidates, PoseSessionConfig(use_heading=True))
    session.set_position(np.array([12.0, 9.5, 1.6]), 0.5)
    camera = CameraModel(k=K, width=640, height=480)
    result = session.estimate(np.full((480, 640, 3), 128, np.uint8), camera, 0)
    assert not result.success and result.message
    assert result.detections == []
