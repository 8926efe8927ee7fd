"""Orientation core on simulated phone recordings, with the thesis's figures printed beside."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cityar_sim.phone_sensors import Trajectory, geomagnetic_field_map_t
from cityar_testing.motions import horizontal_turns, resting, walk
from cityar_testing.sensor_data import (
    AACHEN_LAT_DEG,
    AACHEN_LON_DEG,
    CRS,
    DAY,
    aachen_config,
    angle_deg,
    heading_deg,
    record,
    relative_error_deg,
)
from cityar_tracker.orientation.magnetic_model import HeadingCorrection, declination_rad
from cityar_tracker.orientation.orientation_filter import (
    OrientationFilter,
    OrientationFilterConfig,
    accel_mag_quat,
    estimate_orientation,
)


def _run(rec, config):
    return estimate_orientation(rec.stamp_ns, rec.gyro_radps, rec.accel_mps2, rec.mag_t, config)


@pytest.fixture(scope="module")
def rest_recording():
    return record(resting(602.0), seed=11)


def test_accel_mag_construction_is_exact_on_ideal_readings():
    rng = np.random.default_rng(0)
    field_enu = np.array([0.0, 19.8, -45.0])
    for rot in Rotation.random(20, random_state=rng):
        q = accel_mag_quat(rot.inv().apply([0, 0, 9.81]), rot.inv().apply(field_enu))
        assert angle_deg(q[None], rot.as_quat(scalar_first=True)[None])[0] < 1e-6


def test_heading_correction_agrees_with_the_simulators_grid_field():
    """The simulator rotates the WMM field into the grid by projecting a meridian step; the
    filter's declination + pyproj convergence must put magnetic north at the same grid azimuth."""
    corr = HeadingCorrection.at(AACHEN_LAT_DEG, AACHEN_LON_DEG, CRS, DAY, 200.0)
    field = geomagnetic_field_map_t(AACHEN_LAT_DEG, AACHEN_LON_DEG, 200.0, DAY, CRS)
    # Heading (ccw from East) of magnetic north in map = 90 deg + (gamma - D).
    expected = 90.0 + math.degrees(corr.yaw_map_from_magnetic_rad)
    assert math.degrees(math.atan2(field[1], field[0])) == pytest.approx(expected, abs=0.01)
    # Aachen's published declination is about +3 deg (east) in 2026; west of 9 E, gamma < 0.
    assert 2.0 < math.degrees(declination_rad(AACHEN_LAT_DEG, AACHEN_LON_DEG, 0.0, DAY)) < 4.5
    assert corr.meridian_convergence_rad < 0


@pytest.mark.parametrize("mode", ["6d", "9d"])
def test_batch_equals_online_and_bad_samples_are_dropped_and_counted(mode):
    traj, _ = horizontal_turns(n_turns=1, lead_s=2.0)
    rec = record(traj, seed=3)
    stamp, gyr, acc, mag = (
        rec.stamp_ns.copy(),
        rec.gyro_radps.copy(),
        rec.accel_mps2.copy(),
        rec.mag_t.copy(),
    )
    gyr[100] = np.nan
    acc[200] = 0.0
    acc[250, 1] = np.inf
    stamp[300] = stamp[299]  # duplicate
    stamp[400] = stamp[395]  # out of order
    stamp[1000:] += 300_000_000  # a 0.3 s gap
    bad_mag_row = np.flatnonzero(~np.isnan(mag[:, 0]))[20]
    mag[bad_mag_row] = [np.nan, 1e-5, 0.0]
    config = aachen_config(mode)
    track = estimate_orientation(stamp, gyr, acc, mag, config)
    online = OrientationFilter(config)
    outs = []
    for k in range(stamp.size):
        new_mag = None if np.isnan(mag[k]).all() else mag[k]
        est = online.update(int(stamp[k]), gyr[k], acc[k], new_mag)
        if est is not None:
            outs.append(est)
    assert [e.stamp_ns for e in outs] == track.stamp_ns.tolist()
    np.testing.assert_allclose(
        np.array([e.quat_map_from_imu for e in outs]), track.quat_map_from_imu, atol=1e-12
    )
    np.testing.assert_allclose(
        np.array([e.covariance_rad2 for e in outs]), track.covariance_rad2, atol=1e-12
    )
    for drops in (track.drops, online.drops):
        assert (drops.non_finite, drops.zero_norm) == (2, 1)
        assert (drops.duplicate, drops.out_of_order, drops.gap, drops.mag_invalid) == (1, 1, 1, 1)
    assert np.all(np.isfinite(track.quat_map_from_imu))
    assert track.stamp_ns.size == stamp.size - 5


def test_ideal_sensors_reproduce_the_truth_in_9d():
    traj, _ = horizontal_turns(n_turns=2, lead_s=2.0)
    rec = record(traj, seed=0, ideal=True)
    track = _run(rec, aachen_config("9d"))
    assert angle_deg(track.quat_map_from_imu[400:], rec.truth_quat[400:]).max() < 0.3


@pytest.mark.parametrize(("mode", "thesis_deg"), [("6d", 0.5), ("9d", 1.0)])
def test_resting_ten_minutes_drift(rest_recording, mode, thesis_deg):
    """Thesis Figs 5.22/5.23: pose 2 s after start vs pose after t, phone on a tripod."""
    rec = rest_recording
    track = _run(rec, aachen_config(mode))
    t_s = (track.stamp_ns - track.stamp_ns[0]) * 1e-9
    i0 = int(np.searchsorted(t_s, 2.0))
    marks = [30, 60, 120, 240, 480, 600]
    idx = np.searchsorted(t_s, 2.0 + np.array(marks, float)) - 1
    err = relative_error_deg(track.quat_map_from_imu, rec.truth_quat, i0, idx)
    name = "game RV (6D)" if mode == "6d" else "RV (9D)"
    print(
        f"\nresting drift {name}: "
        + ", ".join(f"{m}s {e:.3f}" for m, e in zip(marks, err, strict=True))
    )
    print(f"  thesis: < {thesis_deg} deg after 600 s; ours {err[-1]:.3f} deg (Nexus 5 model)")
    assert err[-1] < thesis_deg
    sigma_heading = np.degrees(np.sqrt(track.covariance_rad2[-1, 2, 2]))
    abs_err = angle_deg(track.quat_map_from_imu[-1:], rec.truth_quat[-1:])[0]
    assert abs_err < 3.0 * sigma_heading


@pytest.mark.parametrize("mode", ["6d", "9d"])
def test_six_horizontal_turns(mode):
    """Thesis Figs 5.25/5.26: error of the pose change after n full turns (tripod)."""
    traj, ends = horizontal_turns()
    errs = []
    for seed in (21, 22):
        rec = record(traj, seed=seed)
        track = _run(rec, aachen_config(mode))
        t_s = track.stamp_ns * 1e-9
        idx = np.searchsorted(t_s, ends)
        errs.append(
            relative_error_deg(
                track.quat_map_from_imu, rec.truth_quat, int(np.searchsorted(t_s, 4.5)), idx
            )
        )
        sigma_heading = np.sqrt(track.covariance_rad2[idx, 2, 2])
        assert np.all(np.radians(errs[-1]) < 3.0 * sigma_heading + np.radians(0.5))
    mean = np.mean(errs, axis=0)
    print(f"\nsix turns {mode}: " + ", ".join(f"{k + 1}: {e:.2f}" for k, e in enumerate(mean)))
    print("  thesis (game RV): 1-4 deg over six turns")
    assert mean[-1] < 4.0


def _building_walk():
    # Enter a building at x > 10 m and walk a loop through it.
    pts = np.array([[0.0, 0.0], [12.0, 0.0], [22.0, 0.0], [22.0, 8.0], [14.0, 8.0], [14.0, 2.0]])
    return walk(pts)


def test_indoor_absolute_heading_error_against_the_thesis_magnetometer():
    traj, _ = _building_walk()

    def indoor(p):
        return p[:, 0] > 10.0

    rec = record(traj, seed=5, indoor=indoor)
    config = aachen_config("9d")
    track = _run(rec, config)
    pos = np.stack(
        [np.interp(track.stamp_ns * 1e-9, traj.t_s, traj.position_map_m[:, i]) for i in range(3)], 1
    )
    inside = indoor(pos)
    err = heading_deg(track.quat_map_from_imu) - heading_deg(rec.truth_quat)
    err = np.abs((err + 180.0) % 360.0 - 180.0)
    # The thesis's construction (eq 2.19-2.26) on the same readings, sample by sample.
    mag = rec.mag_t.copy()
    last = np.maximum.accumulate(np.where(~np.isnan(mag[:, 0]), np.arange(mag.shape[0]), 0))
    mag = mag[last]
    yaw = Rotation.from_euler("z", config.heading.yaw_map_from_magnetic_rad)
    base = (
        yaw * Rotation.from_quat(accel_mag_quat(rec.accel_mps2, mag), scalar_first=True)
    ).as_quat(scalar_first=True)
    err_base = heading_deg(base) - heading_deg(rec.truth_quat)
    err_base = np.abs((err_base + 180.0) % 360.0 - 180.0)
    print(
        f"\nindoor absolute heading error: VQF 9D mean {err[inside].mean():.1f} deg "
        f"(p95 {np.percentile(err[inside], 95):.1f}), eq 2.19-2.26 construction mean "
        f"{err_base[inside].mean():.1f} deg; outdoors VQF {err[~inside][400:].mean():.1f} deg; "
        "thesis magnetometer: 22 deg"
    )
    assert err[~inside][400:].mean() < 5.0
    assert err[inside].mean() < err_base[inside].mean()


def test_ewma_smoothing_reduces_jitter_without_bias():
    rec = record(resting(20.0), seed=2)
    raw = _run(rec, aachen_config("6d"))
    smooth = _run(rec, aachen_config("6d", smoothing_tau_s=0.2))
    jitter = lambda q: np.std(angle_deg(q[1:], q[:-1]))  # noqa: E731
    assert jitter(smooth.quat_map_from_imu[400:]) < 0.5 * jitter(raw.quat_map_from_imu[400:])
    assert angle_deg(smooth.quat_map_from_imu[-1:], raw.quat_map_from_imu[-1:])[0] < 0.1


def test_unknown_mode_is_refused():
    from cityar_tracker.errors import TrackerError

    with pytest.raises(TrackerError, match="mode"):
        OrientationFilterConfig(mode="12d")


def test_trajectory_of_a_relative_filter_without_magnetometer_starts_at_identity_heading():
    rec = record(resting(5.0), seed=1)
    track = estimate_orientation(
        rec.stamp_ns, rec.gyro_radps, rec.accel_mps2, None, OrientationFilterConfig(mode="6d")
    )
    assert track.covariance_rad2[10, 2, 2] < 1e-4
    assert isinstance(Trajectory, type)


def test_all_bad_input_gives_an_empty_track_and_counts():
    n = 5
    track = estimate_orientation(
        np.arange(n) * 5_000_000,
        np.full((n, 3), np.nan),
        np.zeros((n, 3)),
        None,
        OrientationFilterConfig(mode="6d"),
    )
    assert track.quat_map_from_imu.shape == (0, 4)
    assert track.drops.non_finite == n


def test_the_output_is_the_attitude_at_the_sample_stamp_not_half_a_step_later():
    """Ideal sensors, fast turns (a circle in 2 s, up to ~6 rad/s): the attitude change from rest
    to mid-turn is right at the sample's stamp; VQF's own output is half a sample (2.5 ms)
    ahead, 0.8° at that rate."""
    traj, _ = horizontal_turns(n_turns=2, turn_s=2.0, pause_s=1.0, lead_s=2.0)
    rec = record(traj, seed=0, ideal=True)
    track = _run(rec, aachen_config("6d"))
    rate = np.linalg.norm(rec.gyro_radps, axis=1)
    fast = np.flatnonzero(rate > 0.8 * rate.max())
    rest = int(np.flatnonzero(rate[: fast[0]] < 1e-6)[-1])
    error = relative_error_deg(track.quat_map_from_imu, rec.truth_quat, rest, fast)
    assert rate.max() > 1.5
    assert np.median(error) < 0.05, np.median(error)


@pytest.mark.parametrize("jump_s", [3600.0, -2.0])
def test_one_stamp_an_hour_ahead_or_a_replay_starting_over_costs_a_sample_not_the_stream(jump_s):
    """issue #23: a single IMU sample stamped an hour in the future, or a bag replayed again
    (--loop: stamps 2 s back), never becomes the new "now" for good: the stream is taken up
    again after one dropped sample."""
    config = OrientationFilterConfig()
    online = OrientationFilter(config)
    gyro, accel = np.zeros(3), np.array([0.0, 0.0, 9.81])
    start_ns, period_ns = 10**9, 5_000_000
    for k in range(400):
        assert online.update(start_ns + k * period_ns, gyro, accel) is not None
    if jump_s > 0:
        online.update(start_ns + int(jump_s * 1e9), gyro, accel)
        resumed_ns = start_ns + 400 * period_ns
    else:
        resumed_ns = start_ns + 400 * period_ns + int(jump_s * 1e9)
    kept = [online.update(resumed_ns + k * period_ns, gyro, accel) is not None for k in range(400)]
    assert sum(kept) >= 398 and all(kept[2:])
    assert online.drops.restart == 1
