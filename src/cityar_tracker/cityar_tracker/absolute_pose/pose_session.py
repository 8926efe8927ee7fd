"""The absolute pose node's pose work, free of ROS: a door fix from a frame with the sensors'
coarse pose at its stamp, and model-edge tracking from the fused pose near that stamp.

Poses are ``t_map_from_cam`` (4×4, camera_optical → map, m); orientation samples rotate
``phone_imu`` into map; stamps are integer nanoseconds.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from cityar_ros.camera_model import CameraModel
from cityar_tracker.absolute_pose.absolute_pose import AbsolutePose, AbsolutePoseEstimator
from cityar_tracker.absolute_pose.door_association import CoarsePose
from cityar_tracker.absolute_pose.door_candidates import DoorCandidates
from cityar_tracker.absolute_pose.frame_scheduler import ORIENTATION_MAX_GAP_NS
from cityar_tracker.absolute_pose.model_edge_tracking import (
    EdgeTrack,
    prior_from_fused,
    track_model_edges,
)
from cityar_tracker.orientation.orientation_buffer import OrientationBuffer

T = TypeVar("T")

DOWN_MAP = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class PoseSessionConfig:
    """The priors of a fix and of a track (the node's parameters and constants).

    ``gravity_sigma_rad`` (rad): the orientation's gravity as the door association's tilt prior.
    ``heading_sigma_rad`` (rad): its heading's σ, used only with ``use_heading`` (the heading is
    absolute, 9D: it tells a door's two faces apart).
    ``position_sigma_m`` (m): the coarse position's σ when its message carries no covariance.
    ``tracking_gravity_sigma_rad`` (rad): the orientation filter's gravity at the frame's stamp
    holds the tracked pose's tilt (VQF in the simulations: 0.13° median, 0.3° p95 off), see
    ``prior_from_fused``.
    ``orientation_max_gap_ns`` (ns): an orientation sample farther from the stamp says nothing
    of the camera's attitude there (``frame_scheduler.ORIENTATION_MAX_GAP_NS``).
    ``max_prior_gap_ns`` (ns): the fused pose (published at IMU rate) nearest to a frame's stamp
    must be this close to serve as the tracking prior (the orientation carries its rotation to
    the stamp; its position holds).
    """

    gravity_sigma_rad: float = math.radians(2.0)
    heading_sigma_rad: float = math.radians(25.0)
    use_heading: bool = False
    position_sigma_m: float = 3.0
    tracking_gravity_sigma_rad: float = math.radians(0.5)
    orientation_max_gap_ns: int = ORIENTATION_MAX_GAP_NS
    max_prior_gap_ns: int = 200_000_000


class StampedQueue(Generic[T]):
    """The last ``maxlen`` items with their stamps (ns), looked up by the nearest stamp; items
    are kept as given (a node keeps its messages and converts only the one it uses)."""

    def __init__(self, maxlen: int) -> None:
        self._items: deque[tuple[int, T]] = deque(maxlen=maxlen)

    def add(self, stamp_ns: int, item: T) -> None:
        self._items.append((stamp_ns, item))

    def nearest(self, stamp_ns: int, max_gap_ns: int) -> tuple[int, T] | None:
        """(stamp, item) nearest to ``stamp_ns``; None when empty or farther than ``max_gap_ns``."""
        near = min(self._items, key=lambda s: abs(s[0] - stamp_ns), default=None)
        if near is None or abs(near[0] - stamp_ns) > max_gap_ns:
            return None
        return near


class AbsolutePoseSession:
    """The coarse position, the orientation samples and the model's doors, turned into door
    fixes and tracks.

    ``orientations`` holds the orientation filter's samples (world = map, from ``phone_imu``);
    ``r_imu_from_cam`` (3×3) is the camera's fixed mounting (``phone_frames.t_cam_from_imu``
    transposed)."""

    def __init__(
        self,
        config: PoseSessionConfig,
        candidates: DoorCandidates,
        orientations: OrientationBuffer,
        r_imu_from_cam: np.ndarray,
        estimator: AbsolutePoseEstimator | None = None,
    ) -> None:
        self.config = config
        self.candidates = candidates
        self.orientations = orientations
        self.r_imu_from_cam = np.asarray(r_imu_from_cam, np.float64)
        self.estimator = estimator or AbsolutePoseEstimator()
        self.position_map_m: np.ndarray | None = None
        self.position_sigma_m: float | None = None

    def set_position(self, position_map_m: np.ndarray, sigma_m: float) -> None:
        """The coarse position (map, m) and its σ (m; 0 when unknown: the configured σ holds)."""
        self.position_map_m = np.asarray(position_map_m, np.float64)
        self.position_sigma_m = sigma_m if sigma_m > 0 else None

    def r_map_from_cam_at(self, stamp_ns: int) -> np.ndarray | None:
        """The orientation's camera → map rotation (3×3) at the stamp; None without a sample
        within ``orientation_max_gap_ns``."""
        r_map_from_imu = self.orientations.nearest(stamp_ns, self.config.orientation_max_gap_ns)
        return None if r_map_from_imu is None else r_map_from_imu.as_matrix() @ self.r_imu_from_cam

    def coarse_pose(self, stamp_ns: int) -> CoarsePose:
        """What the sensors say of the camera at the stamp: gravity, coarse position and (with
        ``use_heading``) the orientation's rotation, each with its σ."""
        cfg = self.config
        r_map_from_cam = self.r_map_from_cam_at(stamp_ns)
        return CoarsePose(
            gravity_down_cam=None if r_map_from_cam is None else r_map_from_cam.T @ DOWN_MAP,
            gravity_sigma_rad=cfg.gravity_sigma_rad,
            position_map_m=self.position_map_m,
            position_sigma_m=self.position_sigma_m or cfg.position_sigma_m,
            r_map_from_cam=r_map_from_cam if cfg.use_heading else None,
            heading_sigma_rad=cfg.heading_sigma_rad,
        )

    def estimate(
        self, image_bgr: np.ndarray, camera: CameraModel, stamp_ns: int, door_id: str = ""
    ) -> AbsolutePose:
        """A door fix on the frame (BGR, distorted as ``camera`` says) taken at ``stamp_ns``,
        among the doors around the coarse position, or on ``door_id`` alone when given."""
        coarse = self.coarse_pose(stamp_ns)
        doors = self.candidates.near(coarse.position_map_m, coarse.position_sigma_m)
        return self.estimator.estimate(
            image_bgr,
            camera,
            doors,
            coarse,
            door_id or None,
            edges_at=self.candidates.tracking_edges,
        )

    def track(
        self,
        image_bgr: np.ndarray,
        camera: CameraModel,
        stamp_ns: int,
        fused_stamp_ns: int,
        t_map_from_cam_fused: np.ndarray,
        covariance_fused: np.ndarray,
    ) -> EdgeTrack | None:
        """Track the room's edges on the frame from the fused pose (6×6 covariance x y z rx ry
        rz) of ``fused_stamp_ns``, turned by the orientation to the frame's stamp; None outside
        the rooms."""
        segments = self.candidates.tracking_edges(t_map_from_cam_fused[:3, 3])
        if segments is None or not len(segments):
            return None
        gap_ns = self.config.orientation_max_gap_ns
        at_fused = self.orientations.nearest(fused_stamp_ns, gap_ns)
        at_frame = self.orientations.nearest(stamp_ns, gap_ns)
        r_imu_from_cam = self.r_imu_from_cam
        r_turn_cam = (
            None
            if at_fused is None or at_frame is None
            else r_imu_from_cam.T @ (at_fused.inv() * at_frame).as_matrix() @ r_imu_from_cam
        )
        prior = prior_from_fused(
            t_map_from_cam_fused, covariance_fused, r_turn_cam, self.r_map_from_cam_at(stamp_ns)
        )
        undistorted, pinhole = self.estimator.undistort(image_bgr, camera)
        # Colour: a wall and a floor of one grey level still differ in hue.
        return track_model_edges(
            undistorted.astype(np.float32),
            pinhole.k,
            None,
            prior.t_cam_from_map,
            segments,
            prior.rotation_sigma_rad,
            prior.position_sigma_m,
            prior.gravity_down_cam,
            self.config.tracking_gravity_sigma_rad,
        )
