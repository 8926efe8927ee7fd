"""The pose fusion's tuning, in one place for ``PoseFusion`` and the filters it composes
(``YawFilter``, ``MotionFilter``): one threshold, one field, so that the fusion and a filter
cannot disagree on it (the jump threshold both restarts the yaw filter and replaces the pose)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FusionConfig:
    """Tuning of the fusion; rates are 1-σ growth per second since the anchor."""

    buffer_s: float = 10.0
    # The IMU clock minus the camera clock at one instant (s): an anchor image stamped t is
    # related to the orientation at t + this. Where the camera's stamps are late (a capture
    # pipeline stamping frames when they reach it), the orientation they get is too late by as
    # much, and a turning phone's anchor is off by the turn rate times it.
    camera_time_offset_s: float = 0.0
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
    # coarse position). A velocity is used once ``min_velocity_anchors`` anchors are in: two,
    # since the door approaches of unseen models give a fix a second or less and the walker
    # would be held still until the third (replayed offline on the graph's own fixes, 0.3 s
    # late, five recordings: fused position error mean 0.16–0.60 → 0.13–0.48 m, p95 0.35–1.29
    # → 0.30–1.16 m, every recording better; the filter shrinks a velocity it cannot tell from
    # zero, so a user standing still is not moved).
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
    min_velocity_anchors: int = 2
    # χ² (3 dof) beyond which an anchor's position is an outlier to the motion filter (99.9 %).
    motion_gate_chi2: float = 16.3
