"""The run's scores with and without ground truth, on plain data: what needs no truth (fixes, their
corner residuals and σ, coverage, augmented frames, latencies) is measured either way; without
truth the errors are null and the scores say so, never an error. Also the reading of a truth-free,
renamed recording (sqlite3) as the remap publishes it, and the report and summary lines."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from scipy.spatial.transform import Rotation

from cityar_ros import topics
from cityar_ros.bag_typestore import project_typestore
from cityar_testing.bag_fixtures import copy_bag
from cityar_tracker.graph.demo_command import report_markdown
from cityar_tracker.graph.eval_command import summary_lines
from cityar_tracker.graph.graph_scoring import (
    NO_TRUTH,
    AugmentedLog,
    Calibration,
    ChosenDoor,
    DoorFace,
    PoseEstimates,
    RunData,
    corner_residual_px,
    json_ready,
    read_run,
    score,
)
from cityar_tracker.graph.pose_scoring import PoseTrack
from cityar_tracker.graph.topic_remap import TopicRemap

REPO = Path(__file__).resolve().parents[2]
BAG = REPO / "bags" / "door_approach_lod4"
K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
CAMERA = Calibration(K, np.zeros(5), (640, 480))
LOOK_NORTH = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # camera z = map +y, y = map -z
EYE = np.array([0.0, 0.0, 1.5])
# A 1 m × 2 m door 5 m ahead, TL TR BR BL seen from the camera (its normal towards it).
DOOR = DoorFace(
    np.array([[-0.5, 5.0, 2.5], [0.5, 5.0, 2.5], [0.5, 5.0, 0.5], [-0.5, 5.0, 0.5]]),
    np.array([0.0, -1.0, 0.0]),
)
T0 = 1_700_000_000_000_000_000
FRAME_NS = 100_000_000


def _pose(p: np.ndarray = EYE, yaw_deg: float = 0.0) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix() @ LOOK_NORTH
    t[:3, 3] = p
    return t


def _project(points_map: np.ndarray, t_map_from_cam: np.ndarray, dist=None) -> np.ndarray:
    r_cam_from_map = t_map_from_cam[:3, :3].T
    rvec, _ = cv2.Rodrigues(r_cam_from_map)
    tvec = -r_cam_from_map @ t_map_from_cam[:3, 3]
    d = np.zeros(5) if dist is None else dist
    return cv2.projectPoints(points_map, rvec, tvec, K, d)[0].reshape(-1, 2)


def test_corner_residual_of_a_fix() -> None:
    pose = _pose()
    exact = _project(DOOR.corners_map_m, pose)
    assert corner_residual_px(DOOR, exact, pose, K, None) < 1e-6
    # Every corner 1 px to the right: 1 px RMS (no casing reading explains a shift).
    assert corner_residual_px(DOOR, exact + np.array([1.0, 0.0]), pose, K, None) == pytest.approx(
        1.0, 1e-3
    )
    # Corners seen through lens distortion are measured on the undistorted image.
    dist = np.array([-0.2, 0.05, 0.0, 0.0, 0.0])
    distorted = _project(DOOR.corners_map_m, pose, dist)
    assert corner_residual_px(DOOR, distorted, pose, K, dist) < 1e-3


def test_corner_residual_of_a_recessed_door_read_on_the_wall_hole() -> None:
    """Outlined on the wall hole's edge (10 cm in front of the door), the quadrilateral is one of
    the readings the association tries: no residual, though it is 10+ px off the door's own."""
    recessed = DoorFace(DOOR.corners_map_m, DOOR.normal_map, reveal_m=0.1)
    pose = _pose()
    hole = _project(DOOR.corners_map_m + 0.1 * DOOR.normal_map, pose)
    own = _project(DOOR.corners_map_m, pose)
    assert np.max(np.linalg.norm(hole - own, axis=1)) > 2.0
    assert corner_residual_px(recessed, hole, pose, K, None) < 1e-3
    assert corner_residual_px(recessed, own, pose, K, None) < 1e-6


def _cov(sigma_m: float, sigma_rad: float) -> np.ndarray:
    return np.diag([sigma_m**2] * 3 + [sigma_rad**2] * 3)


def _run(with_truth: bool, with_rrd: bool = True) -> RunData:
    """20 camera frames at 10 Hz of a camera standing 5 m before the door; door fixes on frames 5
    and 10 (1 cm off, their corners the true ones), one tracked pose, the fused pose from frame 5
    on, the IMU at 100 Hz with its orientation 2 ms later."""
    frames = T0 + FRAME_NS * np.arange(20)
    truth = PoseTrack.from_lists(list(frames), [LOOK_NORTH] * 20, [EYE] * 20)
    fixes = [int(frames[5]), int(frames[10])]
    off = EYE + np.array([0.01, 0.0, 0.0])
    absolute = PoseEstimates.from_lists(
        fixes, [LOOK_NORTH] * 2, [off] * 2, [_cov(0.01, 0.002), _cov(0.03, 0.004)]
    )
    corners = _project(DOOR.corners_map_m, _pose())
    chosen = {s: ChosenDoor("door_1", corners) for s in fixes}
    tracked = PoseEstimates.from_lists([int(frames[15])], [LOOK_NORTH], [EYE], [_cov(0.02, 0.003)])
    fused_ns = list(range(int(frames[5]), int(frames[-1]) + 1, 5_000_000))
    fused = PoseTrack.from_lists(fused_ns, [LOOK_NORTH] * len(fused_ns), [off] * len(fused_ns))
    imu = range(T0, int(frames[-1]), 10_000_000)
    received = {
        topics.IMU_RAW: {s: s + 1_000_000 for s in imu},
        topics.ORIENTATION: {s: s + 3_000_000 for s in imu},
        topics.CAMERA_IMAGE_COMPRESSED: {int(s): int(s) + 5_000_000 for s in frames},
        topics.ABSOLUTE_POSE: {s: s + 105_000_000 for s in fixes},
    }
    return RunData(
        frames_ns=frames,
        camera=CAMERA,
        truth=truth if with_truth else None,
        absolute=absolute,
        tracked=tracked,
        fused=fused,
        door_runs_ns=frames[[3, 5, 8, 10]],
        chosen=chosen,
        received=received,
        inputs_in_bag={topics.IMU_RAW: 200, topics.CAMERA_IMAGE_COMPRESSED: 20, topics.MAG: 50},
        augmented=AugmentedLog(10, np.array([30.0, 40.0, 50.0])) if with_rrd else None,
    )


def _faces(door_id: str, camera_map_m: np.ndarray) -> DoorFace | None:
    return DOOR if door_id == "door_1" else None


def test_without_truth_what_needs_none_is_measured_and_the_errors_are_not_scored() -> None:
    scores = score(_run(with_truth=False), DOOR.corners_map_m, _faces)
    assert scores["ground_truth"] is False and scores["not_scored"] == NO_TRUTH
    fixes = scores["fixes"]
    assert fixes["n"] == 2 and fixes["tried"] == 4
    assert fixes["per_s"] == pytest.approx(2 / 1.9)
    # The fixes are 1 cm off sideways at 5 m: 1 px on the door's corners.
    assert fixes["residual_n"] == 2 and fixes["residual_px_median"] == pytest.approx(1.0, 0.01)
    assert fixes["sigma_position_m"] == pytest.approx(0.02)
    assert fixes["sigma_rotation_deg"] == pytest.approx(np.degrees(0.003))
    assert scores["tracking"]["n"] == 1 and scores["tracking"]["edge_residual_px"] is None
    assert scores["frames"] == 20 and scores["camera_s"] == pytest.approx(1.9)
    assert scores["fused_coverage"] == pytest.approx(15 / 20)
    assert scores["augmented"]["n"] == 10 and scores["augmented"]["share"] == 0.5
    assert scores["augmented"]["latency_ms"]["median"] == 40.0
    assert scores["first_fix_s"] == pytest.approx(0.5) and scores["frames_from_first_fix"] == 15
    assert scores["orientation_coverage"] == 1.0
    assert scores["latency"]["orientation_ms"]["median"] == pytest.approx(2.0)
    assert scores["latency"]["absolute_pose_ms"]["median"] == pytest.approx(100.0)
    assert scores["inputs"][topics.IMU_RAW] == {"in_bag": 200, "recorded": 19 * 10}
    assert scores["inputs"][topics.MAG] == {"in_bag": 50, "recorded": None}
    back = json.loads(json.dumps(json_ready(scores), allow_nan=False))
    for key in ("absolute_pose", "fused", "tracked_pose"):
        assert back[key]["n"] == 0 and back[key]["position_err_m"] is None, key
        assert back[key]["wrong"] is None
    assert back["overlay"]["n"] == 0 and back["overlay_px"] is None
    lines = summary_lines(scores)
    assert lines[-1] == NO_TRUTH and "n=2 of 4 tried" in lines[0]
    report = report_markdown(scores, Path("phone_walk"), 12.0, None, "no fused pose", TopicRemap())
    assert "No ground truth in the bag: errors not scored" in report
    assert "| absolute-pose fixes (door PnP) | 2 of 4 door runs, 1.05 per s" in report
    assert "| camera frames augmented (logged to the .rrd) | 50 % (10) |" in report
    assert "No augmented frame drawn: no fused pose." in report
    assert "| `/phone/imu/mag` | 50 | – |" in report


def test_with_truth_the_errors_come_too_and_the_rest_is_the_same() -> None:
    without = score(_run(with_truth=False), DOOR.corners_map_m, _faces)
    scores = score(_run(with_truth=True), DOOR.corners_map_m, _faces)
    assert scores["ground_truth"] is True and scores["not_scored"] is None
    assert scores["absolute_pose"]["n"] == 2 and scores["absolute_pose"]["wrong"] == 0
    assert scores["absolute_pose"]["position_err_m"] == pytest.approx(0.01)
    assert scores["fused"]["n"] == 15 and scores["fused"]["position_err_m"] == pytest.approx(0.01)
    assert scores["tracked_pose"]["position_err_m"] == pytest.approx(0.0, abs=1e-9)
    # 1 cm sideways at 5 m with f = 500 px: 1 px on the door's corners.
    assert scores["overlay"]["n"] == 15 and scores["overlay_px"] == pytest.approx(1.0, 0.01)
    truth_keys = {"ground_truth", "not_scored", "absolute_pose", "fused", "tracked_pose"}
    for key in set(scores) - truth_keys - {"overlay", "overlay_px"}:
        assert json_ready(scores[key]) == json_ready(without[key]), key
    lines = summary_lines(scores)
    assert any(line.startswith("absolute pose: n=2  0.010 m") for line in lines)
    report = report_markdown(scores, Path("sim"), 12.0, Path("augmented.png"), "a frame")
    assert "| absolute pose (door PnP) | 2 | 1.00 cm |" in report
    assert "not scored" not in report


def test_a_run_with_nothing_published_still_scores() -> None:
    """A recording the graph finds no door in: zeros and nulls, no exception."""
    empty = RunData(
        frames_ns=np.zeros(0, np.int64),
        camera=None,
        truth=None,
        absolute=PoseEstimates.empty(),
        tracked=PoseEstimates.empty(),
        fused=PoseTrack.from_lists([], [], []),
    )
    scores = score(empty)
    assert scores["fixes"]["n"] == 0 and scores["frames"] == 0
    assert scores["first_fix_s"] is None and scores["augmented"] is None
    json.dumps(json_ready(scores), allow_nan=False)
    assert summary_lines(scores)[-1] == NO_TRUTH
    report_markdown(scores, Path("nothing"), 1.0, None, "no fused pose")


def _write_outputs(path: Path, fix_ns: int, corners: np.ndarray) -> None:
    """A recorded bag as the graph writes it: one fix with its door detection."""
    ts = project_typestore()
    T = ts.types
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=fix_ns // 10**9, nanosec=fix_ns % 10**9),
        frame_id="map",
    )
    q = Rotation.from_matrix(LOOK_NORTH).as_quat()
    pose = T["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=header,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](*EYE),
                orientation=T["geometry_msgs/msg/Quaternion"](*q),
            ),
            covariance=_cov(0.01, 0.002).ravel(),
        ),
    )
    point = T["geometry_msgs/msg/Point32"]
    doors = T["cityar_msgs/msg/DoorDetections"](
        header=header,
        doors=[
            T["cityar_msgs/msg/DoorDetection"](
                corners_px=[point(x=float(u), y=float(v), z=0.0) for u, v in corners],
                score=0.9,
                door_id="door_1",
            )
        ],
        detect_ms=10.0,
    )
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic, msg in ((topics.ABSOLUTE_POSE, pose), (topics.DOORS, doors)):
            conn = writer.add_connection(topic, msg.__msgtype__, typestore=ts)
            writer.write(conn, fix_ns, ts.serialize_cdr(msg, msg.__msgtype__))


def test_a_truth_free_renamed_sqlite3_recording_is_read_as_the_remap_publishes_it(
    tmp_path: Path,
) -> None:
    source = tmp_path / "phone_sqlite3"
    rename = {
        topics.IMU_RAW: "/android/imu",
        topics.CAMERA_IMAGE_COMPRESSED: "/cam/image/compressed",
    }
    counts = copy_bag(BAG, source, ("/ground_truth/",), rename, storage="sqlite3")
    assert not any(t.startswith("/ground_truth/") for t in counts)
    assert next(source.glob("*.db3")).exists()
    fix_ns = T0 + 5 * FRAME_NS
    corners = _project(DOOR.corners_map_m, _pose())
    recorded = tmp_path / "recorded"
    _write_outputs(recorded, fix_ns, corners)
    remap = TopicRemap({v: k for k, v in rename.items()})
    run = read_run(source, recorded, remap)
    assert run.truth is None and len(run.frames_ns) == counts["/cam/image/compressed"]
    assert run.camera is not None and run.camera.size == (640, 480)
    assert run.inputs_in_bag == {
        topics.IMU_RAW: counts["/android/imu"],
        topics.CAMERA_IMAGE_COMPRESSED: counts["/cam/image/compressed"],
        topics.CAMERA_INFO: counts[topics.CAMERA_INFO],
        topics.MAG: counts[topics.MAG],
    }
    assert len(run.absolute) == 1 and run.chosen[fix_ns].door_id == "door_1"
    np.testing.assert_allclose(run.chosen[fix_ns].corners_px, corners, atol=1e-4)  # float32
    assert run.absolute.sigma_position_m[0] == pytest.approx(0.01)
    # Not remapped, the bag has no camera frames the graph would read.
    assert len(read_run(source, recorded).frames_ns) == 0
    # The shipped bag read the same way has its truth at every camera frame.
    with_truth = read_run(BAG, recorded)
    assert with_truth.truth is not None
    np.testing.assert_array_equal(with_truth.truth.stamps_ns, np.sort(with_truth.frames_ns))
