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
not filtered again. Frames and conventions: docs/CONVENTIONS.md.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from cityar_ros.quaternion import multiply_wxyz


@dataclass(frozen=True)
class FusionConfig:
    """Tuning of the fusion; rates are 1-σ growth per second since the anchor."""

    buffer_s: float = 10.0
    blend_s: float = 0.5
    # A tracked anchor's correction is small and comes every few frames: faded in faster.
    tracked_blend_s: float = 0.1
    jump_threshold_m: float = 0.5
    jump_threshold_rad: float = np.deg2rad(5.0)
    rotation_drift_rad_per_s: float = np.deg2rad(0.05)
    position_drift_m_per_s: float = 0.3
    # Without a coarse position source the camera may walk away from the anchor.
    position_drift_no_coarse_m_per_s: float = 0.7
    # Random walk of the 6D filter's yaw against map (its gyro bias left over).
    yaw_drift_rad_per_sqrt_s: float = np.deg2rad(0.1)
    # The yaw offset's change per radian turned (the gyro's scale error about the vertical, sign
    # reversed): prior σ, and a random walk (1/√s) for the posture changing which axes carry it.
    gyro_scale_prior: float = 0.003
    gyro_scale_drift_per_sqrt_s: float = 2e-5
    # χ² (1 dof) beyond which an anchor's yaw innovation does not teach the scale (99.7 %).
    scale_gate_chi2: float = 9.0
    # Timing uncertainty of an anchor's image (exposure, rolling shutter, stamp jitter; s): its
    # rotation σ grows by the turn rate (measured over ±turn_rate_window_s) times this.
    anchor_timing_sigma_s: float = 0.02
    turn_rate_window_s: float = 0.05
    # Random walk of the orientation filter's tilt error, and its prior σ.
    tilt_drift_rad_per_sqrt_s: float = np.deg2rad(1.0)
    tilt_prior_rad: float = np.deg2rad(1.0)
    # The anchors' positions go through a constant-velocity Kalman filter (white acceleration
    # of σ ``walking_accel_m_per_s2``; measurement σ from the anchor's covariance, at least
    # ``min_anchor_sigma_m``); its velocity, capped at ``max_speed_m_per_s``, carries the pose at
    # most ``velocity_horizon_s`` past the newest anchor (then the pose holds, or follows the
    # coarse position). A velocity is used once ``min_velocity_anchors`` anchors are in.
    walking_accel_m_per_s2: float = 0.6
    # With the accelerometer (specific force, phone_imu) the filter predicts with the measured
    # acceleration instead; what is left is its error (bias, the filter's tilt), σ this.
    imu_accel_sigma_m_per_s2: float = 1.0
    # The accelerometer is integrated over at most this long (s) and not while the phone turns
    # faster than this (rad/s); beyond, the constant-velocity model.
    inertial_horizon_s: float = 1.0
    inertial_max_turn_rate_rad_per_s: float = 1.0
    gravity_m_per_s2: float = 9.80665
    min_anchor_sigma_m: float = 0.01
    max_speed_m_per_s: float = 2.5
    velocity_horizon_s: float = 1.0
    min_velocity_anchors: int = 3
    # χ² (3 dof) beyond which an anchor's position is an outlier to the motion filter (99.9 %).
    motion_gate_chi2: float = 16.3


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


@dataclass(frozen=True)
class _YawState:
    """The yaw offset of ``map`` from the filter's world at ``stamp_ns`` (rad) and its change
    per radian the filter turned about its vertical since (``scale``), with their 2×2
    covariance; ``turned_rad``: the filter's accumulated turn at ``stamp_ns``."""

    stamp_ns: int
    turned_rad: float
    offset_rad: float
    scale: float
    covariance: np.ndarray


@dataclass(frozen=True)
class _MotionState:
    """The constant-velocity filter at ``stamp_ns``: position and velocity (map) and, per axis,
    the covariance entries (pp m², pv m²/s, vv m²/s²); ``n`` anchors filtered."""

    stamp_ns: int
    p: np.ndarray
    v: np.ndarray
    pp: np.ndarray
    pv: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vv: np.ndarray = field(default_factory=lambda: np.full(3, 1.0))
    n: int = 1


class PoseFusion:
    """Anchor-plus-relative-rotation fusion. Feed orientation samples, anchors and coarse positions
    in any interleaving; ask for the pose at the newest orientation sample."""

    def __init__(self, r_cam_from_imu: np.ndarray, config: FusionConfig | None = None) -> None:
        self._r_cam_from_imu = Rotation.from_matrix(r_cam_from_imu)
        self._cfg = config or FusionConfig()
        self._stamps: deque[int] = deque()
        self._quats_wxyz: deque[np.ndarray] = deque()
        # Specific force in the filter's world frame per sample (m/s², NaN when not given).
        self._forces_world: deque[np.ndarray] = deque()
        self._anchor: _Anchor | None = None
        self._blend_from: tuple[Rotation, np.ndarray] | None = None
        self._blend_start_ns = 0
        self._blend_s = self._cfg.blend_s
        self._coarse: tuple[int, np.ndarray] | None = None
        # The filter's turn about its vertical accumulated per sample (rad, unwrapped).
        self._turned_rad: deque[float] = deque()
        self._yaw: _YawState | None = None
        self._motion: _MotionState | None = None
        self._motion_outliers = 0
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
        if self._stamps and stamp_ns <= self._stamps[-1]:
            return
        q = np.asarray(q_world_from_imu_wxyz, dtype=np.float64)
        self._turned_rad.append(
            self._turned_rad[-1] + _world_z_turn(self._quats_wxyz[-1], q)
            if self._quats_wxyz
            else 0.0
        )
        self._stamps.append(stamp_ns)
        self._quats_wxyz.append(q)
        self._forces_world.append(
            np.full(3, np.nan)
            if specific_force_imu_m_s2 is None
            else Rotation.from_quat(q, scalar_first=True).apply(
                np.asarray(specific_force_imu_m_s2, float)
            )
        )
        horizon = stamp_ns - int(self._cfg.buffer_s * 1e9)
        while self._stamps and self._stamps[0] < horizon:
            self._stamps.popleft()
            self._quats_wxyz.popleft()
            self._forces_world.popleft()
            self._turned_rad.popleft()
        while self._waiting and self._waiting[0][0] <= stamp_ns:
            self._apply_anchor(*self._waiting.popleft())

    def add_coarse_position(self, stamp_ns: int, position_map_m: np.ndarray) -> None:
        """The newest coarse position (GNSS average / PDR) in map (m)."""
        self._coarse = (stamp_ns, np.asarray(position_map_m, dtype=np.float64))

    def _world_from_imu_at(self, stamp_ns: int) -> Rotation | None:
        if not self._stamps or stamp_ns < self._stamps[0] or stamp_ns > self._stamps[-1]:
            return None
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if self._stamps[i] == stamp_ns:
            return Rotation.from_quat(self._quats_wxyz[i], scalar_first=True)
        t0, t1 = self._stamps[i - 1], self._stamps[i]
        slerp = Slerp(
            [0.0, 1.0],
            Rotation.from_quat([self._quats_wxyz[i - 1], self._quats_wxyz[i]], scalar_first=True),
        )
        return slerp([(stamp_ns - t0) / (t1 - t0)])[0]

    def _turned_at(self, stamp_ns: int) -> float:
        """The filter's accumulated turn about its vertical at ``stamp_ns`` (rad), interpolated;
        ``stamp_ns`` within the buffer."""
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if self._stamps[i] == stamp_ns:
            return self._turned_rad[i]
        t0, t1 = self._stamps[i - 1], self._stamps[i]
        w = (stamp_ns - t0) / (t1 - t0)
        return (1.0 - w) * self._turned_rad[i - 1] + w * self._turned_rad[i]

    def add_anchor(
        self,
        stamp_ns: int,
        r_map_from_cam: np.ndarray,
        p_map_cam_m: np.ndarray,
        covariance: np.ndarray,
        tracked: bool = False,
    ) -> bool:
        """An optical pose of the image taken at ``stamp_ns``; False when the stamp is older than
        the orientation buffer (the anchor cannot be related to the IMU and is dropped). An
        anchor newer than the newest orientation sample (the filter's output is late) waits for
        the orientation to reach its stamp.

        ``tracked``: the pose was tracked from this fusion's own prediction (model-edge
        tracking), so it already holds the prediction's information: it is taken as the new
        estimate instead of being averaged with it again — which would also filter its rotation
        and position apart, where the edges fix them together (a yaw traded against a sideways
        shift that fits the same lines)."""
        if not self._stamps or stamp_ns < self._stamps[0]:
            self.anchors_rejected += 1
            return False
        if stamp_ns > self._stamps[-1]:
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
        r_world_from_imu = self._world_from_imu_at(stamp_ns)
        assert r_world_from_imu is not None  # add_anchor checked the stamp
        r_map_from_imu = Rotation.from_matrix(r_map_from_cam) * self._r_cam_from_imu
        anchor_offset = r_map_from_imu * r_world_from_imu.inv()
        anchor_yaw = _yaw_of(anchor_offset)
        previous = self.current()
        # A frame taken while the phone turns is blurred and its stamp's error turns into a
        # rotation error: its rotation σ grows by the turn rate times the timing uncertainty.
        rate_rad_per_s = self._turn_rate_at(stamp_ns)
        rotation_variance = (
            np.diag(np.asarray(covariance, np.float64).reshape(6, 6))[3:]
            + (rate_rad_per_s * self._cfg.anchor_timing_sigma_s) ** 2
        )
        tilt = (anchor_offset * Rotation.from_euler("z", anchor_yaw).inv()).as_rotvec()[:2]
        tilt_variance = float(np.mean(rotation_variance[:2]))
        if tracked:
            # Taken as it tracked; the correction it makes still teaches the gyro's scale.
            self._filtered_yaw(stamp_ns, anchor_yaw, float(rotation_variance[2]), previous)
            self._yaw = dataclasses.replace(self._yaw, offset_rad=anchor_yaw)
            self._tilt = (tilt, max(tilt_variance, 1e-12), stamp_ns)
            r_map_from_world = anchor_offset
        else:
            yaw = Rotation.from_euler(
                "z", self._filtered_yaw(stamp_ns, anchor_yaw, float(rotation_variance[2]), previous)
            )
            filtered_tilt = self._filtered_tilt(stamp_ns, tilt, tilt_variance)
            r_map_from_world = Rotation.from_rotvec([*filtered_tilt, 0.0]) * yaw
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
        fit = self._motion_fit(stamp_ns, position, self._anchor.covariance)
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
                self._blend_start_ns = self._stamps[-1]
                self._blend_s = self._cfg.tracked_blend_s if tracked else self._cfg.blend_s
        self.anchors_accepted += 1

    def _inertial_motion(
        self, start_ns: int, end_ns: int, r_map_from_world: Rotation
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Displacement (m) and velocity change (m/s) in map from the accelerometer over
        (start, end]: the specific force turned into map, less gravity, integrated twice; None
        where a sample lacks it. Over the second or so between anchors its bias and the filter's
        tilt cost centimetres; the anchors correct the rest."""
        if end_ns <= start_ns:
            return np.zeros(3), np.zeros(3)
        if end_ns - start_ns > self._cfg.inertial_horizon_s * 1e9:
            return None
        lo = bisect.bisect_right(self._stamps, start_ns)
        hi = bisect.bisect_right(self._stamps, end_ns)
        if lo == 0 or hi <= lo:
            return None
        stamps = np.array([start_ns] + [self._stamps[i] for i in range(lo, hi)], np.int64)
        forces = np.array([self._forces_world[i] for i in range(lo, hi)])
        if not np.all(np.isfinite(forces)):
            return None
        dt = np.diff(stamps) / 1e9
        # While the phone turns fast the filter's gravity lags by degrees (3–4° at the start of
        # a 90°/s turn, measured): that leak, integrated twice, is worse than no acceleration.
        turns = Rotation.from_quat(
            [self._quats_wxyz[i] for i in range(lo - 1, hi)], scalar_first=True
        )
        if len(turns) > 1:
            rates = (turns[:-1].inv() * turns[1:]).magnitude() / np.maximum(dt, 1e-6)
            if float(np.max(rates)) > self._cfg.inertial_max_turn_rate_rad_per_s:
                return None
        accel = r_map_from_world.apply(forces) - np.array([0.0, 0.0, self._cfg.gravity_m_per_s2])
        dv = np.cumsum(accel * dt[:, None], axis=0)
        v_before = np.vstack([np.zeros(3), dv[:-1]])
        dp = np.sum(v_before * dt[:, None] + 0.5 * accel * dt[:, None] ** 2, axis=0)
        return dp, dv[-1]

    def _motion_fit(
        self, stamp_ns: int, position_map_m: np.ndarray, covariance: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The anchor's position through the constant-velocity filter (map): the filtered
        position at ``stamp_ns`` (m) and the velocity (m/s), so that the pose does not lag a
        walking user by the time since the anchor image; None until enough anchors are in."""
        variance_m2 = np.maximum(np.diag(covariance)[:3], self._cfg.min_anchor_sigma_m**2)
        state = self._motion
        if state is None or stamp_ns <= state.stamp_ns:
            self._motion = _MotionState(stamp_ns, position_map_m.copy(), np.zeros(3), variance_m2)
            return None
        dt = (stamp_ns - state.stamp_ns) / 1e9
        # Per axis, state (p, v): predict with F = [[1, dt], [0, 1]] and the measured
        # acceleration when there is one, else white acceleration.
        inertial = (
            None
            if self._anchor is None
            else self._inertial_motion(state.stamp_ns, stamp_ns, self._anchor.r_map_from_world)
        )
        p = state.p + state.v * dt
        v = state.v
        if inertial is None:
            q = self._cfg.walking_accel_m_per_s2**2
        else:
            q = self._cfg.imu_accel_sigma_m_per_s2**2
            p, v = p + inertial[0], v + inertial[1]
        pp = state.pp + 2 * dt * state.pv + dt**2 * state.vv + q * dt**4 / 4
        pv = state.pv + dt * state.vv + q * dt**3 / 2
        vv = state.vv + q * dt**2
        innovation = position_map_m - p
        # An anchor far outside the prediction (a smeared frame, a wrong door) would throw the
        # velocity, and the pose with it, for the next second: gated, unless the outliers keep
        # coming — then the user did move that way, and the filter starts over there.
        distance2 = float(np.sum(innovation**2 / (pp + variance_m2)))
        if distance2 > self._cfg.motion_gate_chi2 and self._motion_outliers < 2:
            # The prediction stands in for the anchor's position; the filter is left as it was.
            self._motion_outliers += 1
            if state.n < self._cfg.min_velocity_anchors:
                return None
            return p, self._usable_velocity(v, vv)
        if distance2 > self._cfg.motion_gate_chi2:
            self._motion = _MotionState(stamp_ns, position_map_m.copy(), np.zeros(3), variance_m2)
            self._motion_outliers = 0
            return None
        self._motion_outliers = 0
        gain_p, gain_v = pp / (pp + variance_m2), pv / (pp + variance_m2)
        self._motion = _MotionState(
            stamp_ns,
            p + gain_p * innovation,
            v + gain_v * innovation,
            (1 - gain_p) * pp,
            (1 - gain_p) * pv,
            vv - gain_v * pv,
            state.n + 1,
        )
        if self._motion.n < self._cfg.min_velocity_anchors:
            return None
        return self._motion.p.copy(), self._usable_velocity(self._motion.v, self._motion.vv)

    def _usable_velocity(self, v_m_per_s: np.ndarray, vv: np.ndarray) -> np.ndarray:
        """The filter's velocity, shrunk where it cannot be told from zero and capped."""
        velocity = np.array(v_m_per_s, dtype=np.float64)
        speed = float(np.linalg.norm(velocity))
        # Shrink a velocity the filter cannot tell from zero (a user standing, noisy anchors):
        # extrapolating noise moves the pose more than it helps.
        variance = float(np.mean(vv))
        if speed**2 > 0:
            velocity *= max(0.0, 1.0 - variance / speed**2)
            speed = float(np.linalg.norm(velocity))
        if speed > self._cfg.max_speed_m_per_s:
            velocity *= self._cfg.max_speed_m_per_s / speed
        return velocity

    def _turn_rate_at(self, stamp_ns: int) -> float:
        """The phone's rotation rate (rad/s) around ``stamp_ns``, from the buffered orientation
        over ±``turn_rate_window_s``."""
        half = int(self._cfg.turn_rate_window_s * 1e9)
        before = self._world_from_imu_at(max(stamp_ns - half, self._stamps[0]))
        after = self._world_from_imu_at(min(stamp_ns + half, self._stamps[-1]))
        span_s = (
            min(stamp_ns + half, self._stamps[-1]) - max(stamp_ns - half, self._stamps[0])
        ) / 1e9
        if before is None or after is None or span_s <= 0:
            return 0.0
        return float((before.inv() * after).magnitude()) / span_s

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

    def _filtered_yaw(
        self, stamp_ns: int, yaw_rad: float, variance_rad2: float, previous: FusedPose | None
    ) -> float:
        """The yaw offset (rad) after an anchor's measurement of it: a Kalman filter of the offset
        and its change per radian turned (random walks ``yaw_drift_rad_per_sqrt_s``,
        ``gyro_scale_drift_per_sqrt_s``), so sharp anchors weigh more than loose ones; a
        disagreement beyond the jump threshold (or no pose yet) restarts the offset there, the
        scale kept."""
        variance_rad2 = max(variance_rad2, 1e-12)
        turned = self._turned_at(stamp_ns)
        state = self._yaw
        if state is not None and previous is not None:
            d_turn = turned - state.turned_rad
            dt_s = abs(stamp_ns - state.stamp_ns) / 1e9
            f = np.array([[1.0, d_turn], [0.0, 1.0]])
            p = f @ state.covariance @ f.T + np.diag(
                [
                    self._cfg.yaw_drift_rad_per_sqrt_s**2 * dt_s,
                    self._cfg.gyro_scale_drift_per_sqrt_s**2 * dt_s,
                ]
            )
            predicted = state.offset_rad + state.scale * d_turn
            innovation = _wrap(yaw_rad - predicted)
            if abs(innovation) <= self._cfg.jump_threshold_rad:
                total = p[0, 0] + variance_rad2
                if innovation**2 > self._cfg.scale_gate_chi2 * total:
                    # Beyond what the scale's uncertainty explains (a wrong door, a smeared
                    # track): 4° after a quarter turn would teach it 0.6 %, 2° a turn from
                    # then on. Uncorrelated, the offset alone takes it, as without a scale.
                    p = np.diag(np.diag(p))
                gain = p[:, 0] / total
                self._yaw = _YawState(
                    stamp_ns,
                    turned,
                    _wrap(predicted + gain[0] * innovation),
                    state.scale + gain[1] * innovation,
                    p - np.outer(gain, p[0]),
                )
                return self._yaw.offset_rad
        scale, scale_var = (
            (0.0, self._cfg.gyro_scale_prior**2)
            if state is None
            else (state.scale, float(state.covariance[1, 1]))
        )
        self._yaw = _YawState(stamp_ns, turned, yaw_rad, scale, np.diag([variance_rad2, scale_var]))
        return yaw_rad

    def current(self) -> FusedPose | None:
        """The fused pose at the newest orientation sample; None before the first anchor."""
        if self._anchor is None or not self._stamps:
            return None
        a = self._anchor
        stamp_ns = self._stamps[-1]
        r_world_from_imu = Rotation.from_quat(self._quats_wxyz[-1], scalar_first=True)
        r_map_from_world = a.r_map_from_world
        scale_var_turn = 0.0
        if self._yaw is not None:
            # The yaw state was last set by this anchor, at its stamp.
            d_turn = self._turned_rad[-1] - self._yaw.turned_rad
            r_map_from_world = Rotation.from_rotvec([0.0, 0.0, self._yaw.scale * d_turn]) * (
                r_map_from_world
            )
            scale_var_turn = float(self._yaw.covariance[1, 1]) * d_turn**2
        r_map_from_cam = r_map_from_world * r_world_from_imu * self._r_cam_from_imu.inv()
        p = a.p_map_cam_m.copy()
        dt = max(0.0, (stamp_ns - a.stamp_ns) / 1e9)
        have_coarse = a.coarse_at_anchor_m is not None and self._coarse is not None
        if a.velocity_map_m_per_s is not None:
            horizon_s = min(dt, self._cfg.velocity_horizon_s)
            p += a.velocity_map_m_per_s * horizon_s
            inertial_s = min(horizon_s, self._cfg.inertial_horizon_s)
            inertial = self._inertial_motion(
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


def _yaw_of(r: Rotation) -> float:
    """Rotation about z (rad) of a rotation between two z-up frames (its x axis's azimuth)."""
    m = r.as_matrix()
    return float(np.arctan2(m[1, 0], m[0, 0]))


def _world_z_turn(q0_wxyz: np.ndarray, q1_wxyz: np.ndarray) -> float:
    """The turn about the world's z from attitude q0 to q1 (world_from_body, rad): the twist
    about z of q1·q0⁻¹ (once per orientation sample)."""
    w0, x0, y0, z0 = q0_wxyz
    w, _, _, z = multiply_wxyz(q1_wxyz, (w0, -x0, -y0, -z0))
    return _wrap(2.0 * math.atan2(z, w))


def _wrap(angle_rad: float) -> float:
    return float(np.arctan2(np.sin(angle_rad), np.cos(angle_rad)))
