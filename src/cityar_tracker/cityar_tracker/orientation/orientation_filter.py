"""Orientation of ``phone_imu`` in ``map`` from gyroscope, accelerometer and magnetometer.

The estimator is VQF (Laidig & Seel 2023, the ``vqf`` package), which leads the public BROAD
benchmark; it estimates gyro bias at rest and in motion and rejects magnetic disturbances.
Two modes (thesis 2.4.4, 5.4.2):

- ``6d`` relative (Android's game rotation vector): gyro + accelerometer. Its heading is only
  relative; when a magnetometer is present the thesis's accelerometer + magnetometer
  construction (eq 2.19-2.24, ``accel_mag_quat``) sets the initial heading, after which the
  heading drifts only with the gyro. This is what the fusion tracks with after an optical fix.
- ``9d`` absolute (Android's rotation vector): VQF with the magnetometer.

VQF's earth frames are ENU; its 9D frame is magnetic-north aligned. The magnetic → grid rotation
(``HeadingCorrection``: declination and meridian convergence) is applied here, once.

Input semantics, shared by the online ``OrientationFilter`` and the batch ``estimate_orientation``
so both give the same quaternions: samples at a nominal rate; each sample's gyro is scaled by its
real interval over the nominal one (jitter, dropped samples), capped at ``max_gap_s``. The
magnetometer comes at its own rate: a sample carries a new reading or none (``None`` online, a
NaN row in the batch), and VQF's magnetometer step runs only on new readings. Bad input is
dropped and counted (``DropCounts``), never propagated: non-finite or zero-norm vectors,
out-of-order or duplicate stamps; gaps longer than three nominal intervals are counted (the
sample itself is used), and so is a stream that starts over (its stamps far back: the sample is
used, the attitude and bias carry on).

Rates: VQF's sample times are constructor arguments that set its time constants, bias and rest
detection timers. Fixed (``rate_hz``, ``mag_rate_hz``), or by default estimated from the stamps
(``sample_rate.SampleRateEstimator``: the IMU's, and the magnetometer's from the stamps of the
samples that carry a new reading, which are the readings VQF gets). VQF starts at
``INITIAL_RATE_HZ`` / ``INITIAL_MAG_RATE_HZ`` and is rebuilt at the estimated sample times
whenever the rate in effect moves: after 16 intervals when the start guess is off by more than
10 %, when the estimate settles (64 intervals), later on a change of more than 10 %; the new VQF
carries the old one's state on (``_rebuilt_vqf``). The gyro scaling keeps the integrated angle
right whatever the sample time; a wrong one stretches the time constants (a 50 Hz stream taken
for 200 Hz: 4×) and scales the gyro that bias and rest detection see.

Covariance (rad², about ``map`` x, y, z): tilt from a floor plus the low-passed linear
acceleration (which is what corrupts the accelerometer's gravity direction); heading in 6D grows
by VQF's bias uncertainty (rad/s) over time from its initial value; in 9D it relaxes towards the
magnetometer's heading accuracy while the field is undisturbed and grows like 6D while VQF
rejects a disturbance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from vqf import VQF

from cityar_ros.quaternion import multiply_wxyz
from cityar_tracker.errors import TrackerError
from cityar_tracker.orientation.magnetic_model import HeadingCorrection, MagneticReference
from cityar_tracker.orientation.sample_rate import (
    CARRIED_STREAM,
    SampleRateConfig,
    SampleRateEstimator,
    Stamp,
    is_material_change,
)

GRAVITY_MPS2 = 9.80665
MODES = ("6d", "9d")
# Where VQF starts while the rates are estimated (Hz): the simulator's and a phone's fast IMU,
# Android's "game" magnetometer. A wrong guess holds for 16 intervals (0.3 s at 50 Hz).
INITIAL_RATE_HZ = 200.0
INITIAL_MAG_RATE_HZ = 50.0
_NS = 1e-9


@dataclass(frozen=True)
class OrientationFilterConfig:
    """Tuning; times in s, angles in rad. ``rate_hz`` / ``mag_rate_hz`` (Hz) fix the IMU's and
    the magnetometer's rates; None (the default) estimates each from the stamps. ``smoothing_tau_s``
    > 0 adds the thesis's EWMA output smoothing (eq 2.27-2.28, alpha = Ts / (tau + Ts)); it never
    feeds back into the filter."""

    rate_hz: float | None = None
    mag_rate_hz: float | None = None
    mode: str = "9d"
    heading: HeadingCorrection = field(default_factory=HeadingCorrection)
    mag_reference: MagneticReference | None = None
    tau_acc_s: float = 3.0
    tau_mag_s: float = 9.0
    smoothing_tau_s: float = 0.0
    max_gap_s: float = 0.1
    heading_init_samples: int = 10
    tilt_std_floor_rad: float = math.radians(0.5)
    heading_std_mag_rad: float = math.radians(8.0)
    heading_std_unknown_rad: float = math.pi
    gyro_scale_std: float = 0.003

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise TrackerError(f"orientation mode must be one of {MODES}, not {self.mode!r}")
        for what, rate in (("rate", self.rate_hz), ("magnetometer rate", self.mag_rate_hz)):
            if rate is not None and not (rate > 0 and math.isfinite(rate)):
                raise TrackerError(f"orientation {what} must be a positive number of Hz: {rate}")


@dataclass
class DropCounts:
    """How many samples were dropped, by reason; ``gap`` counts intervals > 3 nominal periods,
    ``restart`` streams that started over and ``mag_invalid`` magnetometer readings that were not
    used (none of these drop the IMU sample)."""

    non_finite: int = 0
    zero_norm: int = 0
    out_of_order: int = 0
    duplicate: int = 0
    gap: int = 0
    mag_invalid: int = 0
    restart: int = 0

    @property
    def dropped(self) -> int:
        return self.non_finite + self.zero_norm + self.out_of_order + self.duplicate


@dataclass(frozen=True)
class OrientationEstimate:
    """One output sample: ``quat_map_from_imu`` wxyz, ``covariance_rad2`` 3×3 about map axes."""

    stamp_ns: int
    quat_map_from_imu: np.ndarray
    covariance_rad2: np.ndarray
    rest: bool
    mag_disturbed: bool


@dataclass(frozen=True)
class SampleRates:
    """The rates VQF runs at (Hz), what the stamps say (``*_measured_hz``, None until the estimate
    settles), and whether each rate follows the stamps (``*_estimated``) or is fixed."""

    imu_hz: float
    imu_measured_hz: float | None
    imu_estimated: bool
    mag_hz: float
    mag_measured_hz: float | None
    mag_estimated: bool

    @property
    def mismatch(self) -> bool:
        """True when the stamps contradict a fixed rate by more than 10 %."""
        return any(
            not estimated
            and measured is not None
            and is_material_change(used, measured, SampleRateConfig.change_fraction)
            for used, measured, estimated in (
                (self.imu_hz, self.imu_measured_hz, self.imu_estimated),
                (self.mag_hz, self.mag_measured_hz, self.mag_estimated),
            )
        )

    def describe(self) -> str:
        """One line for a log: per stream, the measured rate and the one the filter runs at."""

        def one(name: str, used: float, measured: float | None, estimated: bool) -> str:
            seen = "not measured yet" if measured is None else f"{measured:.1f} Hz measured"
            how = "estimated" if estimated else "fixed"
            return f"{name} {seen}, filter at {used:.1f} Hz ({how})"

        return (
            f"{one('IMU', self.imu_hz, self.imu_measured_hz, self.imu_estimated)}; "
            f"{one('magnetometer', self.mag_hz, self.mag_measured_hz, self.mag_estimated)}"
        )


@dataclass(frozen=True)
class OrientationTrack:
    """Batch output: the kept samples' stamps (M,), quaternions (M, 4) wxyz, covariances
    (M, 3, 3) rad², rest and disturbance flags (M,), the drop counts and the rates at the end."""

    stamp_ns: np.ndarray
    quat_map_from_imu: np.ndarray
    covariance_rad2: np.ndarray
    rest: np.ndarray
    mag_disturbed: np.ndarray
    drops: DropCounts
    rates: SampleRates


def accel_mag_quat(accel: np.ndarray, mag: np.ndarray) -> np.ndarray:
    """The thesis's accelerometer + magnetometer orientation (eq 2.19-2.24, Android's
    getRotationMatrix): Up from the specific force, East = m × a, North = Up × East. Takes (3,)
    or (N, 3) readings, returns wxyz (4,) or (N, 4) rotating ``phone_imu`` into magnetic-north
    ENU. Raises on a degenerate input (zero, or acceleration parallel to the field)."""
    a = np.asarray(accel, np.float64)
    m = np.asarray(mag, np.float64)
    east = np.cross(m, a)
    norm_e = np.linalg.norm(east, axis=-1, keepdims=True)
    norm_a = np.linalg.norm(a, axis=-1, keepdims=True)
    if not (np.all(norm_e > 1e-12) and np.all(norm_a > 1e-12)):
        raise TrackerError("accel_mag_quat: acceleration parallel to the field or zero")
    east = east / norm_e
    up = a / norm_a
    north = np.cross(up, east)
    r_enu_from_imu = np.stack([east, north, up], axis=-2)
    return _quat_from_matrix(r_enu_from_imu)


def _quat_from_matrix(r: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(r).as_quat(scalar_first=True)


def _yaw_quat(yaw_rad: float) -> tuple[float, float, float, float]:
    return (math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad))


def _twist_yaw(q: tuple) -> float:
    """Rotation about z of the swing-twist decomposition of q (rad)."""
    return 2.0 * math.atan2(q[3], q[0])


def _half_step_back(gyr, ts: float) -> tuple[float, float, float, float]:
    """The body rotation of minus half a sample interval at rate ``gyr`` (rad/s, already scaled
    by the sample's real interval). VQF turns by the whole step ω·Ts at each sample, so its output
    is the attitude half an interval after the sample's stamp (2.5 ms at 200 Hz: 0.4° at 170°/s,
    measured as a turn-rate-proportional error on the look-around); turning back by half a step
    puts it at the stamp."""
    half = -0.5 * ts
    x, y, z = gyr[0] * half, gyr[1] * half, gyr[2] * half
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), x * s, y * s, z * s)


def _bad_vector(v) -> str | None:
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return "non_finite"
    if x * x + y * y + z * z < 1e-24:
        return "zero_norm"
    return None


class _PostProcessor:
    """Per-sample output stage after VQF: heading offset, magnetic → grid rotation, covariance,
    smoothing. Plain-float math so the online and the batch path compute alike."""

    def __init__(self, config: OrientationFilterConfig, ts: float) -> None:
        self.c = config
        self.set_ts(ts)
        self.yaw_corr_q = _yaw_quat(config.heading.yaw_map_from_magnetic_rad)
        self.lin_acc_lp = 0.0
        self.init_sin = 0.0
        self.init_cos = 0.0
        self.init_n = 0
        self.offset_q: tuple[float, float, float, float] | None = None
        # 6D without a magnetometer is relative: its heading is exact at the start, then drifts.
        self.heading_std = config.heading_std_unknown_rad if config.mode == "9d" else 0.0
        self.smoothed: tuple[float, float, float, float] | None = None

    def set_ts(self, ts: float) -> None:
        """The IMU's sample time (s) the gains and the heading drift are per sample of."""
        c = self.c
        self.ts = ts
        self.alpha_acc = ts / (c.tau_acc_s + ts)
        self.alpha_mag = ts / (c.tau_mag_s + ts)
        self.alpha_out = ts / (c.smoothing_tau_s + ts) if c.smoothing_tau_s > 0 else 1.0

    def step(self, q6, q9, acc, gyr, mag_new, have_mag: bool, rest, mag_dist, bias_sigma: float):
        c = self.c
        a_norm = math.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])
        self.lin_acc_lp += self.alpha_acc * (abs(a_norm - GRAVITY_MPS2) - self.lin_acc_lp)
        tilt_std = math.hypot(c.tilt_std_floor_rad, math.atan2(self.lin_acc_lp, GRAVITY_MPS2))
        # Heading error grows with the bias uncertainty while moving (at rest VQF measures the
        # bias directly) and with the gyro's scale error times the angle turned.
        rate = math.sqrt(gyr[0] * gyr[0] + gyr[1] * gyr[1] + gyr[2] * gyr[2])
        drift = ((0.0 if rest else bias_sigma) + c.gyro_scale_std * rate) * self.ts
        if c.mode == "9d":
            q_mag = q9
            if not have_mag:
                self.heading_std = c.heading_std_unknown_rad
            elif mag_dist:
                self.heading_std = min(self.heading_std + drift, c.heading_std_unknown_rad)
            else:
                self.heading_std = min(self.heading_std, 2.0 * c.heading_std_mag_rad)
                self.heading_std += self.alpha_mag * (c.heading_std_mag_rad - self.heading_std)
        else:
            if self.init_n < c.heading_init_samples and mag_new is not None:
                try:
                    q_am = tuple(accel_mag_quat(acc, mag_new))
                except TrackerError:
                    q_am = None
                if q_am is not None:
                    q6_inv = (q6[0], -q6[1], -q6[2], -q6[3])
                    yaw = _twist_yaw(multiply_wxyz(q_am, q6_inv))
                    self.init_sin += math.sin(yaw)
                    self.init_cos += math.cos(yaw)
                    self.init_n += 1
                    self.offset_q = _yaw_quat(math.atan2(self.init_sin, self.init_cos))
                    self.heading_std = c.heading_std_mag_rad
            self.heading_std = min(self.heading_std + drift, c.heading_std_unknown_rad)
            q_mag = None if self.offset_q is None else multiply_wxyz(self.offset_q, q6)
        q_map = q6 if q_mag is None else multiply_wxyz(self.yaw_corr_q, q_mag)
        q_map = multiply_wxyz(q_map, _half_step_back(gyr, self.ts))
        return self._smooth(q_map), tilt_std * tilt_std, self.heading_std * self.heading_std

    def _smooth(self, q: tuple) -> tuple:
        if self.alpha_out >= 1.0:
            return q
        s = self.smoothed
        if s is None:
            self.smoothed = q
            return q
        if s[0] * q[0] + s[1] * q[1] + s[2] * q[2] + s[3] * q[3] < 0.0:
            q = (-q[0], -q[1], -q[2], -q[3])
        a = self.alpha_out
        blended = tuple(a * qi + (1.0 - a) * si for qi, si in zip(q, s, strict=True))
        n = math.sqrt(sum(x * x for x in blended))
        self.smoothed = tuple(x / n for x in blended)
        return self.smoothed


def _make_vqf(config: OrientationFilterConfig, ts: float, mag_ts: float) -> VQF:
    """A fresh VQF at the IMU's and the magnetometer's sample times (s)."""
    vqf = VQF(ts, magTs=mag_ts, tauAcc=config.tau_acc_s, tauMag=config.tau_mag_s)
    if config.mag_reference is not None:
        # The WMM's norm and dip let VQF judge disturbances from the first sample on, instead of
        # waiting for 20 deg/s of motion to accept a field (magNewMinGyr). VQF sees µT.
        vqf.setMagRef(config.mag_reference.norm_t * 1e6, config.mag_reference.dip_rad)
    return vqf


# VQF's second-order low-pass filters, whose coefficients depend on the sample time: (state,
# last output or None where VQF keeps none, coefficient name without its B / A).
_LOW_PASS_STATES = (
    ("accLpState", "lastAccLp", "accLp"),
    ("motionBiasEstRLpState", None, "accLp"),
    ("motionBiasEstBiasLpState", None, "accLp"),
    ("restGyrLpState", "restLastGyrLp", "restGyrLp"),
    ("restAccLpState", "restLastAccLp", "restAccLp"),
    ("magNormDipLpState", "magNormDip", "magNormDipLp"),
)


def _scale_low_pass(lp: list[float], factor: float) -> np.ndarray:
    """A VQF low-pass state (interleaved pairs) of a signal multiplied by ``factor``; in the
    averaging start-up (NaN first) only the sums after the sample count scale."""
    out = np.array(lp, dtype=np.float64)
    if np.isnan(out[0]):
        out[2:] *= factor
    else:
        out *= factor
    return out


@dataclass(frozen=True)
class _SampleTimes:
    """The sample times VQF runs at (s); ``*_after_guess``: VQF ran at a start guess before
    these, not at a measured rate."""

    ts: float
    mag_ts: float
    imu_after_guess: bool = False
    mag_after_guess: bool = False


def _rebuilt_vqf(old: VQF, config: OrientationFilterConfig, times: _SampleTimes) -> VQF:
    """A VQF at new sample times (s) that carries on from ``old``: its whole state (attitude 6D
    and 9D, gyro bias and its covariance, rest and disturbance detection, the accepted field) is
    copied, and the low-pass filters' states are moved to the new coefficients the way VQF's own
    ``setTauAcc`` does (exact in steady state, no output jump otherwise; where VQF keeps no last
    output, its state's first half stands in, as there). A filter still in its averaging start-up
    counts samples, and at the new sample time the count is the time it was meant to be.

    After a start guess, what VQF accumulated is in the guess's units. It is fed the gyro scaled
    by interval / sample time, so what it measured of the gyro (bias, the rest detector's
    low-pass and deviation, the motion bias filter's bias) scales by old / new sample time (a
    50 Hz stream's bias learnt at the 200 Hz guess is 4× too large), and its timers (rest,
    undisturbed field, field candidate: a sample time per sample) by new / old. The bias
    covariance stays: after a guess's few samples it is still the prior, which is in real units
    (scaled, it made VQF 16× too sure of a bias it had hardly learnt, and on the bench's walk
    the heading drifted away); for a bias actually learnt it errs on the safe side. After a
    measured rate (a stream that changed its rate) the state is taken as it is: it was learnt at
    the right rate up to the change, the samples since at the old one are a transient."""
    new = _make_vqf(config, times.ts, times.mag_ts)
    state = old.state
    c_old, c_new = old.coeffs, new.coeffs
    if times.imu_after_guess:
        k = c_old["gyrTs"] / times.ts
        state["bias"] = (np.array(state["bias"], dtype=np.float64) * k).tolist()
        state["restLastGyrLp"] = (np.array(state["restLastGyrLp"], dtype=np.float64) * k).tolist()
        state["restLastSquaredDeviations"][0] *= k * k
        for name in ("restGyrLpState", "motionBiasEstBiasLpState"):
            state[name] = _scale_low_pass(state[name], k).tolist()
        state["restT"] /= k
    if times.mag_after_guess:
        m = times.mag_ts / c_old["magTs"]
        state["magUndisturbedT"] *= m
        state["magCandidateT"] *= m
    for name, last, coeffs in _LOW_PASS_STATES:
        lp = np.array(state[name], dtype=np.float64)
        last_y = lp[0::2].copy() if last is None else np.array(state[last], dtype=np.float64)
        VQF.filterAdaptStateForCoeffChange(
            last_y,
            np.asarray(c_old[coeffs + "B"], dtype=np.float64),
            np.asarray(c_old[coeffs + "A"], dtype=np.float64),
            np.asarray(c_new[coeffs + "B"], dtype=np.float64),
            np.asarray(c_new[coeffs + "A"], dtype=np.float64),
            lp,
        )
        state[name] = lp
    new.state = state
    return new


class _Rates:
    """The IMU's and the magnetometer's rate estimators and the sample times (s) VQF runs at:
    the same steps for the online and the batch filter, so both rebuild VQF at the same sample."""

    def __init__(self, config: OrientationFilterConfig) -> None:
        self.imu_estimated = config.rate_hz is None
        self.mag_estimated = config.mag_rate_hz is None
        self.imu = SampleRateEstimator(config.rate_hz or INITIAL_RATE_HZ)
        self.mag = SampleRateEstimator(config.mag_rate_hz or INITIAL_MAG_RATE_HZ, CARRIED_STREAM)
        self.times = _SampleTimes(self.imu.period_s, self.mag.period_s)
        self._imu_at_guess = self.imu_estimated
        self._mag_at_guess = self.mag_estimated
        self._moved = False  # an estimator's rate moved or settled since the last retune
        # The node logs the rates when an estimate settles or changes (also a fixed rate's).
        self.report_pending = False

    @property
    def ts(self) -> float:
        return self.times.ts

    @property
    def mag_ts(self) -> float:
        return self.times.mag_ts

    def add_imu(self, stamp_ns: int) -> Stamp:
        verdict = self.imu.add(stamp_ns)
        self._moved = self._moved or self.imu.changed
        return verdict

    def add_mag(self, stamp_ns: int) -> None:
        """The stamp of the IMU sample that carries a new reading to VQF."""
        self.mag.add(stamp_ns)
        self._moved = self._moved or self.mag.changed

    def retune(self) -> _SampleTimes | None:
        """After a sample's stamps went to ``add_imu`` / ``add_mag``: the new sample times when
        they changed (VQF must be rebuilt), else None."""
        if not self._moved:
            return None  # the sample times follow the estimators' rates, which did not move
        self._moved = False
        self.report_pending = True
        ts = self.imu.period_s if self.imu_estimated else self.ts
        mag_ts = self.mag.period_s if self.mag_estimated else self.mag_ts
        if (ts, mag_ts) == (self.ts, self.mag_ts):
            return None
        imu_after_guess = self._imu_at_guess and ts != self.ts
        mag_after_guess = self._mag_at_guess and mag_ts != self.mag_ts
        self._imu_at_guess = self._imu_at_guess and not imu_after_guess
        self._mag_at_guess = self._mag_at_guess and not mag_after_guess
        self.times = _SampleTimes(ts, mag_ts, imu_after_guess, mag_after_guess)
        return self.times

    def gap_period_s(self) -> float:
        """The period a gap is judged against (s): the one in effect, but while it is the start
        guess at least the shortest interval seen, so that a stream slower than the guess does
        not count each of its samples as a gap."""
        shortest = self.imu.shortest_interval_ns
        if not self.imu_estimated or not self.imu.guessed or shortest is None:
            return self.ts
        return max(self.ts, shortest * _NS)

    def snapshot(self) -> SampleRates:
        return SampleRates(
            1.0 / self.ts,
            self.imu.measured_hz,
            self.imu_estimated,
            1.0 / self.mag_ts,
            self.mag.measured_hz,
            self.mag_estimated,
        )


def _count_rejected(drops: DropCounts, verdict: Stamp) -> None:
    if verdict is Stamp.DUPLICATE:
        drops.duplicate += 1
    else:
        drops.out_of_order += 1


class OrientationFilter:
    """Online filter: feed samples in arrival order with ``update``; ``drops`` counts rejects,
    ``rates`` tells the sample rates, ``take_rates_report`` them once after they settle or
    change."""

    def __init__(self, config: OrientationFilterConfig) -> None:
        self.config = config
        self._rates = _Rates(config)
        self._vqf = _make_vqf(config, self._rates.ts, self._rates.mag_ts)
        self._post = _PostProcessor(config, self._rates.ts)
        self._last_stamp_ns: int | None = None
        self._have_mag = False
        self.drops = DropCounts()

    @property
    def rates(self) -> SampleRates:
        return self._rates.snapshot()

    def take_rates_report(self) -> SampleRates | None:
        """The rates, when an estimate settled or changed since the last call; else None."""
        if not self._rates.report_pending:
            return None
        self._rates.report_pending = False
        return self._rates.snapshot()

    def update(
        self,
        stamp_ns: int,
        gyro_radps: np.ndarray,
        accel_mps2: np.ndarray,
        mag_t: np.ndarray | None = None,
    ) -> OrientationEstimate | None:
        """One IMU sample (stamp in ns, rad/s and m/s² in ``phone_imu``) and optionally a new
        magnetometer reading (Tesla); returns the estimate, or None when the sample is dropped."""
        mag_ut = None
        if mag_t is not None:
            if _bad_vector(mag_t) is None:
                mag_ut = np.array(mag_t, dtype=np.float64) * 1e6
                self._have_mag = True
            else:
                self.drops.mag_invalid += 1
        # A zero gyro is a phone at rest; a zero accelerometer is a broken reading.
        reason = "non_finite" if _bad_vector(gyro_radps) == "non_finite" else None
        reason = reason or _bad_vector(accel_mps2)
        if reason is not None:
            setattr(self.drops, reason, getattr(self.drops, reason) + 1)
            return None
        stamp_ns = int(stamp_ns)
        rates = self._rates
        verdict = rates.add_imu(stamp_ns)
        if not verdict.accepted:
            _count_rejected(self.drops, verdict)
            return None
        if mag_ut is not None:
            rates.add_mag(stamp_ns)
        times = rates.retune()
        if times is not None:
            self._vqf = _rebuilt_vqf(self._vqf, self.config, times)
            self._post.set_ts(times.ts)
        last_ns = self._last_stamp_ns
        if verdict is Stamp.NEXT and last_ns is not None:
            dt_s = (stamp_ns - last_ns) * _NS
            if dt_s > 3.0 * rates.gap_period_s():
                self.drops.gap += 1
        else:
            dt_s = rates.ts
            if verdict is Stamp.RESTART:
                self.drops.restart += 1
        self._last_stamp_ns = stamp_ns
        scale = min(dt_s, self.config.max_gap_s) / rates.ts
        gyr = np.ascontiguousarray(gyro_radps, dtype=np.float64) * scale
        acc = np.ascontiguousarray(accel_mps2, dtype=np.float64)
        v = self._vqf
        if mag_ut is None:
            v.update(gyr, acc)
        else:
            v.update(gyr, acc, mag_ut)
        _, bias_sigma = v.getBiasEstimate()
        rest, mag_dist = bool(v.getRestDetected()), bool(v.getMagDistDetected())
        q, var_tilt, var_heading = self._post.step(
            v.getQuat6D().tolist(),
            v.getQuat9D().tolist(),
            acc.tolist(),
            gyr.tolist(),
            None if mag_ut is None else mag_ut.tolist(),
            self._have_mag,
            rest,
            mag_dist,
            float(bias_sigma),
        )
        cov = np.diag((var_tilt, var_tilt, var_heading))
        return OrientationEstimate(stamp_ns, np.array(q), cov, rest, mag_dist)


def _valid_values(gyr: np.ndarray, acc: np.ndarray, drops: DropCounts) -> np.ndarray:
    """Mask of the rows whose values the online filter takes (non-finite, zero norm)."""
    finite = np.isfinite(gyr).all(1)
    acc_finite = np.isfinite(acc).all(1)
    acc_zero = acc_finite & (np.einsum("ij,ij->i", acc, acc) < 1e-24)
    drops.non_finite += int(np.sum(~finite | ~acc_finite))
    drops.zero_norm += int(np.sum(finite & acc_zero))
    return finite & acc_finite & ~acc_zero


@dataclass(frozen=True)
class _Segment:
    """Kept rows ``start`` onwards run at ``times`` until the next segment."""

    start: int
    times: _SampleTimes


def _walk_stamps(
    stamp_ns: np.ndarray,
    valid: np.ndarray,
    is_new_mag: np.ndarray,
    rates: _Rates,
    drops: DropCounts,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[_Segment]]:
    """The online stamp rules row by row: the kept rows, each one's interval (s), its gap period
    (s), and where the sample times change. A stream's first sample (and a restart's) gets the
    sample time in effect as its interval."""
    kept: list[int] = []
    dt_s: list[float] = []
    gap_s: list[float] = []
    segments = [_Segment(0, rates.times)]
    last_ns = 0
    new_mag = is_new_mag.tolist()
    for k in np.flatnonzero(valid).tolist():
        stamp = int(stamp_ns[k])
        verdict = rates.add_imu(stamp)
        if not verdict.accepted:
            _count_rejected(drops, verdict)
            continue
        if new_mag[k]:
            rates.add_mag(stamp)
        times = rates.retune()
        if times is not None:
            if segments[-1].start == len(kept):
                segments.pop()  # a segment without rows: VQF was rebuilt before using it
            segments.append(_Segment(len(kept), times))
        if verdict is Stamp.NEXT:
            dt_s.append((stamp - last_ns) * _NS)
        else:
            dt_s.append(rates.ts)
            if verdict is Stamp.RESTART:
                drops.restart += 1
        gap_s.append(rates.gap_period_s())
        last_ns = stamp
        kept.append(k)
    return np.array(kept, dtype=np.int64), np.array(dt_s), np.array(gap_s), segments


def estimate_orientation(
    stamp_ns: np.ndarray,
    gyro_radps: np.ndarray,
    accel_mps2: np.ndarray,
    mag_t: np.ndarray | None,
    config: OrientationFilterConfig,
) -> OrientationTrack:
    """Batch filter over (N,) stamps and (N, 3) samples; ``mag_t`` (N, 3) Tesla with NaN rows
    where no new reading came, or None. Same results as ``OrientationFilter``."""
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    gyr = np.asarray(gyro_radps, dtype=np.float64)
    acc = np.asarray(accel_mps2, dtype=np.float64)
    n = stamp_ns.size
    if gyr.shape != (n, 3) or acc.shape != (n, 3):
        raise TrackerError("estimate_orientation: gyro and accel must be (N, 3) like the stamps")
    drops = DropCounts()
    valid = _valid_values(gyr, acc, drops)

    # Rows without a new reading stay zero: VQF skips a [0, 0, 0] magnetometer sample.
    mag_new = np.zeros((n, 3))
    is_new = np.zeros(n, bool)
    have_mag = np.zeros(n, bool)
    if mag_t is not None:
        mag = np.asarray(mag_t, dtype=np.float64)
        if mag.shape != (n, 3):
            raise TrackerError("estimate_orientation: mag must be (N, 3) like the stamps")
        present = ~np.isnan(mag).all(1)
        is_new = np.isfinite(mag).all(1) & (np.einsum("ij,ij->i", mag, mag) > 1e-24)
        drops.mag_invalid += int(np.sum(present & ~is_new))
        have_mag = np.logical_or.accumulate(is_new)
        mag_new[is_new] = mag[is_new] * 1e6

    rates = _Rates(config)
    idx, dt_s, gap_s, segments = _walk_stamps(stamp_ns, valid, is_new, rates, drops)
    s = stamp_ns[idx]
    if idx.size == 0:
        empty = np.zeros(0, bool)
        return OrientationTrack(
            s, np.zeros((0, 4)), np.zeros((0, 3, 3)), empty, empty, drops, rates.snapshot()
        )
    drops.gap += int(np.sum(dt_s > 3.0 * gap_s))
    ts_rows = np.empty(idx.size)
    bounds = [seg.start for seg in segments[1:]] + [idx.size]
    for seg, end in zip(segments, bounds, strict=True):
        ts_rows[seg.start : end] = seg.times.ts
    scale = np.minimum(dt_s, config.max_gap_s) / ts_rows
    g = np.ascontiguousarray(gyr[idx] * scale[:, None])
    a = np.ascontiguousarray(acc[idx])
    m = np.ascontiguousarray(mag_new[idx])
    vqf = _make_vqf(config, segments[0].times.ts, segments[0].times.mag_ts)
    parts = []
    for seg, end in zip(segments, bounds, strict=True):
        if seg.start > 0:
            vqf = _rebuilt_vqf(vqf, config, seg.times)
        parts.append(vqf.updateBatch(g[seg.start : end], a[seg.start : end], m[seg.start : end]))
    out = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}

    post = _PostProcessor(config, segments[0].times.ts)
    # Plain Python floats in the per-sample loop: numpy scalars would cost more than VQF itself.
    q6s, q9s = out["quat6D"].tolist(), out["quat9D"].tolist()
    rests, dists = out["restDetected"].tolist(), out["magDistDetected"].tolist()
    sigmas = out["biasSigma"].tolist()
    news, haves = is_new[idx].tolist(), have_mag[idx].tolist()
    a_list, g_list, m_list = a.tolist(), g.tolist(), m.tolist()
    step = post.step
    results = []
    for seg, end in zip(segments, bounds, strict=True):
        post.set_ts(seg.times.ts)
        results += [
            step(q6s[k], q9s[k], a_list[k], g_list[k], m_list[k] if news[k] else None, haves[k],
                 rests[k], dists[k], sigmas[k])
            for k in range(seg.start, end)
        ]  # fmt: skip
    quats = np.array([r[0] for r in results], dtype=np.float64).reshape(-1, 4)
    covs = np.zeros((idx.size, 3, 3))
    covs[:, 0, 0] = covs[:, 1, 1] = [r[1] for r in results]
    covs[:, 2, 2] = [r[2] for r in results]
    return OrientationTrack(
        stamp_ns=s,
        quat_map_from_imu=quats,
        covariance_rad2=covs,
        rest=out["restDetected"].astype(bool),
        mag_disturbed=out["magDistDetected"].astype(bool),
        drops=drops,
        rates=rates.snapshot(),
    )
