"""Fusion core: anchor + relative IMU rotation reproduces the true camera pose, compensates the
anchor image's latency, blends small corrections without jumps and grows its uncertainty."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from cityar_ros.phone_frames import t_cam_from_imu
from cityar_tracker.fusion.pose_fusion import FusionConfig, PoseFusion

R_CAM_FROM_IMU = t_cam_from_imu("portrait")[:3, :3]
# The 6D filter's world frame is the map turned by an unknown yaw.
R_WORLD_FROM_MAP = Rotation.from_euler("z", 73.0, degrees=True)


def _truth_map_from_imu(t_s: float) -> Rotation:
    """A phone held upright (screen towards the user) turning about the vertical and nodding."""
    upright = Rotation.from_euler("x", 90.0, degrees=True)
    return (
        Rotation.from_euler("z", 40.0 * np.sin(0.7 * t_s), degrees=True)
        * upright
        * Rotation.from_euler("x", 10.0 * np.sin(1.3 * t_s), degrees=True)
    )


def _imu_quat_wxyz(t_s: float) -> np.ndarray:
    x, y, z, w = (R_WORLD_FROM_MAP * _truth_map_from_imu(t_s)).as_quat()
    return np.array([w, x, y, z])


def _truth_map_from_cam(t_s: float) -> np.ndarray:
    return (_truth_map_from_imu(t_s) * Rotation.from_matrix(R_CAM_FROM_IMU).inv()).as_matrix()


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.rad2deg((Rotation.from_matrix(a).inv() * Rotation.from_matrix(b)).magnitude()))


def test_tracks_truth_from_a_late_anchor() -> None:
    fusion = PoseFusion(R_CAM_FROM_IMU)
    stamps = np.arange(0, 4000) * 5_000_000  # 200 Hz for 20 s
    for k, t_ns in enumerate(stamps):
        fusion.add_orientation(int(t_ns), _imu_quat_wxyz(t_ns / 1e9))
        if k == 400:  # the anchor for the image of t = 1.337 s arrives at t = 2 s
            t_a = 1.337
            assert fusion.add_anchor(
                int(t_a * 1e9),
                _truth_map_from_cam(t_a),
                np.array([1.0, 2.0, 1.5]),
                np.eye(6) * 1e-4,
            )
        if k > 400 and k % 200 == 0:
            pose = fusion.current()
            assert pose is not None
            # Only the slerp between two 200 Hz samples at the anchor stamp differs from truth.
            assert _angle_deg(pose.r_map_from_cam, _truth_map_from_cam(t_ns / 1e9)) < 1e-3
            np.testing.assert_allclose(pose.p_map_cam_m, [1.0, 2.0, 1.5])
    final = fusion.current()
    assert final is not None and final.since_anchor_s > 17
    assert final.covariance[0, 0] > 1e-4 and final.covariance[5, 5] > 1e-4


def test_anchor_older_than_the_buffer_is_rejected_a_newer_one_waits() -> None:
    fusion = PoseFusion(R_CAM_FROM_IMU)
    assert fusion.current() is None
    assert not fusion.add_anchor(1_000_000_000, np.eye(3), np.zeros(3), np.eye(6))
    fusion.add_orientation(1_000_000_000, _imu_quat_wxyz(1.0))
    assert not fusion.add_anchor(500_000_000, np.eye(3), np.zeros(3), np.eye(6))
    assert fusion.anchors_rejected == 2 and not fusion.has_anchor
    # The orientation filter is late: the anchor of t = 1.2 s waits for its orientation.
    assert fusion.add_anchor(1_200_000_000, _truth_map_from_cam(1.2), np.ones(3), np.eye(6) * 1e-4)
    assert not fusion.has_anchor
    for t_ns in range(1_005_000_000, 1_300_000_000, 5_000_000):
        fusion.add_orientation(t_ns, _imu_quat_wxyz(t_ns / 1e9))
    assert fusion.has_anchor and fusion.anchors_accepted == 1
    pose = fusion.current()
    assert _angle_deg(pose.r_map_from_cam, _truth_map_from_cam(1.295)) < 1e-3


def test_small_correction_is_blended_large_one_jumps() -> None:
    cfg = FusionConfig(blend_s=0.5)
    fusion = PoseFusion(R_CAM_FROM_IMU, cfg)
    t_ns = 0
    for _ in range(100):
        t_ns += 5_000_000
        fusion.add_orientation(t_ns, _imu_quat_wxyz(t_ns / 1e9))
    fusion.add_anchor(t_ns, _truth_map_from_cam(t_ns / 1e9), np.zeros(3), np.eye(6) * 1e-4)
    before = fusion.current()
    # 2° and 10 cm off: blended.
    off = (
        Rotation.from_euler("z", 2.0, degrees=True)
        * Rotation.from_matrix(_truth_map_from_cam(t_ns / 1e9))
    ).as_matrix()
    fusion.add_anchor(t_ns, off, np.array([0.1, 0.0, 0.0]), np.eye(6) * 1e-4)
    after = fusion.current()
    assert before is not None and after is not None
    assert _angle_deg(before.r_map_from_cam, after.r_map_from_cam) < 1e-6
    np.testing.assert_allclose(after.p_map_cam_m, before.p_map_cam_m, atol=1e-9)
    for _ in range(120):  # 0.6 s > blend_s
        t_ns += 5_000_000
        fusion.add_orientation(t_ns, _imu_quat_wxyz(t_ns / 1e9))
    settled = fusion.current()
    assert settled is not None
    # Two consistent anchors at one stamp: their yaws are averaged (0° and 2° → 1°).
    expected = (
        Rotation.from_euler("z", 1.0, degrees=True)
        * Rotation.from_matrix(_truth_map_from_cam(t_ns / 1e9))
    ).as_matrix()
    assert _angle_deg(settled.r_map_from_cam, expected) < 1e-6
    np.testing.assert_allclose(settled.p_map_cam_m, [0.1, 0.0, 0.0], atol=1e-9)
    # 30° off: replaced at once.
    far = (
        Rotation.from_euler("z", 30.0, degrees=True)
        * Rotation.from_matrix(_truth_map_from_cam(t_ns / 1e9))
    ).as_matrix()
    fusion.add_anchor(t_ns, far, np.zeros(3), np.eye(6) * 1e-4)
    jumped = fusion.current()
    assert jumped is not None and _angle_deg(jumped.r_map_from_cam, far) < 1e-6


def test_coarse_position_moves_the_anchor() -> None:
    fusion = PoseFusion(R_CAM_FROM_IMU)
    fusion.add_coarse_position(0, np.array([10.0, 10.0, 1.6]))
    fusion.add_orientation(1, _imu_quat_wxyz(0.0))
    fusion.add_anchor(1, _truth_map_from_cam(0.0), np.array([10.2, 9.9, 1.5]), np.eye(6) * 1e-4)
    fusion.add_coarse_position(2, np.array([11.0, 10.5, 1.6]))
    fusion.add_orientation(2, _imu_quat_wxyz(0.0))
    pose = fusion.current()
    assert pose is not None
    np.testing.assert_allclose(pose.p_map_cam_m, [11.2, 10.4, 1.5])
    # Duplicate / out-of-order orientation stamps are ignored.
    fusion.add_orientation(2, _imu_quat_wxyz(5.0))
    fusion.add_orientation(1, _imu_quat_wxyz(5.0))
    assert _angle_deg(fusion.current().r_map_from_cam, pose.r_map_from_cam) < 1e-9


def test_noisy_anchors_average_out_by_their_covariance() -> None:
    """Noisy optical poses (1.5° of rotation noise, said so by their covariance) average: 20
    such anchors leave about half of a single one's error (the tilt follows the anchors of the
    last second or so: the filter's gravity wanders that fast while the user walks)."""
    rng = np.random.default_rng(3)
    fusion = PoseFusion(R_CAM_FROM_IMU, FusionConfig(jump_threshold_rad=np.deg2rad(15.0)))
    covariance = np.diag([1e-4] * 3 + [np.deg2rad(1.5) ** 2] * 3)
    t_ns = 0
    errors = []
    for k in range(2000):
        t_ns += 5_000_000
        fusion.add_orientation(t_ns, _imu_quat_wxyz(t_ns / 1e9))
        if k % 100 == 50:
            noise = Rotation.from_rotvec(np.deg2rad(rng.normal(0.0, 1.5, 3)))
            noisy = (noise * Rotation.from_matrix(_truth_map_from_cam(t_ns / 1e9))).as_matrix()
            fusion.add_anchor(t_ns, noisy, np.zeros(3), covariance)
            errors.append(_angle_deg(noisy, _truth_map_from_cam(t_ns / 1e9)))
    final = fusion.current()
    assert final is not None
    assert np.mean(errors) > 2.0
    assert _angle_deg(final.r_map_from_cam, _truth_map_from_cam(t_ns / 1e9)) < 0.6 * np.mean(errors)


def test_sharp_anchors_correct_the_filters_tilt() -> None:
    """The orientation filter's gravity is 2° off (as while walking); anchors good to 0.1° take
    the tilt out, where yaw alone would leave the 2°."""
    filter_tilt = Rotation.from_euler("x", 2.0, degrees=True)
    rng = np.random.default_rng(4)
    fusion = PoseFusion(R_CAM_FROM_IMU)
    covariance = np.diag([1e-4] * 3 + [np.deg2rad(0.1) ** 2] * 3)
    t_ns = 0
    for k in range(600):
        t_ns += 5_000_000
        x, y, z, w = (filter_tilt * R_WORLD_FROM_MAP * _truth_map_from_imu(t_ns / 1e9)).as_quat()
        fusion.add_orientation(t_ns, np.array([w, x, y, z]))
        if k % 50 == 25:
            noise = Rotation.from_rotvec(np.deg2rad(rng.normal(0.0, 0.1, 3)))
            sharp = (noise * Rotation.from_matrix(_truth_map_from_cam(t_ns / 1e9))).as_matrix()
            fusion.add_anchor(t_ns, sharp, np.zeros(3), covariance)
    final = fusion.current()
    assert final is not None
    assert _angle_deg(final.r_map_from_cam, _truth_map_from_cam(t_ns / 1e9)) < 0.15


def _walk(
    position_at,
    sigma_m: float,
    rng: np.random.Generator | None = None,
    interval_s: float = 0.25,
    delay_s: float = 0.3,
    accel_map_at=None,
    from_s: float = 1.0,
    wild_anchor: tuple[int, np.ndarray] | None = None,
) -> list:
    """Orientation at 200 Hz for 6 s (with the accelerometer's reading when ``accel_map_at``
    gives the true acceleration in map), an anchor of the position every ``interval_s``
    arriving ``delay_s`` late (noise of σ ``sigma_m`` when ``rng`` is given; anchor number n of
    ``wild_anchor`` moved by its offset); the fused position error (m) at every sample after
    ``from_s``."""
    fusion = PoseFusion(R_CAM_FROM_IMU)
    covariance = np.diag([sigma_m**2] * 3 + [1e-6] * 3)
    pending, errors, n = [], [], 0
    for k in range(1200):
        t_s = k * 0.005
        t_ns = int(t_s * 1e9)
        q = _imu_quat_wxyz(t_s)
        force_imu = None
        if accel_map_at is not None:
            force_world = R_WORLD_FROM_MAP.apply(accel_map_at(t_s) + np.array([0.0, 0.0, 9.80665]))
            force_imu = Rotation.from_quat([q[1], q[2], q[3], q[0]]).inv().apply(force_world)
        fusion.add_orientation(t_ns, q, force_imu)
        if k % round(interval_s / 0.005) == 0:
            measured = position_at(t_s)
            if rng is not None:
                measured = measured + rng.normal(0.0, sigma_m, 3)
            n += 1
            if wild_anchor is not None and n == wild_anchor[0]:
                measured = measured + wild_anchor[1]
            pending.append((t_s + delay_s, t_ns, _truth_map_from_cam(t_s), measured))
        while pending and pending[0][0] <= t_s:
            _, stamp, r, p = pending.pop(0)
            fusion.add_anchor(stamp, r, p, covariance)
        pose = fusion.current()
        if pose is not None and t_s > from_s:
            errors.append(float(np.linalg.norm(pose.p_map_cam_m - position_at(t_s))))
    return errors


def test_a_walking_user_is_not_lagged_by_the_anchor_latency() -> None:
    """At 1 m/s with anchors 0.3 s late, holding the anchor's position would lag by 0.3 m; the
    anchors' velocity carries the pose on."""
    rng = np.random.default_rng(5)
    errors = _walk(lambda t: np.array([1.0 * t, 2.0, 1.5]), 0.01, rng)
    assert np.median(errors) < 0.05 and np.max(errors) < 0.1


def test_a_standing_user_does_not_drift_on_noisy_anchors() -> None:
    """Standing still with 5 cm (per axis) anchor noise, four noise seeds: the fused position
    stays within it (the anchors' own error: 7.7 cm median, 14 cm p95 in 3D), the velocity the
    noise suggests is not extrapolated. (A velocity from the second anchor on, not the third,
    moved the pooled p95 from 0.110 to 0.117 m, one seed of the four 0.08 → 0.10 m.)"""
    errors = np.concatenate(
        [
            _walk(lambda t: np.array([3.0, 2.0, 1.5]), 0.05, np.random.default_rng(seed))
            for seed in (6, 7, 8, 9)
        ]
    )
    assert np.median(errors) < 0.065 and np.percentile(errors, 95) < 0.125


def test_the_accelerometer_carries_the_pose_while_the_walk_speeds_up() -> None:
    """Speeding up at 0.5 m/s² with anchors every 0.5 s that arrive 0.45 s late (a loaded
    graph): a constant velocity lags by decimetres, the measured acceleration does not."""

    def position_at(t_s: float) -> np.ndarray:
        return np.array([0.25 * min(t_s, 3.0) ** 2 + 1.5 * max(t_s - 3.0, 0.0), 2.0, 1.5])

    def accel_map(t_s: float) -> np.ndarray:
        return np.array([0.5 if t_s < 3.0 else 0.0, 0.0, 0.0])

    def run(with_accelerometer: bool) -> float:
        # Once three anchors have given a velocity and its first correction has faded: the
        # speeding up and the steady walk after it.
        errors = _walk(
            position_at,
            0.01,
            interval_s=0.5,
            delay_s=0.45,
            accel_map_at=accel_map if with_accelerometer else None,
            from_s=2.0,
        )
        return float(np.percentile(errors, 95))

    constant_velocity, inertial = run(False), run(True)
    assert constant_velocity > 0.15
    assert inertial < 0.06 and inertial < 0.25 * constant_velocity


def test_one_wild_anchor_does_not_throw_the_pose() -> None:
    """Standing, anchors good to 1 cm, one of them 30 cm off (a smeared frame): the pose stays
    within centimetres instead of running off on the velocity that anchor would imply."""
    rng = np.random.default_rng(7)
    errors = _walk(
        lambda t: np.array([3.0, 2.0, 1.5]),
        0.01,
        rng,
        wild_anchor=(10, np.array([0.3, 0.0, 0.0])),
    )
    assert np.max(errors) < 0.05


def test_a_tracked_pose_replaces_the_estimate_a_door_fix_is_averaged() -> None:
    """A pose tracked from the fusion's own prediction already holds it: it becomes the
    estimate (rotation and position together, after a short blend; the position holds, no
    velocity from it); the same pose as a door fix is averaged with what the yaw and tilt
    filters hold."""
    covariance = np.diag([0.03**2] * 3 + [np.deg2rad(1.0) ** 2] * 3)
    offset = Rotation.from_euler("z", 1.0, degrees=True)
    shift = np.array([0.05, -0.03, 0.0])
    results = {}
    for tracked in (False, True):
        fusion = PoseFusion(R_CAM_FROM_IMU)
        t_ns = 0
        for k in range(600):
            t_ns += 5_000_000
            fusion.add_orientation(t_ns, _imu_quat_wxyz(t_ns / 1e9))
            truth = _truth_map_from_cam(t_ns / 1e9)
            if k == 10:
                fusion.add_anchor(t_ns, truth, np.zeros(3), covariance)
            if k == 300:
                moved = (offset * Rotation.from_matrix(truth)).as_matrix()
                fusion.add_anchor(t_ns, moved, shift, covariance, tracked=tracked)
        pose = fusion.current()
        assert pose is not None
        results[tracked] = (
            _angle_deg(pose.r_map_from_cam, _truth_map_from_cam(t_ns / 1e9)),
            pose.p_map_cam_m,
        )
    angle, position = results[True]
    assert abs(angle - 1.0) < 1e-3
    np.testing.assert_allclose(position, shift, atol=1e-9)
    averaged_angle, _ = results[False]
    assert 0.1 < averaged_angle < 0.9


def _look_around_map_from_imu(yaw_rad: float) -> Rotation:
    return Rotation.from_euler("z", yaw_rad) * Rotation.from_euler("x", 90.0, degrees=True)


class _TurningPhone:
    """A phone turning about the vertical, its gyro reading ``scale_error`` high: feeds the
    fusion at 200 Hz and makes anchors at the true pose (plus a yaw error)."""

    def __init__(self, fusion: PoseFusion, scale_error: float) -> None:
        self.fusion, self.scale_error = fusion, scale_error
        self.yaw_rad, self.t_ns, self.step_ns = 0.0, 0, 5_000_000

    def turn(self, turns: float, duration_s: float = 4.0) -> None:
        start = self.yaw_rad
        n = int(duration_s * 1e9 / self.step_ns)
        for k in range(1, n + 1):
            s = k / n
            self.yaw_rad = start + turns * 2 * np.pi * (3 * s**2 - 2 * s**3)
            x, y, z, w = (
                R_WORLD_FROM_MAP * _look_around_map_from_imu((1 + self.scale_error) * self.yaw_rad)
            ).as_quat()
            self.fusion.add_orientation(self.t_ns, np.array([w, x, y, z]))
            self.t_ns += self.step_ns

    def truth_map_from_cam(self) -> np.ndarray:
        r = _look_around_map_from_imu(self.yaw_rad) * Rotation.from_matrix(R_CAM_FROM_IMU).inv()
        return r.as_matrix()

    def yaw_error_deg(self) -> float:
        pose = self.fusion.current()
        assert pose is not None
        return _angle_deg(pose.r_map_from_cam, self.truth_map_from_cam())

    def anchor(self, yaw_error_deg: float = 0.0) -> None:
        r = Rotation.from_euler("z", yaw_error_deg, degrees=True).as_matrix()
        cov = np.diag([1e-4] * 3 + [np.radians(0.1) ** 2] * 3)
        stamp = self.t_ns - self.step_ns
        assert self.fusion.add_anchor(stamp, r @ self.truth_map_from_cam(), np.zeros(3), cov)


def test_learns_the_gyro_scale_from_the_corrections_after_turns() -> None:
    """A gyro reading 0.2 % high about the vertical: full turns one way, then back, each ending
    on an anchor at the true pose. Before the next anchor the fused yaw is off by 0.72° a turn
    without a scale; once a few turns have taught it, by a fraction of that."""
    phone = _TurningPhone(PoseFusion(R_CAM_FROM_IMU), 0.002)
    phone.turn(0.0, 1.0)
    phone.anchor()
    errors_before_anchor = []
    for direction in [1.0] * 4 + [-1.0] * 4:
        phone.turn(direction)
        errors_before_anchor.append(phone.yaw_error_deg())
        phone.anchor()
    assert errors_before_anchor[0] > 0.6
    assert max(errors_before_anchor[3:]) < 0.2


def test_an_anchor_far_off_after_a_turn_does_not_teach_the_scale() -> None:
    """An anchor 4° off after a quarter turn (a wrong match) would teach a scale of 0.6 % while
    nothing is known of it yet — 2° a turn from then on (2.8° measured without the gate); it
    moves the offset only, so after a correct anchor the next turn is off by the gyro's own
    0.2 % (0.72°) and what is left of the offset's pull (1.1° in all)."""
    phone = _TurningPhone(PoseFusion(R_CAM_FROM_IMU), 0.002)
    phone.turn(0.0, 1.0)
    phone.anchor()
    phone.turn(0.25, 1.0)
    phone.anchor(yaw_error_deg=4.0)
    phone.turn(0.0, 1.0)
    assert phone.yaw_error_deg() > 2.0
    phone.anchor()
    phone.turn(1.0)
    assert phone.yaw_error_deg() < 1.5
