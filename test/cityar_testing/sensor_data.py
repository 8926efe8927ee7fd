"""Simulated phone recordings for the orientation tests: the simulator's sensor models on a truth
trajectory, with each magnetometer reading on the first IMU row after it."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from cityar_sim.phone_sensors import (
    NEXUS_5,
    PhoneModel,
    Trajectory,
    geomagnetic_field_map_t,
    simulate_imu,
    simulate_magnetometer,
)
from cityar_tracker.orientation.magnetic_model import HeadingCorrection, magnetic_reference
from cityar_tracker.orientation.orientation_filter import OrientationFilterConfig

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


def hold_onto(
    imu_stamp_ns: np.ndarray, mag_stamp_ns: np.ndarray, field_t: np.ndarray, strict: bool = False
):
    """Each IMU row gets the newest magnetometer reading stamped at or before it (``strict``:
    before it, as the orientation node pairs them), NaN when none is new."""
    side = "left" if strict else "right"
    idx = np.searchsorted(mag_stamp_ns, imu_stamp_ns, side=side) - 1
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


def write_sensor_bag(
    path,
    traj: Trajectory,
    seed: int,
    origin_crs_m: np.ndarray,
    indoor=None,
    lat_lon_deg: tuple[float, float] = (AACHEN_LAT_DEG, AACHEN_LON_DEG),
) -> tuple[Recording, int]:
    """A phone recording as the simulator writes it (IMU 200 Hz, magnetometer 50 Hz, GNSS 1 Hz
    with satellite counts), through the simulator's own bag writer. Returns the recording (as
    the orientation filter sees it) and the number of fixes."""
    from cityar_sim.phone_sensors import simulate_gnss
    from cityar_sim.sim_bag import BagBuilder

    rng = np.random.default_rng(seed)
    field = geomagnetic_field_map_t(*lat_lon_deg, float(origin_crs_m[2]), DAY, CRS)
    imu = simulate_imu(traj, rng)
    mag = simulate_magnetometer(traj, rng, field, indoor=indoor)
    gnss = simulate_gnss(traj, rng, CRS, origin_crs_m, indoor=indoor)
    bag = BagBuilder()
    for k in range(imu.stamp_ns.size):
        bag.add_imu(int(imu.stamp_ns[k]), imu.accel_mps2[k], imu.gyro_radps[k], 1e-4, 1e-6)
    for k in range(mag.stamp_ns.size):
        bag.add_mag(int(mag.stamp_ns[k]), mag.field_t[k], 1e-13)
    for k in range(gnss.stamp_ns.size):
        bag.add_fix(
            int(gnss.stamp_ns[k]),
            float(gnss.lat_deg[k]),
            float(gnss.lon_deg[k]),
            float(gnss.alt_m[k]),
            float(gnss.horizontal_std_m[k]),
            int(gnss.satellites[k]),
        )
    bag.write(path)
    rec = Recording(
        imu.stamp_ns,
        imu.gyro_radps,
        imu.accel_mps2,
        hold_onto(imu.stamp_ns, mag.stamp_ns, mag.field_t, strict=True),
        imu.quat_map_from_imu,
    )
    return rec, int(gnss.stamp_ns.size)
