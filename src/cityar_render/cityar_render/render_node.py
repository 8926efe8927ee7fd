"""Render node: the camera frame + its pose + the store's scene → the overlay, logged to rerun.

Run: ``python -m cityar_render.render_node --ros-args -p rrd_path:=out/live.rrd [-p style:=xray]``

Subscribes ``/phone/camera/image_raw/compressed`` and ``/phone/camera/image_raw`` (whichever
delivers first is used), ``/phone/camera/camera_info``, ``/cityar/camera_pose`` (PoseStamped,
camera_optical in map), ``/cityar/doors`` (DoorDetections) and, for the uncertainty timelines,
``/cityar/camera_pose_with_covariance``, ``/cityar/absolute_pose`` and ``/cityar/position``.
Asks ``/cityar/store/select_scene`` for the scene around the camera at the first pose and again
whenever the camera moved more than ``reselect_distance_m`` from where the scene was selected
(``reselect_distance_indoor_m`` inside a building, so a change of room is noticed); an answer
with the same objects keeps the uploaded scene. Textured batches are drawn with their image,
read from the path the store node sends (the two nodes run on one machine); an image this node
cannot read leaves its polygons in their material's colour and is named once in the log.
Each camera frame waits for the pose stream to reach its stamp (at most ``max_frame_wait_s``),
then is composited with the pose nearest in time (at most ``max_pose_dt_s`` away) and logged (camera frame, augmented frame, pinhole + pose, model mesh, doors, timelines); with
``publish_overlay`` the augmented frame goes out on ``/cityar/overlay/image_raw`` (rgb8), with
``publish_overlay_jpeg`` on ``/cityar/overlay/image_raw/compressed`` (JPEG at ``jpeg_quality``,
for rviz2, Foxglove and recordings).
Serves ``/cityar/pick`` (cityar_msgs/srv/Pick) from the latest id buffer, with the object's info
from ``/cityar/store/object_info``.

Parameters: ``rrd_path`` ("" = none; a file already there is kept as ``<stem>.<n>.rrd``, so a
restarted node never truncates its recording), ``spawn_viewer`` (false), ``serve_web`` (false),
``web_port`` (9090), ``grpc_port`` (9876), ``style`` (shaded | edges | xray), ``alpha`` (0.5),
``publish_overlay`` (false), ``pose_topic`` (/cityar/camera_pose; a simulated bag's
/ground_truth/camera_pose draws the overlay from the truth), ``reselect_distance_m`` (5.0),
``reselect_distance_indoor_m`` (1.0), ``scene_radius_m`` (0 = the store's default),
``max_pose_dt_s`` (0.25), ``use_sun`` (true), ``jpeg_quality`` (80), ``queue_depth`` (30),
``max_frame_wait_s`` (1.0: how long a frame waits for the poses to reach its stamp),
``fixed_frame`` (map: the frame every pose input must be in). Every input goes through the
validation layer (``cityar_ros.input_validation``): dropped inputs are counted on
``/diagnostics``; a jump back of the inputs' time drops the poses and waiting frames.

SIGINT and SIGTERM end the node: the camera frames already queued are still rendered (at most
2 s; a second signal skips that), then the .rrd is flushed and closed.
"""

from __future__ import annotations

import signal
import sys
import time
from collections import deque
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from cityar_render.errors import RenderError
from cityar_render.overlay import OverlayParams, OverlayRenderer, OverlayStyle, parse_style
from cityar_render.picking import PickResult, pick
from cityar_render.recording_rotation import keep_previous_recording
from cityar_render.renderer import Frame, Lighting
from cityar_render.rerun_logger import RerunLogger
from cityar_render.sun_light import sun_light_at_map_position
from cityar_ros import topics
from cityar_ros.adaptive_subscription import AdaptiveSubscription
from cityar_ros.camera_model import CameraModel, camera_from_info
from cityar_ros.diagnostics_publisher import DiagnosticsPublisher
from cityar_ros.errors import RosError
from cityar_ros.image_messages import image_from_compressed, image_from_raw, jpeg_from_rgb
from cityar_ros.input_validation import DropReason, InputGuard, covariance_problem
from cityar_ros.message_validation import (
    COMPRESSED,
    RAW,
    image_problem,
    info_problem,
    pose_message_problem,
)
from cityar_ros.pose_covariance import position_sigma_m
from cityar_ros.rigid_transform import invert_rigid, rigid_from_rt
from cityar_ros.time_buffer import StampedBuffer
from cityar_ros.wall_timer import create_wall_timer
from cityar_store.scene import MeshBatch, Scene

# Poses kept for matching camera frames (ns): the fusion runs at IMU rate, frames lag a little.
POSE_HORIZON_NS = 3_000_000_000
# The sun moves ~0.25° a minute: relight at most this often (ns).
SUN_REFRESH_NS = 60_000_000_000
# Poses arrive at IMU rate; the position timeline keeps at most one per this interval (ns).
POSE_LOG_INTERVAL_NS = 20_000_000
# After the store refused a selection, wait this long (s) before asking again nearby.
SELECT_RETRY_S = 5.0
# On the first stop signal, frames still queued are rendered for at most DRAIN_S (s), until none
# arrived for DRAIN_QUIET_S (s): within the launcher's 3 s before it sends SIGTERM.
DRAIN_S = 2.0
DRAIN_QUIET_S = 0.3


class FrameWait:
    """Camera frames waiting for the pose stream to pass their stamp: a frame's fused pose comes
    after the frame (the fusion needs the IMU up to that stamp; under load seconds after), and
    composited on arrival 97 of a demo's 126 frames found no pose yet (load 2.7). Each frame
    waits at most ``max_wait_ns`` (monotonic clock), at most ``depth`` frames wait."""

    def __init__(self, max_wait_ns: int, depth: int) -> None:
        self.max_wait_ns = max_wait_ns
        self.depth = depth
        self._frames: deque[tuple[int, int, Any]] = deque()

    def __len__(self) -> int:
        return len(self._frames)

    def add(self, stamp_ns: int, received_ns: int, frame: Any) -> None:
        self._frames.append((stamp_ns, received_ns, frame))

    def ready(self, pose_reached_ns: int | None, now_ns: int, flush: bool = False) -> list[Any]:
        """The frames, oldest first, that the poses have reached (``pose_reached_ns``: the newest
        pose's stamp), that waited long enough, that overflow the depth, or all (``flush``)."""
        out = []
        reached = -1 if pose_reached_ns is None else pose_reached_ns
        while self._frames and (
            flush
            or self._frames[0][0] <= reached
            or now_ns - self._frames[0][1] > self.max_wait_ns
            or len(self._frames) > self.depth
        ):
            out.append(self._frames.popleft()[2])
        return out


@dataclass
class SessionStats:
    """Counts and per-frame latencies (ms, receipt → augmented frame logged)."""

    frames: int = 0
    augmented: int = 0
    without_pose: int = 0
    without_scene: int = 0
    latencies_ms: list[float] = field(default_factory=list)

    def summary(self) -> str:
        lat = np.asarray(self.latencies_ms)
        timing = (
            f", latency p50 {np.percentile(lat, 50):.1f} ms, p95 {np.percentile(lat, 95):.1f} ms"
            if lat.size
            else ""
        )
        return (
            f"{self.frames} camera frames, {self.augmented} augmented, {self.without_pose} "
            f"without a pose, {self.without_scene} before a scene{timing}"
        )


@dataclass(frozen=True)
class LastRender:
    """What picking needs of the latest augmented frame."""

    frame: Frame
    camera: CameraModel
    t_cam_from_map: np.ndarray
    scene: Scene


class OverlaySession:
    """The node's state, free of ROS: camera, scene, poses, the overlay renderer and the rerun
    log. Use from one thread (it owns an EGL context)."""

    def __init__(
        self,
        logger: RerunLogger,
        style: OverlayStyle,
        params: OverlayParams | None = None,
        reselect_distance_m: float = 5.0,
        reselect_distance_indoor_m: float = 1.0,
        max_pose_dt_s: float = 0.25,
        use_sun: bool = True,
    ) -> None:
        self.logger = logger
        self.style = style
        self.params = params or OverlayParams()
        self.reselect_distance_m = reselect_distance_m
        self.reselect_distance_indoor_m = reselect_distance_indoor_m
        self.max_pose_dt_ns = int(max_pose_dt_s * 1e9)
        self.use_sun = use_sun
        # Camera poses, t_map_from_cam (4×4), by stamp (ns).
        self.poses: StampedBuffer[np.ndarray] = StampedBuffer(horizon_ns=POSE_HORIZON_NS)
        self.stats = SessionStats()
        self.camera: CameraModel | None = None
        self.scene: Scene | None = None
        self.last: LastRender | None = None
        self._overlay: OverlayRenderer | None = None
        self._lighting: Lighting | None = None
        self._lighting_ns = 0
        self._pose_logged_ns = 0
        self.sun_note = ""
        self._missing_textures_named: set[str] = set()

    def set_camera(self, camera: CameraModel) -> bool:
        """Use ``camera`` from now on; True when it differs from the current one."""
        same = (
            self.camera is not None
            and (self.camera.width, self.camera.height) == (camera.width, camera.height)
            and np.array_equal(self.camera.k, camera.k)
            and (
                (self.camera.dist is None and camera.dist is None)
                or (
                    self.camera.dist is not None
                    and camera.dist is not None
                    and np.array_equal(self.camera.dist, camera.dist)
                )
            )
        )
        if same:
            return False
        if self._overlay is not None:
            self._overlay.release()
        self.camera = camera
        self._overlay = OverlayRenderer(camera, self.params)
        if self.scene is not None:
            self._overlay.set_scene(self.scene)
        return True

    @property
    def gl_renderer(self) -> str:
        """The OpenGL renderer in use ("" before the first camera_info)."""
        return "" if self._overlay is None else self._overlay.gl_renderer

    def wants_scene(self, position_map_m: np.ndarray) -> bool:
        """True at the start and when the camera left the selection's neighbourhood (closer
        inside a building: the next room may be a wall away)."""
        if self.scene is None:
            return True
        moved = np.linalg.norm(np.asarray(position_map_m) - self.scene.selected_at_map_m)
        indoor = self.scene.case in ("in_room", "in_building")
        return bool(
            moved > (self.reselect_distance_indoor_m if indoor else self.reselect_distance_m)
        )

    def set_scene(self, scene: Scene) -> bool:
        """Use ``scene``; False when it holds the same objects as the current one (then only
        where it was selected is updated, nothing is uploaded or logged again)."""
        current = self.scene
        if (
            current is not None
            and current.object_ids == scene.object_ids
            and current.triangle_count == scene.triangle_count
        ):
            self.scene = replace(current, selected_at_map_m=scene.selected_at_map_m)
            if self._overlay is not None:
                # Same objects on the GPU; the x-ray part, uploaded on first use, is ordered
                # from the new selection point.
                self._overlay.scene = self.scene
            return False
        self.scene = scene
        self._lighting = None
        if self._overlay is not None:
            self._overlay.set_scene(scene)
        self.logger.log_model((m.vertices_map_m, m.diffuse_rgba) for m in scene.batches)
        return True

    def missing_textures(self) -> list[str]:
        """Texture images of the scene that cannot be read on this machine and were not named
        before (each is named once per session; its batches are drawn in their colour)."""
        if self._overlay is None or self._overlay.textures is None:
            return []
        new = sorted(self._overlay.textures.missing - self._missing_textures_named)
        self._missing_textures_named.update(new)
        return new

    def start_over(self) -> None:
        """Forget the poses (their time line ended: a looped bag); camera and scene stay."""
        self.poses = StampedBuffer(horizon_ns=POSE_HORIZON_NS)
        self._pose_logged_ns = 0

    def add_pose(self, stamp_ns: int, t_map_from_cam: np.ndarray) -> None:
        latest = self.poses.latest()
        self.poses.add(stamp_ns, t_map_from_cam)
        if latest is None or not 0 <= stamp_ns - self._pose_logged_ns < POSE_LOG_INTERVAL_NS:
            self.logger.log_pose(stamp_ns, t_map_from_cam[:3, 3])
            self._pose_logged_ns = stamp_ns

    def _light(self, stamp_ns: int, position_map_m: np.ndarray) -> Lighting | None:
        if not self.use_sun or self.scene is None or self.scene.srid <= 0:
            return None
        if self._lighting is None or abs(stamp_ns - self._lighting_ns) > SUN_REFRESH_NS:
            sun = sun_light_at_map_position(
                position_map_m, self.scene.origin_model_m, self.scene.srid, stamp_ns
            )
            self._lighting = Lighting(
                to_light_map=tuple(float(c) for c in sun.direction_map),
                ambient=sun.ambient,
                diffuse=sun.diffuse,
            )
            self._lighting_ns = stamp_ns
            self.sun_note = (
                f"sun azimuth {sun.azimuth_deg:.1f}°, elevation {sun.elevation_deg:.1f}°"
            )
        return self._lighting

    def augment(
        self, stamp_ns: int, image_rgb: np.ndarray, jpeg: bytes | None, received_ns: int
    ) -> np.ndarray | None:
        """Log one camera frame and, when a pose and a scene are there, its augmented frame
        (returned). ``received_ns``: monotonic clock at receipt, for the latency timeline."""
        if self.camera is not None and (image_rgb.shape[1], image_rgb.shape[0]) != (
            self.camera.width,
            self.camera.height,
        ):
            raise RenderError(
                f"camera frame {image_rgb.shape[1]}x{image_rgb.shape[0]} does not match "
                f"camera_info {self.camera.width}x{self.camera.height}"
            )
        frame_index = self.stats.frames
        self.stats.frames += 1
        self.logger.log_camera_image(stamp_ns, frame_index, jpeg if jpeg else image_rgb)
        if self.camera is None or self._overlay is None:
            self.stats.without_scene += 1
            return None
        match = self.poses.nearest(stamp_ns, self.max_pose_dt_ns)
        if match is None:
            self.stats.without_pose += 1
            return None
        if self.scene is None:
            self.stats.without_scene += 1
            return None
        _, t_map_from_cam = match
        t_cam_from_map = invert_rigid(t_map_from_cam)
        lighting = self._light(stamp_ns, t_map_from_cam[:3, 3])
        overlay = self._overlay.overlay(image_rgb, t_cam_from_map, self.style, lighting)
        cam = self.camera
        self.logger.log_camera(stamp_ns, frame_index, t_map_from_cam, cam.k, cam.width, cam.height)
        self.logger.log_augmented_image(stamp_ns, frame_index, overlay.augmented_rgb)
        latency_ms = (time.monotonic_ns() - received_ns) / 1e6
        self.logger.log_latency(stamp_ns, "augment", latency_ms)
        self.stats.augmented += 1
        self.stats.latencies_ms.append(latency_ms)
        self.last = LastRender(overlay.frame, self.camera, t_cam_from_map, self.scene)
        return overlay.augmented_rgb

    def pick(self, u: float, v: float) -> tuple[PickResult | None, LastRender]:
        """The object at pixel (u, v) of the latest augmented frame."""
        if self.last is None:
            raise RenderError("nothing rendered yet: picking needs an augmented camera frame")
        last = self.last
        return pick(last.frame, u, v, last.scene.object_ids, last.camera, last.t_cam_from_map), last

    def close(self) -> None:
        if self._overlay is not None:
            self._overlay.release()
            self._overlay = None
        self.logger.close()


def scene_from_response(response: Any, selected_at_map_m: np.ndarray) -> Scene:
    """A SelectScene response as the store's :class:`~cityar_store.scene.Scene`, selected at
    ``selected_at_map_m`` (map, m); arrays viewed, not copied; no terrain points (the response
    carries none). A textured batch keeps its texture coordinates and image path (read by the
    overlay; an image not on this machine is drawn in the batch's colour). RosError when a
    batch's arrays do not fit together."""
    from cityar_ros.ros_conversions import mesh_batch_from_msg

    batches = [MeshBatch(**mesh_batch_from_msg(b)._asdict()) for b in response.batches]
    return Scene(
        case=response.selection_case,
        city_model_id=response.city_model_id,
        building_id=response.building_id,
        room_id=response.room_id,
        origin_model_m=np.asarray(response.origin_model_crs_m, np.float64),
        srid=int(response.srid),
        object_ids=list(response.object_ids),
        object_classes=list(response.object_classes),
        batches=batches,
        polygon_count=int(response.polygon_count),
        terrain_points_map_m=np.zeros((0, 3)),
        query_ms=float(response.query_ms),
        selected_at_map_m=np.asarray(selected_at_map_m, np.float64),
    )


def _rgb_from_compressed(msg: Any) -> np.ndarray:
    return image_from_compressed(msg, "rgb")


def _rgb_from_raw(msg: Any) -> np.ndarray:
    return image_from_raw(msg, "rgb")


def _stamp_ns(msg: Any) -> int:
    """The header stamp of ``msg`` (ns)."""
    from cityar_ros.ros_conversions import stamp_to_ns

    return stamp_to_ns(msg.header.stamp)


# The node's parameters and their defaults (the module docstring says what each does).
PARAMETERS: tuple[tuple[str, Any], ...] = (
    ("rrd_path", ""),
    ("spawn_viewer", False),
    ("serve_web", False),
    ("web_port", 9090),
    ("grpc_port", 9876),
    ("style", "shaded"),
    ("alpha", 0.5),
    ("publish_overlay", False),
    ("publish_overlay_jpeg", False),
    ("pose_topic", topics.CAMERA_POSE),
    ("reselect_distance_m", 5.0),
    ("reselect_distance_indoor_m", 1.0),
    ("scene_radius_m", 0.0),
    ("max_pose_dt_s", 0.25),
    ("use_sun", True),
    ("jpeg_quality", 80),
    ("queue_depth", 30),
    ("max_frame_wait_s", 1.0),
    ("fixed_frame", "map"),
)


def session_from_parameters(p: dict[str, Any]) -> OverlaySession:
    """The session (and its rerun log) the node's parameters ask for; a :class:`RenderError`
    names an unknown style."""
    style = parse_style(str(p["style"]))
    if p["rrd_path"]:
        keep_previous_recording(Path(p["rrd_path"]))
    logger = RerunLogger(
        application_id="cityar",
        rrd_path=p["rrd_path"] or None,
        spawn_viewer=bool(p["spawn_viewer"]),
        serve_web=bool(p["serve_web"]),
        jpeg_quality=int(p["jpeg_quality"]),
        grpc_port=int(p["grpc_port"]),
        web_port=int(p["web_port"]),
    )
    return OverlaySession(
        logger,
        style,
        replace(OverlayParams(), alpha=float(p["alpha"])),
        reselect_distance_m=float(p["reselect_distance_m"]),
        reselect_distance_indoor_m=float(p["reselect_distance_indoor_m"]),
        max_pose_dt_s=float(p["max_pose_dt_s"]),
        use_sun=bool(p["use_sun"]),
    )


class RenderNode:
    """The node's ROS side: each callback converts its message and hands it to the
    :class:`OverlaySession`; scenes are asked of the store as the camera moves, picks answered
    from the latest augmented frame. Every callback runs on the executor's one thread (the
    session owns an EGL context). ``stop`` gets one entry per stop signal (SIGINT, SIGTERM)."""

    def __init__(
        self, node: Any, session: OverlaySession, p: dict[str, Any], stop: list[bool]
    ) -> None:
        from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
        from rclpy.callback_groups import ReentrantCallbackGroup
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image

        from cityar_msgs.msg import DoorDetections
        from cityar_msgs.srv import ObjectInfo, Pick, SelectScene

        self.node = node
        self.log = node.get_logger()
        self.session = session
        self.stop = stop
        self.scene_radius_m = float(p["scene_radius_m"])
        self.waiting = FrameWait(int(float(p["max_frame_wait_s"]) * 1e9), int(p["queue_depth"]))
        # The select_scene call in flight, and (monotonic s, map position) of the last refusal.
        self._selecting: Any = None
        self._refused: tuple[float, np.ndarray] | None = None
        # The camera topic frames are taken from: the first one to deliver.
        self._source: str | None = None
        self._warned: set[str] = set()
        self._fixed_frame = str(p["fixed_frame"])
        self._pose_topic = str(p["pose_topic"])
        self.guard = InputGuard()
        DiagnosticsPublisher(node, self.guard)

        qos = QoSProfile(depth=int(p["queue_depth"]), reliability=ReliabilityPolicy.RELIABLE)
        self._select_client = node.create_client(SelectScene, topics.SELECT_SCENE)
        # The pick handler awaits the object_info reply: in the node's default (mutually
        # exclusive) group that reply could never be taken while the handler waits. One thread
        # runs both anyway.
        pick_group = ReentrantCallbackGroup()
        self._info_client = node.create_client(
            ObjectInfo, topics.OBJECT_INFO, callback_group=pick_group
        )
        self._overlay_pub = (
            node.create_publisher(Image, topics.OVERLAY_IMAGE, qos)
            if p["publish_overlay"]
            else None
        )
        self._jpeg_quality = int(p["jpeg_quality"])
        self._overlay_jpeg_pub = (
            node.create_publisher(CompressedImage, topics.OVERLAY_IMAGE_COMPRESSED, qos)
            if p["publish_overlay_jpeg"]
            else None
        )
        node.create_subscription(PoseStamped, str(p["pose_topic"]), self.on_pose, qos)
        # Camera drivers and phone apps publish best-effort or reliable: take either.
        depth = int(p["queue_depth"])
        self._camera_inputs = (
            AdaptiveSubscription(
                node, CameraInfo, topics.CAMERA_INFO, self.on_camera_info, depth=depth
            ),
            AdaptiveSubscription(
                node,
                CompressedImage,
                topics.CAMERA_IMAGE_COMPRESSED,
                partial(self.on_frame, topics.CAMERA_IMAGE_COMPRESSED, _rgb_from_compressed),
                depth=depth,
            ),
            AdaptiveSubscription(
                node,
                Image,
                topics.CAMERA_IMAGE,
                partial(self.on_frame, topics.CAMERA_IMAGE, _rgb_from_raw),
                depth=depth,
            ),
        )
        node.create_subscription(DoorDetections, topics.DOORS, self.on_doors, qos)
        for name, topic in (
            ("fused", topics.CAMERA_POSE_WITH_COVARIANCE),
            ("absolute", topics.ABSOLUTE_POSE),
            ("position", topics.POSITION),
        ):
            node.create_subscription(
                PoseWithCovarianceStamped, topic, partial(self.on_uncertainty, name, topic), qos
            )
        node.create_service(Pick, topics.PICK, self.on_pick, callback_group=pick_group)
        # Frames whose poses stopped coming (the fusion lost its anchor, a replay ended) go out
        # when their wait is over.
        create_wall_timer(node, 0.05, self.release_frames)

    def warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.log.warning(text)

    def request_scene(self, position_map_m: np.ndarray) -> None:
        """Ask the store for the scene around ``position_map_m`` (map, m), unless a request is
        in flight or the store refused one recently nearby."""
        from cityar_msgs.srv import SelectScene

        if self._selecting is not None:
            return
        if self._refused is not None:
            # Poses come at IMU rate: after a refusal, ask again only later or farther away.
            refused_s, refused_at = self._refused
            moved = np.linalg.norm(position_map_m - refused_at)
            if (
                time.monotonic() - refused_s < SELECT_RETRY_S
                and moved < self.session.reselect_distance_m
            ):
                return
        if not self._select_client.service_is_ready():
            self.warn_once("store", f"waiting for {topics.SELECT_SCENE}: no overlay until then")
            return
        req = SelectScene.Request()
        req.position.x, req.position.y, req.position.z = (float(c) for c in position_map_m)
        req.in_map_frame = True
        req.radius_m = self.scene_radius_m
        self._selecting = self._select_client.call_async(req)
        self._selecting.add_done_callback(partial(self._scene_selected, position_map_m))

    def _scene_selected(self, position_map_m: np.ndarray, future: Any) -> None:
        self._selecting = None
        response = future.result()
        if response is None or not response.success:
            self._refused = (time.monotonic(), position_map_m)
            message = "no response" if response is None else response.message
            self.log.error(f"select_scene at {np.round(position_map_m, 2).tolist()}: {message}")
            return
        self._refused = None
        try:
            scene = scene_from_response(response, position_map_m)
            if not self.session.set_scene(scene):
                return
        except (RenderError, RosError) as err:
            self.log.error(f"scene from the store is unusable: {err}")
            return
        textured = sum(b.st is not None for b in scene.batches)
        self.log.info(
            f"scene: {scene.case}, {len(scene.object_ids)} objects, "
            f"{scene.triangle_count} triangles, {len({b.material_id for b in scene.batches})} "
            f"materials, {textured} textured batches ({scene.query_ms:.0f} ms in the store; "
            f"{response.message})"
        )
        self.name_missing_textures()

    def name_missing_textures(self) -> None:
        """Log, once each, the scene's texture images this machine cannot read."""
        missing = self.session.missing_textures()
        if missing:
            self.log.warning(
                f"{len(missing)} texture image(s) not readable on this machine, their polygons "
                f"drawn in their material's colour (the store node's paths; both nodes must "
                f"run on one machine): {', '.join(missing)}"
            )

    def _accept(self, stream: str, msg: Any, problem: DropReason | None) -> bool:
        """The validation layer (``input_validation``) on one input; after the inputs' time
        jumped back (a looped bag) the poses and waiting frames of the old time line go."""
        if not self.guard.accept(stream, problem, _stamp_ns(msg)):
            return False
        if self.guard.take_restart():
            self.session.start_over()
            self.waiting = FrameWait(self.waiting.max_wait_ns, self.waiting.depth)
            self.log.warning(f"{stream}: time jumped back; poses and waiting frames dropped")
        return True

    def on_pose(self, msg: Any) -> None:
        from cityar_ros.ros_conversions import pose_msg_to_rt

        if not self._accept(self._pose_topic, msg, pose_message_problem(msg, self._fixed_frame)):
            return
        r, t = pose_msg_to_rt(msg.pose)
        self.session.add_pose(_stamp_ns(msg), rigid_from_rt(r, t))
        if self.session.wants_scene(t):
            self.request_scene(t)
        self.release_frames()

    def on_camera_info(self, msg: Any) -> None:
        problem = info_problem(msg) or self.guard.frames.problem(
            topics.CAMERA_INFO, msg.header.frame_id
        )
        if not self._accept(topics.CAMERA_INFO, msg, problem):
            return
        try:
            if self.session.set_camera(camera_from_info(msg)):
                self.log.info(
                    f"camera {msg.width}x{msg.height}, renderer {self.session.gl_renderer}"
                )
                self.name_missing_textures()
        except (RenderError, RosError) as err:
            self.warn_once("camera_info", f"camera_info unusable: {err}")

    def on_frame(self, source: str, decode: Any, msg: Any) -> None:
        """Queue a camera frame from ``source`` (decoded by ``decode`` when it is rendered) until
        the poses reach its stamp."""
        received_ns = time.monotonic_ns()
        if self._source is None:
            self._source = source
            self.log.info(f"camera frames from {source}")
        if self._source != source:
            return
        camera = self.session.camera
        size = None if camera is None else (camera.width, camera.height)
        kind = COMPRESSED if source == topics.CAMERA_IMAGE_COMPRESSED else RAW
        problem = image_problem(kind, msg, size) or self.guard.frames.problem(
            source, msg.header.frame_id
        )
        if not self._accept(source, msg, problem):
            return
        self.waiting.add(_stamp_ns(msg), received_ns, (msg, source, decode, received_ns))
        self.release_frames()

    def release_frames(self, flush: bool = False) -> None:
        """Render the queued frames that are ready (all with ``flush``), oldest first."""
        ready = self.waiting.ready(self.session.poses.newest_stamp_ns(), time.monotonic_ns(), flush)
        for frame in ready:
            if len(self.stop) >= 2:  # a second signal: end now
                return
            self.render_frame(*frame)

    def render_frame(self, msg: Any, source: str, decode: Any, received_ns: int) -> None:
        from sensor_msgs.msg import CompressedImage, Image

        try:
            image = decode(msg)
            # A JPEG frame is logged as it came: no second encode.
            is_jpeg = source.endswith("compressed") and "png" not in msg.format.lower()
            jpeg = bytes(msg.data) if is_jpeg else None
            augmented = self.session.augment(_stamp_ns(msg), image, jpeg, received_ns)
        except (RenderError, RosError) as err:
            self.warn_once(f"frame:{err}", f"camera frame skipped: {err}")
            return
        if augmented is not None and self._overlay_pub is not None:
            out = Image()
            out.header = msg.header
            out.height, out.width = augmented.shape[:2]
            out.encoding = "rgb8"
            out.step = out.width * 3
            out.data = augmented.tobytes()
            self._overlay_pub.publish(out)
        if augmented is not None and self._overlay_jpeg_pub is not None:
            try:
                data = jpeg_from_rgb(augmented, self._jpeg_quality)
            except RosError as err:
                self.warn_once("overlay_jpeg", f"augmented frame not published as JPEG: {err}")
                return
            self._overlay_jpeg_pub.publish(
                CompressedImage(header=msg.header, format="jpeg", data=data)
            )

    def on_doors(self, msg: Any) -> None:
        if not self._accept(topics.DOORS, msg, None):
            return
        corners = [np.array([[c.x, c.y] for c in d.corners_px]) for d in msg.doors]
        labels = [d.door_id or f"door {d.score:.2f}" for d in msg.doors]
        self.session.logger.log_doors(_stamp_ns(msg), None, corners, labels)

    def on_uncertainty(self, name: str, topic: str, msg: Any) -> None:
        """A PoseWithCovarianceStamped's position sigma (m) on the ``name`` timeline."""
        if not self._accept(topic, msg, covariance_problem(msg.pose.covariance, 6)):
            return
        sigma = position_sigma_m(msg.pose.covariance)
        self.session.logger.log_sigma(_stamp_ns(msg), name, sigma)

    async def on_pick(self, request: Any, response: Any) -> Any:
        """The object at pixel (u, v) of the latest augmented frame, with the store's info."""
        from cityar_msgs.srv import ObjectInfo

        try:
            hit, last = self.session.pick(request.u, request.v)
        except (RenderError, RosError) as err:
            response.success, response.message = False, str(err)
            return response
        if hit is None:
            response.success = False
            response.message = f"no model object at pixel ({request.u:.1f}, {request.v:.1f})"
            return response
        response.success = True
        response.object_id = hit.object_id
        response.object_class = last.scene.object_classes[hit.object_index]
        x, y, z = (float(c) for c in hit.point_map_m)
        response.point_map_m.x, response.point_map_m.y, response.point_map_m.z = x, y, z
        if not self._info_client.service_is_ready():
            response.message = f"picked; no object info: {topics.OBJECT_INFO} is not available"
            return response
        info = await self._info_client.call_async(ObjectInfo.Request(object_id=hit.object_id))
        if info is None or not info.success:
            response.message = f"picked; no object info: {'' if info is None else info.message}"
            return response
        response.object_class = info.object_class
        response.info_json = info.info_json
        response.message = f"{info.object_class} {hit.object_id}"
        return response

    def spin(self, executor: Any) -> None:
        """Spin until the first stop signal, then finish the camera frames already queued (a
        replay's last frames), for at most DRAIN_S and while they keep coming; a second signal
        ends at once."""
        import rclpy

        while not self.stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        deadline = time.monotonic() + DRAIN_S
        quiet_until = time.monotonic() + DRAIN_QUIET_S
        seen = self.session.stats.frames
        while len(self.stop) < 2 and rclpy.ok() and time.monotonic() < min(deadline, quiet_until):
            executor.spin_once(timeout_sec=0.05)
            if self.session.stats.frames != seen or len(self.waiting):
                seen = self.session.stats.frames
                quiet_until = time.monotonic() + DRAIN_QUIET_S
        if len(self.stop) < 2:
            self.release_frames(flush=True)


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from cityar_ros.ros_env import exit_at_start, start_node

    node = start_node("render", argv, signal_handler_options=SignalHandlerOptions.NO)
    stop: list[bool] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    log = node.get_logger()
    try:
        p = {name: node.declare_parameter(name, default).value for name, default in PARAMETERS}
        session = session_from_parameters(p)
    except (RenderError, RosError) as err:
        return exit_at_start(node, str(err))
    render = RenderNode(node, session, p, stop)
    log.info(
        f"rendering in style {session.style.value}"
        + (f", logging to {p['rrd_path']}" if p["rrd_path"] else "")
        + (", web viewer on 127.0.0.1:" + str(p["web_port"]) if p["serve_web"] else "")
    )
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        render.spin(executor)
    finally:
        log.info(session.stats.summary() + (f"; {session.sun_note}" if session.sun_note else ""))
        session.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
