"""Absolute pose node: camera image + CameraInfo + gravity + coarse position + city DB →
`/cityar/absolute_pose` (PoseWithCovarianceStamped, camera_optical in map), `/cityar/doors` and,
between door fixes, `/cityar/tracked_pose` (the same type: the pose tracked on the model's edges).

Runs on request (service `/cityar/estimate_absolute_pose`), on a rate (``rate`` Hz of data time,
0 = off: the newest frame the orientation has caught up with, once 1/rate has passed since the
frame last used) and whenever the fused pose's position σ on
`/cityar/camera_pose_with_covariance` grows past ``max_position_sigma`` (m; 0 = off), at most
every ``min_interval`` s. When to run is ``frame_scheduler.FrameScheduler``'s policy, what a run
computes ``pose_session.AbsolutePoseSession``'s (``absolute_pose.AbsolutePoseEstimator`` on the
store's doors, ``model_edge_tracking``); this shell converts messages and parameters for them.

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
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import Point32, PoseWithCovarianceStamped

from cityar_msgs.msg import DoorDetection, DoorDetections
from cityar_ros import topics
from cityar_ros.camera_model import CameraModel, camera_from_info
from cityar_ros.diagnostics_publisher import DiagnosticsPublisher
from cityar_ros.errors import RosError
from cityar_ros.image_messages import image_from_compressed, image_from_raw
from cityar_ros.input_validation import (
    DropReason,
    InputGuard,
    finite_problem,
    frame_problem,
    quaternion_problem,
)
from cityar_ros.message_validation import image_problem, info_problem, pose_message_problem
from cityar_ros.phone_frames import t_cam_from_imu
from cityar_ros.pose_covariance import position_sigma_m
from cityar_ros.rigid_transform import invert_rigid
from cityar_ros.ros_conversions import pose_msg_to_rt, quat_msg_to_wxyz, rt_to_pose_msg, stamp_to_ns
from cityar_tracker.absolute_pose.absolute_pose import AbsolutePose
from cityar_tracker.absolute_pose.door_candidates import DoorCandidates
from cityar_tracker.absolute_pose.frame_scheduler import (
    FrameDecision,
    FrameScheduler,
    SchedulerConfig,
    Skip,
)
from cityar_tracker.absolute_pose.model_edge_tracking import EdgeTrack
from cityar_tracker.absolute_pose.pose_session import (
    AbsolutePoseSession,
    PoseSessionConfig,
    StampedQueue,
)
from cityar_tracker.errors import TrackerError
from cityar_tracker.orientation.orientation_buffer import OrientationBuffer

# A camera frame as it arrived: ("compressed" | "raw", its message); decoded only when used.
Frame = tuple[str, Any]
# Orientation samples and fused poses kept to be looked up at a frame's stamp (2-4 s at the IMU's
# 100-200 Hz).
HISTORY = 400


@dataclass(frozen=True)
class NodeParameters:
    """The node's ROS parameters, read once at start-up (the module docstring lists them).

    ``edge_radius_m`` is None when ``edge_refinement`` is off."""

    db: str
    screen_orientation: str
    fixed_frame: str
    door_radius_m: float
    edge_radius_m: float | None
    scheduler: SchedulerConfig
    session: PoseSessionConfig


def read_parameters(node: Any) -> NodeParameters:
    """Declare the node's parameters with their defaults and read them."""

    def param(name: str, default: Any) -> Any:
        return node.declare_parameter(name, default).value

    db = param("db", "")
    screen = param("screen_orientation", "portrait")
    fixed_frame = param("fixed_frame", "map")
    rate_hz = float(param("rate", 0.0))
    max_sigma_m = float(param("max_position_sigma", 0.0))
    min_interval_s = float(param("min_interval", 1.0))
    door_radius_m = float(param("door_radius", 30.0))
    gravity_sigma = float(param("gravity_sigma", math.radians(2.0)))
    heading_sigma = float(param("heading_sigma", math.radians(25.0)))
    use_heading = bool(param("use_heading", False))
    position_sigma = float(param("position_sigma", 3.0))
    use_edges = bool(param("edge_refinement", True))
    edge_radius_m = float(param("edge_radius", 6.0))
    max_fixes = int(param("max_fixes", 0))
    max_turn_rate = float(param("max_turn_rate", 0.3))
    use_tracking = bool(param("edge_tracking", True))
    tracking_turn_rate = float(param("tracking_max_turn_rate", 1.0))
    tracking_gravity_sigma = float(param("tracking_gravity_sigma", math.radians(0.5)))
    return NodeParameters(
        db=db,
        screen_orientation=screen,
        fixed_frame=fixed_frame,
        door_radius_m=door_radius_m,
        edge_radius_m=edge_radius_m if use_edges else None,
        scheduler=SchedulerConfig(
            rate_hz=rate_hz,
            max_position_sigma_m=max_sigma_m,
            min_interval_s=min_interval_s,
            max_fixes=max_fixes,
            max_turn_rate_rad_per_s=max_turn_rate,
            edge_tracking=use_tracking,
            tracking_max_turn_rate_rad_per_s=tracking_turn_rate,
        ),
        session=PoseSessionConfig(
            gravity_sigma_rad=gravity_sigma,
            heading_sigma_rad=heading_sigma,
            use_heading=use_heading,
            position_sigma_m=position_sigma,
            tracking_gravity_sigma_rad=tracking_gravity_sigma,
        ),
    )


def _decode(kind: str, msg: Any) -> np.ndarray:
    """A camera message (``kind`` "compressed" or "raw") as BGR, as the detector takes it."""
    return image_from_compressed(msg, "bgr") if kind == "compressed" else image_from_raw(msg, "bgr")


def detection_messages(result: AbsolutePose) -> list[DoorDetection]:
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


class AbsolutePoseNode:
    """The node's topics and service on an rclpy node: each callback converts its message and
    hands it to the scheduler (when to run) or the session (what a run computes), then
    publishes what came out. Inputs and the service's requests go through the validation layer
    (``input_validation``) first; when the inputs' time jumps back (a looped bag) the session
    and the scheduler start over.

    Raises TrackerError for an unusable city database and RosError for an unknown screen
    orientation."""

    def __init__(self, node: Any, params: NodeParameters) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu

        from cityar_msgs.srv import EstimateAbsolutePose

        self._log = node.get_logger()
        self._params = params
        self._fixed_frame = params.fixed_frame
        self._candidates = DoorCandidates(params.db, params.door_radius_m, params.edge_radius_m)
        self._r_imu_from_cam = t_cam_from_imu(params.screen_orientation)[:3, :3].T
        self._camera: CameraModel | None = None
        self._start_over()
        self.guard = InputGuard()
        DiagnosticsPublisher(node, self.guard)

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self._pose_pub = node.create_publisher(
            PoseWithCovarianceStamped, topics.ABSOLUTE_POSE, reliable
        )
        self._tracked_pub = node.create_publisher(
            PoseWithCovarianceStamped, topics.TRACKED_POSE, reliable
        )
        self._doors_pub = node.create_publisher(DoorDetections, topics.DOORS, reliable)
        sensor = qos_profile_sensor_data
        node.create_subscription(
            CompressedImage, topics.CAMERA_IMAGE_COMPRESSED, self.on_compressed, sensor
        )
        node.create_subscription(Image, topics.CAMERA_IMAGE, self.on_raw, sensor)
        node.create_subscription(CameraInfo, topics.CAMERA_INFO, self.on_info, sensor)
        node.create_subscription(Imu, topics.ORIENTATION, self.on_imu, sensor)
        node.create_subscription(
            PoseWithCovarianceStamped, topics.POSITION, self.on_position, reliable
        )
        if params.scheduler.max_position_sigma_m > 0 or params.scheduler.edge_tracking:
            node.create_subscription(
                PoseWithCovarianceStamped,
                topics.CAMERA_POSE_WITH_COVARIANCE,
                self.on_fused,
                reliable,
            )
        node.create_service(EstimateAbsolutePose, topics.ESTIMATE_ABSOLUTE_POSE, self.on_request)

    def _start_over(self) -> None:
        """The session, scheduler and buffers of a fresh start (the camera stays known)."""
        params = self._params
        orientations = OrientationBuffer(maxlen=HISTORY)
        self.session = AbsolutePoseSession(
            params.session, self._candidates, orientations, self._r_imu_from_cam
        )
        self.scheduler: FrameScheduler[Frame] = FrameScheduler(params.scheduler, orientations)
        self.scheduler.camera_known = self._camera is not None
        # The fused pose, the tracking prior: its messages, converted only when used.
        self._fused: StampedQueue[PoseWithCovarianceStamped] = StampedQueue(HISTORY)
        self._latest: Frame | None = None

    def _accept(self, stream: str, header: Any, problem: DropReason | None) -> bool:
        if not self.guard.accept(stream, problem, stamp_to_ns(header.stamp)):
            return False
        if self.guard.take_restart():
            self._start_over()
            self._log.warning(f"{stream}: time jumped back; absolute pose restarted")
        return True

    def _size(self) -> tuple[int, int] | None:
        """The calibration's image size (px), None before a camera_info."""
        return None if self._camera is None else (self._camera.width, self._camera.height)

    def _sensor_problem(
        self, stream: str, header: Any, problem: DropReason | None
    ) -> DropReason | None:
        return problem or self.guard.frames.problem(stream, header.frame_id)

    def on_compressed(self, msg: Any) -> None:
        self._on_image(topics.CAMERA_IMAGE_COMPRESSED, ("compressed", msg))

    def on_raw(self, msg: Any) -> None:
        self._on_image(topics.CAMERA_IMAGE, ("raw", msg))

    def _on_image(self, stream: str, frame: Frame) -> None:
        kind, msg = frame
        problem = self._sensor_problem(stream, msg.header, image_problem(kind, msg, self._size()))
        if not self._accept(stream, msg.header, problem):
            return
        self._latest = frame
        stamp_ns = stamp_to_ns(msg.header.stamp)
        self._run(self.scheduler.add_frame(frame, stamp_ns, time.monotonic()))

    def on_info(self, msg: Any) -> None:
        stream = topics.CAMERA_INFO
        if not self._accept(
            stream, msg.header, self._sensor_problem(stream, msg.header, info_problem(msg))
        ):
            return
        try:
            self._camera = camera_from_info(msg)
        except RosError as err:
            self._log.warning(str(err), throttle_duration_sec=10.0)
            return
        self.scheduler.camera_known = True

    def on_imu(self, msg: Any) -> None:
        q = quat_msg_to_wxyz(msg.orientation)
        stream = topics.ORIENTATION
        problem = self._sensor_problem(stream, msg.header, quaternion_problem(q))
        if self._accept(stream, msg.header, problem):
            stamp_ns = stamp_to_ns(msg.header.stamp)
            self._run(self.scheduler.add_orientation(stamp_ns, q, time.monotonic()))

    def on_position(self, msg: PoseWithCovarianceStamped) -> None:
        p = msg.pose.pose.position
        problem = finite_problem([p.x, p.y, p.z]) or frame_problem(
            msg.header.frame_id, self._fixed_frame
        )
        if not self._accept(topics.POSITION, msg.header, problem):
            return
        self.session.set_position(np.array([p.x, p.y, p.z]), position_sigma_m(msg.pose.covariance))

    def on_fused(self, msg: PoseWithCovarianceStamped) -> None:
        if not self._accept(
            topics.CAMERA_POSE_WITH_COVARIANCE,
            msg.header,
            pose_message_problem(msg, self._fixed_frame),
        ):
            return
        self._fused.add(stamp_to_ns(msg.header.stamp), msg)
        sigma_m = position_sigma_m(msg.pose.covariance)
        self._run(self.scheduler.fused_sigma(sigma_m, time.monotonic()))

    def on_request(self, request: Any, response: Any) -> Any:
        t0 = time.perf_counter()
        try:
            if request.use_latest_image:
                if self._latest is None or self._camera is None:
                    raise TrackerError("no camera image and camera_info received yet")
                kind, msg = self._latest
                image, header = _decode(kind, msg), msg.header
                camera = self._camera
            else:
                if request.compressed_image.data:
                    kind, msg = "compressed", request.compressed_image
                elif request.image.data:
                    kind, msg = "raw", request.image
                else:
                    raise TrackerError("the request carries no image (set use_latest_image)")
                given = any(request.camera_info.k)
                problem = info_problem(request.camera_info) if given else None
                if problem is None:
                    camera = camera_from_info(request.camera_info) if given else self._camera
                    if camera is None:
                        raise TrackerError("no camera_info in the request nor received")
                    problem = image_problem(kind, msg, (camera.width, camera.height))
                if self.guard.drop(topics.ESTIMATE_ABSOLUTE_POSE, problem):
                    raise TrackerError(f"request dropped: {problem}")
                image, header = _decode(kind, msg), msg.header
            result = self._estimate(image, header, camera, request.door_id)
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
            response.pose.header.frame_id = self._fixed_frame
            response.pose.pose.pose = rt_to_pose_msg(
                result.t_map_from_cam[:3, :3], result.t_map_from_cam[:3, 3]
            )
            response.pose.pose.covariance = result.covariance.ravel().tolist()
        response.detections.header = header
        response.detections.detect_ms = float(result.detect_ms)
        response.detections.doors = detection_messages(result)
        response.latency_ms = (time.perf_counter() - t0) * 1000.0
        return response

    def _run(self, decision: FrameDecision[Frame] | None) -> None:
        """Carry out the scheduler's decision on a frame: a door fix, else tracking."""
        if decision is None:
            return
        if decision.skip is Skip.NO_ORIENTATION:
            gap_ms = self.scheduler.config.orientation_max_gap_ns / 1e6
            self._log.info(
                f"{decision.trigger}: no orientation within {gap_ms:.0f} ms of the "
                "frame's stamp; frame skipped",
                throttle_duration_sec=5.0,
            )
            return
        if decision.skip is not None:
            return
        kind, msg = decision.frame
        camera = self._camera
        try:
            image = _decode(kind, msg)
            if decision.fix:
                result = self._estimate(image, msg.header, camera, "")
                self.scheduler.count_fix(result.success)
                if result.success:
                    return
                self._log.info(f"{decision.trigger}: {result.message}", throttle_duration_sec=5.0)
            if decision.track:
                track = self._track(image, msg.header, camera)
                if track is not None and not track.success:
                    self._log.info(f"tracking: {track.message}", throttle_duration_sec=5.0)
        except (TrackerError, RosError) as err:
            self._log.warning(f"{decision.trigger}: {err}", throttle_duration_sec=5.0)

    def _estimate(
        self, image: np.ndarray, header: Any, camera: CameraModel, door_id: str
    ) -> AbsolutePose:
        """A door fix on the frame; publishes its detections and, on success, the pose."""
        result = self.session.estimate(image, camera, stamp_to_ns(header.stamp), door_id)
        detections = DoorDetections()
        detections.header = header
        detections.detect_ms = float(result.detect_ms)
        detections.doors = detection_messages(result)
        self._doors_pub.publish(detections)
        if result.success:
            self._publish_pose(self._pose_pub, header, result.t_map_from_cam, result.covariance)
        self.scheduler.estimated(time.monotonic())
        return result

    def _track(self, image: np.ndarray, header: Any, camera: CameraModel) -> EdgeTrack | None:
        """Track the room's edges from the fused pose at the frame's stamp; None when there is
        no prior near that stamp or no room around it. Publishes the tracked pose."""
        stamp_ns = stamp_to_ns(header.stamp)
        near = self._fused.nearest(stamp_ns, self.session.config.max_prior_gap_ns)
        if near is None:
            return None
        fused_ns, fused = near
        t_map_from_cam = np.eye(4)
        t_map_from_cam[:3, :3], t_map_from_cam[:3, 3] = pose_msg_to_rt(fused.pose.pose)
        cov = np.array(fused.pose.covariance, dtype=np.float64).reshape(6, 6)
        track = self.session.track(image, camera, stamp_ns, fused_ns, t_map_from_cam, cov)
        if track is not None and track.success:
            t_map_from_cam_tracked = invert_rigid(track.t_cam_from_map)
            self._publish_pose(self._tracked_pub, header, t_map_from_cam_tracked, track.covariance)
        return track

    def _publish_pose(
        self, publisher: Any, header: Any, t_map_from_cam: np.ndarray, covariance: np.ndarray
    ) -> None:
        pose = PoseWithCovarianceStamped()
        pose.header.stamp = header.stamp
        pose.header.frame_id = self._fixed_frame
        pose.pose.pose = rt_to_pose_msg(t_map_from_cam[:3, :3], t_map_from_cam[:3, 3])
        pose.pose.covariance = covariance.ravel().tolist()
        publisher.publish(pose)


def main(argv: list[str] | None = None) -> int:
    from cityar_ros.ros_env import exit_at_start, spin_until_shutdown, start_node

    node = start_node("absolute_pose", argv)
    params = read_parameters(node)
    if not params.db:
        return exit_at_start(
            node, "parameter db (the city database) is required: --ros-args -p db:=PATH"
        )
    try:
        shell = AbsolutePoseNode(node, params)
    except (TrackerError, RosError) as err:
        return exit_at_start(node, str(err))
    candidates = shell.session.candidates
    node.get_logger().info(
        f"absolute pose from the {candidates.n_doors} model doors in {params.db}, read within "
        f"{candidates.area_radius_m:.0f} m of the position (again past "
        f"{candidates.refill_margin_m:.0f} m)"
    )
    spin_until_shutdown(node)
    return 0


if __name__ == "__main__":
    sys.exit(main())
