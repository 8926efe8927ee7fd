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
magnetometer comes at its own rate (``mag_rate_hz``): a sample carries a new reading or none
(``None`` online, a NaN row in the batch), and VQF's magnetometer step runs only on new readings. Bad input is dropped and counted (``DropCounts``), never propagated: non-finite or
zero-norm vectors, out-of-order or duplicate stamps; gaps longer than three nominal intervals are
counted (the sample itself is used).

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

GRAVITY_MPS2 = 9.80665
MODES = ("6d", "9d")
_NS = 1e-9


@dataclass(frozen=True)
class OrientationFilterConfig:
    """Tuning; times in s, angles in rad. ``smoothing_tau_s`` > 0 adds the thesis's EWMA output
    smoothing (eq 2.27-2.28, alpha = Ts / (tau + Ts)); it never feeds back into the filter."""

    rate_hz: float = 200.0
    mag_rate_hz: float = 50.0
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
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)):
            raise TrackerError(f"orientation rate must be a positive number of Hz: {self.rate_hz}")


@dataclass
class DropCounts:
    """How many samples were dropped, by reason; ``gap`` counts intervals > 3 nominal periods and
    ``mag_invalid`` magnetometer readings that were not used (neither drop the IMU sample)."""

    non_finite: int = 0
    zero_norm: int = 0
    out_of_order: int = 0
    duplicate: int = 0
    gap: int = 0
    mag_invalid: int = 0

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
class OrientationTrack:
    """Batch output: the kept samples' stamps (M,), quaternions (M, 4) wxyz, covariances
    (M, 3, 3) rad², rest and disturbance flags (M,), and the drop counts."""

    stamp_ns: np.ndarray
    quat_map_from_imu: np.ndarray
    covariance_rad2: np.ndarray
    rest: np.ndarray
    mag_disturbed: np.ndarray
    drops: DropCounts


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

    def __init__(self, config: OrientationFilterConfig) -> None:
        self.c = config
        self.ts = 1.0 / config.rate_hz
        self.yaw_corr_q = _yaw_quat(config.heading.yaw_map_from_magnetic_rad)
        self.alpha_acc = self.ts / (config.tau_acc_s + self.ts)
        self.alpha_mag = self.ts / (config.tau_mag_s + self.ts)
        self.alpha_out = (
            self.ts / (config.smoothing_tau_s + self.ts) if config.smoothing_tau_s > 0 else 1.0
        )
        self.lin_acc_lp = 0.0
        self.init_sin = 0.0
        self.init_cos = 0.0
        self.init_n = 0
        self.offset_q: tuple[float, float, float, float] | None = None
        # 6D without a magnetometer is relative: its heading is exact at the start, then drifts.
        self.heading_std = config.heading_std_unknown_rad if config.mode == "9d" else 0.0
        self.smoothed: tuple[float, float, float, float] | None = None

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


def _make_vqf(config: OrientationFilterConfig) -> VQF:
    ts = 1.0 / config.rate_hz
    vqf = VQF(ts, magTs=1.0 / config.mag_rate_hz, tauAcc=config.tau_acc_s, tauMag=config.tau_mag_s)
    if config.mag_reference is not None:
        # The WMM's norm and dip let VQF judge disturbances from the first sample on, instead of
        # waiting for 20 deg/s of motion to accept a field (magNewMinGyr). VQF sees µT.
        vqf.setMagRef(config.mag_reference.norm_t * 1e6, config.mag_reference.dip_rad)
    return vqf


class OrientationFilter:
    """Online filter: feed samples in stamp order with ``update``; ``drops`` counts rejects."""

    def __init__(self, config: OrientationFilterConfig) -> None:
        self.config = config
        self._ts = 1.0 / config.rate_hz
        self._vqf = _make_vqf(config)
        self._post = _PostProcessor(config)
        self._last_stamp_ns: int | None = None
        self._have_mag = False
        self.drops = DropCounts()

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
        if self._last_stamp_ns is None:
            dt_s = self._ts
        else:
            if stamp_ns == self._last_stamp_ns:
                self.drops.duplicate += 1
                return None
            if stamp_ns < self._last_stamp_ns:
                self.drops.out_of_order += 1
                return None
            dt_s = (stamp_ns - self._last_stamp_ns) * _NS
            if dt_s > 3.0 * self._ts:
                self.drops.gap += 1
        self._last_stamp_ns = stamp_ns
        scale = min(dt_s, self.config.max_gap_s) / self._ts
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


def _validate_batch(stamp_ns, gyr, acc, drops: DropCounts) -> np.ndarray:
    """Mask of kept rows, applying the online rules in order (non-finite, zero norm, stamps)."""
    finite = np.isfinite(gyr).all(1)
    acc_finite = np.isfinite(acc).all(1)
    acc_zero = acc_finite & (np.einsum("ij,ij->i", acc, acc) < 1e-24)
    drops.non_finite += int(np.sum(~finite | ~acc_finite))
    drops.zero_norm += int(np.sum(finite & acc_zero))
    ok = finite & acc_finite & ~acc_zero
    kept_stamps = np.where(ok, stamp_ns, np.iinfo(np.int64).min)
    prev_max = np.concatenate(([np.iinfo(np.int64).min], np.maximum.accumulate(kept_stamps)[:-1]))
    dup = ok & (stamp_ns == prev_max)
    back = ok & (stamp_ns < prev_max)
    drops.duplicate += int(np.sum(dup))
    drops.out_of_order += int(np.sum(back))
    return ok & ~dup & ~back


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
    keep = _validate_batch(stamp_ns, gyr, acc, drops)
    ts = 1.0 / config.rate_hz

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

    idx = np.flatnonzero(keep)
    s = stamp_ns[idx]
    dt_s = np.empty(idx.size)
    if idx.size:
        dt_s[0] = ts
        dt_s[1:] = np.diff(s) * _NS
    drops.gap += int(np.sum(dt_s > 3.0 * ts))
    scale = np.minimum(dt_s, config.max_gap_s) / ts
    if idx.size == 0:
        empty = np.zeros(0, bool)
        return OrientationTrack(s, np.zeros((0, 4)), np.zeros((0, 3, 3)), empty, empty, drops)
    g = np.ascontiguousarray(gyr[idx] * scale[:, None])
    a = np.ascontiguousarray(acc[idx])
    m = np.ascontiguousarray(mag_new[idx])
    out = _make_vqf(config).updateBatch(g, a, m)

    post = _PostProcessor(config)
    # Plain Python floats in the per-sample loop: numpy scalars would cost more than VQF itself.
    q6s, q9s = out["quat6D"].tolist(), out["quat9D"].tolist()
    rests, dists = out["restDetected"].tolist(), out["magDistDetected"].tolist()
    sigmas = out["biasSigma"].tolist()
    news, haves = is_new[idx].tolist(), have_mag[idx].tolist()
    a_list, g_list, m_list = a.tolist(), g.tolist(), m.tolist()
    step = post.step
    results = [
        step(q6s[k], q9s[k], a_list[k], g_list[k], m_list[k] if news[k] else None, haves[k],
             rests[k], dists[k], sigmas[k])
        for k in range(idx.size)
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
    )
