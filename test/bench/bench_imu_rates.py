"""Orientation accuracy at lower IMU rates: the simulator's motions at 200 Hz, and the same
recordings subsampled to 100 Hz and 50 Hz (every 2nd / 4th sample, each magnetometer reading on
the next kept sample), with the rates fixed at the truth ("known") or estimated from the stamps
("estimated"), and the 50 Hz stream run as if it were 200 Hz (what a browser's stream got before
the rates were estimated). Two errors (deg), pooled over the seeds: ``abs``, the attitude against
the truth, which in 6D carries the initial heading from the first magnetometer readings and in
9D the magnetometer's, alike at every rate; and ``rel``, the thesis's measure: the attitude change
since ``SETTLE_S`` estimated against the true one, which is what the rate changes. Then the worst
seed's p95 excess over the 200 Hz run. Subsampling keeps the 200 Hz sensor noise per sample, so
the lower rates are, if anything, noisier than a phone's.

Run: ``.venv/bin/pytest test/bench/bench_imu_rates.py -s -o addopts=""`` (about 40 s).
"""

from __future__ import annotations

import numpy as np

from cityar_testing.motions import horizontal_turns, resting, walk
from cityar_testing.sensor_data import (
    Recording,
    aachen_config,
    angle_deg,
    record,
    relative_error_deg,
)
from cityar_tracker.orientation.orientation_filter import estimate_orientation

SEEDS = (1, 2, 3, 4, 5)
# The stated tolerance (test/orientation/test_sample_rate.py asserts it on a short run): the
# worst seed's relative-error p95 at 50 Hz, rate estimated, exceeds the 200 Hz run's by less.
TOLERANCE_50_HZ_DEG = 0.75
SETTLE_S = 3.0  # the first seconds are the filter's start (tilt, 9D heading), alike at any rate
# (label, subsampling step, fixed IMU rate or None, fixed magnetometer rate or None)
RUNS = (
    ("200 Hz known", 1, 200.0, 50.0),
    ("200 Hz estimated", 1, None, None),
    ("100 Hz known", 2, 100.0, 50.0),
    ("100 Hz estimated", 2, None, None),
    ("50 Hz known", 4, 50.0, 50.0),
    ("50 Hz estimated", 4, None, None),
    ("50 Hz taken for 200 Hz", 4, 200.0, 50.0),
)


def subsampled(rec: Recording, step: int) -> Recording:
    """Every ``step``-th sample of ``rec``; each kept sample carries the newest magnetometer
    reading since the previous kept one (NaN when none), as the pairing would."""
    n = rec.stamp_ns.size
    keep = np.arange(0, n, step)
    has_reading = ~np.isnan(rec.mag_t[:, 0])
    newest = np.maximum.accumulate(np.where(has_reading, np.arange(n), -1))[keep]
    new = newest > np.concatenate(([-1], keep[:-1]))
    mag = np.full((keep.size, 3), np.nan)
    mag[new] = rec.mag_t[newest[new]]
    return Recording(
        rec.stamp_ns[keep], rec.gyro_radps[keep], rec.accel_mps2[keep], mag, rec.truth_quat[keep]
    )


def errors_deg(rec: Recording, mode: str, rate_hz: float | None, mag_rate_hz: float | None):
    """The absolute and the relative error (deg, see the module doc) of each sample after
    ``SETTLE_S``, and the rates VQF ended at."""
    config = aachen_config(mode, rate_hz=rate_hz, mag_rate_hz=mag_rate_hz)
    track = estimate_orientation(rec.stamp_ns, rec.gyro_radps, rec.accel_mps2, rec.mag_t, config)
    assert track.stamp_ns.size == rec.stamp_ns.size
    t_s = (track.stamp_ns - track.stamp_ns[0]) * 1e-9
    after = np.flatnonzero(t_s > SETTLE_S)
    q = track.quat_map_from_imu
    absolute = angle_deg(q[after], rec.truth_quat[after])
    return absolute, relative_error_deg(q, rec.truth_quat, int(after[0]), after), track.rates


def _motions():
    loop = np.array([[0.0, 0.0], [12.0, 0.0], [22.0, 0.0], [22.0, 8.0], [14.0, 8.0], [14.0, 2.0]])
    return (
        ("six turns (tripod)", horizontal_turns()[0]),
        ("walk (building loop)", walk(loop)[0]),
        ("resting 60 s", resting(60.0)),
    )


def test_imu_rate_accuracy_table() -> None:
    rows = []
    worst_excess: dict[str, float] = {}
    for motion, traj in _motions():
        recordings = [record(traj, seed=seed) for seed in SEEDS]
        for mode in ("6d", "9d"):
            p95_200: list[float] = []
            for label, step, rate, mag_rate in RUNS:
                pooled_abs, pooled_rel, p95s, imu_hz = [], [], [], []
                for rec in recordings:
                    absolute, rel, rates = errors_deg(subsampled(rec, step), mode, rate, mag_rate)
                    pooled_abs.append(absolute)
                    pooled_rel.append(rel)
                    p95s.append(float(np.percentile(rel, 95)))
                    imu_hz.append(rates.imu_hz)
                if not p95_200:
                    p95_200 = p95s
                excess = max(p - q for p, q in zip(p95s, p95_200, strict=True))
                worst_excess[label] = max(worst_excess.get(label, -np.inf), excess)
                stats = [
                    f(np.concatenate(pooled))
                    for pooled in (pooled_abs, pooled_rel)
                    for f in (np.median, lambda e: np.percentile(e, 95), np.max)
                ]
                rows.append((motion, mode, label, stats, excess, min(imu_hz), max(imu_hz)))
    print(
        f"\nOrientation error (deg) after {SETTLE_S:.0f} s, seeds {SEEDS} pooled; p95-200: the "
        "worst seed's rel p95 minus its 200 Hz known one"
    )
    print(
        f"{'motion':<21} {'mode':<4} {'run':<23} {'abs med':>7} {'p95':>6} {'max':>6} "
        f"{'rel med':>7} {'p95':>6} {'max':>6} {'p95-200':>7}  VQF at"
    )
    for motion, mode, label, stats, excess, lo, hi in rows:
        rate = f"{lo:.0f} Hz" if lo == hi else f"{lo:.0f}-{hi:.0f} Hz"
        a_med, a_p95, a_max, r_med, r_p95, r_max = stats
        print(
            f"{motion:<21} {mode:<4} {label:<23} {a_med:7.2f} {a_p95:6.2f} {a_max:6.2f} "
            f"{r_med:7.3f} {r_p95:6.3f} {r_max:6.3f} {excess:+7.3f}  {rate}"
        )
    print("worst seed's rel p95 excess over 200 Hz known, all motions and modes:")
    for label, excess in worst_excess.items():
        print(f"  {label:<23} {excess:+.3f} deg")
    # A bench states, it does not gate: the tolerance is the unit test's to hold.
    held = worst_excess["50 Hz estimated"] < TOLERANCE_50_HZ_DEG
    print(
        f"50 Hz estimated within {TOLERANCE_50_HZ_DEG}° of 200 Hz at p95: "
        f"{'holds' if held else 'DOES NOT HOLD'}"
    )
