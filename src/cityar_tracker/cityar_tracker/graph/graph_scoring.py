"""Scores of one graph run, in the `cityar eval` JSON shape of docs/ARCHITECTURE.md.

Two halves: ``read_run`` reads the source bag (its topics as ``topic_remap`` publishes them), the
recorded bag of the graph's outputs and the render node's .rrd into plain data (``RunData``);
``score`` turns that into the scores without touching a file. What needs no truth is always
measured — the absolute-pose fixes (count, rate, the corners' reprojection residual, their σ), the
tracked poses, the share of camera frames with a fused pose and augmented, latencies, what the
recording shows was lost on the way. Errors against the truth (the simulator's
``/ground_truth/camera_pose``: means, with medians and p95 beside them) only when the bag has it;
otherwise ``not_scored`` says so and the error statistics are null."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from cityar_ros import topics
from cityar_ros.input_validation import dropped_by_reason
from cityar_ros.pose_covariance import position_sigma_m, rotation_sigma_rad
from cityar_ros.rigid_transform import invert_rigid
from cityar_tracker.absolute_pose.door_association import CASING_WIDTHS_M, MIN_JAMB_PX
from cityar_tracker.absolute_pose.recessed_opening import OpeningObservation
from cityar_tracker.errors import TrackerError
from cityar_tracker.graph.pose_scoring import PoseTrack, pose_errors, reprojection_px, stats
from cityar_tracker.graph.topic_remap import TopicRemap

TRUTH_TOPIC = topics.TRUTH_CAMERA_POSE
NO_TRUTH = "no ground truth in the bag: errors not scored"
# Truth comes at camera rate; estimates between two frames further apart are not scored.
MAX_TRUTH_GAP_NS = 250_000_000
# Fused poses come at IMU rate (200 Hz): two within 50 ms around a camera frame stand for it.
MAX_FUSED_GAP_NS = 50_000_000
# The sensor inputs whose arrival the recorder also takes (latencies, losses on the way).
RECORDED_INPUTS = (topics.IMU_RAW, topics.CAMERA_IMAGE_COMPRESSED)


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _pose_of(msg) -> tuple[np.ndarray, np.ndarray]:
    pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
    q = pose.orientation
    r = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    return r, np.array([pose.position.x, pose.position.y, pose.position.z])


@contextmanager
def open_bag(bag: Path) -> Iterator:
    """A rosbags AnyReader (rosbag2 MCAP or sqlite3), open for the ``with`` block; TrackerError
    naming the bag when it cannot be read."""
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
            stamps.append(_stamp_ns(msg))
            rs.append(r)
            ps.append(p)
    return {t: PoseTrack.from_lists(*v) for t, v in found.items()}


def read_camera_info(
    bag: Path, topic: str = topics.CAMERA_INFO
) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """K (3×3), distortion and (width, height) of the bag's first CameraInfo on ``topic``."""
    with open_bag(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _, raw in reader.messages(connections=conns):
            info = reader.deserialize(raw, conn.msgtype)
            return np.array(info.k).reshape(3, 3), np.array(info.d), (info.width, info.height)
    raise TrackerError(f"{bag} has no {topic}")


# ---- plain data of one run ------------------------------------------------------------------


@dataclass(frozen=True)
class Calibration:
    """The camera of a bag's first CameraInfo: K (3×3), distortion, (width, height) px."""

    k: np.ndarray
    dist: np.ndarray
    size: tuple[int, int]


@dataclass(frozen=True)
class PoseEstimates:
    """Published poses with covariance, in stamp order: the track and per pose the σ of its
    position (m, RMS of the three axes) and rotation (deg, likewise)."""

    track: PoseTrack
    sigma_position_m: np.ndarray
    sigma_rotation_deg: np.ndarray

    @staticmethod
    def from_lists(
        stamps_ns: list[int],
        rs: list[np.ndarray],
        ps: list[np.ndarray],
        covariances: list[np.ndarray],
    ) -> PoseEstimates:
        order = np.argsort(np.asarray(stamps_ns, dtype=np.int64), kind="stable")
        covs = [covariances[i] for i in order]
        return PoseEstimates(
            PoseTrack.from_lists(stamps_ns, rs, ps),
            np.array([position_sigma_m(c) for c in covs], dtype=np.float64),
            np.degrees(np.array([rotation_sigma_rad(c) for c in covs], dtype=np.float64)),
        )

    @staticmethod
    def empty() -> PoseEstimates:
        return PoseEstimates.from_lists([], [], [], [])

    def __len__(self) -> int:
        return len(self.track)


@dataclass(frozen=True)
class ChosenDoor:
    """The detection a door fix used (from `/cityar/doors`): the model door's gml:id and the
    quadrilateral, 4×2 px of the input (distorted) image, TL TR BR BL."""

    door_id: str
    corners_px: np.ndarray


@dataclass(frozen=True)
class DoorFace:
    """A model door's face as seen from a camera: corners (4×3, map m, TL TR BR BL from the side
    ``normal_map`` points to) and how deep it sits in its wall on that side (m)."""

    corners_map_m: np.ndarray
    normal_map: np.ndarray
    reveal_m: float = 0.0


# The model door's face seen from a camera position (map, m); None for a door the model lacks.
DoorFaces = Callable[[str, np.ndarray], DoorFace | None]


@dataclass(frozen=True)
class AugmentedLog:
    """What the render node logged: augmented frames and their latencies (ms, receipt of the
    camera frame → augmented frame logged)."""

    frames: int
    latency_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class RunData:
    """Everything one run is scored on.

    ``frames_ns``: header stamps of the source bag's camera frames (its compressed images, else
    its raw ones); ``truth`` None when the bag has no ``/ground_truth/camera_pose``;
    ``door_runs_ns``: stamps of every `/cityar/doors` message (one per door-fix attempt);
    ``chosen``: by stamp, the detection each successful fix used; ``received``: per recorded
    topic, header stamp → the recorder's receive time (ns; the first of equal stamps);
    ``inputs_in_bag``: messages per graph input in the source bag (by published name);
    ``augmented`` None when no .rrd was written; ``dropped``: per node, the inputs its
    validation layer dropped by reason (its last status on ``/diagnostics``: the counts are
    totals), ``time_jumps_back`` likewise."""

    frames_ns: np.ndarray
    camera: Calibration | None
    truth: PoseTrack | None
    absolute: PoseEstimates
    tracked: PoseEstimates
    fused: PoseTrack
    door_runs_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    chosen: dict[int, ChosenDoor] = field(default_factory=dict)
    received: dict[str, dict[int, int]] = field(default_factory=dict)
    inputs_in_bag: dict[str, int] = field(default_factory=dict)
    augmented: AugmentedLog | None = None
    dropped: dict[str, dict[str, int]] = field(default_factory=dict)
    time_jumps_back: dict[str, int] = field(default_factory=dict)


# ---- the scores -----------------------------------------------------------------------------

# (input topic, output topic): an output's header stamp is the stamp of the input it came from.
LATENCY_PAIRS = {
    "absolute_pose_ms": (topics.CAMERA_IMAGE_COMPRESSED, topics.ABSOLUTE_POSE),
    "orientation_ms": (topics.IMU_RAW, topics.ORIENTATION),
    "fused_pose_ms": (topics.IMU_RAW, topics.CAMERA_POSE),
}


def latencies_of(received: dict[str, dict[int, int]]) -> dict[str, dict[str, float]]:
    """End-to-end latencies (ms) through the graph: the recorder's receive time of an output
    minus its receive time of the input with the same header stamp (one clock, the recorder's)."""
    out = {}
    for name, (src, dst) in LATENCY_PAIRS.items():
        inputs, outputs = received.get(src, {}), received.get(dst, {})
        d = [(t_out - inputs[s]) / 1e6 for s, t_out in outputs.items() if s in inputs]
        out[name] = {"n": len(d), **stats(np.array(d))}
    return out


def latencies(recorded_bag: Path) -> dict[str, dict[str, float]]:
    """``latencies_of`` a recorded bag."""
    wanted = {t for pair in LATENCY_PAIRS.values() for t in pair}
    received: dict[str, dict[int, int]] = {t: {} for t in wanted}
    with open_bag(recorded_bag) as reader:
        conns = [c for c in reader.connections if c.topic in wanted]
        for conn, log_ns, raw in reader.messages(connections=conns):
            stamp = _stamp_ns(reader.deserialize(raw, conn.msgtype))
            received[conn.topic].setdefault(stamp, log_ns)
    return latencies_of(received)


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


def _unscored() -> dict:
    """The error summary's shape with nothing scored (no truth): n 0, the rest null."""
    return {**_summary(np.zeros(0), np.zeros(0)), "wrong": None}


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


def corner_residual_px(
    face: DoorFace,
    corners_px: np.ndarray,
    t_map_from_cam: np.ndarray,
    k: np.ndarray,
    dist: np.ndarray | None,
) -> float:
    """RMS (px) of a fix's corners against the model door's outline projected with the fix's
    pose, as the absolute pose measures it (``OpeningObservation.rms_px`` on the undistorted
    image; a corner hidden by the wall held by its two sides): the best of the quadrilateral's
    readings the association tries — on a recessed door the sides whose jamb shows read as the
    wall hole's edge or not, on a flush door the outline grown by a casing or not."""
    pts = np.asarray(corners_px, np.float64).reshape(-1, 1, 2)
    undistorted = (
        cv2.undistortPoints(pts, k, np.asarray(dist, np.float64), P=k).reshape(-1, 2)
        if dist is not None and np.any(np.asarray(dist) != 0)
        else pts.reshape(-1, 2)
    )
    t_cam_from_map = invert_rigid(t_map_from_cam)
    plain = OpeningObservation(face.corners_map_m, face.normal_map, face.reveal_m, undistorted)
    if face.reveal_m > 0.0:
        jambs = np.flatnonzero(plain.jambs_in_view_px(t_cam_from_map, k, None) >= MIN_JAMB_PX)
        readings = plain.readings(jambs)
    else:
        readings = [plain] + [replace(plain, casing_m=w) for w in CASING_WIDTHS_M]
    return min(reading.rms_px(t_cam_from_map, k, None) for reading in readings)


def _sigma_summary(estimates: PoseEstimates) -> dict:
    sp, sr = stats(estimates.sigma_position_m), stats(estimates.sigma_rotation_deg)
    return {
        "sigma_position_m": sp["median"],
        "sigma_position_m_p95": sp["p95"],
        "sigma_rotation_deg": sr["median"],
        "sigma_rotation_deg_p95": sr["p95"],
    }


def _fix_residuals(run: RunData, door_faces: DoorFaces | None) -> np.ndarray:
    if run.camera is None or door_faces is None:
        return np.zeros(0)
    out = []
    track = run.absolute.track
    for stamp, r, p in zip(track.stamps_ns, track.r_map_from_cam, track.p_map_cam_m, strict=True):
        chosen = run.chosen.get(int(stamp))
        if chosen is None:
            continue
        face = door_faces(chosen.door_id, p)
        if face is None:
            continue
        t_map_from_cam = np.eye(4)
        t_map_from_cam[:3, :3], t_map_from_cam[:3, 3] = r, p
        out.append(
            corner_residual_px(
                face, chosen.corners_px, t_map_from_cam, run.camera.k, run.camera.dist
            )
        )
    return np.array(out)


def _per_s(n: int, seconds: float | None) -> float:
    return n / seconds if seconds else float("nan")


def score(
    run: RunData,
    door_corners_map_m: np.ndarray | None = None,
    door_faces: DoorFaces | None = None,
) -> dict:
    """The eval JSON of one run. ``door_corners_map_m`` (N×3) are the model points whose overlay
    misalignment is scored in pixels (with truth); ``door_faces`` gives the model door a fix
    used, for the fixes' corner residuals (None: not measured)."""
    frames = np.sort(np.asarray(run.frames_ns, dtype=np.int64))
    camera_s = float((frames[-1] - frames[0]) / 1e9) if len(frames) > 1 else None
    absolute, tracked, fused = run.absolute.track, run.tracked.track, run.fused
    ok_frames, _ = fused.at(frames, MAX_FUSED_GAP_NS)
    result: dict = {"ground_truth": run.truth is not None and len(run.truth) > 0}
    result["not_scored"] = None if result["ground_truth"] else NO_TRUTH

    residuals = _fix_residuals(run, door_faces)
    res = stats(residuals)
    result["fixes"] = {
        "n": len(absolute),
        "tried": len(run.door_runs_ns),
        "per_s": _per_s(len(absolute), camera_s),
        "residual_n": len(residuals),
        "residual_px": res["mean"],
        "residual_px_median": res["median"],
        "residual_px_p95": res["p95"],
        **_sigma_summary(run.absolute),
    }
    result["tracking"] = {
        "n": len(tracked),
        "per_s": _per_s(len(tracked), camera_s),
        # The tracking's edge RMS is not on any topic the graph publishes.
        "edge_residual_px": None,
        **_sigma_summary(run.tracked),
    }
    if run.augmented is None:
        result["augmented"] = None
    else:
        lat = run.augmented.latency_ms
        result["augmented"] = {
            "n": run.augmented.frames,
            "share": run.augmented.frames / len(frames) if len(frames) else 0.0,
            "latency_ms": {"n": len(lat), **stats(lat)},
        }
    result["inputs"] = {
        topic: {
            "in_bag": n,
            "recorded": len(run.received[topic]) if topic in run.received else None,
        }
        for topic, n in sorted(run.inputs_in_bag.items())
    }
    imu = run.received.get(topics.IMU_RAW, {})
    oriented = run.received.get(topics.ORIENTATION, {})
    result["orientation_coverage"] = (
        sum(1 for s in imu if s in oriented) / len(imu) if imu else float("nan")
    )

    if result["ground_truth"]:
        assert run.truth is not None
        truth = run.truth
        abs_pos, abs_rot = pose_errors(truth, absolute, MAX_TRUTH_GAP_NS)
        # The fused pose is scored at the truth's frames (where the overlay is drawn).
        ok, fused_at_frames = fused.at(truth.stamps_ns, MAX_FUSED_GAP_NS)
        truth_at_frames = PoseTrack(
            truth.stamps_ns[ok], truth.r_map_from_cam[ok], truth.p_map_cam_m[ok]
        )
        fus_pos, fus_rot = pose_errors(truth_at_frames, fused_at_frames, MAX_TRUTH_GAP_NS)
        tracked_pos, tracked_rot = pose_errors(truth, tracked, MAX_TRUTH_GAP_NS)
        result["absolute_pose"] = _summary(abs_pos, abs_rot)
        result["fused"] = _summary(fus_pos, fus_rot)
        result["tracked_pose"] = _summary(tracked_pos, tracked_rot)
        if run.camera is not None and door_corners_map_m is not None and len(door_corners_map_m):
            px = reprojection_px(
                truth,
                fused,
                door_corners_map_m,
                run.camera.k,
                run.camera.dist,
                run.camera.size,
                MAX_FUSED_GAP_NS,
            )
        else:
            px = np.zeros(0)
    else:
        result["absolute_pose"] = _unscored()
        result["fused"] = _unscored()
        result["tracked_pose"] = _unscored()
        px = np.zeros(0)
    px_stats = stats(px)
    result["overlay_px"] = px_stats["mean"]
    result["overlay"] = {"n": len(px), "px_median": px_stats["median"], "px_p95": px_stats["p95"]}
    result["frames"] = len(frames)
    result["camera_s"] = camera_s
    result["fused_coverage"] = float(ok_frames.mean()) if len(ok_frames) else 0.0
    result["latency"] = latencies_of(run.received)
    first_fix = int(absolute.stamps_ns[0]) if len(absolute) else None
    result["dropped"] = {
        node: dict(sorted(reasons.items())) for node, reasons in sorted(run.dropped.items())
    }
    result["time_jumps_back"] = dict(sorted(run.time_jumps_back.items()))
    result["first_fix_s"] = (
        None if first_fix is None or not len(frames) else float((first_fix - frames[0]) / 1e9)
    )
    result["frames_from_first_fix"] = 0 if first_fix is None else int(np.sum(frames >= first_fix))
    return result


# ---- reading a run --------------------------------------------------------------------------


def _read_source(bag: Path, remap: TopicRemap, inputs: tuple[str, ...]):
    """Camera frame stamps, calibration, truth and message counts per input (published names)
    of the source bag."""
    with open_bag(bag) as reader:
        present = sorted({c.topic for c in reader.connections})
        counts: dict[str, int] = {}
        for c in reader.connections:
            name = remap.published(c.topic)
            if name in inputs:
                counts[name] = counts.get(name, 0) + c.msgcount
        image_topic = next(
            (
                t
                for t in (topics.CAMERA_IMAGE_COMPRESSED, topics.CAMERA_IMAGE)
                if counts.get(t, 0) > 0
            ),
            None,
        )
        wanted = {
            remap.recorded(t, present): t
            for t in (image_topic, topics.CAMERA_INFO, TRUTH_TOPIC)
            if t is not None and remap.recorded(t, present) is not None
        }
        frames: list[int] = []
        camera = None
        truth: tuple[list, list, list] = ([], [], [])
        conns = [c for c in reader.connections if c.topic in wanted]
        for conn, _, raw in reader.messages(connections=conns):
            name = wanted[conn.topic]
            if name == topics.CAMERA_INFO and camera is not None:
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            if name == image_topic:
                frames.append(_stamp_ns(msg))
            elif name == topics.CAMERA_INFO:
                camera = Calibration(
                    np.array(msg.k, np.float64).reshape(3, 3),
                    np.array(msg.d, np.float64),
                    (int(msg.width), int(msg.height)),
                )
            else:
                r, p = _pose_of(msg)
                truth[0].append(_stamp_ns(msg))
                truth[1].append(r)
                truth[2].append(p)
    track = PoseTrack.from_lists(*truth) if truth[0] else None
    return np.array(frames, np.int64), camera, track, counts


def read_diagnostics(recorded_bag: Path) -> tuple[dict[str, dict[str, int]], dict[str, int]]:
    """Per node (the DiagnosticStatus name) its last status's dropped inputs by reason and its
    time jumps back, from the ``/diagnostics`` a recording holds (none: empty)."""
    dropped: dict[str, dict[str, int]] = {}
    jumps: dict[str, int] = {}
    with open_bag(recorded_bag) as reader:
        conns = [c for c in reader.connections if c.topic == topics.DIAGNOSTICS]
        # No connections to read would read every message (rosbags reads all then).
        for conn, _, raw in reader.messages(connections=conns) if conns else ():
            for status in reader.deserialize(raw, conn.msgtype).status:
                values = [(kv.key, kv.value) for kv in status.values]
                dropped[status.name] = dropped_by_reason(values)
                jumps[status.name] = int(dict(values).get("time_jumps_back", 0))
    return dropped, jumps


def _read_recorded(recorded_bag: Path):
    """Poses, door runs and receive times of the graph's recorded outputs."""
    poses = {t: ([], [], [], []) for t in (topics.ABSOLUTE_POSE, topics.TRACKED_POSE)}
    fused: tuple[list, list, list] = ([], [], [])
    door_runs: list[int] = []
    chosen: dict[int, ChosenDoor] = {}
    timed = {*RECORDED_INPUTS, topics.ORIENTATION, topics.ABSOLUTE_POSE, topics.CAMERA_POSE}
    received: dict[str, dict[int, int]] = {t: {} for t in timed}
    wanted = timed | set(poses) | {topics.DOORS}
    with open_bag(recorded_bag) as reader:
        conns = [c for c in reader.connections if c.topic in wanted]
        for conn, log_ns, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = _stamp_ns(msg)
            if conn.topic in received:
                received[conn.topic].setdefault(stamp, log_ns)
            if conn.topic in poses:
                r, p = _pose_of(msg)
                for values, v in zip(
                    poses[conn.topic],
                    (stamp, r, p, np.asarray(msg.pose.covariance, np.float64)),
                    strict=True,
                ):
                    values.append(v)
            elif conn.topic == topics.CAMERA_POSE:
                r, p = _pose_of(msg)
                fused[0].append(stamp)
                fused[1].append(r)
                fused[2].append(p)
            elif conn.topic == topics.DOORS:
                door_runs.append(stamp)
                for door in msg.doors:
                    if door.door_id:
                        corners = np.array([[c.x, c.y] for c in door.corners_px], np.float64)
                        chosen[stamp] = ChosenDoor(door.door_id, corners)
    absolute = PoseEstimates.from_lists(*poses[topics.ABSOLUTE_POSE])
    tracked = PoseEstimates.from_lists(*poses[topics.TRACKED_POSE])
    return (
        absolute,
        tracked,
        PoseTrack.from_lists(*fused),
        np.array(door_runs, np.int64),
        chosen,
        received,
    )


def read_augmented(rrd_path: Path) -> AugmentedLog:
    """The augmented frames and their latencies the render node logged to ``rrd_path``."""
    from cityar_render.errors import RenderError
    from cityar_render.rerun_logger import ENTITY_AUGMENTED, rrd_row_counts, rrd_scalars

    try:
        frames = rrd_row_counts(rrd_path).get("/" + ENTITY_AUGMENTED, 0)
        _, latency_ms = rrd_scalars(rrd_path, "/latency/augment_ms")
    except RenderError as err:
        raise TrackerError(str(err)) from None
    return AugmentedLog(frames, latency_ms)


def read_run(
    source_bag: Path,
    recorded_bag: Path,
    remap: TopicRemap | None = None,
    rrd_path: Path | None = None,
    inputs: tuple[str, ...] = topics.SENSOR_INPUTS,
) -> RunData:
    """The plain data of one run: the source bag read as ``remap`` publishes it (``inputs``: the
    graph's input topics to count), the recorded outputs and, when given, the .rrd."""
    remap = remap or TopicRemap()
    frames, camera, truth, counts = _read_source(source_bag, remap, inputs)
    absolute, tracked, fused, door_runs, chosen, received = _read_recorded(recorded_bag)
    augmented = read_augmented(rrd_path) if rrd_path is not None and rrd_path.exists() else None
    dropped, jumps = read_diagnostics(recorded_bag)
    return RunData(
        frames_ns=frames,
        camera=camera,
        truth=truth,
        absolute=absolute,
        tracked=tracked,
        fused=fused,
        door_runs_ns=door_runs,
        chosen=chosen,
        received=received,
        inputs_in_bag=counts,
        augmented=augmented,
        dropped=dropped,
        time_jumps_back=jumps,
    )


def store_door_faces(store) -> DoorFaces:
    """``DoorFaces`` from an open ``CityStore``: a door's face turned to the camera, with its
    reveal; None for an id the store does not know."""
    from cityar_store.errors import StoreError

    def face(door_id: str, camera_map_m: np.ndarray) -> DoorFace | None:
        try:
            corners = store.opening_corners(door_id, camera_map_m)
            reveal = store.opening_reveal_m(door_id, corners.normal_map)
        except StoreError:
            return None
        return DoorFace(corners.corners_map_m, corners.normal_map, float(reveal))

    return face


def score_run(
    source_bag: Path,
    recorded_bag: Path,
    db: Path,
    remap: TopicRemap | None = None,
    rrd_path: Path | None = None,
    inputs: tuple[str, ...] = topics.SENSOR_INPUTS,
) -> dict:
    """``score`` of ``read_run``, with the model's doors from the city database ``db`` (the
    overlay's points, the fixes' faces)."""
    from cityar_store.city_store import CityStore
    from cityar_store.errors import StoreError

    run = read_run(source_bag, recorded_bag, remap, rrd_path, inputs)
    try:
        with CityStore(db) as store:
            doors = store.doors()
            points = (
                np.vstack([d.corners.corners_map_m for d in doors]) if doors else np.zeros((0, 3))
            )
            return score(run, points, store_door_faces(store))
    except StoreError as err:
        raise TrackerError(f"city database {db}: {err}") from None
