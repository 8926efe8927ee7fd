"""The fusion's yaw filter: the offset of map from the orientation filter's world averaged over
measurements by their variance, the gyro's scale about the vertical learnt from the corrections
after turns, outliers kept from teaching the scale, jumps restarting the offset."""

from __future__ import annotations

import numpy as np

from cityar_tracker.fusion.fusion_config import FusionConfig
from cityar_tracker.fusion.yaw_filter import YawFilter

STEP_NS = 500_000_000  # a measurement every 0.5 s
TURN_RAD = 2 * np.pi


def test_the_first_measurement_starts_the_offset_there_with_the_prior_scale() -> None:
    cfg = FusionConfig()
    yaw = YawFilter(cfg)
    assert yaw.state is None and yaw.turn_since(1.0) is None
    assert yaw.update(0, 3.0, 0.4, np.deg2rad(1.0) ** 2) == 0.4
    state = yaw.state
    assert state is not None and (state.offset_rad, state.scale, state.turned_rad) == (
        0.4,
        0.0,
        3.0,
    )
    np.testing.assert_allclose(
        state.covariance, np.diag([np.deg2rad(1.0) ** 2, cfg.gyro_scale_prior**2])
    )


def test_a_constant_yaw_offset_is_learnt_from_noisy_measurements() -> None:
    """50 measurements of 1° noise, said so by their variance, without turning: the offset is
    their average, good to a fraction of a single one's error."""
    rng = np.random.default_rng(11)
    yaw = YawFilter()
    sigma_rad = np.deg2rad(1.0)
    offset_rad = 0.3
    for k in range(50):
        measured = offset_rad + rng.normal(0.0, sigma_rad)
        estimate = yaw.update(k * STEP_NS, 0.0, measured, sigma_rad**2)
    assert abs(estimate - offset_rad) < 0.4 * sigma_rad
    assert yaw.state is not None and np.sqrt(yaw.state.covariance[0, 0]) < 0.4 * sigma_rad


def test_a_sharp_measurement_outweighs_a_loose_one() -> None:
    yaw = YawFilter()
    yaw.update(0, 0.0, 0.0, np.deg2rad(2.0) ** 2)
    estimate = yaw.update(STEP_NS, 0.0, np.deg2rad(2.0), np.deg2rad(0.2) ** 2)
    assert np.deg2rad(1.9) < estimate < np.deg2rad(2.0)


def test_the_scale_is_learnt_after_turns() -> None:
    """The offset grows by 0.2 % of every turn (a gyro reading 0.2 % low about the vertical):
    after a few full turns each ending on a sharp measurement the filter has the scale, and it
    predicts the next turn's change of offset to a small share of the 0.72° it makes."""
    true_scale = 0.002
    yaw = YawFilter()
    turned = 0.0
    sigma_rad = np.deg2rad(0.1)
    for k, direction in enumerate([1.0] * 4 + [-1.0] * 2):
        yaw.update(k * 4 * STEP_NS, turned, 0.1 + true_scale * turned, sigma_rad**2)
        turned += direction * TURN_RAD
    state = yaw.state
    assert state is not None and abs(state.scale - true_scale) < 0.2 * true_scale
    turn = yaw.turn_since(turned)
    assert turn is not None
    change_rad, variance_rad2 = turn
    true_change_rad = true_scale * (turned - state.turned_rad)
    assert abs(change_rad - true_change_rad) < 0.2 * abs(true_change_rad)
    assert 0.0 < variance_rad2 < true_change_rad**2


def test_an_outlier_after_a_turn_moves_the_offset_but_does_not_teach_the_scale() -> None:
    """4° off after a quarter turn, with nothing known of the scale yet: within the jump
    threshold, so the offset takes it in, but beyond what the scale's uncertainty explains, so
    the scale stays where it was (ungated it would learn 3 % here: 12° a turn from then on)."""
    yaw = YawFilter()
    sigma_rad = np.deg2rad(0.1)
    yaw.update(0, 0.0, 0.0, sigma_rad**2)
    estimate = yaw.update(STEP_NS, TURN_RAD / 4, np.deg2rad(4.0), sigma_rad**2)
    state = yaw.state
    assert state is not None and abs(state.scale) < 1e-12
    assert np.deg2rad(3.0) < estimate <= np.deg2rad(4.0)


def test_a_near_measurement_after_a_turn_teaches_the_scale() -> None:
    """The same quarter turn, 0.1° off (the scale explains it): the scale takes a share."""
    yaw = YawFilter()
    sigma_rad = np.deg2rad(0.1)
    yaw.update(0, 0.0, 0.0, sigma_rad**2)
    yaw.update(STEP_NS, TURN_RAD / 4, np.deg2rad(0.1), sigma_rad**2)
    state = yaw.state
    assert state is not None and state.scale > 1e-4


def test_a_jump_beyond_the_threshold_restarts_the_offset_and_keeps_the_scale() -> None:
    cfg = FusionConfig()
    yaw = YawFilter(cfg)
    sigma_rad = np.deg2rad(0.1)
    turned = 0.0
    for k in range(4):
        yaw.update(k * 4 * STEP_NS, turned, 0.002 * turned, sigma_rad**2)
        turned += TURN_RAD
    before = yaw.state
    assert before is not None
    far_rad = 0.002 * turned + 2 * cfg.jump_threshold_rad
    assert yaw.update(20 * STEP_NS, turned, far_rad, sigma_rad**2) == far_rad
    after = yaw.state
    assert after is not None and after.scale == before.scale
    assert after.covariance[0, 0] == sigma_rad**2 and after.covariance[0, 1] == 0.0
    assert after.covariance[1, 1] == before.covariance[1, 1]


def test_an_offset_across_pi_is_averaged_not_torn_apart() -> None:
    yaw = YawFilter()
    sigma_rad = np.deg2rad(1.0)
    yaw.update(0, 0.0, np.pi - np.deg2rad(1.0), sigma_rad**2)
    estimate = yaw.update(STEP_NS, 0.0, -np.pi + np.deg2rad(1.0), sigma_rad**2)
    assert abs(abs(estimate) - np.pi) < np.deg2rad(0.1)


def test_an_adopted_measurement_becomes_the_offset_yet_teaches_the_scale() -> None:
    """A pose tracked from the fusion's own prediction is taken as it is; the correction it
    makes after a turn still tells of the scale."""
    sigma_rad = np.deg2rad(0.5)
    averaged, adopted = YawFilter(), YawFilter()
    for yaw in (averaged, adopted):
        yaw.update(0, 0.0, 0.0, sigma_rad**2)
    measured = np.deg2rad(0.5)
    assert adopted.update(STEP_NS, TURN_RAD / 4, measured, sigma_rad**2, adopt=True) == measured
    average = averaged.update(STEP_NS, TURN_RAD / 4, measured, sigma_rad**2)
    assert 0.0 < average < measured
    assert adopted.state is not None and averaged.state is not None
    assert adopted.state.offset_rad == measured
    assert adopted.state.scale == averaged.state.scale > 0.0
