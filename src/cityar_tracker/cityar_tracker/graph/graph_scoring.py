"""Scores of one graph run: what the graph published (a recorded bag) against the truth the
simulator stored in the source bag (``/ground_truth/camera_pose``), in the `cityar eval` JSON shape
of docs/ARCHITECTURE.md (means, with medians and p95 beside them)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from cityar_ros import topics
from cityar_tracker.errors import TrackerError
from cityar_tracker.graph.pose_scoring import PoseTrack, pose_errors, reprojection_px, stats

TRUTH_TOPIC = topics.TRUTH_CAMERA_POSE
# Truth comes at camera rate; estimates between two frames further apart are not scored.
MAX_TRUTH_GAP_NS = 250_000_000
# Fused poses come at IMU rate (200 Hz): two within 50 ms around a camera frame stand for it.
MAX_FUSED_GAP_NS = 50_000_000


def _pose_of(msg) -> tuple[np.ndarray, np.ndarray]:
    pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
    q = pose.orientation
    r = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    return r, np.array([pose.position.x, pose.position.y, pose.position.z])


@contextmanager
def open_bag(bag: Path) -> Iterator:
    """A rosbags AnyReader, open for the ``with`` block; TrackerError naming the bag when it
    cannot be read."""
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader([bag])
        reader.open()
    except Exception as err:  # rosbags raises several types for missing or broken bags
        raise TrackerError(f"could not read bag {bag}: {err}") from None
    try:
        yield reader
    finally:
        reader.close()


def read_tracks(bag: Path, pose_topics: tuple[str, ...]) -> dict[str, PoseTrack]:
    """Pose-typed topics of a bag as tracks, keyed by topic (header stamps)."""
    found: dict[str, tuple[list, list, list]] = {t: ([], [], []) for t in pose_topics}
    with open_bag(bag) as reader:
        conns = [c for c in reader.connections if c.topic in found]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            r, p = _pose_of(msg)
            stamps, rs, ps = found[conn.topic]
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            rs.append(r)
            ps.append(p)
    return {t: PoseTrack.from_lists(*v) for t, v in found.items()}


def read_camera_info(bag: Path) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """K (3×3), distortion and (width, height) of the bag's first CameraInfo."""
    with open_bag(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topics.CAMERA_INFO]
        for conn, _, raw in reader.messages(connections=conns):
            info = reader.deserialize(raw, conn.msgtype)
            return np.array(info.k).reshape(3, 3), np.array(info.d), (info.width, info.height)
    raise TrackerError(f"{bag} has no /phone/camera/camera_info")


# (input topic, output topic): an output's header stamp is the stamp of the input it came from.
LATENCY_PAIRS = {
    "absolute_pose_ms": (topics.CAMERA_IMAGE_COMPRESSED, topics.ABSOLUTE_POSE),
    "orientation_ms": (topics.IMU_RAW, topics.ORIENTATION),
    "fused_pose_ms": (topics.IMU_RAW, topics.CAMERA_POSE),
}


def latencies(recorded_bag: Path) -> dict[str, dict[str, float]]:
    """End-to-end latencies (ms) through the graph: the recorder's receive time of an output minus
    its receive time of the input with the same header stamp (one clock, the recorder's)."""
    wanted = {t for pair in LATENCY_PAIRS.values() for t in pair}
    received: dict[str, dict[int, int]] = {t: {} for t in wanted}
    with open_bag(recorded_bag) as reader:
        conns = [c for c in reader.connections if c.topic in wanted]
        for conn, log_ns, raw in reader.messages(connections=conns):
            stamp = reader.deserialize(raw, conn.msgtype).header.stamp
            received[conn.topic].setdefault(stamp.sec * 1_000_000_000 + stamp.nanosec, log_ns)
    out = {}
    for name, (src, dst) in LATENCY_PAIRS.items():
        d = [
            (t_out - received[src][s]) / 1e6
            for s, t_out in received[dst].items()
            if s in received[src]
        ]
        out[name] = {"n": len(d), **stats(np.array(d))}
    return out


# A pose further than this from the truth is a wrong one (issue #21: no published absolute pose
# may be).
WRONG_POSITION_M = 0.3
WRONG_ROTATION_DEG = 2.0


def _summary(pos: np.ndarray, rot: np.ndarray) -> dict:
    p, r = stats(pos), stats(rot)
    return {
        "n": len(pos),
        "wrong": int(np.sum((pos > WRONG_POSITION_M) | (rot > WRONG_ROTATION_DEG))),
        "position_err_m": p["mean"],
        "position_err_m_median": p["median"],
        "position_err_m_p95": p["p95"],
        "rotation_err_deg": r["mean"],
        "rotation_err_deg_median": r["median"],
        "rotation_err_deg_p95": r["p95"],
    }


def json_ready(value):
    """The scores with every non-finite number (a statistic of nothing) as None, so that the
    JSON written is strict (NaN is not JSON; jq and browsers refuse it)."""
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def score_run(source_bag: Path, recorded_bag: Path, door_corners_map_m: np.ndarray) -> dict:
    """The eval JSON for one run; ``door_corners_map_m`` (N×3) are the model points whose overlay
    misalignment is scored in pixels."""
    truth = read_tracks(source_bag, (TRUTH_TOPIC,))[TRUTH_TOPIC]
    if len(truth) == 0:
        raise TrackerError(f"{source_bag} has no {TRUTH_TOPIC}: only simulated bags can be scored")
    out_tracks = read_tracks(
        recorded_bag, (topics.ABSOLUTE_POSE, topics.TRACKED_POSE, topics.CAMERA_POSE)
    )
    absolute = out_tracks[topics.ABSOLUTE_POSE]
    fused = out_tracks[topics.CAMERA_POSE]
    k, dist, size = read_camera_info(source_bag)
    abs_pos, abs_rot = pose_errors(truth, absolute, MAX_TRUTH_GAP_NS)
    # The fused pose is scored at the camera frames (where the overlay is drawn).
    ok, fused_at_frames = fused.at(truth.stamps_ns, MAX_FUSED_GAP_NS)
    truth_at_frames = PoseTrack(
        truth.stamps_ns[ok], truth.r_map_from_cam[ok], truth.p_map_cam_m[ok]
    )
    fus_pos, fus_rot = pose_errors(truth_at_frames, fused_at_frames, MAX_TRUTH_GAP_NS)
    tracked_pos, tracked_rot = pose_errors(truth, out_tracks[topics.TRACKED_POSE], MAX_TRUTH_GAP_NS)
    px = reprojection_px(truth, fused, door_corners_map_m, k, dist, size, MAX_FUSED_GAP_NS)
    px_stats = stats(px)
    result = {
        "absolute_pose": _summary(abs_pos, abs_rot),
        "fused": _summary(fus_pos, fus_rot),
        "tracked_pose": _summary(tracked_pos, tracked_rot),
        "overlay_px": px_stats["mean"],
        "overlay": {"n": len(px), "px_median": px_stats["median"], "px_p95": px_stats["p95"]},
        "frames": len(truth),
        "fused_coverage": float(ok.mean()) if len(ok) else 0.0,
    }
    result["latency"] = latencies(recorded_bag)
    first_fix = absolute.stamps_ns[0] if len(absolute) else None
    result["first_fix_s"] = (
        None if first_fix is None else float((first_fix - truth.stamps_ns[0]) / 1e9)
    )
    result["frames_from_first_fix"] = (
        0 if first_fix is None else int(np.sum(truth.stamps_ns >= first_fix))
    )
    return result
