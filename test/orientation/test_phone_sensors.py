"""The simulator's phone sensor models: truth in, physically right measurements out."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cityar_sim.phone_sensors import (
    GRAVITY_MPS2,
    NEXUS_5,
    Trajectory,
    geomagnetic_field_map_t,
    simulate_gnss,
    simulate_imu,
    simulate_magnetometer,
)

CRS = "EPSG:25832"
AACHEN = (50.7753, 6.0839)


def _wobbly_trajectory(duration_s: float = 20.0, rate_hz: float = 400.0) -> Trajectory:
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    euler = np.stack(
        [0.8 * np.sin(0.5 * t), 0.3 * np.sin(1.3 * t + 0.2), 0.2 * np.cos(0.9 * t)], axis=1
    )
    quat = Rotation.from_euler("zxy", euler).as_quat(scalar_first=True)
    pos = np.stack([np.sin(0.4 * t), 0.5 * t, 0.1 * np.sin(2.0 * t)], axis=1)
    return Trajectory(t, pos, quat)


def test_ideal_gyro_integrates_to_the_truth():
    traj = _wobbly_trajectory()
    imu = simulate_imu(traj, np.random.default_rng(1), ideal=True)
    rot = Rotation.from_quat(imu.quat_map_from_imu[0], scalar_first=True)
    dt_s = np.diff(imu.stamp_ns) * 1e-9
    for k in range(dt_s.size):
        # midpoint rate: second-order accurate body-frame integration
        w = 0.5 * (imu.gyro_radps[k] + imu.gyro_radps[k + 1])
        rot = rot * Rotation.from_rotvec(w * dt_s[k])
    truth = Rotation.from_quat(imu.quat_map_from_imu[-1], scalar_first=True)
    assert np.degrees((truth.inv() * rot).magnitude()) < 0.05


def test_ideal_accelerometer_reads_plus_g_at_rest_and_gravity_in_body_axes():
    t = np.arange(0.0, 2.0, 1.0 / 200.0)
    tilt = Rotation.from_euler("x", 30, degrees=True)
    traj = Trajectory(
        t, np.zeros((t.size, 3)), np.tile(tilt.as_quat(scalar_first=True), (t.size, 1))
    )
    imu = simulate_imu(traj, np.random.default_rng(0), ideal=True)
    expected = tilt.inv().apply([0.0, 0.0, GRAVITY_MPS2])
    np.testing.assert_allclose(imu.accel_mps2, np.tile(expected, (imu.stamp_ns.size, 1)), atol=1e-9)
    np.testing.assert_allclose(imu.gyro_radps, 0.0, atol=1e-9)


def test_noisy_imu_is_quantised_seeded_and_jittered():
    traj = _wobbly_trajectory(5.0)
    a = simulate_imu(traj, np.random.default_rng(7))
    b = simulate_imu(traj, np.random.default_rng(7))
    np.testing.assert_array_equal(a.gyro_radps, b.gyro_radps)
    steps = a.gyro_radps / NEXUS_5.gyro_resolution_radps
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    dt_s = np.diff(a.stamp_ns) * 1e-9
    assert np.all(dt_s > 0)
    assert 1e-5 < dt_s.std() < 1e-3
    assert abs(np.median(dt_s) - 0.005) < 1e-4


def test_geomagnetic_field_matches_wmm_declination_in_grid_axes():
    field = geomagnetic_field_map_t(*AACHEN, 200.0, dt.date(2026, 12, 14), CRS)
    assert 45e-6 < np.linalg.norm(field) < 52e-6
    assert field[2] < 0  # northern hemisphere: the field dips down
    # Aachen lies west of UTM 32's central meridian (9 E): grid north is west of true north,
    # so the magnetic azimuth in the grid is declination (~+3 deg) plus ~2.2 deg.
    azimuth_grid_deg = np.degrees(np.arctan2(field[0], field[1]))
    assert 4.0 < azimuth_grid_deg < 6.5


def test_magnetometer_reads_the_field_in_body_axes_and_is_disturbed_indoors():
    t = np.arange(0.0, 10.0, 1.0 / 200.0)
    yaw = Rotation.from_euler("z", 90, degrees=True)
    pos = np.stack([t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    traj = Trajectory(t, pos, np.tile(yaw.as_quat(scalar_first=True), (t.size, 1)))
    field = np.array([0.0, 20e-6, -45e-6])
    ideal = simulate_magnetometer(traj, np.random.default_rng(0), field, ideal=True)
    np.testing.assert_allclose(ideal.field_t[0], yaw.inv().apply(field), atol=1e-12)

    def indoor(p):
        return p[:, 0] > 5.0

    noisy = simulate_magnetometer(traj, np.random.default_rng(0), field, indoor=indoor)
    assert abs(np.median(np.diff(noisy.stamp_ns)) * 1e-9 - 0.02) < 1e-3
    inside = noisy.stamp_ns * 1e-9 > 5.0
    spread_in = np.linalg.norm(noisy.field_t[inside] - noisy.field_t[inside].mean(0), axis=1)
    spread_out = np.linalg.norm(noisy.field_t[~inside] - noisy.field_t[~inside].mean(0), axis=1)
    assert spread_in.mean() > 5 * spread_out.mean()


def test_gnss_has_metre_errors_no_fixes_indoors_and_round_trips_the_crs():
    t = np.arange(0.0, 120.0, 1.0 / 200.0)
    pos = np.stack([0.5 * t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1))
    traj = Trajectory(t, pos, quat)
    origin = np.array([294000.0, 5628000.0, 180.0])

    def indoor(p):
        return (p[:, 0] > 40.0) & (p[:, 0] < 50.0)

    import pyproj

    to_crs = pyproj.Transformer.from_crs("EPSG:4326", CRS, always_xy=True)
    ideal = simulate_gnss(traj, np.random.default_rng(0), CRS, origin, indoor=indoor, ideal=True)
    x, y = to_crs.transform(ideal.lon_deg, ideal.lat_deg)
    np.testing.assert_allclose(
        np.stack([x, y], 1) - origin[:2], ideal.position_map_m[:, :2], atol=1e-6
    )
    assert not np.any((ideal.position_map_m[:, 0] > 40.0) & (ideal.position_map_m[:, 0] < 50.0))

    noisy = simulate_gnss(traj, np.random.default_rng(3), CRS, origin, indoor=indoor)
    x, y = to_crs.transform(noisy.lon_deg, noisy.lat_deg)
    err = np.hypot(
        x - origin[0] - noisy.position_map_m[:, 0], y - origin[1] - noisy.position_map_m[:, 1]
    )
    late = err[20:]
    assert 1.0 < np.sqrt(np.mean(late**2)) < 6.0
    assert err[:3].mean() > late.mean()
    assert noisy.satellites.min() >= 2 and noisy.satellites.max() <= 12


@pytest.mark.parametrize("phone", [NEXUS_5])
def test_resting_noisy_gyro_bias_is_small(phone):
    t = np.arange(0.0, 60.0, 1.0 / 200.0)
    traj = Trajectory(t, np.zeros((t.size, 3)), np.tile([1.0, 0, 0, 0], (t.size, 1)))
    imu = simulate_imu(traj, np.random.default_rng(5), phone)
    assert np.all(np.abs(imu.gyro_radps.mean(0)) < 6 * phone.gyro_bias_turn_on_std_radps)
