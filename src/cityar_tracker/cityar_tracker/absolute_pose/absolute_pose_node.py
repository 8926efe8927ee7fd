"""Absolute pose node: camera image + CameraInfo + gravity + coarse position + city DB →
`/cityar/absolute_pose` (PoseWithCovarianceStamped, camera_optical in map), `/cityar/doors` and,
between door fixes, `/cityar/tracked_pose` (the same type: the pose tracked on the model's edges).

Runs on request (service `/cityar/estimate_absolute_pose`), on a rate (``rate`` Hz of data time,
0 = off: the newest frame the orientation has caught up with, once 1/rate has passed since the
frame last used) and whenever the fused pose's position σ on
`/cityar/camera_pose_with_covariance` grows past ``max_position_sigma`` (m; 0 = off), at most
every ``min_interval`` s. The algorithm is
``absolute_pose.AbsolutePoseEstimator``; this shell converts messages, parameters and the store's
doors into its inputs.

Parameters: ``db`` (city DB path, required), ``screen_orientation`` (portrait | landscape: the
fixed phone_imu → camera_optical rotation), ``fixed_frame`` (map), ``door_radius`` (m: candidate
doors around the coarse position), ``gravity_sigma`` and ``heading_sigma`` (rad),
``use_heading`` (the orientation's heading is absolute, 9D), ``position_sigma`` (m, used when
the coarse position carries no covariance), ``edge_refinement`` (bool), ``edge_radius`` (m:
model edges around the door used to refine), ``max_fixes`` (stop the automatic door fixes — rate
and uncertainty — after this many poses; 0 = never; requests are always served),
``max_turn_rate`` (rad/s: no automatic door fix on a frame taken while the phone turns faster;
0 = off), ``edge_tracking`` (bool: when an automatic run finds no door, or the fixes are spent,
track the room's model edges from the fused pose at the frame's stamp — ``model_edge_tracking``
— and publish that pose on `/cityar/tracked_pose`), ``tracking_max_turn_rate`` (rad/s: no
tracking on a frame smeared by a faster turn) and ``tracking_gravity_sigma`` (rad: the
orientation filter's gravity at the frame's stamp holds the tracked pose's tilt).
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from dataclasses import replace

import numpy as np

from cityar_ros import topics
from cityar_ros.camera_model import CameraModel, camera_from_info
from cityar_ros.errors import RosError
from cityar_ros.image_messages import image_from_compressed, image_from_raw
from cityar_ros.pose_covariance import position_sigma_m
from cityar_ros.rigid_transform import invert_rigid
from cityar_tracker.absolute_pose.absolute_pose import AbsolutePose
from cityar_tracker.absolute_pose.door_association import CandidateDoor
from cityar_tracker.errors import TrackerError

IMAGE_COMPRESSED = topics.CAMERA_IMAGE_COMPRESSED
IMAGE_RAW = topics.CAMERA_IMAGE
CAMERA_INFO = topics.CAMERA_INFO
IMU = topics.ORIENTATION
POSITION = topics.POSITION
FUSED = topics.CAMERA_POSE_WITH_COVARIANCE
POSE_OUT = topics.ABSOLUTE_POSE
TRACKED_OUT = topics.TRACKED_POSE
DOORS_OUT = topics.DOORS
SERVICE = topics.ESTIMATE_ABSOLUTE_POSE
# The fused pose (published at IMU rate) nearest to a frame's stamp must be this close to serve as
# the tracking prior (the orientation carries its rotation to the stamp; its position holds).
MAX_PRIOR_GAP_NS = 200_000_000
# Frames kept while the orientation catches up (3 s at 10 fps; raw 1280×720 frames: 80 MB at
# most); an orientation stream silent this long (wall time) is dead or absent, and frames no
# longer wait for it.
FRAME_QUEUE = 30
STREAM_SILENT_S = 1.0
# An orientation sample farther than this from a frame's stamp is no prior for it (the filter
# publishes at the IMU's rate, 100-200 Hz): a frame let through because the stream went silent
# gets none, and no automatic fix: a stale heading can make the door's far face win (the likely
# cause of one look-around fix 8 m off, seen once under load and not reproduced).
ORIENTATION_MAX_GAP_NS = 50_000_000


class DoorCandidates:
    """Model doors from the city store near a position, with the corners facing the camera and,
    with ``edge_radius_m``, the model edges around each face (None: no edges)."""

    def __init__(self, db: str, radius_m: float, edge_radius_m: float | None = None) -> None:
        from cityar_store.city_store import CityStore
        from cityar_store.errors import StoreError

        try:
            self.store = CityStore(db)
            # One physical door may be two model doors (a room's door referencing the
            # building's exterior door): keep one per place, the room's.
            self.doors = []
            for door in sorted(self.store.doors(), key=lambda d: d.room_id is None):
                centre = door.corners.corners_map_m.mean(axis=0)
                if all(
                    np.linalg.norm(centre - kept.corners.corners_map_m.mean(axis=0)) > 0.05
                    for kept in self.doors
                ):
                    self.doors.append(door)
            openings = self.store.doors(("Door", "Window"))
        except StoreError as err:
            raise TrackerError(f"city database {db}: {err}") from None
        self.radius_m = radius_m
        self.edge_radius_m = edge_radius_m
        self.openings = openings
        self._cache: dict[tuple[str, int], CandidateDoor] = {}
        self._space_boxes = {d.gml_id: self._space_box(d) for d in self.doors}
        self._rooms = {d.gml_id: d.room_id for d in self.doors if d.room_id}
        self._room_edge_cache: dict[str, np.ndarray] = {}

    def _space_box(self, door) -> np.ndarray | None:
        """The box (2×3, map) of the room the door belongs to, else of its building."""
        from cityar_store.errors import StoreError

        owner = door.room_id or door.building_id
        if not owner:
            return None
        try:
            info = self.store.object_info(owner).info
            box = np.array(
                [[info[f"min_{a}"] for a in "xyz"], [info[f"max_{a}"] for a in "xyz"]],
                dtype=np.float64,
            )
        except (StoreError, KeyError, TypeError):
            return None
        return box - self.store.origin_model_m

    def near(self, position_map_m: np.ndarray | None) -> list[CandidateDoor]:
        """Candidate doors with their corners as seen from the camera's side. Without a coarse
        position the side is unknown: both faces of every door are candidates (a door is seen
        from either side, mirrored) and the association decides."""
        out = []
        for door in self.doors:
            centre = door.corners.corners_map_m.mean(axis=0)
            normal = door.corners.normal_map
            if position_map_m is None:
                out += [self._face(door.gml_id, centre, normal, side) for side in (1, -1)]
                continue
            if float(np.linalg.norm(centre - position_map_m)) > self.radius_m:
                continue
            side = 1 if float((position_map_m - centre) @ normal) >= 0 else -1
            out.append(self._face(door.gml_id, centre, normal, side))
        return out

    def _face(
        self, gml_id: str, centre: np.ndarray, normal: np.ndarray, side: int
    ) -> CandidateDoor:
        key = (gml_id, side)
        if key not in self._cache:
            corners = self.store.opening_corners(gml_id, centre + side * normal)
            box = self._space_boxes.get(gml_id)
            into_space = True
            if box is not None:
                into_space = float((box.mean(axis=0) - centre) @ corners.normal_map) > 0.0
            door = CandidateDoor(
                gml_id,
                corners.corners_map_m,
                corners.normal_map,
                box,
                into_space,
                self.store.opening_reveal_m(gml_id, corners.normal_map),
            )
            if self.edge_radius_m is not None:
                door = replace(door, edges_map_m=self.edges_around(door, self.edge_radius_m))
            self._cache[key] = door
        return self._cache[key]

    def edges_around(self, door: CandidateDoor, radius_m: float) -> np.ndarray:
        """Model segments (S×2×3, map) near a door: its own outline and the outlines of the
        other openings (doors, windows) within ``radius_m`` in walls parallel to it, facing the
        same side."""
        centre = door.corners_map_m.mean(axis=0)
        outlines = [door.corners_map_m]
        for opening in self.openings:
            c = opening.corners.corners_map_m
            if opening.gml_id == door.door_id or np.allclose(c.mean(axis=0), centre, atol=0.05):
                continue
            if float(np.linalg.norm(c.mean(axis=0) - centre)) > radius_m:
                continue
            if float(opening.corners.normal_map @ door.normal_map) < 0.5:
                continue
            outlines.append(c)
        segments = np.concatenate([np.stack([o, np.roll(o, -1, axis=0)], axis=1) for o in outlines])
        room = self._rooms.get(door.door_id)
        if room is not None and door.camera_in_space:
            # Seen from inside its room, the room's wall/floor/ceiling lines pin the yaw that a
            # small, far door quadrilateral leaves loose.
            segments = np.concatenate([segments, self._room_edges(room)])
        return segments

    def room_at(self, position_map_m: np.ndarray) -> str | None:
        """The room (of a door's) whose bounding box holds the position, the smallest if several
        do; None outside every room."""
        best, best_volume = None, math.inf
        for door_id, room in self._rooms.items():
            box = self._space_boxes.get(door_id)
            if box is None or not np.all((box[0] <= position_map_m) & (position_map_m <= box[1])):
                continue
            volume = float(np.prod(box[1] - box[0]))
            if volume < best_volume:
                best, best_volume = room, volume
        return best

    def tracking_edges(self, position_map_m: np.ndarray) -> np.ndarray | None:
        """The model edges a camera at the position sees all around (S×2×3, map): the lines of
        the room it stands in; None outside the rooms (a facade's edges are not all in view)."""
        room = self.room_at(position_map_m)
        return None if room is None else self._room_edges(room)

    def _room_edges(self, room_id: str) -> np.ndarray:
        if room_id not in self._room_edge_cache:
            self._room_edge_cache[room_id] = self.store.room_edges(room_id)
        return self._room_edge_cache[room_id]


def _decode(kind: str, msg) -> np.ndarray:
    """A camera message (``kind`` "compressed" or "raw") as BGR, as the detector takes it."""
    return image_from_compressed(msg, "bgr") if kind == "compressed" else image_from_raw(msg, "bgr")


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from geometry_msgs.msg import Point32, PoseWithCovarianceStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu

    from cityar_msgs.msg import DoorDetection, DoorDetections
    from cityar_msgs.srv import EstimateAbsolutePose
    from cityar_ros.phone_frames import t_cam_from_imu
    from cityar_ros.ros_conversions import (
        pose_msg_to_rt,
        quat_msg_to_wxyz,
        rt_to_pose_msg,
        stamp_to_ns,
    )
    from cityar_ros.ros_env import apply_to_current_process, spin_until_shutdown
    from cityar_tracker.absolute_pose.absolute_pose import AbsolutePoseEstimator
    from cityar_tracker.absolute_pose.door_association import CoarsePose
    from cityar_tracker.absolute_pose.model_edge_tracking import (
        EdgeTrack,
        prior_from_fused,
        track_model_edges,
    )
    from cityar_tracker.orientation.orientation_buffer import OrientationBuffer

    apply_to_current_process()
    rclpy.init(args=sys.argv if argv is None else argv)
    node = rclpy.create_node("absolute_pose")
    log = node.get_logger()
    db = node.declare_parameter("db", "").value
    screen = node.declare_parameter("screen_orientation", "portrait").value
    fixed_frame = node.declare_parameter("fixed_frame", "map").value
    rate_hz = float(node.declare_parameter("rate", 0.0).value)
    max_sigma_m = float(node.declare_parameter("max_position_sigma", 0.0).value)
    min_interval_s = float(node.declare_parameter("min_interval", 1.0).value)
    door_radius_m = float(node.declare_parameter("door_radius", 30.0).value)
    gravity_sigma = float(node.declare_parameter("gravity_sigma", math.radians(2.0)).value)
    heading_sigma = float(node.declare_parameter("heading_sigma", math.radians(25.0)).value)
    use_heading = bool(node.declare_parameter("use_heading", False).value)
    position_sigma = float(node.declare_parameter("position_sigma", 3.0).value)
    use_edges = bool(node.declare_parameter("edge_refinement", True).value)
    edge_radius_m = float(node.declare_parameter("edge_radius", 6.0).value)
    max_fixes = int(node.declare_parameter("max_fixes", 0).value)
    max_turn_rate = float(node.declare_parameter("max_turn_rate", 0.3).value)
    use_tracking = bool(node.declare_parameter("edge_tracking", True).value)
    # Up to 1 rad/s the smeared edges still track (look-around, 4 s turns: 54 tracked poses
    # instead of 40 at 0.5, overlay p95 6.2 -> 5.8 px on the worse gyro); beyond, none match.
    tracking_turn_rate = float(node.declare_parameter("tracking_max_turn_rate", 1.0).value)
    # The filter's tilt (VQF in the simulations: 0.13° median, 0.3° p95 off), see prior_from_fused.
    tracking_gravity_sigma = float(
        node.declare_parameter("tracking_gravity_sigma", math.radians(0.5)).value
    )
    if not db:
        log.error("parameter db (the city database) is required: --ros-args -p db:=PATH")
        rclpy.try_shutdown()
        return 2
    try:
        candidates = DoorCandidates(db, door_radius_m, edge_radius_m if use_edges else None)
        r_imu_from_cam = t_cam_from_imu(screen)[:3, :3].T
    except (TrackerError, RosError) as err:
        log.error(str(err))
        rclpy.try_shutdown()
        return 2
    estimator = AbsolutePoseEstimator()
    state: dict = {"image": None, "stamp": None, "camera": None, "position": None, "sigma": None}
    orientations = OrientationBuffer(maxlen=400)
    # (stamp ns, message) of the fused pose, the tracking prior: converted only when used.
    fused_poses: deque[tuple[int, PoseWithCovarianceStamped]] = deque(maxlen=400)
    last_run = [0.0]

    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pose_pub = node.create_publisher(PoseWithCovarianceStamped, POSE_OUT, reliable)
    tracked_pub = node.create_publisher(PoseWithCovarianceStamped, TRACKED_OUT, reliable)
    doors_pub = node.create_publisher(DoorDetections, DOORS_OUT, reliable)

    def detection_messages(result: AbsolutePose) -> list:
        """One DoorDetection per detected door; the associated one carries its door id and the
        quadrilateral the pose used."""
        out = []
        for i, door in enumerate(result.detections):
            chosen = i == result.detection_index and result.door_corners_px is not None
            corners = result.door_corners_px if chosen else door.corners_px
            msg = DoorDetection()
            msg.corners_px = [Point32(x=float(u), y=float(v), z=0.0) for u, v in corners]
            msg.score = float(door.score)
            msg.door_id = result.door_id if chosen else ""
            out.append(msg)
        return out

    def r_map_from_cam_at(stamp_ns: int) -> np.ndarray | None:
        r_map_from_imu = orientations.nearest(stamp_ns, ORIENTATION_MAX_GAP_NS)
        return None if r_map_from_imu is None else r_map_from_imu.as_matrix() @ r_imu_from_cam

    def run_estimate(image, header, camera: CameraModel, door_id: str) -> AbsolutePose:
        stamp_ns = stamp_to_ns(header.stamp)
        r_map_from_cam = r_map_from_cam_at(stamp_ns)
        position = state["position"]
        coarse = CoarsePose(
            gravity_down_cam=None
            if r_map_from_cam is None
            else r_map_from_cam.T @ np.array([0.0, 0.0, -1.0]),
            gravity_sigma_rad=gravity_sigma,
            position_map_m=position,
            position_sigma_m=state["sigma"] or position_sigma,
            r_map_from_cam=r_map_from_cam if use_heading else None,
            heading_sigma_rad=heading_sigma,
        )
        doors = candidates.near(position)
        result = estimator.estimate(image, camera, doors, coarse, door_id or None)
        detections = DoorDetections()
        detections.header = header
        detections.detect_ms = float(result.detect_ms)
        detections.doors = detection_messages(result)
        doors_pub.publish(detections)
        if result.success:
            publish_pose(pose_pub, header, result.t_map_from_cam, result.covariance)
        last_run[0] = time.monotonic()
        return result

    def publish_pose(publisher, header, t_map_from_cam: np.ndarray, covariance: np.ndarray) -> None:
        pose = PoseWithCovarianceStamped()
        pose.header.stamp = header.stamp
        pose.header.frame_id = fixed_frame
        pose.pose.pose = rt_to_pose_msg(t_map_from_cam[:3, :3], t_map_from_cam[:3, 3])
        pose.pose.covariance = covariance.ravel().tolist()
        publisher.publish(pose)

    def run_track(image, header, camera: CameraModel) -> EdgeTrack | None:
        """Track the room's edges from the fused pose at the frame's stamp; None when there is
        no prior near that stamp or no room around it."""
        stamp_ns = stamp_to_ns(header.stamp)
        near = min(fused_poses, key=lambda f: abs(f[0] - stamp_ns), default=None)
        if near is None or abs(near[0] - stamp_ns) > MAX_PRIOR_GAP_NS:
            return None
        fused_ns, fused = near
        t_map_from_cam = np.eye(4)
        t_map_from_cam[:3, :3], t_map_from_cam[:3, 3] = pose_msg_to_rt(fused.pose.pose)
        cov = np.array(fused.pose.covariance, dtype=np.float64).reshape(6, 6)
        segments = candidates.tracking_edges(t_map_from_cam[:3, 3])
        if segments is None or not len(segments):
            return None
        at_fused = orientations.nearest(fused_ns, ORIENTATION_MAX_GAP_NS)
        at_frame = orientations.nearest(stamp_ns, ORIENTATION_MAX_GAP_NS)
        r_turn_cam = (
            None
            if at_fused is None or at_frame is None
            else r_imu_from_cam.T @ (at_fused.inv() * at_frame).as_matrix() @ r_imu_from_cam
        )
        prior = prior_from_fused(t_map_from_cam, cov, r_turn_cam, r_map_from_cam_at(stamp_ns))
        undistorted, pinhole = estimator.undistort(image, camera)
        # Colour: a wall and a floor of one grey level still differ in hue.
        track = track_model_edges(
            undistorted.astype(np.float32),
            pinhole.k,
            None,
            prior.t_cam_from_map,
            segments,
            prior.rotation_sigma_rad,
            prior.position_sigma_m,
            prior.gravity_down_cam,
            tracking_gravity_sigma,
        )
        if track.success:
            publish_pose(tracked_pub, header, invert_rigid(track.t_cam_from_map), track.covariance)
        return track

    def on_image(kind: str, msg) -> None:
        state["image"] = (kind, msg)
        if rate_hz > 0 or max_sigma_m > 0:
            frames.append((kind, msg))
            process_ready("rate")

    def on_compressed(msg: CompressedImage) -> None:
        on_image("compressed", msg)

    def on_raw(msg: Image) -> None:
        on_image("raw", msg)

    def on_info(msg: CameraInfo) -> None:
        try:
            state["camera"] = camera_from_info(msg)
        except RosError as err:
            log.warning(str(err), throttle_duration_sec=10.0)

    def on_imu(msg: Imu) -> None:
        q = quat_msg_to_wxyz(msg.orientation)
        if np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 1e-3:
            orientations.add(stamp_to_ns(msg.header.stamp), q)
            last_imu_wall[0] = time.monotonic()
            if frames:
                process_ready("rate")

    def on_position(msg: PoseWithCovarianceStamped) -> None:
        p = msg.pose.pose.position
        state["position"] = np.array([p.x, p.y, p.z])
        sigma_m = position_sigma_m(msg.pose.covariance)
        state["sigma"] = sigma_m if sigma_m > 0 else None

    def latest() -> tuple | None:
        if state["image"] is None or state["camera"] is None:
            return None
        kind, msg = state["image"]
        image = _decode(kind, msg)
        return image, msg.header

    def on_request(request, response):
        t0 = time.perf_counter()
        try:
            if request.use_latest_image:
                got = latest()
                if got is None:
                    raise TrackerError("no camera image and camera_info received yet")
                image, header = got
                camera = state["camera"]
            else:
                if request.compressed_image.data:
                    image = image_from_compressed(request.compressed_image, "bgr")
                    header = request.compressed_image.header
                elif request.image.data:
                    image = image_from_raw(request.image, "bgr")
                    header = request.image.header
                else:
                    raise TrackerError("the request carries no image (set use_latest_image)")
                camera = (
                    camera_from_info(request.camera_info)
                    if request.camera_info.k[0] > 0
                    else state["camera"]
                )
                if camera is None:
                    raise TrackerError("no camera_info in the request nor received")
            result = run_estimate(image, header, camera, request.door_id)
        except (TrackerError, RosError) as err:
            response.success = False
            response.message = str(err)
            response.latency_ms = (time.perf_counter() - t0) * 1000.0
            return response
        response.success = result.success
        response.message = result.message
        response.door_id = result.door_id
        response.reprojection_error_px = float(result.reprojection_error_px)
        response.n_points = int(result.n_points)
        if result.success:
            response.pose.header.stamp = header.stamp
            response.pose.header.frame_id = fixed_frame
            response.pose.pose.pose = rt_to_pose_msg(
                result.t_map_from_cam[:3, :3], result.t_map_from_cam[:3, 3]
            )
            response.pose.pose.covariance = result.covariance.ravel().tolist()
        response.detections.header = header
        response.detections.detect_ms = float(result.detect_ms)
        response.detections.doors = detection_messages(result)
        response.latency_ms = (time.perf_counter() - t0) * 1000.0
        return response

    fixes = [0]
    # Frames wait here for the orientation to reach their stamp: under load that stream lags
    # the camera (measured 0.2–4 s with the CPU shared by benchmarks), and a frame used before it
    # gets a stale gravity, no turn rate and a tracking prior turned the wrong way.
    frames: deque = deque(maxlen=FRAME_QUEUE)
    last_frame_ns = [-(1 << 62)]
    last_imu_wall = [-math.inf]

    def inputs_reached_ns() -> int:
        """The newest stamp the orientation has reached; a stream silent for
        ``STREAM_SILENT_S`` (or never heard) is not waited for."""
        if time.monotonic() - last_imu_wall[0] < STREAM_SILENT_S and len(orientations):
            return orientations.newest_stamp_ns()
        return 1 << 62

    def process_ready(reason: str, ignore_rate: bool = False) -> None:
        """Run on the newest frame the inputs have caught up with, at most ``rate`` per second
        of data time (any time with ``ignore_rate``); older ready frames are dropped."""
        reached = inputs_reached_ns()
        newest = None
        while frames and stamp_to_ns(frames[0][1].header.stamp) <= reached:
            newest = frames.popleft()
        if newest is None:
            return
        stamp_ns = stamp_to_ns(newest[1].header.stamp)
        if not ignore_rate and rate_hz > 0 and stamp_ns - last_frame_ns[0] < 1e9 / rate_hz:
            return
        run_on_frame(newest, stamp_ns, reason)

    def run_on_frame(frame, stamp_ns: int, reason: str) -> None:
        # A frame taken while the phone turns fast is smeared (90°/s × 10 ms ≈ 8 px here) and
        # its stamp's error becomes a rotation error: wait for a steadier one.
        rate = orientations.turn_rate_rad_per_s(stamp_ns)
        if len(orientations) and orientations.nearest(stamp_ns, ORIENTATION_MAX_GAP_NS) is None:
            log.info(
                f"{reason}: no orientation within {ORIENTATION_MAX_GAP_NS / 1e6:.0f} ms of the "
                "frame's stamp; frame skipped",
                throttle_duration_sec=5.0,
            )
            return
        want_fix = not (max_fixes and fixes[0] >= max_fixes)
        want_fix = want_fix and not (max_turn_rate > 0 and rate > max_turn_rate)
        want_track = use_tracking and rate <= tracking_turn_rate
        if not (want_fix or want_track) or state["camera"] is None:
            return
        last_frame_ns[0] = stamp_ns
        kind, msg = frame
        try:
            image = _decode(kind, msg)
            if want_fix:
                result = run_estimate(image, msg.header, state["camera"], "")
                fixes[0] += int(result.success)
                if result.success:
                    return
                log.info(f"{reason}: {result.message}", throttle_duration_sec=5.0)
            if want_track:
                track = run_track(image, msg.header, state["camera"])
                if track is not None and not track.success:
                    log.info(f"tracking: {track.message}", throttle_duration_sec=5.0)
        except (TrackerError, RosError) as err:
            log.warning(f"{reason}: {err}", throttle_duration_sec=5.0)

    def on_fused(msg: PoseWithCovarianceStamped) -> None:
        fused_poses.append((stamp_to_ns(msg.header.stamp), msg))
        if max_sigma_m <= 0:
            return
        sigma = position_sigma_m(msg.pose.covariance)
        if sigma > max_sigma_m and time.monotonic() - last_run[0] >= min_interval_s:
            process_ready(f"fused position sigma {sigma:.2f} m", ignore_rate=True)

    node.create_subscription(
        CompressedImage, IMAGE_COMPRESSED, on_compressed, qos_profile_sensor_data
    )
    node.create_subscription(Image, IMAGE_RAW, on_raw, qos_profile_sensor_data)
    node.create_subscription(CameraInfo, CAMERA_INFO, on_info, qos_profile_sensor_data)
    node.create_subscription(Imu, IMU, on_imu, qos_profile_sensor_data)
    node.create_subscription(PoseWithCovarianceStamped, POSITION, on_position, reliable)
    if max_sigma_m > 0 or use_tracking:
        node.create_subscription(PoseWithCovarianceStamped, FUSED, on_fused, reliable)
    node.create_service(EstimateAbsolutePose, SERVICE, on_request)
    log.info(f"absolute pose from {len(candidates.doors)} model doors in {db}")
    spin_until_shutdown(node)
    return 0


if __name__ == "__main__":
    sys.exit(main())
