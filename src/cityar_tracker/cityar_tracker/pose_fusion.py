"""Fused camera pose (thesis 4.3.3, Fig 4.11): the optical pose is the anchor, the 6D orientation
filter carries the rotation from the anchor image's timestamp on.

The thesis found the optical pose too slow and intermittent to track with, and the offset between
the IMU's world frame and the model too variable to correct once; so every optical fix becomes a new
anchor ``t_map_from_cam(t_a)`` and the relative IMU rotation since ``t_a`` is applied to it:

    r_map_from_imu(t) = r_map_from_world · r_world_from_imu(t),
    r_map_from_world  = r_map_from_cam(t_a) · r_cam_from_imu · r_world_from_imu(t_a)ᵀ

where ``world`` is the orientation filter's own (6D: yaw-arbitrary) frame. The anchor image is
older than the newest IMU sample (detection latency), so orientation samples are buffered and
``r_world_from_imu(t_a)`` is interpolated at the image stamp. Position: the anchor's, moved by the
coarse position's change since the anchor when a coarse source (GNSS/PDR) is given.

Both ``map`` and the filter's ``world`` have z up, so ``r_map_from_world`` is a rotation about z:
the filter's gravity (accurate to a fraction of a degree) is trusted for tilt, and each anchor only
says the yaw offset. The optical yaw of a single door fix scatters by degrees (a small, far
quadrilateral), while the offset itself only drifts with the gyro bias, so consistent anchors are
averaged (circular mean, weights decaying with ``yaw_memory_s``).

A new anchor close to the prediction (≤ ``jump_threshold``) is blended in over ``blend_s`` so the
overlay does not jump; a larger disagreement restarts the average and replaces the pose at once.
Uncertainty grows with the time since the anchor (gyro drift, walking). Frames and conventions:
docs/CONVENTIONS.md.
"""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


@dataclass(frozen=True)
class FusionConfig:
    """Tuning of the fusion; rates are 1-σ growth per second since the anchor."""

    buffer_s: float = 10.0
    blend_s: float = 0.5
    jump_threshold_m: float = 0.5
    jump_threshold_rad: float = np.deg2rad(5.0)
    rotation_drift_rad_per_s: float = np.deg2rad(0.05)
    position_drift_m_per_s: float = 0.3
    # Without a coarse position source the camera may walk away from the anchor.
    position_drift_no_coarse_m_per_s: float = 0.7
    # Time constant (s) of the anchors' yaw average; 0 keeps only the newest anchor.
    yaw_memory_s: float = 20.0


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


class PoseFusion:
    """Anchor-plus-relative-rotation fusion. Feed orientation samples, anchors and coarse positions
    in any interleaving; ask for the pose at the newest orientation sample."""

    def __init__(self, r_cam_from_imu: np.ndarray, config: FusionConfig | None = None) -> None:
        self._r_cam_from_imu = Rotation.from_matrix(r_cam_from_imu)
        self._cfg = config or FusionConfig()
        self._stamps: deque[int] = deque()
        self._quats_xyzw: deque[np.ndarray] = deque()
        self._anchor: _Anchor | None = None
        self._blend_from: tuple[Rotation, np.ndarray] | None = None
        self._blend_start_ns = 0
        self._coarse: tuple[int, np.ndarray] | None = None
        self._yaw_sum = np.zeros(2)
        self.anchors_accepted = 0
        self.anchors_rejected = 0

    @property
    def has_anchor(self) -> bool:
        return self._anchor is not None

    def add_orientation(self, stamp_ns: int, q_world_from_imu_wxyz: np.ndarray) -> None:
        """An orientation-filter sample; out-of-order or duplicate stamps are ignored."""
        if self._stamps and stamp_ns <= self._stamps[-1]:
            return
        q = np.asarray(q_world_from_imu_wxyz, dtype=np.float64)
        self._stamps.append(stamp_ns)
        self._quats_xyzw.append(np.array([q[1], q[2], q[3], q[0]]))
        horizon = stamp_ns - int(self._cfg.buffer_s * 1e9)
        while self._stamps and self._stamps[0] < horizon:
            self._stamps.popleft()
            self._quats_xyzw.popleft()

    def add_coarse_position(self, stamp_ns: int, position_map_m: np.ndarray) -> None:
        """The newest coarse position (GNSS average / PDR) in map (m)."""
        self._coarse = (stamp_ns, np.asarray(position_map_m, dtype=np.float64))

    def _world_from_imu_at(self, stamp_ns: int) -> Rotation | None:
        if not self._stamps or stamp_ns < self._stamps[0] or stamp_ns > self._stamps[-1]:
            return None
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if self._stamps[i] == stamp_ns:
            return Rotation.from_quat(self._quats_xyzw[i])
        t0, t1 = self._stamps[i - 1], self._stamps[i]
        slerp = Slerp(
            [0.0, 1.0], Rotation.from_quat([self._quats_xyzw[i - 1], self._quats_xyzw[i]])
        )
        return slerp([(stamp_ns - t0) / (t1 - t0)])[0]

    def add_anchor(
        self,
        stamp_ns: int,
        r_map_from_cam: np.ndarray,
        p_map_cam_m: np.ndarray,
        covariance: np.ndarray,
    ) -> bool:
        """An optical pose of the image taken at ``stamp_ns``; False when no orientation sample
        brackets that stamp (the anchor cannot be related to the IMU and is dropped)."""
        r_world_from_imu = self._world_from_imu_at(stamp_ns)
        if r_world_from_imu is None:
            self.anchors_rejected += 1
            return False
        r_map_from_imu = Rotation.from_matrix(r_map_from_cam) * self._r_cam_from_imu
        anchor_yaw = _yaw_of(r_map_from_imu * r_world_from_imu.inv())
        previous = self.current()
        r_map_from_world = Rotation.from_euler(
            "z", self._average_yaw(stamp_ns, anchor_yaw, previous)
        )
        self._anchor = _Anchor(
            stamp_ns=stamp_ns,
            r_map_from_world=r_map_from_world,
            p_map_cam_m=np.asarray(p_map_cam_m, dtype=np.float64),
            coarse_at_anchor_m=None if self._coarse is None else self._coarse[1].copy(),
            covariance=np.asarray(covariance, dtype=np.float64).reshape(6, 6),
        )
        self._blend_from = None
        if previous is not None:
            target = self.current()
            assert target is not None
            d_rot = (
                Rotation.from_matrix(previous.r_map_from_cam).inv()
                * Rotation.from_matrix(target.r_map_from_cam)
            ).magnitude()
            d_pos = float(np.linalg.norm(previous.p_map_cam_m - target.p_map_cam_m))
            if d_pos <= self._cfg.jump_threshold_m and d_rot <= self._cfg.jump_threshold_rad:
                # Hold the correction (previous ∘ target⁻¹) and fade it out over blend_s.
                corr_r = (
                    Rotation.from_matrix(previous.r_map_from_cam)
                    * Rotation.from_matrix(target.r_map_from_cam).inv()
                )
                self._blend_from = (corr_r, previous.p_map_cam_m - target.p_map_cam_m)
                self._blend_start_ns = self._stamps[-1]
        self.anchors_accepted += 1
        return True

    def _average_yaw(self, stamp_ns: int, yaw: float, previous: FusedPose | None) -> float:
        """The yaw offset (rad) after folding in an anchor's; a jump restarts the average."""
        a = self._anchor
        if a is not None and previous is not None and self._cfg.yaw_memory_s > 0:
            mean = _yaw_of(a.r_map_from_world)
            if abs(_wrap(yaw - mean)) <= self._cfg.jump_threshold_rad:
                decay = np.exp(-abs(stamp_ns - a.stamp_ns) / 1e9 / self._cfg.yaw_memory_s)
                self._yaw_sum *= decay
                self._yaw_sum += np.array([np.sin(yaw), np.cos(yaw)])
                return float(np.arctan2(*self._yaw_sum))
        self._yaw_sum = np.array([np.sin(yaw), np.cos(yaw)])
        return yaw

    def current(self) -> FusedPose | None:
        """The fused pose at the newest orientation sample; None before the first anchor."""
        if self._anchor is None or not self._stamps:
            return None
        a = self._anchor
        stamp_ns = self._stamps[-1]
        r_world_from_imu = Rotation.from_quat(self._quats_xyzw[-1])
        r_map_from_cam = a.r_map_from_world * r_world_from_imu * self._r_cam_from_imu.inv()
        p = a.p_map_cam_m.copy()
        have_coarse = a.coarse_at_anchor_m is not None and self._coarse is not None
        if have_coarse:
            p += self._coarse[1] - a.coarse_at_anchor_m
        if self._blend_from is not None:
            w = 1.0 - (stamp_ns - self._blend_start_ns) / 1e9 / self._cfg.blend_s
            if w <= 0.0:
                self._blend_from = None
            else:
                corr_r, corr_p = self._blend_from
                r_map_from_cam = Rotation.from_rotvec(corr_r.as_rotvec() * w) * r_map_from_cam
                p = p + corr_p * w
        dt = max(0.0, (stamp_ns - a.stamp_ns) / 1e9)
        drift_p = (
            self._cfg.position_drift_m_per_s
            if have_coarse
            else self._cfg.position_drift_no_coarse_m_per_s
        )
        cov = a.covariance.copy()
        cov[:3, :3] += np.eye(3) * (drift_p * dt) ** 2
        cov[3:, 3:] += np.eye(3) * (self._cfg.rotation_drift_rad_per_s * dt) ** 2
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


def _wrap(angle_rad: float) -> float:
    return float(np.arctan2(np.sin(angle_rad), np.cos(angle_rad)))
