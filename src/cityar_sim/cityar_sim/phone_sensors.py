"""Sensor models of a smartphone for the simulator: IMU, magnetometer and GNSS from a trajectory.

Pure numpy/scipy; every random draw comes from the caller's seeded ``np.random.Generator``, so a
seed reproduces a recording bit for bit.

API
---
``Trajectory(t_s, position_map_m, quat_map_from_imu)``
    the truth: times (N,) in s, strictly increasing, sampled at >= 200 Hz and smooth; positions
    (N, 3) of ``phone_imu`` in ``map`` (m); orientations (N, 4) wxyz rotating ``phone_imu`` into
    ``map``.
``simulate_imu(traj, rng, phone=NEXUS_5, rate_hz=200.0, ideal=False) -> ImuSamples``
    accelerometer (specific force in ``phone_imu``, m/s², +g on z when lying face up at rest) and
    gyroscope (rad/s in ``phone_imu``) at ``rate_hz`` with timestamp jitter, white noise, turn-on
    bias, bias instability (Gauss-Markov) and random walk, scale and axis misalignment, and
    saturation and quantisation at the phone's range and resolution (thesis Tables 3.4-3.6).
    The accelerometer differentiates the positions twice: a trajectory with a kink in position
    or orientation gives spikes (up to the range), so give it a smooth one.
``simulate_magnetometer(traj, rng, field_map_t, phone=NEXUS_5, rate_hz=50.0, indoor=None,
ideal=False) -> MagSamples``
    the magnetic field (Tesla, ``phone_imu`` axes) with hard and soft iron, white noise,
    quantisation and, where ``indoor(position_map_m) -> bool`` holds, a smooth spatial
    disturbance (steel, wiring) of ``phone.indoor_disturbance_ut``.
``geomagnetic_field_map_t(lat_deg, lon_deg, alt_m, when, crs) -> (3,)``
    the Earth's field (WMM via pygeomag) in ``map`` axes (grid East, grid North, Up), Tesla.
``simulate_gnss(traj, rng, crs, origin_crs_m, rate_hz=1.0, indoor=None, ideal=False,
vertical_srid=0) -> GnssSamples``
    1 Hz fixes: WGS84 latitude/longitude (deg) and altitude (m above the WGS84 ellipsoid, as
    phones report: the model height, in EPSG:``vertical_srid``, plus the EGM96 geoid undulation
    there; ``cityar_import.geoid_heights``) with a slowly varying 2-3 m error that is larger over the first fixes
    (cold start), a reported horizontal standard deviation and a satellite count; no fix at all
    while ``indoor`` holds.

``ideal=True`` turns off every error (noise, bias, scale, misalignment, quantisation, jitter,
iron, disturbance, GNSS error) so integrating the gyroscope reproduces the truth.

Frames follow docs/CONVENTIONS.md. The grid-north rotation (meridian convergence) of the field
is computed here by projecting a short meridian step, independently of the tracker's pyproj
factors, so a sign slip in either shows up as a heading error in the tests.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pyproj
from scipy.interpolate import CubicSpline
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation, RotationSpline

from cityar_import.geoid_heights import model_heights
from cityar_import.srs import transformer

GRAVITY_MPS2 = 9.80665
_NS_PER_S = 1_000_000_000

IndoorTest = Callable[[np.ndarray], np.ndarray]
"""positions (N, 3) in ``map`` (m) -> bool (N,): True where the point is inside a building."""


@dataclass(frozen=True)
class PhoneModel:
    """Error budget of one phone's sensors. Resolutions from the thesis's Tables 3.4-3.6; the
    noise and bias figures are typical datasheet values of the named chips."""

    name: str
    accel_resolution_mps2: float
    gyro_resolution_radps: float
    mag_resolution_ut: float
    accel_range_mps2: float
    gyro_range_radps: float
    accel_noise_density_mps2_rthz: float = 2.9e-3  # 300 ug/sqrt(Hz)
    gyro_noise_density_radps_rthz: float = 1.75e-4  # 0.01 deg/s/sqrt(Hz)
    mag_noise_ut: float = 0.3
    accel_bias_ut_std_mps2: float = 0.04  # turn-on bias, per axis
    gyro_bias_turn_on_std_radps: float = 1.0e-3  # residual after Android's calibration
    gyro_bias_instability_radps: float = 1.0e-4  # Gauss-Markov std
    gyro_bias_correlation_s: float = 100.0
    gyro_bias_random_walk_radps_rts: float = 4.0e-6
    # Factory-calibrated phones: a gyro-only full turn errs by a few tenths of a degree, which is
    # what the thesis's game rotation vector showed after six turns (Fig 5.26: 1-4 deg).
    scale_error_std: float = 0.002
    misalignment_std_rad: float = 0.001
    hard_iron_std_ut: float = 1.5  # residual after the phone's own calibration
    soft_iron_std: float = 0.02
    indoor_disturbance_ut: float = 8.0
    timestamp_jitter_s: float = 2.0e-4


NEXUS_5 = PhoneModel("Google Nexus 5", 5.950928e-4, 1.0681152e-3, 0.14953613, 19.613297, 34.906586)
XPERIA_Z2 = PhoneModel(
    "Sony Xperia Z2", 0.0191497803, 1.0681152e-3, 0.5996704102, 39.2265930176, 34.9065856934
)
PIXEL_2_XL = PhoneModel(
    "Google Pixel 2 XL", 0.0023956299, 1.2207031e-3, 0.1495361328, 156.9064025879, 17.4532928467
)
PHONES: dict[str, PhoneModel] = {"nexus5": NEXUS_5, "xperia_z2": XPERIA_Z2, "pixel2xl": PIXEL_2_XL}


@dataclass(frozen=True)
class Trajectory:
    """Truth of ``phone_imu``: t_s (N,) s, position_map_m (N, 3) m,
    quat_map_from_imu (N, 4) wxyz."""

    t_s: np.ndarray
    position_map_m: np.ndarray
    quat_map_from_imu: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, dtype=np.float64)
        if t.ndim != 1 or t.size < 4 or np.any(np.diff(t) <= 0):
            raise ValueError("Trajectory.t_s must be >= 4 strictly increasing times (s)")
        if np.shape(self.position_map_m) != (t.size, 3):
            raise ValueError("Trajectory.position_map_m must be (N, 3)")
        if np.shape(self.quat_map_from_imu) != (t.size, 4):
            raise ValueError("Trajectory.quat_map_from_imu must be (N, 4) wxyz")


@dataclass(frozen=True)
class ImuSamples:
    """stamp_ns (M,) int64; accel_mps2 (M, 3) specific force and gyro_radps (M, 3), both in
    ``phone_imu``; quat_map_from_imu (M, 4) wxyz truth at the sample times."""

    stamp_ns: np.ndarray
    accel_mps2: np.ndarray
    gyro_radps: np.ndarray
    quat_map_from_imu: np.ndarray


@dataclass(frozen=True)
class MagSamples:
    """stamp_ns (M,) int64; field_t (M, 3) Tesla in ``phone_imu``."""

    stamp_ns: np.ndarray
    field_t: np.ndarray


@dataclass(frozen=True)
class GnssSamples:
    """One row per fix: stamp_ns int64, lat_deg/lon_deg (WGS84), alt_m (m, ellipsoidal),
    horizontal_std_m (what the receiver reports, 1 sigma), satellites (count), and the true
    position_map_m (M, 3) it was drawn around."""

    stamp_ns: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray
    horizontal_std_m: np.ndarray
    satellites: np.ndarray
    position_map_m: np.ndarray = field(repr=False)


def _sample_times(t0: float, t1: float, rate_hz: float, jitter_s: float, rng) -> np.ndarray:
    n = int(np.floor((t1 - t0) * rate_hz)) + 1
    t = t0 + np.arange(n) / rate_hz
    if jitter_s > 0:
        t = t + np.clip(rng.normal(0.0, jitter_s, n), -0.4 / rate_hz, 0.4 / rate_hz)
        t = np.clip(t, t0, t1)
        t = np.maximum.accumulate(t)
        keep = np.concatenate(([True], np.diff(t) > 0))
        t = t[keep]
    return t


def _stamps_ns(t_s: np.ndarray) -> np.ndarray:
    return np.round(t_s * _NS_PER_S).astype(np.int64)


def _rotations(traj: Trajectory) -> Rotation:
    return Rotation.from_quat(np.asarray(traj.quat_map_from_imu, np.float64), scalar_first=True)


def _misalignment(rng, std_scale: float, std_rad: float) -> np.ndarray:
    """Scale and small-angle axis misalignment as one matrix near identity."""
    m = np.diag(1.0 + rng.normal(0.0, std_scale, 3))
    skew = rng.normal(0.0, std_rad, (3, 3))
    np.fill_diagonal(skew, 0.0)
    return m + skew


def _gauss_markov(rng, n: int, dt_s: float, sigma: float, tau_s: float) -> np.ndarray:
    """First-order Gauss-Markov process (n, 3) with stationary std ``sigma``."""
    phi = np.exp(-dt_s / tau_s)
    drive = rng.normal(0.0, sigma * np.sqrt(1.0 - phi * phi), (n, 3))
    start = rng.normal(0.0, sigma, 3)
    out = lfilter([1.0], [1.0, -phi], drive, axis=0)
    return out + start[None, :] * phi ** np.arange(1, n + 1)[:, None]


def _quantise(x: np.ndarray, resolution: float) -> np.ndarray:
    return np.round(x / resolution) * resolution


def simulate_imu(
    traj: Trajectory,
    rng: np.random.Generator,
    phone: PhoneModel = NEXUS_5,
    rate_hz: float = 200.0,
    ideal: bool = False,
) -> ImuSamples:
    """Accelerometer and gyroscope of ``phone`` carried along ``traj`` (see the module doc)."""
    t_truth = np.asarray(traj.t_s, np.float64)
    jitter = 0.0 if ideal else phone.timestamp_jitter_s
    t = _sample_times(t_truth[0], t_truth[-1], rate_hz, jitter, rng)
    rot_spline = RotationSpline(t_truth, _rotations(traj))
    pos_spline = CubicSpline(t_truth, np.asarray(traj.position_map_m, np.float64), axis=0)
    r_map_from_imu = rot_spline(t)
    gyro = rot_spline(t, 1)  # body-frame angular rate of map_from_imu (rad/s)
    accel_map = pos_spline(t, 2)
    specific_force_map = accel_map + np.array([0.0, 0.0, GRAVITY_MPS2])
    accel = r_map_from_imu.inv().apply(specific_force_map)
    if not ideal:
        n = t.size
        dt_s = 1.0 / rate_hz
        accel = accel @ _misalignment(rng, phone.scale_error_std, phone.misalignment_std_rad).T
        accel += rng.normal(0.0, phone.accel_bias_ut_std_mps2, 3)
        accel += rng.normal(0.0, phone.accel_noise_density_mps2_rthz * np.sqrt(rate_hz), (n, 3))
        gyro = gyro @ _misalignment(rng, phone.scale_error_std, phone.misalignment_std_rad).T
        gyro += rng.normal(0.0, phone.gyro_bias_turn_on_std_radps, 3)
        gyro += _gauss_markov(
            rng, n, dt_s, phone.gyro_bias_instability_radps, phone.gyro_bias_correlation_s
        )
        walk = rng.normal(0.0, phone.gyro_bias_random_walk_radps_rts * np.sqrt(dt_s), (n, 3))
        gyro += np.cumsum(walk, axis=0)
        gyro += rng.normal(0.0, phone.gyro_noise_density_radps_rthz * np.sqrt(rate_hz), (n, 3))
        # Saturation at the chip's range (Tables 3.4-3.6), then quantisation.
        accel = np.clip(accel, -phone.accel_range_mps2, phone.accel_range_mps2)
        gyro = np.clip(gyro, -phone.gyro_range_radps, phone.gyro_range_radps)
        accel = _quantise(accel, phone.accel_resolution_mps2)
        gyro = _quantise(gyro, phone.gyro_resolution_radps)
    return ImuSamples(
        stamp_ns=_stamps_ns(t),
        accel_mps2=accel,
        gyro_radps=gyro,
        quat_map_from_imu=r_map_from_imu.as_quat(scalar_first=True),
    )


def _grid_from_true_yaw_rad(lat_deg: float, lon_deg: float, crs: pyproj.CRS) -> float:
    """Rotation about Up taking true-north ENU axes to the CRS's grid axes (rad, counter-clockwise),
    from the direction a short step north along the meridian takes in the grid."""
    to_grid = transformer("EPSG:4326", crs)
    x0, y0 = to_grid.transform(lon_deg, lat_deg)
    x1, y1 = to_grid.transform(lon_deg, lat_deg + 1e-4)
    # True north appears in the grid at counter-clockwise angle atan2(-dx, dy) from grid north.
    return float(np.arctan2(-(x1 - x0), y1 - y0))


def geomagnetic_field_map_t(
    lat_deg: float, lon_deg: float, alt_m: float, when: dt.date, crs: pyproj.CRS | str
) -> np.ndarray:
    """The WMM main field at a place and date in ``map`` axes (grid E, grid N, Up), Tesla (3,)."""
    from pygeomag import GeoMag, decimal_year_from_date

    year = decimal_year_from_date(when)
    coefficients = "wmm/WMM_2025.COF" if year >= 2025.0 else "wmm/WMM_2020.COF"
    res = GeoMag(coefficients_file=coefficients).calculate(
        glat=lat_deg, glon=lon_deg, alt=alt_m / 1000.0, time=year, allow_date_outside_lifespan=True
    )
    # pygeomag: x north, y east, z down (nT) about true north.
    field_true_enu_t = np.array([res.y, res.x, -res.z]) * 1e-9
    yaw = _grid_from_true_yaw_rad(lat_deg, lon_deg, pyproj.CRS.from_user_input(crs))
    return Rotation.from_euler("z", yaw).apply(field_true_enu_t)


def _smooth_disturbance_ut(
    rng: np.random.Generator, amplitude_ut: float, n_modes: int = 12, wavelength_m: float = 4.0
) -> Callable[[np.ndarray], np.ndarray]:
    """A smooth random vector field (µT) over space: a few random plane waves per axis."""
    k = rng.normal(0.0, 2.0 * np.pi / wavelength_m, (n_modes, 3))
    phase = rng.uniform(0.0, 2.0 * np.pi, n_modes)
    amp = rng.normal(0.0, amplitude_ut * np.sqrt(2.0 / n_modes), (n_modes, 3))

    def field_ut(position_map_m: np.ndarray) -> np.ndarray:
        return np.sin(position_map_m @ k.T + phase) @ amp

    return field_ut


def simulate_magnetometer(
    traj: Trajectory,
    rng: np.random.Generator,
    field_map_t: np.ndarray,
    phone: PhoneModel = NEXUS_5,
    rate_hz: float = 50.0,
    indoor: IndoorTest | None = None,
    ideal: bool = False,
) -> MagSamples:
    """Magnetometer of ``phone`` along ``traj`` in the field ``field_map_t`` (Tesla, map axes)."""
    t_truth = np.asarray(traj.t_s, np.float64)
    jitter = 0.0 if ideal else phone.timestamp_jitter_s
    t = _sample_times(t_truth[0], t_truth[-1], rate_hz, jitter, rng)
    rot = RotationSpline(t_truth, _rotations(traj))(t)
    field_ut = np.broadcast_to(np.asarray(field_map_t, np.float64) * 1e6, (t.size, 3)).copy()
    if not ideal and indoor is not None and phone.indoor_disturbance_ut > 0:
        position = CubicSpline(t_truth, np.asarray(traj.position_map_m, np.float64), axis=0)(t)
        inside = np.asarray(indoor(position), bool)
        disturbance = _smooth_disturbance_ut(rng, phone.indoor_disturbance_ut)
        field_ut[inside] += disturbance(position[inside])
    body_ut = rot.inv().apply(field_ut)
    if not ideal:
        soft = np.eye(3) + rng.normal(0.0, phone.soft_iron_std, (3, 3))
        body_ut = body_ut @ soft.T + rng.normal(0.0, phone.hard_iron_std_ut, 3)
        body_ut += rng.normal(0.0, phone.mag_noise_ut, body_ut.shape)
        body_ut = _quantise(body_ut, phone.mag_resolution_ut)
    return MagSamples(stamp_ns=_stamps_ns(t), field_t=body_ut * 1e-6)


def simulate_gnss(
    traj: Trajectory,
    rng: np.random.Generator,
    crs: pyproj.CRS | str,
    origin_crs_m: np.ndarray,
    rate_hz: float = 1.0,
    indoor: IndoorTest | None = None,
    ideal: bool = False,
    error_std_m: float = 2.5,
    error_correlation_s: float = 20.0,
    vertical_srid: int = 0,
) -> GnssSamples:
    """GNSS fixes along ``traj``; ``origin_crs_m`` (3,) is the DB origin (map = CRS - origin),
    ``vertical_srid`` the EPSG code of the model's heights (0: not stated, taken as above the
    geoid). CityImportError when the geoid grid is missing."""
    t_truth = np.asarray(traj.t_s, np.float64)
    t = np.arange(t_truth[0], t_truth[-1] + 1e-9, 1.0 / rate_hz)
    position = CubicSpline(t_truth, np.asarray(traj.position_map_m, np.float64), axis=0)(t)
    outside = np.ones(t.size, bool) if indoor is None else ~np.asarray(indoor(position), bool)
    n = t.size
    if ideal:
        error_m = np.zeros((n, 3))
        std_m = np.full(n, 0.0)
        sats = np.full(n, 12, np.int32)
    else:
        fix_index = np.cumsum(outside) - 1
        cold_start = 1.0 + 4.0 * np.exp(-np.maximum(fix_index, 0) / 4.0)
        error_m = _gauss_markov(rng, n, 1.0 / rate_hz, error_std_m, error_correlation_s)
        error_m[:, 2] *= 1.6  # vertical is worse than horizontal
        error_m *= cold_start[:, None]
        std_m = error_std_m * cold_start * rng.uniform(0.8, 1.25, n)
        sats = rng.integers(6, 13, n).astype(np.int32)
        sats[fix_index < 3] = rng.integers(2, 5, int(np.sum(fix_index < 3)))
    noisy_crs = position + error_m + np.asarray(origin_crs_m, np.float64)
    to_wgs84 = transformer(crs, "EPSG:4326")
    lon, lat = to_wgs84.transform(noisy_crs[:, 0], noisy_crs[:, 1])
    keep = outside
    return GnssSamples(
        stamp_ns=_stamps_ns(t[keep]),
        lat_deg=np.asarray(lat)[keep],
        lon_deg=np.asarray(lon)[keep],
        alt_m=model_heights(vertical_srid).ellipsoidal_height_m(
            np.asarray(lat)[keep], np.asarray(lon)[keep], noisy_crs[keep, 2]
        ),
        horizontal_std_m=std_m[keep],
        satellites=sats[keep],
        position_map_m=position[keep],
    )
