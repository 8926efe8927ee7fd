"""Sample rates from the stamps: the estimator on plain, seeded stamp sequences (50-500 Hz,
jitter, lost samples, bursts, duplicates, reordering, restarts, rate changes), then the
orientation filter that follows it (VQF rebuilt at the estimated rate with its state kept, the
batch equal to the online filter, 50 Hz as accurate as 200 Hz within the stated tolerance)."""

from __future__ import annotations

import numpy as np
import pytest
from vqf import VQF

from cityar_testing.motions import horizontal_turns, resting
from cityar_testing.sensor_data import Recording, aachen_config, record, relative_error_deg
from cityar_tracker.orientation.orientation_filter import (
    OrientationFilter,
    _make_vqf,
    _rebuilt_vqf,
    _SampleTimes,
    estimate_orientation,
)
from cityar_tracker.orientation.sample_rate import (
    CARRIED_STREAM,
    SampleRateEstimator,
    Stamp,
    snap_rate_hz,
)

RATES_HZ = (50.0, 60.0, 100.0, 200.0, 400.0, 500.0)
T0_NS = 1_000_000_000_000
# The stated accuracy (test/bench/bench_imu_rates.py, worst of five seeds on three motions in
# 6D and 9D: +0.70 deg): the relative attitude error's p95 at 50 Hz, rate estimated, is within
# this of the 200 Hz run's.
RATE_50_HZ_P95_TOLERANCE_DEG = 0.75


def jittered(rate_hz: float, n: int, jitter: float, seed: int) -> np.ndarray:
    """``n`` stamps (ns) at ``rate_hz``, each off by Gaussian noise of ``jitter`` periods."""
    rng = np.random.default_rng(seed)
    period_ns = 1e9 / rate_hz
    t = T0_NS + np.arange(n) * period_ns + rng.normal(0.0, jitter * period_ns, n)
    return np.round(t).astype(np.int64)


def lose(stamps: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """The stamps with ``fraction`` of them lost at random."""
    return stamps[np.random.default_rng(seed).random(stamps.size) >= fraction]


def feed(estimator: SampleRateEstimator, stamps) -> list[Stamp]:
    return [estimator.add(int(s)) for s in stamps]


@pytest.mark.parametrize("rate_hz", RATES_HZ)
@pytest.mark.parametrize("jitter", [0.05, 0.1, 0.2])
def test_rates_from_50_to_500_hz_with_jitter_and_ten_percent_lost(rate_hz, jitter):
    for seed in range(5):
        stamps = lose(jittered(rate_hz, 600, jitter, seed), 0.1, seed + 100)
        est = SampleRateEstimator(200.0)
        verdicts = feed(est, stamps[:64])  # 63 intervals: one short of a full window
        assert not est.settled
        verdicts += feed(est, stamps[64:])
        assert est.settled
        if jitter <= 0.1:
            assert est.rate_hz == rate_hz  # snapped to the nominal rate
        else:
            # 20 % of a period on every stamp and 10 % lost: a full window is within 6 %.
            assert est.rate_hz == pytest.approx(rate_hz, rel=0.06)
        # Jitter this large reorders a few neighbours; every other stamp is the next sample.
        reordered = sum(v is Stamp.OUT_OF_ORDER for v in verdicts)
        assert reordered == est.counts.out_of_order and reordered <= 0.01 * stamps.size
        assert est.counts.duplicate == est.counts.restart == 0


def test_a_wrong_guess_is_corrected_early_and_the_full_window_settles_it():
    stamps = jittered(50.0, 200, 0.1, seed=1)
    est = SampleRateEstimator(200.0)
    changes = []
    for k, stamp in enumerate(stamps):
        est.add(int(stamp))
        if est.changed:
            changes.append((k, est.rate_hz, est.settled))
    assert est.guessed is False
    # After 16 intervals the 4× wrong guess goes; at 64 the full window settles.
    assert [(k, settled) for k, _, settled in changes] == [(16, False), (64, True)]
    assert changes[-1][1] == 50.0


def test_bursts_of_lost_samples_and_of_bunched_stamps():
    rng = np.random.default_rng(7)
    stamps = jittered(100.0, 2000, 0.05, seed=7)
    keep = np.ones(stamps.size, bool)
    for start in rng.choice(stamps.size - 20, 12, replace=False):  # runs of 5-20 lost
        keep[start : start + rng.integers(5, 21)] = False
    lost_runs = stamps[keep]
    est = SampleRateEstimator(200.0)
    feed(est, lost_runs)
    assert keep.mean() < 0.95 and est.rate_hz == 100.0
    # A busy receiver: every 25th sample and the two after it are stamped together when it
    # catches up, 0.1 ms apart, at the time of the third.
    bunched = stamps.copy()
    for start in range(0, stamps.size - 3, 25):
        bunched[start : start + 3] = bunched[start + 2] + np.arange(-2, 1) * 100_000
    est = SampleRateEstimator(200.0)
    assert all(v.accepted for v in feed(est, bunched))
    assert est.rate_hz == 100.0


def test_duplicated_stamps_are_ignored_and_counted():
    stamps = jittered(60.0, 800, 0.1, seed=3)
    rng = np.random.default_rng(3)
    doubled = rng.random(stamps.size) < 0.05
    stream = np.repeat(stamps, np.where(doubled, 2, 1))
    est = SampleRateEstimator(200.0)
    verdicts = feed(est, stream)
    assert sum(v is Stamp.DUPLICATE for v in verdicts) == est.counts.duplicate == doubled.sum()
    assert est.rate_hz == 60.0


def test_out_of_order_stamps_are_ignored_and_counted():
    stamps = jittered(400.0, 3000, 0.05, seed=4)
    swaps = np.arange(10, stamps.size - 1, 37)  # each swapped with the next: one comes late
    stream = stamps.copy()
    stream[swaps], stream[swaps + 1] = stamps[swaps + 1], stamps[swaps]
    est = SampleRateEstimator(200.0)
    verdicts = feed(est, stream)
    assert sum(v is Stamp.OUT_OF_ORDER for v in verdicts) == est.counts.out_of_order == swaps.size
    assert est.rate_hz == 400.0


def test_stamps_rounded_to_a_millisecond_give_60_hz():
    """A browser's coarsened clock: a 60 Hz stream's intervals are 16 or 17 ms."""
    stamps = (jittered(60.0, 500, 0.02, seed=5) // 1_000_000) * 1_000_000
    est = SampleRateEstimator(200.0)
    feed(est, stamps)
    assert est.measured_hz == 60.0 and snap_rate_hz(1000.0 / 16.0, 0.03) != 60.0


def test_a_stream_that_starts_over_is_a_restart_and_one_stray_stamp_is_not():
    first = jittered(200.0, 400, 0.05, seed=6)
    again = first - first[0] + T0_NS - 60 * 10**9  # the same app a minute of clock earlier
    est = SampleRateEstimator(50.0)
    feed(est, first)
    assert est.rate_hz == 200.0 and est.settled
    stray = est.add(0)  # one corrupt stamp: ignored, the stream goes on
    assert stray is Stamp.OUT_OF_ORDER and est.add(int(first[-1]) + 5_000_000) is Stamp.NEXT
    verdicts = feed(est, again)
    assert verdicts[:3] == [Stamp.OUT_OF_ORDER, Stamp.RESTART, Stamp.NEXT]
    assert all(v is Stamp.NEXT for v in verdicts[2:])
    assert (est.counts.restart, est.counts.out_of_order) == (1, 2)
    assert est.settled and est.rate_hz == 200.0  # settled anew from the restarted stream
    est.add(int(again[-1]) - 2_000_000_000)  # a second restart, now at 50 Hz
    feed(est, again[-1] - 1_900_000_000 + np.arange(70) * 20_000_000)
    assert est.counts.restart == 2 and est.rate_hz == 50.0


def test_a_material_rate_change_is_followed_and_a_small_drift_is_not():
    fast = jittered(200.0, 300, 0.05, seed=8)
    slow = fast[-1] + np.cumsum(np.full(200, 20_000_000))
    est = SampleRateEstimator(200.0)
    changed_at = []
    for k, stamp in enumerate(np.concatenate([fast, slow])):
        est.add(int(stamp))
        if est.changed:
            changed_at.append((k, est.rate_hz))
    settle, change = changed_at
    assert settle == (64, 200.0) and change[1] == 50.0
    assert 300 < change[0] <= 300 + 48  # the median turns after half a window
    drift = SampleRateEstimator(200.0)
    feed(drift, jittered(200.0, 100, 0.05, seed=9))
    before = drift.rate_hz
    feed(drift, T0_NS + 10**10 + np.arange(300) * 5_300_000)  # 189 Hz: 6 % slower
    assert before == drift.rate_hz == 200.0 and drift.measured_hz == pytest.approx(188.7, rel=1e-3)


def test_a_magnetometer_carried_by_a_slightly_faster_imu_is_measured_at_its_own_rate():
    """50 Hz readings on the 60 Hz IMU samples after them: one interval in five is a double one.
    The IMU stream's estimate would take them for lost samples and say 60 Hz."""
    imu = jittered(60.0, 1000, 0.05, seed=10)
    mag = T0_NS + 3_000_000 + np.arange(800) * 20_000_000
    carrying = np.unique(imu[np.searchsorted(imu, mag, side="right")[:-2]])
    carried, plain = SampleRateEstimator(50.0, CARRIED_STREAM), SampleRateEstimator(50.0)
    feed(carried, carrying)
    feed(plain, carrying)
    assert carried.rate_hz == 50.0 and plain.rate_hz == 60.0


def subsampled(rec: Recording, step: int) -> Recording:
    """Every ``step``-th sample, each carrying the newest reading since the previous kept one
    (the same as test/bench/bench_imu_rates.py's)."""
    n = rec.stamp_ns.size
    keep = np.arange(0, n, step)
    newest = np.maximum.accumulate(np.where(~np.isnan(rec.mag_t[:, 0]), np.arange(n), -1))[keep]
    new = newest > np.concatenate(([-1], keep[:-1]))
    mag = np.full((keep.size, 3), np.nan)
    mag[new] = rec.mag_t[newest[new]]
    return Recording(
        rec.stamp_ns[keep], rec.gyro_radps[keep], rec.accel_mps2[keep], mag, rec.truth_quat[keep]
    )


def _online(config, rec: Recording):
    filt = OrientationFilter(config)
    quats, reports = [], []
    for k in range(rec.stamp_ns.size):
        mag = None if np.isnan(rec.mag_t[k, 0]) else rec.mag_t[k]
        est = filt.update(int(rec.stamp_ns[k]), rec.gyro_radps[k], rec.accel_mps2[k], mag)
        if est is not None:
            quats.append(est.quat_map_from_imu)
        report = filt.take_rates_report()
        if report is not None:
            reports.append((k, report))
    return filt, np.array(quats), reports


@pytest.mark.parametrize("mode", ["6d", "9d"])
def test_a_50_hz_stream_rebuilds_vqf_and_the_batch_equals_the_online_filter(mode):
    rec = subsampled(record(horizontal_turns(n_turns=1, lead_s=2.0)[0], seed=3), 4)
    config = aachen_config(mode)
    track = estimate_orientation(rec.stamp_ns, rec.gyro_radps, rec.accel_mps2, rec.mag_t, config)
    filt, quats, reports = _online(config, rec)
    np.testing.assert_allclose(quats, track.quat_map_from_imu, atol=1e-12)
    assert track.rates == filt.rates
    rates = filt.rates
    assert (rates.imu_hz, rates.imu_measured_hz, rates.imu_estimated) == (50.0, 50.0, True)
    # The readings VQF gets: those of 50 Hz that are the newest before a 50 Hz sample.
    assert 30.0 < rates.mag_hz < 45.0 and not rates.mismatch
    assert rates.mag_measured_hz == pytest.approx(rates.mag_hz, rel=0.1)
    # Reported when a guess went (16 intervals) and when an estimate settled (64), each once.
    assert [k for k, _ in reports] == [16, 19, 64, 83]
    assert reports[0][1].mag_measured_hz is None
    assert (reports[-1][1].imu_hz, reports[-1][1].mag_hz) == (rates.imu_hz, rates.mag_hz)
    assert track.drops.gap == filt.drops.gap == 0  # a 50 Hz stream is no 200 Hz one with gaps


def test_a_fixed_rate_the_stamps_contradict_is_kept_and_flagged():
    rec = subsampled(record(resting(3.0), seed=2), 4)
    filt, _, reports = _online(aachen_config("6d", rate_hz=200.0, mag_rate_hz=50.0), rec)
    rates = filt.rates
    assert (rates.imu_hz, rates.imu_measured_hz, rates.imu_estimated) == (200.0, 50.0, False)
    assert rates.mismatch and reports[-1][1].mismatch
    assert "IMU 50.0 Hz measured, filter at 200.0 Hz (fixed)" in rates.describe()


def test_rebuilding_vqf_keeps_its_state():
    rec = record(horizontal_turns(n_turns=1, lead_s=2.0)[0], seed=4)
    mag_ut = np.nan_to_num(rec.mag_t * 1e6)
    config = aachen_config("9d")
    g, a = rec.gyro_radps, rec.accel_mps2
    vqf = _make_vqf(config, 0.005, 0.02)
    vqf.updateBatch(g[:800], a[:800], mag_ut[:800])
    same = _rebuilt_vqf(vqf, config, _SampleTimes(0.005, 0.02))
    rest_of_original = vqf.updateBatch(g[800:], a[800:], mag_ut[800:])
    rest_of_rebuilt = same.updateBatch(g[800:], a[800:], mag_ut[800:])
    np.testing.assert_array_equal(rest_of_rebuilt["quat9D"], rest_of_original["quat9D"])

    fresh = _make_vqf(config, 0.005, 0.02)
    fresh.updateBatch(g[:800], a[:800], mag_ut[:800])
    slower = _rebuilt_vqf(fresh, config, _SampleTimes(0.02, 0.04))
    for getter in (VQF.getQuat6D, VQF.getQuat9D, VQF.getRestDetected, VQF.getMagDistDetected):
        np.testing.assert_array_equal(getter(slower), getter(fresh))
    np.testing.assert_array_equal(slower.getBiasEstimate()[0], fresh.getBiasEstimate()[0])
    assert (slower.coeffs["gyrTs"], slower.coeffs["magTs"]) == (0.02, 0.04)
    # After the start guess the gyro it learnt from was scaled by interval / 5 ms: at 20 ms it
    # is a quarter of that, and so is the bias; the rest timer counted 5 ms a sample, now 20.
    after_guess = _rebuilt_vqf(fresh, config, _SampleTimes(0.02, 0.04, True, False))
    np.testing.assert_allclose(after_guess.getBiasEstimate()[0], fresh.getBiasEstimate()[0] / 4)
    assert after_guess.state["restT"] == pytest.approx(4 * fresh.state["restT"])


def test_a_stream_that_starts_over_goes_on_with_the_same_attitude():
    rec = record(resting(4.0), seed=5)
    stamps = rec.stamp_ns.copy()
    stamps[400:] -= 30 * 10**9  # the phone app restarted its clock
    config = aachen_config("6d")
    track = estimate_orientation(stamps, rec.gyro_radps, rec.accel_mps2, rec.mag_t, config)
    filt = OrientationFilter(config)
    quats = []
    for k in range(stamps.size):
        mag = None if np.isnan(rec.mag_t[k, 0]) else rec.mag_t[k]
        est = filt.update(int(stamps[k]), rec.gyro_radps[k], rec.accel_mps2[k], mag)
        if est is not None:
            quats.append(est.quat_map_from_imu)
    np.testing.assert_allclose(np.array(quats), track.quat_map_from_imu, atol=1e-12)
    for drops in (track.drops, filt.drops):
        assert (drops.restart, drops.out_of_order, drops.gap) == (1, 1, 0)
    assert track.stamp_ns.size == stamps.size - 1
    jump = np.degrees(
        2 * np.arccos(min(1.0, abs(float(np.dot(quats[398], quats[399])))))
    )  # the samples either side of the restart
    assert jump < 0.05


def test_50_hz_with_the_rate_estimated_is_within_the_tolerance_of_200_hz():
    """Not timed: the relative attitude error (thesis measure, change since 3 s) of a short
    seeded run, p95, at 50 Hz estimated vs 200 Hz; the stream taken for 200 Hz, as before the
    estimate, is well outside."""
    rec = record(horizontal_turns(n_turns=2, lead_s=3.0)[0], seed=3)

    def p95(rec: Recording, **rates) -> float:
        cfg = aachen_config("6d", **rates)
        track = estimate_orientation(rec.stamp_ns, rec.gyro_radps, rec.accel_mps2, rec.mag_t, cfg)
        t_s = (track.stamp_ns - track.stamp_ns[0]) * 1e-9
        after = np.flatnonzero(t_s > 3.0)
        q = track.quat_map_from_imu
        return float(np.percentile(relative_error_deg(q, rec.truth_quat, after[0], after), 95))

    at_200 = p95(rec, rate_hz=200.0, mag_rate_hz=50.0)
    slow = subsampled(rec, 4)
    estimated = p95(slow)
    known = p95(slow, rate_hz=50.0, mag_rate_hz=50.0)
    as_200 = p95(slow, rate_hz=200.0, mag_rate_hz=50.0)
    assert estimated <= at_200 + RATE_50_HZ_P95_TOLERANCE_DEG
    assert abs(estimated - known) < 0.1
    assert as_200 > at_200 + 1.0
