"""The fusion node's behaviour, free of ROS: every orientation sample, anchor, tracked pose and
coarse position goes into ``PoseFusion``; what goes out and when is decided here.

A pose goes out for each orientation sample the node keeps up with. A sample taken in more than
``MAX_BACKLOG_NS`` after it arrived finds the node behind: then no pose goes out for it, and the
timer (every ``MIN_PUBLISH_INTERVAL_NS``) sends the newest one, until the node has caught up —
publishing each of a backlog costs ~4x taking it in, and on a starved CPU the backlog then only
grew (the fused pose 1.3 s late in a demo at load 2.7, most camera frames without an overlay).
Anchors older than the orientation buffer are dropped; those newer than the newest sample wait
in the fusion for the orientation to reach their stamp. Stamps are integer nanoseconds.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cityar_tracker.fusion.pose_fusion import FusedPose, PoseFusion

# A sample taken this long (ns) after it arrived finds the node behind: then the newest pose
# goes out at this interval (ns) only, until it has caught up.
MAX_BACKLOG_NS = 20_000_000
MIN_PUBLISH_INTERVAL_NS = 50_000_000
# |q| beyond 1 ± this is no attitude (a publisher's garbage, not rounding).
UNIT_QUATERNION_TOLERANCE = 1e-3
# Without a door fix or tracked pose for this long (s of data time) the fused pose is degraded:
# the IMU alone carries it (its covariance grows with the time since the anchor meanwhile).
NO_FIX_DEGRADED_S = 5.0


# A rotation matrix whose RᵀR is this far from the identity is no rotation (rounding in a
# message's float64 quaternion → matrix is ~1e-15).
ROTATION_TOLERANCE = 1e-6


def anchor_problem(
    r_map_from_cam: np.ndarray, p_map_cam_m: np.ndarray, covariance: np.ndarray
) -> str | None:
    """Why a pose (rotation 3×3, position m, covariance 6×6) cannot be an anchor, None when it
    can: one NaN in it would poison every fused pose after it."""
    r = np.asarray(r_map_from_cam, np.float64)
    cov = np.asarray(covariance, np.float64)
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(p_map_cam_m))):
        return "its pose is not finite"
    if np.abs(r.T @ r - np.eye(3)).max() > ROTATION_TOLERANCE or np.linalg.det(r) <= 0:
        return "its orientation is no rotation"
    if cov.shape != (6, 6) or not np.all(np.isfinite(cov)) or np.any(np.diag(cov) < 0):
        return "its covariance is no covariance (non-finite or negative variances)"
    return None


@dataclass(frozen=True)
class Publication:
    """A fused pose to send now: ``pose`` (camera in ``frame_id``) on the pose topics and, when
    ``tf_child_frame_id`` is set, as the transform ``frame_id`` → it."""

    pose: FusedPose
    frame_id: str
    tf_child_frame_id: str | None


class FusionSession:
    """Takes the node's inputs as plain data and says what to publish. ``clock_ns`` gives the
    time (ns, the clock of the messages' reception stamps) a sample has been taken in at."""

    def __init__(
        self,
        fusion: PoseFusion,
        fixed_frame: str,
        camera_frame: str,
        publish_tf: bool,
        clock_ns: Callable[[], int] = time.time_ns,
        max_backlog_ns: int = MAX_BACKLOG_NS,
    ) -> None:
        self.fusion = fusion
        self.fixed_frame = fixed_frame
        self.camera_frame = camera_frame
        self.publish_tf = publish_tf
        self._clock_ns = clock_ns
        self._max_backlog_ns = max_backlog_ns
        # A sample taken in while behind waits for the timer (the newest at most an interval late).
        self._unpublished = False
        # Why the last anchor was dropped ("" when it was taken).
        self.last_drop = ""
        self._orientation_seen = False

    def on_orientation(
        self,
        stamp_ns: int,
        q_world_from_imu_wxyz: np.ndarray,
        specific_force_imu_m_s2: np.ndarray,
        received_ns: int,
    ) -> Publication | None:
        """An orientation sample (w x y z) with the accelerometer's reading (phone_imu, m/s²)
        that arrived at ``received_ns`` (0: unknown, taken as now); the pose to publish for it,
        None when there is none yet, the node is behind, or the quaternion is no attitude (then
        it is ignored). Every valid sample goes into the fusion."""
        q = q_world_from_imu_wxyz
        if not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1.0) > UNIT_QUATERNION_TOLERANCE:
            return None
        self._orientation_seen = True
        force = specific_force_imu_m_s2
        # An all-zero reading is "not measured" (a publisher without an accelerometer).
        usable = bool(np.all(np.isfinite(force)) and np.any(force))
        self.fusion.add_orientation(stamp_ns, q, force if usable else None)
        now_ns = self._clock_ns()
        if now_ns - (received_ns or now_ns) > self._max_backlog_ns:
            self._unpublished = True
            return None
        return self._current()

    def on_timer(self) -> Publication | None:
        """The newest pose when a sample taken in while behind has not gone out yet."""
        return self._current() if self._unpublished else None

    def on_anchor(
        self,
        stamp_ns: int,
        r_map_from_cam: np.ndarray,
        p_map_cam_m: np.ndarray,
        covariance: np.ndarray,
        tracked: bool = False,
    ) -> bool:
        """A door fix (or, ``tracked``, a pose tracked from the fusion's prediction) of the image
        at ``stamp_ns``; covariance 6×6 (x y z rx ry rz). False when it is dropped —
        ``last_drop`` says why: no pose (non-finite, no rotation, a covariance that is no
        variance), older than the orientation buffer, or before any orientation."""
        problem = anchor_problem(r_map_from_cam, p_map_cam_m, covariance)
        if problem is not None:
            self.last_drop = f"absolute pose dropped: {problem}"
            return False
        if not self.fusion.add_anchor(stamp_ns, r_map_from_cam, p_map_cam_m, covariance, tracked):
            self.last_drop = (
                "absolute pose older than the orientation buffer (or before any IMU): dropped"
            )
            return False
        self.last_drop = ""
        return True

    def degraded(self, no_fix_s: float = NO_FIX_DEGRADED_S) -> str:
        """Why the fused pose is degraded ("" when it is not): no anchor yet while orientation
        comes in, or none for more than ``no_fix_s`` of data time."""
        fused = self.fusion.current()
        if fused is None:
            return "no fix yet: no fused pose" if self._orientation_seen else ""
        if fused.since_anchor_s > no_fix_s:
            return f"no fix for {fused.since_anchor_s:.1f} s (IMU only)"
        return ""

    def on_position(self, stamp_ns: int, position_map_m: np.ndarray) -> None:
        """The coarse position (map, m)."""
        self.fusion.add_coarse_position(stamp_ns, position_map_m)

    def _current(self) -> Publication | None:
        self._unpublished = False
        fused = self.fusion.current()
        if fused is None:
            return None
        return Publication(fused, self.fixed_frame, self.camera_frame if self.publish_tf else None)
