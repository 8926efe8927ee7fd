"""The camera's position and velocity in ``map``, filtered over the anchors' positions, so that
the pose does not lag a walking user by the anchor image's latency (0.3–0.5 s here).

Per axis a Kalman filter of position and velocity: with the accelerometer, the measured
acceleration (the specific force turned into map, less gravity) drives the prediction, so a user
speeding up or stopping is followed; without it (or while the phone turns fast, or over more
than ``inertial_horizon_s``) white acceleration of σ ``walking_accel_m_per_s2``. An anchor far
outside the prediction (``motion_gate_chi2``) is gated, unless such anchors keep coming; a
velocity the filter cannot tell from zero is shrunk toward it and capped at
``max_speed_m_per_s``. Config: ``FusionConfig``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from cityar_tracker.fusion.fusion_config import FusionConfig
from cityar_tracker.fusion.orientation_history import OrientationHistory


@dataclass(frozen=True)
class MotionState:
    """The filter at ``stamp_ns``: position (m) and velocity (m/s) in map and, per axis, the
    covariance entries (pp m², pv m²/s, vv m²/s²); ``n`` anchors filtered."""

    stamp_ns: int
    p: np.ndarray
    v: np.ndarray
    pp: np.ndarray
    pv: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vv: np.ndarray = field(default_factory=lambda: np.full(3, 1.0))
    n: int = 1


class MotionFilter:
    """Feed the anchors' positions in stamp order; the accelerometer comes from ``orientation``,
    the history the fusion keeps."""

    def __init__(self, orientation: OrientationHistory, config: FusionConfig | None = None) -> None:
        self._orientation = orientation
        self._cfg = config or FusionConfig()
        self._state: MotionState | None = None
        self._outliers = 0

    @property
    def state(self) -> MotionState | None:
        """The filter after the last anchor it took; None before the first."""
        return self._state

    def inertial_motion(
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
        span = self._orientation.span(start_ns, end_ns)
        if span is None:
            return None
        forces = span.forces_world_m_s2
        if not np.all(np.isfinite(forces)):
            return None
        dt = np.diff(span.stamps_ns) / 1e9
        # While the phone turns fast the filter's gravity lags by degrees (3–4° at the start of
        # a 90°/s turn, measured): that leak, integrated twice, is worse than no acceleration.
        turns = Rotation.from_quat(span.q_world_from_imu_wxyz, scalar_first=True)
        if len(turns) > 1:
            rates = (turns[:-1].inv() * turns[1:]).magnitude() / np.maximum(dt, 1e-6)
            if float(np.max(rates)) > self._cfg.inertial_max_turn_rate_rad_per_s:
                return None
        accel = r_map_from_world.apply(forces) - np.array([0.0, 0.0, self._cfg.gravity_m_per_s2])
        dv = np.cumsum(accel * dt[:, None], axis=0)
        v_before = np.vstack([np.zeros(3), dv[:-1]])
        dp = np.sum(v_before * dt[:, None] + 0.5 * accel * dt[:, None] ** 2, axis=0)
        return dp, dv[-1]

    def fit(
        self,
        stamp_ns: int,
        position_map_m: np.ndarray,
        covariance: np.ndarray,
        r_map_from_world: Rotation,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """An anchor's position (map, m; ``covariance`` its 6×6, position block first) through
        the filter: the filtered position at ``stamp_ns`` (m) and the velocity (m/s); None until
        ``min_velocity_anchors`` anchors are in. ``r_map_from_world`` turns the accelerometer's
        readings into map. An anchor not newer than the last restarts the filter."""
        variance_m2 = np.maximum(np.diag(covariance)[:3], self._cfg.min_anchor_sigma_m**2)
        state = self._state
        if state is None or stamp_ns <= state.stamp_ns:
            self._state = MotionState(stamp_ns, position_map_m.copy(), np.zeros(3), variance_m2)
            return None
        dt = (stamp_ns - state.stamp_ns) / 1e9
        # Per axis, state (p, v): predict with F = [[1, dt], [0, 1]] and the measured
        # acceleration when there is one, else white acceleration.
        inertial = self.inertial_motion(state.stamp_ns, stamp_ns, r_map_from_world)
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
        if distance2 > self._cfg.motion_gate_chi2 and self._outliers < 2:
            # The prediction stands in for the anchor's position; the filter is left as it was.
            self._outliers += 1
            if state.n < self._cfg.min_velocity_anchors:
                return None
            return p, self._usable_velocity(v, vv)
        if distance2 > self._cfg.motion_gate_chi2:
            self._state = MotionState(stamp_ns, position_map_m.copy(), np.zeros(3), variance_m2)
            self._outliers = 0
            return None
        self._outliers = 0
        gain_p, gain_v = pp / (pp + variance_m2), pv / (pp + variance_m2)
        self._state = MotionState(
            stamp_ns,
            p + gain_p * innovation,
            v + gain_v * innovation,
            (1 - gain_p) * pp,
            (1 - gain_p) * pv,
            vv - gain_v * pv,
            state.n + 1,
        )
        if self._state.n < self._cfg.min_velocity_anchors:
            return None
        return self._state.p.copy(), self._usable_velocity(self._state.v, self._state.vv)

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
