"""Bench: the absolute pose pipeline offline on a door-approach recording, frame by frame — where
its time goes and how accurate it is against the simulator's truth, by distance to the door.

Run: ``.venv/bin/pytest test/bench/bench_absolute_pose.py -s -o addopts=""`` (``CITYAR_BAG=DIR``
for another simulated bag, default the shipped bags/door_approach_lod4; ``CITYAR_DB=FILE`` for its
city database, default the LOD4 sample imported here). Prints tables; asserts nothing about time.

The inputs are what the node has: the JPEG frame, its camera_info, gravity from the orientation
filter (here the truth's rotation, perturbed by 0.5° of tilt and 5° of heading — what the filter
achieves indoors), with the graph's σ (config/graph.yaml: 2° gravity, 0.6 rad heading), no coarse
position (indoors, no GNSS). One thread (``cv2.setNumThreads(1)``), as the node runs.
"""

from __future__ import annotations

import cProfile
import os
import pstats
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from cityar_ros.camera_model import CameraModel
from cityar_tracker.absolute_pose.absolute_pose import AbsolutePoseEstimator
from cityar_tracker.absolute_pose.absolute_pose_node import DoorCandidates
from cityar_tracker.absolute_pose.door_association import CoarsePose
from cityar_tracker.graph.graph_scoring import open_bag, read_camera_info

REPO = Path(__file__).resolve().parents[2]
BAG = Path(os.environ.get("CITYAR_BAG", REPO / "bags" / "door_approach_lod4"))
EDGE_RADIUS_M = 6.0
DISTANCE_BINS_M = ((0.0, 3.0), (3.0, 6.0), (6.0, 9.0), (9.0, 99.0))


def _frames(bag: Path) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(JPEG bytes, R map←cam, p map cam m) per frame with truth at the same stamp."""
    truth: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    images: dict[int, np.ndarray] = {}
    with open_bag(bag) as reader:
        topics = ("/ground_truth/camera_pose", "/phone/camera/image_raw/compressed")
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if conn.topic == topics[0]:
                q, p = msg.pose.orientation, msg.pose.position
                r = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
                truth[stamp] = (r, np.array([p.x, p.y, p.z]))
            else:
                images[stamp] = np.frombuffer(msg.data, np.uint8).copy()
    return [(images[s], *truth[s]) for s in sorted(images) if s in truth]


def _rotation_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(a.T @ b).magnitude()))


def test_absolute_pose_offline(shipped_model_db: Path) -> None:
    cv2.setNumThreads(1)
    rng = np.random.default_rng(3)
    k, dist, (width, height) = read_camera_info(BAG)
    camera = CameraModel(k=k, width=width, height=height, dist=np.asarray(dist, np.float64)[:5])
    candidates = DoorCandidates(str(shipped_model_db), 30.0, EDGE_RADIUS_M)
    estimator = AbsolutePoseEstimator()
    frames = _frames(BAG)
    door_centres = np.array([d.corners.corners_map_m.mean(axis=0) for d in candidates.doors])
    rows = []
    profile = cProfile.Profile()
    for jpeg, r_map_from_cam, p_map_cam_m in frames:
        t0 = time.perf_counter()
        image = cv2.imdecode(jpeg, cv2.IMREAD_COLOR)
        decode_ms = (time.perf_counter() - t0) * 1000.0
        tilt = rng.normal(0.0, np.radians(0.5) / np.sqrt(2), 2)
        yaw = rng.normal(0.0, np.radians(5.0))
        r_noise = Rotation.from_rotvec([*tilt, 0.0]) * Rotation.from_rotvec([0.0, 0.0, yaw])
        r_coarse = r_noise.as_matrix() @ r_map_from_cam
        coarse = CoarsePose(
            gravity_down_cam=r_coarse.T @ [0.0, 0.0, -1.0],
            r_map_from_cam=r_coarse,
            heading_sigma_rad=0.6,
        )
        t1 = time.perf_counter()
        doors = candidates.near(None)
        inputs_ms = (time.perf_counter() - t1) * 1000.0
        cpu0 = time.thread_time()
        result = estimator.estimate(
            image, camera, doors, coarse, edges_at=candidates.tracking_edges
        )
        cpu_ms = (time.thread_time() - cpu0) * 1000.0
        if len(rows) % 4 == 0:
            profile.runcall(
                estimator.estimate, image, camera, doors, coarse, None, candidates.tracking_edges
            )
        distance_m = float(np.min(np.linalg.norm(door_centres - p_map_cam_m, axis=1)))
        pos_err = rot_err = float("nan")
        if result.success:
            pos_err = float(np.linalg.norm(result.t_map_from_cam[:3, 3] - p_map_cam_m))
            rot_err = _rotation_deg(r_map_from_cam, result.t_map_from_cam[:3, :3])
        rows.append(
            (distance_m, result.success, pos_err, rot_err, decode_ms, inputs_ms,
             result.detect_ms, result.latency_ms, cpu_ms)
        )  # fmt: skip
    data = np.array(rows, dtype=np.float64)
    print(f"\nabsolute pose offline on {BAG.name}: {len(frames)} frames, {width}×{height}")
    print(
        "| door distance | frames | poses | pos mean / median / p95 (cm) | rot mean / median / p95 (°) |"
    )
    print("|---|---|---|---|---|")
    for lo, hi in DISTANCE_BINS_M:
        sel = data[(data[:, 0] >= lo) & (data[:, 0] < hi)]
        ok = sel[sel[:, 1] > 0]
        if not len(sel):
            continue
        pos, rot = ok[:, 2] * 100.0, ok[:, 3]
        fig = (
            (lambda a: f"{a.mean():.1f} / {np.median(a):.1f} / {np.percentile(a, 95):.1f}")
            if len(ok)
            else (lambda a: "–")
        )
        print(f"| {lo:.0f}–{hi:.0f} m | {len(sel)} | {len(ok)} | {fig(pos)} | {fig(rot)} |")
    print("\n| stage (ms, one thread) | median | p95 |")
    print("|---|---|---|")
    for name, col in (("JPEG decode", 4), ("candidates", 5), ("detect", 6),
                      ("estimate (undistort, detect, associate, PnP, refine)", 7),
                      ("estimate, CPU", 8)):  # fmt: skip
        print(f"| {name} | {np.median(data[:, col]):.1f} | {np.percentile(data[:, col], 95):.1f} |")
    print("\nestimate() on every 4th frame: functions by cumulative time")
    pstats.Stats(profile).sort_stats("cumulative").print_stats(18)
