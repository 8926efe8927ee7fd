"""The position node's policy on plain data: what is published before and after a fix, the steps,
the orientation and the room in each output, the satellite count paired with a fix, and the
position repeated while standing still."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cityar_import.srs import transformer
from cityar_tracker.position.position_estimator import (
    GnssFix,
    PositionConfig,
    PositionEstimate,
    PositionEstimator,
)
from cityar_tracker.position.position_tracker import (
    PositionTracker,
    PositionTrackerConfig,
    fix_horizontal_std_m,
)

CRS = "EPSG:25832"
ORIGIN_CRS_M = np.array([294000.0, 5628000.0, 180.0])
S = 1_000_000_000
IMU_PERIOD_NS = 5_000_000
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])  # phone flat, its +y to grid north: walking north
Q_COV = np.diag([1e-4, 1e-4, 4e-3])
STILL = np.array([0.0, 0.0, 9.80665])


def fix_at(t_s: float, x_map_m: float, y_map_m: float, std_m: float = 3.0) -> GnssFix:
    lon, lat = transformer(CRS, "EPSG:4326").transform(
        x_map_m + ORIGIN_CRS_M[0], y_map_m + ORIGIN_CRS_M[1]
    )
    return GnssFix(int(t_s * S), lat, lon, 999.0, std_m, None)


def walking_accel(t_s: float) -> np.ndarray:
    """Two steps a second: the vertical bounce of a walk (m/s², phone flat)."""
    return STILL + np.array([0.0, 0.0, 3.0 * math.sin(2.0 * math.pi * 2.0 * t_s)])


def real_tracker(**config) -> PositionTracker:
    estimator = PositionEstimator(
        CRS,
        ORIGIN_CRS_M,
        lambda x, y: 0.1 * x,  # a slope: the height comes from the terrain, not from GNSS
        [],
        np.zeros((0, 2, 2)),
        config=PositionConfig(skip_first_fixes=0, average_fixes=1, **config),
        rng=np.random.default_rng(5),
    )
    return PositionTracker(estimator)


def imu_stream(tracker: PositionTracker, t0_s: float, t1_s: float, accel) -> list:
    """Orientation samples at 200 Hz over [t0, t1) s; the outputs that came of them."""
    out = []
    for stamp_ns in range(int(t0_s * S), int(t1_s * S), IMU_PERIOD_NS):
        published = tracker.on_orientation(stamp_ns, accel(stamp_ns / S), IDENTITY, Q_COV)
        if published is not None:
            out.append(published)
    return out


def test_nothing_is_published_before_the_first_fix_even_while_walking():
    tracker = real_tracker()
    assert imu_stream(tracker, 0.0, 3.0, walking_accel) == []


def test_a_fix_is_published_at_its_place_on_the_terrain_with_the_orientation_unknown():
    tracker = real_tracker()
    out = tracker.on_fix(fix_at(1.0, 5.0, 7.0), received_s=0.0)
    assert out is not None and out.stamp_ns == 1 * S and out.source == "gnss"
    np.testing.assert_allclose(out.position_map_m[:2], [5.0, 7.0], atol=1e-6)
    assert out.position_map_m[2] == pytest.approx(0.1 * out.position_map_m[0] + 1.6)
    np.testing.assert_array_equal(out.quat_map_from_imu, IDENTITY)
    np.testing.assert_array_equal(out.covariance[3:, 3:], np.eye(3) * math.pi**2)
    assert out.covariance[0, 0] == pytest.approx(9.0)  # the fix's 3 m
    assert not out.covariance[:3, 3:].any() and out.room_id == "" and not out.entered_room


def test_after_an_orientation_each_position_carries_it_and_its_covariance():
    tracker = real_tracker()
    q = np.array([math.cos(0.3), 0.0, 0.0, math.sin(0.3)])
    assert tracker.on_orientation(0, STILL, q, Q_COV) is None  # no position yet
    out = tracker.on_fix(fix_at(0.01, 0.0, 0.0), received_s=0.0)
    assert out is not None
    np.testing.assert_array_equal(out.quat_map_from_imu, q)
    np.testing.assert_array_equal(out.covariance[3:, 3:], Q_COV)


def test_steps_after_a_fix_move_the_position_along_the_walking_heading():
    tracker = real_tracker()
    tracker.on_fix(fix_at(0.0, 0.0, 0.0), received_s=0.0)
    steps = imu_stream(tracker, 0.005, 2.0, walking_accel)
    assert 3 <= len(steps) <= 5  # two a second, each a GNSS position carried forward
    assert all(s.source == "gnss" for s in steps)
    north = [s.position_map_m[1] for s in steps]
    assert np.all(np.diff(north) > 0.2) and abs(steps[-1].position_map_m[0]) < 1e-6
    assert steps[-1].covariance[0, 0] > steps[0].covariance[0, 0]  # uncertainty grows per metre


def test_walking_on_without_fixes_for_the_gnss_timeout_is_dead_reckoning():
    tracker = real_tracker(gnss_timeout_s=3.0)
    tracker.on_fix(fix_at(1.0, 0.0, 0.0), received_s=0.0)
    steps = imu_stream(tracker, 1.005, 7.0, walking_accel)
    sources = [s.source for s in steps]
    first_pdr = sources.index("pdr")
    assert set(sources[:first_pdr]) == {"gnss"} and set(sources[first_pdr:]) == {"pdr"}
    assert steps[first_pdr].stamp_ns > 4 * S
    # The particles start at the fix and replay the steps since: still walking north.
    assert steps[-1].position_map_m[1] > steps[first_pdr].position_map_m[1] > 1.0


def test_standing_still_the_last_position_is_repeated_once_a_second_of_data_time():
    tracker = real_tracker()
    first = tracker.on_fix(fix_at(0.0, 2.0, 3.0), received_s=0.0)
    assert first is not None
    repeats = imu_stream(tracker, 0.005, 3.5, lambda t: STILL)
    assert [r.stamp_ns for r in repeats] == [
        S + IMU_PERIOD_NS,
        2 * S + 2 * IMU_PERIOD_NS,
        3 * S + 3 * IMU_PERIOD_NS,
    ]
    for r in repeats:
        np.testing.assert_array_equal(r.position_map_m, first.position_map_m)
        assert r.source == first.source


class ScriptedEstimator:
    """Stands in for PositionEstimator: returns the estimates it is given, records its input."""

    def __init__(self) -> None:
        self.fixes: list[GnssFix] = []
        self.imu_stamps: list[int] = []
        self.next_fix: PositionEstimate | None = None
        self.next_imu: PositionEstimate | None = None

    def on_fix(self, fix: GnssFix) -> PositionEstimate | None:
        self.fixes.append(fix)
        return self.next_fix

    def on_imu(self, stamp_ns, accel_mps2, quat_map_from_imu) -> PositionEstimate | None:
        self.imu_stamps.append(stamp_ns)
        return self.next_imu


def estimate(stamp_ns: int, room_id: str | None = None, source: str = "pdr") -> PositionEstimate:
    return PositionEstimate(stamp_ns, np.array([1.0, 2.0, 1.6]), np.eye(3), source, None, room_id)


def test_a_recent_satellite_count_goes_with_the_fix_and_an_old_one_does_not():
    scripted = ScriptedEstimator()
    tracker = PositionTracker(scripted)
    tracker.on_fix(fix_at(0.0, 0.0, 0.0), received_s=10.0)  # no count yet
    tracker.on_satellites(7, received_s=10.5)
    tracker.on_fix(fix_at(1.0, 0.0, 0.0), received_s=12.4)  # 1.9 s after the count
    tracker.on_fix(fix_at(2.0, 0.0, 0.0), received_s=12.5)  # 2 s after: too old
    assert [f.satellites for f in scripted.fixes] == [None, 7, None]


def test_an_imu_sample_without_orientation_is_ignored():
    scripted = ScriptedEstimator()
    tracker = PositionTracker(scripted)
    scripted.next_fix = estimate(0)
    tracker.on_fix(fix_at(0.0, 0.0, 0.0), received_s=0.0)
    no_orientation = np.full((3, 3), 0.0)
    no_orientation[0, 0] = -1.0  # REP-145: orientation not estimated
    assert tracker.on_orientation(5 * S, STILL, IDENTITY, no_orientation) is None
    assert scripted.imu_stamps == []  # not even a repeat, and no step detection on it
    out = tracker.on_fix(fix_at(6.0, 0.0, 0.0), received_s=6.0)
    assert (
        out is not None
        and out.covariance[3, 3] == PositionTrackerConfig().unknown_orientation_var_rad2
    )


def test_the_room_is_published_with_every_position_and_entering_it_is_told_once():
    scripted = ScriptedEstimator()
    tracker = PositionTracker(scripted)
    rooms = []
    for k, room in enumerate([None, "room_a", "room_a", "room_b", None, "room_b"]):
        scripted.next_imu = estimate(k * S, room)
        out = tracker.on_orientation(k * S, STILL, IDENTITY, Q_COV)
        assert out is not None
        rooms.append((out.room_id, out.entered_room))
    assert rooms == [
        ("", False),
        ("room_a", True),
        ("room_a", False),
        ("room_b", True),
        ("", False),
        ("room_b", True),
    ]


def test_a_repeated_position_keeps_its_room_without_entering_it_again():
    scripted = ScriptedEstimator()
    tracker = PositionTracker(scripted)
    scripted.next_imu = estimate(0, "room_a")
    assert tracker.on_orientation(0, STILL, IDENTITY, Q_COV).entered_room
    scripted.next_imu = None
    repeat = tracker.on_orientation(S + 1, STILL, IDENTITY, Q_COV)
    assert repeat is not None and repeat.stamp_ns == S + 1
    assert (repeat.room_id, repeat.entered_room) == ("room_a", False)


def test_the_horizontal_std_is_the_root_of_the_mean_east_north_variance():
    cov = [4.0, 0.0, 0.0, 0.0, 16.0, 0.0, 0.0, 0.0, 100.0]
    assert fix_horizontal_std_m(cov, known=True) == pytest.approx(math.sqrt(10.0))
    assert math.isnan(fix_horizontal_std_m(cov, known=False))
    assert math.isnan(fix_horizontal_std_m([-1.0, 0, 0, 0, 16.0, 0, 0, 0, 1.0], known=True))
