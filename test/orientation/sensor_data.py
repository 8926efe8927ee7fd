"""Simulated phone recordings for the orientation tests: the simulator's sensor models on a truth
trajectory, with each magnetometer reading on the first IMU row at or after it."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from cityar_render.phone_sensors import (
    NEXUS_5,
    PhoneModel,
    Trajectory,
    geomagnetic_field_map_t,
    simulate_imu,
    simulate_magnetometer,
)
from cityar_tracker.magnetic_model import HeadingCorrection, magnetic_reference
from cityar_tracker.orientation_filter import OrientationFilterConfig

CRS = "EPSG:25832"
AACHEN_LAT_DEG, AACHEN_LON_DEG, AACHEN_ALT_M = 50.7753, 6.0839, 200.0
DAY = dt.date(2026, 12, 14)


@dataclass(frozen=True)
class Recording:
    stamp_ns: np.ndarray
    gyro_radps: np.ndarray
    accel_mps2: np.ndarray
    mag_t: np.ndarray  # (N, 3), NaN rows where no new reading came
    truth_quat: np.ndarray  # wxyz map_from_imu at the IMU stamps


def hold_onto(imu_stamp_ns: np.ndarray, mag_stamp_ns: np.ndarray, field_t: np.ndarray):
    """Each IMU row gets the newest magnetometer reading at or before it, NaN when none is new."""
    idx = np.searchsorted(mag_stamp_ns, imu_stamp_ns, side="right") - 1
    rows = np.full((imu_stamp_ns.size, 3), np.nan)
    new = np.concatenate(([True], np.diff(idx) > 0)) & (idx >= 0)
    rows[new] = field_t[idx[new]]
    return rows


def record(
    traj: Trajectory,
    seed: int,
    phone: PhoneModel = NEXUS_5,
    indoor=None,
    ideal: bool = False,
) -> Recording:
    rng = np.random.default_rng(seed)
    field = geomagnetic_field_map_t(AACHEN_LAT_DEG, AACHEN_LON_DEG, AACHEN_ALT_M, DAY, CRS)
    imu = simulate_imu(traj, rng, phone, ideal=ideal)
    mag = simulate_magnetometer(traj, rng, field, phone, indoor=indoor, ideal=ideal)
    return Recording(
        imu.stamp_ns,
        imu.gyro_radps,
        imu.accel_mps2,
        hold_onto(imu.stamp_ns, mag.stamp_ns, mag.field_t),
        imu.quat_map_from_imu,
    )


def aachen_config(mode: str, **kw) -> OrientationFilterConfig:
    return OrientationFilterConfig(
        mode=mode,
        heading=HeadingCorrection.at(AACHEN_LAT_DEG, AACHEN_LON_DEG, CRS, DAY, AACHEN_ALT_M),
        mag_reference=magnetic_reference(AACHEN_LAT_DEG, AACHEN_LON_DEG, AACHEN_ALT_M, DAY),
        **kw,
    )


def angle_deg(quat_a: np.ndarray, quat_b: np.ndarray) -> np.ndarray:
    """Rotation angle between two (N, 4) wxyz arrays, degrees."""
    a = Rotation.from_quat(quat_a, scalar_first=True)
    b = Rotation.from_quat(quat_b, scalar_first=True)
    return np.degrees((a * b.inv()).magnitude())


def heading_deg(quat: np.ndarray) -> np.ndarray:
    """Heading of the phone's viewing direction (-z) in map, degrees counter-clockwise from East."""
    look = Rotation.from_quat(quat, scalar_first=True).apply([0.0, 0.0, -1.0])
    return np.degrees(np.arctan2(look[:, 1], look[:, 0]))


def relative_error_deg(est: np.ndarray, truth: np.ndarray, i0: int, i1: np.ndarray) -> np.ndarray:
    """The thesis's measure: the pose change from sample i0 to i1 estimated vs true, degrees."""
    e = Rotation.from_quat(est, scalar_first=True)
    t = Rotation.from_quat(truth, scalar_first=True)
    d_est = e[i1] * e[i0].inv()
    d_true = t[i1] * t[i0].inv()
    return np.degrees((d_est * d_true.inv()).magnitude())
