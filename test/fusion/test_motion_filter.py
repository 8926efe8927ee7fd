"""The fusion's motion filter: the anchors' positions through a Kalman filter of position and
velocity, predicted with the accelerometer where it can be trusted; outliers gated, a velocity
it cannot tell from zero shrunk, the speed capped."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cityar_tracker.fusion.fusion_config import FusionConfig
from cityar_tracker.fusion.motion_filter import MotionFilter
from cityar_tracker.fusion.orientation_history import OrientationHistory

SAMPLE_NS = 5_000_000  # the orientation at 200 Hz
ANCHOR_NS = 250_000_000  # an anchor every 0.25 s
GRAVITY_M_S2 = np.array([0.0, 0.0, 9.80665])
# The filter's world is map (identity): the accelerometer's readings need no turning.
SAME = Rotation.identity()


def _history(
    duration_s: float,
    yaw_rate_rad_per_s: float = 0.0,
    accel_world_at: Callable[[float], np.ndarray] | None = None,
) -> OrientationHistory:
    """A phone held upright turning about the vertical at ``yaw_rate_rad_per_s``, with the
    accelerometer's reading of ``accel_world_at(t_s)`` (m/s², world) when given."""
    history = OrientationHistory(buffer_s=10.0)
    for k in range(int(duration_s * 1e9 / SAMPLE_NS) + 1):
        t_s = k * SAMPLE_NS / 1e9
        attitude = Rotation.from_euler("z", yaw_rate_rad_per_s * t_s) * Rotation.from_euler(
            "x", 90.0, degrees=True
        )
        force_imu = None
        if accel_world_at is not None:
            force_imu = attitude.inv().apply(accel_world_at(t_s) + GRAVITY_M_S2)
        history.add(k * SAMPLE_NS, attitude.as_quat(scalar_first=True), force_imu)
    return history


def _covariance(sigma_m: float) -> np.ndarray:
    return np.diag([sigma_m**2] * 3 + [1e-6] * 3)


def _feed(
    motion: MotionFilter,
    position_at: Callable[[float], np.ndarray],
    n: int,
    sigma_m: float = 0.01,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """``n`` anchors every 0.25 s from t = 0 (noise σ ``sigma_m`` when ``rng`` is given); the
    last fit."""
    fit = None
    for k in range(n):
        measured = position_at(k * ANCHOR_NS / 1e9)
        if rng is not None:
            measured = measured + rng.normal(0.0, sigma_m, 3)
        fit = motion.fit(k * ANCHOR_NS, measured, _covariance(sigma_m), SAME)
    return fit


def _walking(t_s: float) -> np.ndarray:
    return np.array([1.0, 2.0, 1.5]) + np.array([1.0, -0.5, 0.0]) * t_s


def test_a_constant_velocity_is_recovered() -> None:
    """Exact anchors of a user walking at (1, -0.5, 0) m/s: the filter has the velocity and the
    position; what it gives to extrapolate with is shrunk by its uncertainty only (≤ 1 %)."""
    motion = MotionFilter(_history(6.0))
    fit = _feed(motion, _walking, 20)
    assert fit is not None and motion.state is not None
    position, velocity = fit
    np.testing.assert_allclose(motion.state.v, [1.0, -0.5, 0.0], atol=1e-3)
    np.testing.assert_allclose(velocity, [1.0, -0.5, 0.0], rtol=0.01)
    np.testing.assert_allclose(position, _walking(19 * ANCHOR_NS / 1e9), atol=1e-3)


def test_noisy_anchors_give_the_velocity_within_its_stated_uncertainty() -> None:
    rng = np.random.default_rng(21)
    motion = MotionFilter(_history(6.0))
    fit = _feed(motion, _walking, 20, rng=rng)
    assert fit is not None and motion.state is not None
    sigma_m_per_s = np.sqrt(motion.state.vv)
    assert np.all(sigma_m_per_s < 0.15)
    assert np.all(np.abs(motion.state.v - [1.0, -0.5, 0.0]) < 3 * sigma_m_per_s)
    np.testing.assert_allclose(fit[0], _walking(19 * ANCHOR_NS / 1e9), atol=0.03)


def test_no_velocity_comes_before_enough_anchors() -> None:
    cfg = FusionConfig()
    motion = MotionFilter(_history(2.0), cfg)
    fits = [
        motion.fit(k * ANCHOR_NS, _walking(k * ANCHOR_NS / 1e9), _covariance(0.01), SAME)
        for k in range(cfg.min_velocity_anchors)
    ]
    assert all(f is None for f in fits[:-1]) and fits[-1] is not None
    assert motion.state is not None and motion.state.n == cfg.min_velocity_anchors


def test_a_velocity_it_cannot_tell_from_zero_is_shrunk_toward_it() -> None:
    """Standing, anchors of 5 cm noise: the filter's velocity is the noise's; what it gives to
    extrapolate with is less than half of it."""
    rng = np.random.default_rng(22)
    motion = MotionFilter(_history(3.0))
    fit = _feed(motion, lambda t: np.array([3.0, 2.0, 1.5]), 10, sigma_m=0.05, rng=rng)
    assert fit is not None and motion.state is not None
    assert np.linalg.norm(fit[1]) < 0.5 * np.linalg.norm(motion.state.v)


def test_the_speed_is_capped() -> None:
    cfg = FusionConfig()
    motion = MotionFilter(_history(3.0), cfg)
    fit = _feed(motion, lambda t: np.array([4.0 * t, 0.0, 1.5]), 10)
    assert fit is not None
    assert np.linalg.norm(fit[1]) == pytest.approx(cfg.max_speed_m_per_s)
    assert motion.state is not None and motion.state.v[0] > 3.5


def test_one_outlier_is_gated_and_the_prediction_stands_in() -> None:
    """A wild anchor 1 m off (a smeared frame): the filter is left as it was and gives the
    position it predicted, not the anchor's, with the velocity it had."""
    motion = MotionFilter(_history(4.0))
    _feed(motion, _walking, 10)
    before = motion.state
    stamp_ns = 10 * ANCHOR_NS
    wild = _walking(stamp_ns / 1e9) + np.array([1.0, 0.0, 0.0])
    fit = motion.fit(stamp_ns, wild, _covariance(0.01), SAME)
    assert fit is not None and motion.state is before
    np.testing.assert_allclose(fit[0], _walking(stamp_ns / 1e9), atol=0.01)
    np.testing.assert_allclose(fit[1], [1.0, -0.5, 0.0], rtol=0.05)


def test_outliers_that_keep_coming_restart_the_filter_there() -> None:
    """The user did move that way: the third anchor in a row off the prediction starts the
    filter over at it."""
    motion = MotionFilter(_history(4.0))
    _feed(motion, _walking, 10)
    fits = []
    for k in range(10, 13):
        moved = _walking(k * ANCHOR_NS / 1e9) + np.array([1.0, 0.0, 0.0])
        fits.append(motion.fit(k * ANCHOR_NS, moved, _covariance(0.01), SAME))
    assert fits[0] is not None and fits[1] is not None and fits[2] is None
    state = motion.state
    assert state is not None and state.n == 1 and state.stamp_ns == 12 * ANCHOR_NS
    np.testing.assert_array_equal(state.p, moved)
    np.testing.assert_array_equal(state.v, np.zeros(3))


def test_an_anchor_not_newer_than_the_last_restarts_the_filter() -> None:
    motion = MotionFilter(_history(4.0))
    _feed(motion, _walking, 10)
    assert motion.fit(5 * ANCHOR_NS, np.zeros(3), _covariance(0.01), SAME) is None
    assert motion.state is not None and motion.state.n == 1


def test_the_accelerometer_gives_the_motion_of_a_constant_acceleration() -> None:
    accel = np.array([0.4, -0.2, 0.0])
    motion = MotionFilter(_history(2.0, accel_world_at=lambda t: accel))
    got = motion.inertial_motion(200_000_000, 700_000_000, SAME)
    assert got is not None
    dp, dv = got
    np.testing.assert_allclose(dp, 0.5 * accel * 0.5**2, atol=1e-9)
    np.testing.assert_allclose(dv, accel * 0.5, atol=1e-9)


def test_a_fast_turn_disables_the_inertial_motion() -> None:
    """Turning faster than ``inertial_max_turn_rate_rad_per_s`` the filter's gravity lags: no
    inertial motion then; a slow turn keeps it."""
    cfg = FusionConfig()

    def accel(_t: float) -> np.ndarray:
        return np.array([0.4, 0.0, 0.0])

    for rate, usable in ((0.5 * cfg.inertial_max_turn_rate_rad_per_s, True), (2.0, False)):
        motion = MotionFilter(_history(2.0, rate, accel), cfg)
        got = motion.inertial_motion(200_000_000, 700_000_000, SAME)
        assert (got is not None) == usable


def test_no_inertial_motion_without_the_accelerometer_or_beyond_its_horizon() -> None:
    cfg = FusionConfig()
    without = MotionFilter(_history(2.0), cfg)
    assert without.inertial_motion(200_000_000, 700_000_000, SAME) is None
    with_accel = MotionFilter(_history(3.0, accel_world_at=lambda t: np.zeros(3)), cfg)
    beyond_ns = int(cfg.inertial_horizon_s * 1e9) + SAMPLE_NS
    assert with_accel.inertial_motion(0, beyond_ns, SAME) is None
    dp, dv = with_accel.inertial_motion(SAMPLE_NS, SAMPLE_NS, SAME)
    np.testing.assert_array_equal(dp, np.zeros(3))
    np.testing.assert_array_equal(dv, np.zeros(3))


def test_the_accelerometer_lets_the_filter_follow_a_user_speeding_up() -> None:
    """From rest at 0.5 m/s² with exact anchors every 0.25 s: the constant-velocity model trails
    the speed by centimetres a second, the measured acceleration follows it."""
    accel = np.array([0.5, 0.0, 0.0])

    def position_at(t_s: float) -> np.ndarray:
        return 0.5 * accel * t_s**2

    lag_m_per_s = {}
    for measured in (True, False):
        history = _history(3.0, accel_world_at=(lambda t: accel) if measured else None)
        motion = MotionFilter(history)
        _feed(motion, position_at, 12)
        assert motion.state is not None
        lag_m_per_s[measured] = float(np.linalg.norm(motion.state.v - accel * 11 * ANCHOR_NS / 1e9))
    assert lag_m_per_s[False] > 0.03
    assert lag_m_per_s[True] < 1e-3
