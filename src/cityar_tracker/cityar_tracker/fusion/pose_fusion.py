"""Fused camera pose (thesis 4.3.3, Fig 4.11): the optical pose is the anchor, the 6D orientation
filter carries the rotation from the anchor image's timestamp on.

The thesis found the optical pose too slow and intermittent to track with, and the offset between
the IMU's world frame and the model too variable to correct once; so every optical fix becomes a new
anchor ``t_map_from_cam(t_a)`` and the relative IMU rotation since ``t_a`` is applied to it:

    r_map_from_imu(t) = r_map_from_world · r_world_from_imu(t),
    r_map_from_world  = r_map_from_cam(t_a) · r_cam_from_imu · r_world_from_imu(t_a)ᵀ

where ``world`` is the orientation filter's own (6D: yaw-arbitrary) frame. The anchor image is
older than the newest IMU sample (detection latency), so orientation samples are buffered and
``r_world_from_imu(t_a)`` is interpolated at the image stamp; an anchor newer than the newest
sample (the filter's output is late too) waits for it.

Position: the anchors go through a Kalman filter of position and velocity, and the pose moves on
from the newest anchor at its velocity (a user walking at 1 m/s is otherwise lagged by the time
since the anchor image, 0.3–0.5 s here). With the accelerometer, the measured acceleration (the
specific force turned into map, less gravity) drives the filter's prediction and carries the pose
between anchors, so a user speeding up or stopping is followed too; without it the filter assumes
a constant velocity. A velocity the filter cannot tell from zero is shrunk toward it. Without a velocity, the
coarse position's change since the anchor moves it when a coarse source (GNSS/PDR) is given.

Rotation: both ``map`` and ``world`` have z up, so ``r_map_from_world`` is mostly a rotation about
z, the yaw offset. The optical yaw of one door fix scatters by degrees (a small, far quadrilateral)
while the offset only drifts with the gyro bias, so the anchors' yaws are averaged by their
covariance (a Kalman filter, random walk ``yaw_drift_rad_per_sqrt_s``, restarted by a jump). A
phone gyro's scale error (0.1–0.3 %) turns the offset by that share of every turn — 0.7° a full
turn, on the simulated look-around the largest error left after tracking — so the filter also
estimates the offset's change per radian the filter turned about its vertical
(``gyro_scale_prior``), learnt from the corrections anchors make after turns, and the pose turns by
it between anchors. The filter's gravity is off by up to 2° while the user walks (measured on the
door approach) where a near door's pose is good to 0.1°, so the small tilt between ``world`` and
``map`` is filtered the same way (random walk ``tilt_drift_rad_per_sqrt_s``): near, sharp anchors
correct it, far and loose ones barely move it. A frame taken while the phone turns counts less (its
rotation σ grows with the turn rate times ``anchor_timing_sigma_s``).

A new anchor close to the prediction (≤ ``jump_threshold``) is blended in over ``blend_s`` so the
overlay does not jump; a larger disagreement replaces the pose at once. Uncertainty grows with
the time since the anchor (gyro drift, walking). A pose tracked on the model's edges from this
fusion's own prediction (``tracked``) is taken as the new estimate, rotation and position together,
not filtered again. The parts: ``yaw_filter.YawFilter`` (yaw offset and gyro scale),
``motion_filter.MotionFilter`` (position and velocity), ``orientation_history`` (the buffered
samples), ``fusion_config.FusionConfig`` (the tuning of all). Frames and conventions:
docs/CONVENTIONS.md.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from cityar_tracker.fusion.angles import yaw_of
from cityar_tracker.fusion.fusion_config import FusionConfig
from cityar_tracker.fusion.motion_filter import MotionFilter
from cityar_tracker.fusion.orientation_history import OrientationHistory
from cityar_tracker.fusion.yaw_filter import YawFilter

__all__ = ["FusedPose", "FusionConfig", "PoseFusion"]


@dataclass(frozen=True)
class FusedPose:
    """Pose of ``camera_optical`` in ``map`` at ``stamp_ns``; covariance 6×6 (x y z rx ry rz)."""

    stamp_ns: int
    r_map_from_cam: np.ndarray
    p_map_cam_m: np.ndarray
    covariance: np.ndarray
    since_anchor_s: float


@dataclass
class _Anchor:
    stamp_ns: int
    r_map_from_world: Rotation
    p_map_cam_m: np.ndarray
    coarse_at_anchor_m: np.ndarray | None
    covariance: np.ndarray
    velocity_map_m_per_s: np.ndarray | None = None


class PoseFusion:
    """Anchor-plus-relative-rotation fusion. Feed orientation samples, anchors and coarse positions
    in any interleaving; ask for the pose at the newest orientation sample."""

    def __init__(self, r_cam_from_imu: np.ndarray, config: FusionConfig | None = None) -> None:
        self._r_cam_from_imu = Rotation.from_matrix(r_cam_from_imu)
        self._cfg = config or FusionConfig()
        self._orientation = OrientationHistory(self._cfg.buffer_s)
        self._camera_offset_ns = round(self._cfg.camera_time_offset_s * 1e9)
        self._anchor: _Anchor | None = None
        self._blend_from: tuple[Rotation, np.ndarray] | None = None
        self._blend_start_ns = 0
        self._blend_s = self._cfg.blend_s
        self._coarse: tuple[int, np.ndarray] | None = None
        self._yaw = YawFilter(self._cfg)
        self._motion = MotionFilter(self._orientation, self._cfg)
        # Anchors newer than the newest orientation sample, oldest first.
        self._waiting: deque[tuple[int, np.ndarray, np.ndarray, np.ndarray, bool]] = deque(maxlen=8)
        self._tilt: tuple[np.ndarray, float, int] | None = None
        self.anchors_accepted = 0
        self.anchors_rejected = 0

    @property
    def has_anchor(self) -> bool:
        return self._anchor is not None

    def add_orientation(
        self,
        stamp_ns: int,
        q_world_from_imu_wxyz: np.ndarray,
        specific_force_imu_m_s2: np.ndarray | None = None,
    ) -> None:
        """An orientation-filter sample, with the accelerometer's reading (phone_imu, m/s², the
        ROS convention: +g up at rest) when there is one; out-of-order or duplicate stamps are
        ignored."""
        if not self._orientation.add(stamp_ns, q_world_from_imu_wxyz, specific_force_imu_m_s2):
            return
        while self._waiting and self._waiting[0][0] <= stamp_ns:
            self._apply_anchor(*self._waiting.popleft())

    def add_coarse_position(self, stamp_ns: int, position_map_m: np.ndarray) -> None:
        """The newest coarse position (GNSS average / PDR) in map (m)."""
        self._coarse = (stamp_ns, np.asarray(position_map_m, dtype=np.float64))

    def add_anchor(
        self,
        stamp_ns: int,
        r_map_from_cam: np.ndarray,
        p_map_cam_m: np.ndarray,
        covariance: np.ndarray,
        tracked: bool = False,
    ) -> bool:
        """An optical pose of the image taken at ``stamp_ns`` (camera clock; the fusion works on
        the IMU's, ``camera_time_offset_s`` later); False when the stamp is older than
        the orientation buffer (the anchor cannot be related to the IMU and is dropped). An
        anchor newer than the newest orientation sample (the filter's output is late) waits for
        the orientation to reach its stamp.

        ``tracked``: the pose was tracked from this fusion's own prediction (model-edge
        tracking), so it already holds the prediction's information: it is taken as the new
        estimate instead of being averaged with it again — which would also filter its rotation
        and position apart, where the edges fix them together (a yaw traded against a sideways
        shift that fits the same lines)."""
        stamp_ns += self._camera_offset_ns
        if not self._orientation or stamp_ns < self._orientation.first_ns:
            self.anchors_rejected += 1
            return False
        if stamp_ns > self._orientation.last_ns:
            self._waiting.append((stamp_ns, r_map_from_cam, p_map_cam_m, covariance, tracked))
            return True
        self._apply_anchor(stamp_ns, r_map_from_cam, p_map_cam_m, covariance, tracked)
        return True

    def _apply_anchor(
        self,
        stamp_ns: int,
        r_map_from_cam: np.ndarray,
        p_map_cam_m: np.ndarray,
        covariance: np.ndarray,
        tracked: bool = False,
    ) -> None:
        r_world_from_imu = self._orientation.world_from_imu_at(stamp_ns)
        assert r_world_from_imu is not None  # add_anchor checked the stamp
        r_map_from_imu = Rotation.from_matrix(r_map_from_cam) * self._r_cam_from_imu
        anchor_offset = r_map_from_imu * r_world_from_imu.inv()
        anchor_yaw = yaw_of(anchor_offset)
        previous = self.current()
        # A frame taken while the phone turns is blurred and its stamp's error turns into a
        # rotation error: its rotation σ grows by the turn rate times the timing uncertainty.
        rate_rad_per_s = self._orientation.turn_rate_at(stamp_ns, self._cfg.turn_rate_window_s)
        rotation_variance = (
            np.diag(np.asarray(covariance, np.float64).reshape(6, 6))[3:]
            + (rate_rad_per_s * self._cfg.anchor_timing_sigma_s) ** 2
        )
        tilt = (anchor_offset * Rotation.from_euler("z", anchor_yaw).inv()).as_rotvec()[:2]
        tilt_variance = float(np.mean(rotation_variance[:2]))
        turned_rad = self._orientation.turned_at(stamp_ns)
        # A tracked pose is taken as it tracked; the correction it makes still teaches the
        # gyro's scale.
        yaw_rad = self._yaw.update(
            stamp_ns, turned_rad, anchor_yaw, float(rotation_variance[2]), adopt=tracked
        )
        if tracked:
            self._tilt = (tilt, max(tilt_variance, 1e-12), stamp_ns)
            r_map_from_world = anchor_offset
        else:
            filtered_tilt = self._filtered_tilt(stamp_ns, tilt, tilt_variance)
            r_map_from_world = Rotation.from_rotvec([*filtered_tilt, 0.0]) * Rotation.from_euler(
                "z", yaw_rad
            )
        position = np.asarray(p_map_cam_m, dtype=np.float64)
        self._anchor = _Anchor(
            stamp_ns=stamp_ns,
            r_map_from_world=r_map_from_world,
            p_map_cam_m=position,
            coarse_at_anchor_m=None if self._coarse is None else self._coarse[1].copy(),
            covariance=np.asarray(covariance, dtype=np.float64).reshape(6, 6),
        )
        self._blend_from = None
        # The velocity first: the blend below compares the prediction with the pose this anchor
        # gives now, extrapolated as it will be.
        fit = self._motion.fit(stamp_ns, position, self._anchor.covariance, r_map_from_world)
        # A tracked anchor holds the position it tracked: a velocity from tracked positions
        # (noisy by the tracker's rotation-for-position trade) and the accelerometer through a
        # turn (centripetal force, the filter's tilt error) moved a user who stood still by
        # 0.2 m/s in the look-around; a walker's motion comes from door fixes and the coarse
        # position.
        if fit is not None and not tracked:
            self._anchor.p_map_cam_m, self._anchor.velocity_map_m_per_s = fit
        if previous is not None:
            target = self.current()
            assert target is not None
            d_rot = (
                Rotation.from_matrix(previous.r_map_from_cam).inv()
                * Rotation.from_matrix(target.r_map_from_cam)
            ).magnitude()
            d_pos = float(np.linalg.norm(previous.p_map_cam_m - target.p_map_cam_m))
            jumped = d_pos > self._cfg.jump_threshold_m or d_rot > self._cfg.jump_threshold_rad
            if not jumped:
                # Hold the correction (previous ∘ target⁻¹) and fade it out over blend_s.
                corr_r = (
                    Rotation.from_matrix(previous.r_map_from_cam)
                    * Rotation.from_matrix(target.r_map_from_cam).inv()
                )
                self._blend_from = (corr_r, previous.p_map_cam_m - target.p_map_cam_m)
                self._blend_start_ns = self._orientation.last_ns
                self._blend_s = self._cfg.tracked_blend_s if tracked else self._cfg.blend_s
        self.anchors_accepted += 1

    def _filtered_tilt(
        self, stamp_ns: int, tilt_rad: np.ndarray, variance_rad2: float
    ) -> np.ndarray:
        """The tilt between the filter's world and map (rotation vector, x and y, rad) after an
        anchor's measurement of it (a scalar Kalman filter per axis, isotropic)."""
        if self._tilt is None:
            estimate, p, last_ns = np.zeros(2), self._cfg.tilt_prior_rad**2, stamp_ns
        else:
            estimate, p, last_ns = self._tilt
            p += self._cfg.tilt_drift_rad_per_sqrt_s**2 * abs(stamp_ns - last_ns) / 1e9
        gain = p / (p + max(variance_rad2, 1e-12))
        estimate = estimate + gain * (tilt_rad - estimate)
        self._tilt = (estimate, (1.0 - gain) * p, stamp_ns)
        return estimate

    def current(self) -> FusedPose | None:
        """The fused pose at the newest orientation sample; None before the first anchor."""
        if self._anchor is None or not self._orientation:
            return None
        a = self._anchor
        stamp_ns = self._orientation.last_ns
        r_world_from_imu = self._orientation.last_world_from_imu()
        r_map_from_world = a.r_map_from_world
        scale_var_turn = 0.0
        # The yaw filter was last updated by this anchor, at its stamp.
        turn = self._yaw.turn_since(self._orientation.last_turned_rad)
        if turn is not None:
            yaw_turn_rad, scale_var_turn = turn
            r_map_from_world = Rotation.from_rotvec([0.0, 0.0, yaw_turn_rad]) * r_map_from_world
        r_map_from_cam = r_map_from_world * r_world_from_imu * self._r_cam_from_imu.inv()
        p = a.p_map_cam_m.copy()
        dt = max(0.0, (stamp_ns - a.stamp_ns) / 1e9)
        have_coarse = a.coarse_at_anchor_m is not None and self._coarse is not None
        if a.velocity_map_m_per_s is not None:
            horizon_s = min(dt, self._cfg.velocity_horizon_s)
            p += a.velocity_map_m_per_s * horizon_s
            inertial_s = min(horizon_s, self._cfg.inertial_horizon_s)
            inertial = self._motion.inertial_motion(
                a.stamp_ns, a.stamp_ns + int(inertial_s * 1e9), a.r_map_from_world
            )
            if inertial is not None:
                # Past the integration window the velocity it reached carries on.
                p += inertial[0] + inertial[1] * (horizon_s - inertial_s)
        elif have_coarse:
            p += self._coarse[1] - a.coarse_at_anchor_m
        if self._blend_from is not None:
            w = 1.0 - (stamp_ns - self._blend_start_ns) / 1e9 / self._blend_s
            if w <= 0.0:
                self._blend_from = None
            else:
                corr_r, corr_p = self._blend_from
                r_map_from_cam = Rotation.from_rotvec(corr_r.as_rotvec() * w) * r_map_from_cam
                p = p + corr_p * w
        drift_p = (
            self._cfg.position_drift_m_per_s
            if have_coarse
            else self._cfg.position_drift_no_coarse_m_per_s
        )
        cov = a.covariance.copy()
        cov[:3, :3] += np.eye(3) * (drift_p * dt) ** 2
        cov[3:, 3:] += np.eye(3) * (self._cfg.rotation_drift_rad_per_s * dt) ** 2
        cov[5, 5] += scale_var_turn
        return FusedPose(
            stamp_ns=stamp_ns,
            r_map_from_cam=r_map_from_cam.as_matrix(),
            p_map_cam_m=p,
            covariance=cov,
            since_anchor_s=dt,
        )
