"""The orientation node's pairing of magnetometer readings with IMU samples, on plain data: which
reading goes with which sample, how long samples wait, and the drops reported on the way."""

from __future__ import annotations

import numpy as np

from cityar_testing.sensor_data import aachen_config
from cityar_tracker.orientation.imu_mag_pairing import ImuMagPairing, ImuMagPairingConfig
from cityar_tracker.orientation.orientation_filter import (
    DropCounts,
    OrientationEstimate,
    OrientationFilter,
)

MS = 1_000_000
GYRO = np.array([0.0, 0.0, 0.01])
ACCEL = np.array([0.0, 0.0, 9.81])
FIELD_T = np.array([0.0, 19e-6, -45e-6])


class RecordingFilter:
    """Stands in for OrientationFilter: records each update's stamp and magnetometer reading."""

    def __init__(self) -> None:
        self.drops = DropCounts()
        self.calls: list[tuple[int, np.ndarray | None]] = []

    def update(
        self,
        stamp_ns: int,
        gyro_radps: np.ndarray,
        accel_mps2: np.ndarray,
        mag_t: np.ndarray | None = None,
    ) -> OrientationEstimate:
        self.calls.append((stamp_ns, mag_t))
        return OrientationEstimate(stamp_ns, np.array([1.0, 0, 0, 0]), np.eye(3), False, False)


def field(k: float) -> np.ndarray:
    """A reading told apart by its x component (T)."""
    return np.array([k * 1e-6, 19e-6, -45e-6])


def pairing(**config) -> tuple[ImuMagPairing[int], RecordingFilter]:
    filt = RecordingFilter()
    return ImuMagPairing(filt, ImuMagPairingConfig(**config)), filt


def imu(p: ImuMagPairing[int], stamp_ms: int, received_ms: int | None = None) -> list[int]:
    """Adds a sample (payload: its stamp in ms); returns the payloads processed."""
    received = (stamp_ms if received_ms is None else received_ms) * MS
    return [s.payload for s in p.add_imu(stamp_ms * MS, GYRO, ACCEL, stamp_ms, received)]


def mag(
    p: ImuMagPairing[int], stamp_ms: int, k: float, received_ms: int | None = None
) -> list[int]:
    received = (stamp_ms if received_ms is None else received_ms) * MS
    return [s.payload for s in p.add_mag(stamp_ms * MS, field(k), received)]


def paired(filt: RecordingFilter) -> dict[int, float | None]:
    """{sample stamp (ms): the x of the reading that went with it (µT), or None}."""
    return {
        stamp // MS: None if m is None else round(float(m[0]) * 1e6, 6) for stamp, m in filt.calls
    }


def test_a_reading_goes_with_the_first_sample_stamped_after_it():
    p, filt = pairing()
    mag(p, 0, 1.0)
    for t in (2, 7, 12):
        imu(p, t)
    mag(p, 9, 2.0)
    imu(p, 17)
    assert paired(filt) == {2: 1.0, 7: None, 12: 2.0, 17: None}


def test_a_reading_and_a_sample_with_one_stamp_pair_with_the_next_sample():
    p, filt = pairing()
    mag(p, 0, 1.0)
    imu(p, 5)
    mag(p, 10, 2.0)
    imu(p, 10)
    imu(p, 15)
    assert paired(filt) == {5: 1.0, 10: None, 15: 2.0}


def test_of_several_readings_before_a_sample_only_the_newest_goes_with_it():
    p, filt = pairing()
    mag(p, 0, 1.0)
    imu(p, 1)
    mag(p, 3, 2.0)
    mag(p, 5, 3.0)
    imu(p, 6)
    assert paired(filt) == {1: 1.0, 6: 3.0}


def test_samples_wait_for_the_first_reading_which_releases_them_in_order():
    p, filt = pairing()
    assert imu(p, 0) == [] and imu(p, 5) == [] and imu(p, 10) == []
    assert p.waiting == 3
    assert mag(p, 7, 1.0) == [0, 5, 10]  # the filter starts, its first heading from this reading
    assert paired(filt) == {0: None, 5: None, 10: 1.0}


def test_without_a_magnetometer_the_filter_starts_after_a_second_of_data_time():
    p, filt = pairing()
    waiting = [imu(p, t) for t in range(0, 1001, 5)]
    assert all(done == [] for done in waiting) and p.waiting == 201  # waited exactly 1 s: holds
    assert imu(p, 1005) == list(range(0, 1006, 5))
    assert all(m is None for _, m in filt.calls)
    assert imu(p, 1010) == [1010]  # started: no more waiting without sync_mag


def test_without_sync_mag_a_late_reading_goes_with_the_next_sample():
    p, filt = pairing()
    mag(p, 0, 1.0)
    imu(p, 2)
    mag(p, 3, 2.0)  # started
    assert imu(p, 7) == [7]  # the reading stamped 5 ms is not in yet: no wait
    mag(p, 5, 3.0, received_ms=8)
    imu(p, 12)
    assert paired(filt) == {2: 1.0, 7: 2.0, 12: 3.0}


def test_with_sync_mag_a_sample_waits_until_the_magnetometer_passes_its_stamp():
    p, filt = pairing(sync_mag=True)
    mag(p, 0, 1.0)
    assert imu(p, 2) == [] and imu(p, 7) == []
    assert mag(p, 5, 2.0) == [2]  # the stream passed 2 ms, not 7 ms
    assert mag(p, 10, 3.0) == [7]
    assert paired(filt) == {2: 1.0, 7: 2.0}


def test_with_sync_mag_a_stalled_magnetometer_holds_samples_for_at_most_the_sync_wait():
    p, _ = pairing(sync_mag=True)
    mag(p, 0, 1.0)
    imu(p, 1)
    assert mag(p, 2, 2.0) == [1]  # started
    held = [imu(p, t) for t in range(5, 106, 5)]
    assert all(done == [] for done in held)  # 5 ms .. 105 ms: waited 100 ms, within the wait
    assert imu(p, 110) == [5]  # 105 ms after the first waiting sample: beyond the wait
    assert imu(p, 115) == [10]


def test_waiting_samples_go_to_the_filter_when_the_streams_pause():
    p, filt = pairing(sync_mag=True)
    assert p.flush_if_stalled(now_ns=10_000 * MS) == []  # nothing waits
    mag(p, 0, 1.0, received_ms=1000)
    imu(p, 2, received_ms=1001)
    imu(p, 7, received_ms=1002)
    assert p.flush_if_stalled(now_ns=1102 * MS) == []  # 100 ms of silence: not yet a pause
    assert [s.payload for s in p.flush_if_stalled(now_ns=1103 * MS)] == [2, 7]
    assert p.waiting == 0 and paired(filt) == {2: 1.0, 7: None}


def test_a_pause_before_the_first_reading_starts_the_filter_without_it():
    p, filt = pairing()
    imu(p, 0, received_ms=0)
    assert [s.payload for s in p.flush_if_stalled(now_ns=101 * MS)] == [0]
    assert imu(p, 5) == [5]  # started: later samples no longer wait for the first reading
    assert paired(filt) == {0: None, 5: None}


def started_pairing() -> tuple[ImuMagPairing[int], OrientationFilter]:
    """A pairing on the real 9D filter at 200 Hz (5 ms), started by a sample at 0 and a reading
    at 1 ms (the reading goes with the sample at 5 ms)."""
    filt = OrientationFilter(aachen_config("9d"))
    p: ImuMagPairing[int] = ImuMagPairing(filt)
    p.add_imu(0, GYRO, ACCEL, 0, 0)
    assert [s.payload for s in p.add_mag(1 * MS, FIELD_T, 1 * MS)] == [0]
    return p, filt


def add(p: ImuMagPairing[int], stamp_ms: int, gyro: np.ndarray = GYRO):
    (sample,) = p.add_imu(stamp_ms * MS, gyro, ACCEL, stamp_ms, stamp_ms * MS)
    return sample


def test_out_of_order_and_nan_samples_are_dropped_counted_and_reported_once():
    p, _ = started_pairing()
    samples = {
        t: add(p, t, g)
        for t, g in [(5, GYRO), (10, GYRO), (8, GYRO), (15, np.full(3, np.nan)), (20, GYRO)]
    }
    assert samples[8].estimate is None and samples[15].estimate is None
    assert all(samples[t].estimate is not None for t in (5, 10, 20))
    out_of_order = samples[8].drops_changed
    assert out_of_order is not None and (out_of_order.dropped, out_of_order.out_of_order) == (1, 1)
    non_finite = samples[15].drops_changed
    assert non_finite is not None and (non_finite.dropped, non_finite.non_finite) == (2, 1)
    assert all(samples[t].drops_changed is None for t in (5, 10, 20))


def test_a_gap_is_reported_and_the_sample_is_used():
    p, _ = started_pairing()
    assert add(p, 5).drops_changed is None
    late = add(p, 30)  # 25 ms after the last: more than 3 periods of 5 ms
    assert late.estimate is not None
    drops = late.drops_changed
    assert drops is not None and (drops.gap, drops.dropped) == (1, 0)


def test_a_nan_reading_is_not_used_and_its_sample_is_kept_without_a_report():
    p, filt = started_pairing()
    add(p, 5)
    p.add_mag(7 * MS, np.full(3, np.nan), 7 * MS)
    sample = add(p, 10)
    assert sample.estimate is not None and sample.drops_changed is None
    assert filt.drops.mag_invalid == 1  # counted by the filter, but it drops no IMU sample


def first_estimates(field_t: np.ndarray) -> tuple[OrientationEstimate, OrientationEstimate]:
    """6D filter: samples at 0 and 5 ms wait, then the first reading (3 ms) releases both."""
    p: ImuMagPairing[int] = ImuMagPairing(OrientationFilter(aachen_config("6d")))
    assert p.add_imu(0, GYRO, ACCEL, 0, 0) == []
    assert p.add_imu(5 * MS, GYRO, ACCEL, 5, 5 * MS) == []
    before, paired_sample = p.add_mag(3 * MS, field_t, 6 * MS)
    assert before.estimate is not None and paired_sample.estimate is not None
    return before.estimate, paired_sample.estimate


def test_the_first_heading_comes_from_the_reading_the_first_samples_waited_for():
    before, north_y = first_estimates(FIELD_T)  # north along the phone's +y
    _, north_x = first_estimates(np.array([19e-6, 0.0, -45e-6]))  # north along its +x
    assert before.covariance_rad2[2, 2] < 1e-6  # 6D before the reading: relative, exact
    assert 0.0 < north_y.covariance_rad2[2, 2] < np.radians(10.0) ** 2  # now from the field
    # The same flat phone, its heading from the reading: a quarter turn apart.
    dot = abs(float(np.dot(north_y.quat_map_from_imu, north_x.quat_map_from_imu)))
    assert abs(np.degrees(2 * np.arccos(min(1.0, dot))) - 90.0) < 1.0


def test_a_reading_stamped_an_hour_ahead_holds_back_none_of_the_readings_behind_it():
    """issue #23: a magnetometer reading with a bad clock (or left over from a replay's first
    pass) waits for a sample of its own stamp; the readings after it still pair."""
    p, filt = pairing()
    mag(p, 0, 1.0)
    imu(p, 5)
    mag(p, 3_600_000, 9.0)
    for t in range(10, 60, 10):
        mag(p, t - 2, float(t))
        imu(p, t)
    assert paired(filt) == {5: 1.0, 10: 10.0, 20: 20.0, 30: 30.0, 40: 40.0, 50: 50.0}
