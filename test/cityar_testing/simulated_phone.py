"""A simulated recording played by a browser as if it were the phone.

:func:`simulated_phone` reads the first seconds of a ``cityar simulate`` bag — the rendered camera
frames, the IMU and magnetometer samples, the camera calibration, the truth trajectory of
``phone_imu`` — and draws the simulator's GNSS fixes along that trajectory. The camera becomes
Chromium's fake-camera clip (:meth:`SimulatedPhone.write_clip`), its calibration the bridge's
``--camera-info`` YAML (:func:`calibration_yaml`), and :func:`play_sensors` sets Chromium's
virtual sensors and geolocation from the samples in real time, in step with the clip, so the
page streams what the simulated phone measured.

Times are seconds from the recording's start (``t_s``); the truth is ``phone_imu`` in ``map``.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyproj
from rosbags.highlevel import AnyReader

from cityar_ros import topics
from cityar_sim import phone_sensors as ps
from cityar_sim.sim_world import load_sim_world
from cityar_testing.bridge_harness import Chromium, stamp_ns
from cityar_testing.y4m_video import write_y4m

_NS_PER_S = 1_000_000_000
# Chromium's sensor types the phone's samples drive; the gyroscope first, so that the bridge
# pairs each accelerometer reading with the rate of the same interval.
VIRTUAL_SENSORS = ("gyroscope", "accelerometer", "magnetometer")
# Chromium's Magnetometer delivers 10 Hz at most: readings set faster are never seen.
MAGNETOMETER_HZ = 10.0


def _xyz(v) -> tuple[float, float, float]:
    return (v.x, v.y, v.z)


@dataclass(frozen=True)
class SimulatedPhone:
    """The first ``duration_s`` of a simulated recording. Camera: ``frames_bgr`` at ``fps``
    (a little past ``duration_s``, see :func:`simulated_phone`), ``camera_k`` (3×3,
    px) and plumb_bob ``camera_d`` for ``width``×``height``. IMU: specific force (m/s²) and
    rate (rad/s) in ``phone_imu``. Magnetometer: µT in ``phone_imu`` (the Generic Sensor API's
    unit). Fixes: WGS84 degrees, altitude above the ellipsoid (m), horizontal 1-σ (m)."""

    duration_s: float
    fps: float
    frames_bgr: list[np.ndarray]
    camera_k: np.ndarray
    camera_d: np.ndarray
    width: int
    height: int
    imu_t_s: np.ndarray
    accel_mps2: np.ndarray
    gyro_radps: np.ndarray
    mag_t_s: np.ndarray
    mag_ut: np.ndarray
    fix_t_s: np.ndarray
    fix_lat_deg: np.ndarray
    fix_lon_deg: np.ndarray
    fix_alt_m: np.ndarray
    fix_std_m: np.ndarray

    def write_clip(self, path: Path) -> int:
        """The camera frames as Chromium's fake-camera Y4M; returns the number of frames."""
        return write_y4m(path, self.frames_bgr, self.fps)

    def readings(
        self, t0_s: float, t1_s: float, sensors: tuple[str, ...] = VIRTUAL_SENSORS
    ) -> dict[str, dict]:
        """Virtual sensor readings of ``sensors`` for the interval [t0_s, t1_s): the mean of the
        samples in it (a box filter before the browser's lower rate, so the integrated rotation
        is kept), the nearest sample where none falls in it."""
        samples = {
            "gyroscope": (self.imu_t_s, self.gyro_radps),
            "accelerometer": (self.imu_t_s, self.accel_mps2),
            "magnetometer": (self.mag_t_s, self.mag_ut),
        }
        out = {}
        for sensor in sensors:
            t_s, values = samples[sensor]
            inside = (t_s >= t0_s) & (t_s < t1_s)
            v = values[inside].mean(axis=0) if inside.any() else values[_nearest(t_s, t1_s)]
            out[sensor] = {"xyz": {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}}
        return out

    def fix_override(self, i: int) -> dict:
        """Fix ``i`` as ``Emulation.setGeolocationOverride``'s parameters."""
        return {
            "latitude": float(self.fix_lat_deg[i]),
            "longitude": float(self.fix_lon_deg[i]),
            "altitude": float(self.fix_alt_m[i]),
            "accuracy": float(self.fix_std_m[i]),
        }

    def gyro_lag_s(self, t_s: np.ndarray, gyro_radps: np.ndarray, max_lag_s: float = 0.5) -> float:
        """How far the times ``t_s`` (s, on the recording's time) of a stream of the phone's
        gyroscope (N×3, rad/s) lag what it shows: the shift (to 5 ms) that best lines it up
        with the simulated rate, averaged over the browser's 20 ms like the readings."""
        box = max(1, round(0.02 / float(np.median(np.diff(self.imu_t_s)))))
        kernel = np.ones(box) / box
        smooth = np.stack(
            [np.convolve(self.gyro_radps[:, k], kernel, mode="same") for k in range(3)], axis=1
        )
        lags = np.arange(-max_lag_s, max_lag_s + 1e-9, 0.005)
        errors = [
            np.mean(
                [
                    (np.interp(t_s - lag, self.imu_t_s, smooth[:, k]) - gyro_radps[:, k]) ** 2
                    for k in range(3)
                ]
            )
            for lag in lags
        ]
        return float(lags[int(np.argmin(errors))])

    def frame_index(self, image_bgr: np.ndarray) -> int:
        """The clip frame an image (e.g. one the browser streamed) shows: the least mean squared
        difference of the two, grey and at a quarter size."""
        small = _grey_small(image_bgr)
        errors = [float(np.mean((small - _grey_small(f)) ** 2)) for f in self.frames_bgr]
        return int(np.argmin(errors))


def calibration_yaml(k: np.ndarray, d: np.ndarray, width: int, height: int) -> str:
    """A camera (K 3×3 in px, plumb_bob ``d``, size in px) as a ROS calibration YAML: the
    bridge's ``--camera-info``."""
    k_rows = np.asarray(k, float).ravel().tolist()
    p = [*k_rows[0:3], 0.0, *k_rows[3:6], 0.0, *k_rows[6:9], 0.0]

    def block(name: str, rows: int, cols: int, data: list[float]) -> str:
        values = ", ".join(repr(float(v)) for v in data)
        return f"{name}:\n  rows: {rows}\n  cols: {cols}\n  data: [{values}]\n"

    return (
        f"image_width: {width}\nimage_height: {height}\ncamera_name: simulated\n"
        + block("camera_matrix", 3, 3, k_rows)
        + "distortion_model: plumb_bob\n"
        + block("distortion_coefficients", 1, 5, np.asarray(d, float).ravel().tolist())
        + block("rectification_matrix", 3, 3, np.eye(3).ravel().tolist())
        + block("projection_matrix", 3, 4, p)
    )


def _nearest(t_s: np.ndarray, at_s: float) -> int:
    return int(np.argmin(np.abs(t_s - at_s)))


def _grey_small(image_bgr: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY)
    return cv2.resize(grey, None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA).astype(float)


def simulated_phone(
    bag: Path, db: Path, duration_s: float, seed: int, clip_tail_s: float = 1.0
) -> SimulatedPhone:
    """The first ``duration_s`` of the simulated bag ``bag`` of the model in ``db``.

    The clip holds ``clip_tail_s`` more frames than the sensors, so a camera that starts a
    little ahead of them does not loop back to the first frame before the sensors end. The
    simulator gives no GNSS fix inside a building (a receiver has none there); a phone's
    browser reports a location all the same, so the fixes are the simulator's GNSS model along
    the truth with no indoor mask (``seed`` draws their errors)."""
    frames: list[tuple[int, np.ndarray]] = []
    imu: list[tuple[int, tuple, tuple]] = []
    mag: list[tuple[int, tuple]] = []
    truth: list[tuple[int, tuple, tuple]] = []
    info = None
    with AnyReader([bag]) as reader:
        wanted = {
            topics.CAMERA_IMAGE_COMPRESSED,
            topics.CAMERA_INFO,
            topics.IMU_RAW,
            topics.MAG,
            topics.TRUTH_IMU_POSE,
        }
        conns = [c for c in reader.connections if c.topic in wanted]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = stamp_ns(msg)
            if conn.topic == topics.CAMERA_IMAGE_COMPRESSED:
                image = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
                frames.append((stamp, image))
            elif conn.topic == topics.CAMERA_INFO:
                info = info or msg
            elif conn.topic == topics.IMU_RAW:
                imu.append((stamp, _xyz(msg.linear_acceleration), _xyz(msg.angular_velocity)))
            elif conn.topic == topics.MAG:
                mag.append((stamp, _xyz(msg.magnetic_field)))
            else:
                o = msg.pose.orientation
                truth.append((stamp, _xyz(msg.pose.position), (o.w, o.x, o.y, o.z)))
    if not frames or info is None or not imu or not mag or not truth:
        raise ValueError(f"{bag}: not a simulated recording (camera, IMU, magnetometer, truth)")
    frames.sort(key=lambda f: f[0])
    start_ns = min(frames[0][0], imu[0][0], mag[0][0], truth[0][0])

    def seconds(stamp_ns: int) -> float:
        return (stamp_ns - start_ns) / _NS_PER_S

    frame_t = np.array([seconds(s) for s, _ in frames])
    fps = float(1.0 / np.median(np.diff(frame_t)))
    clip = [
        image for (_, image), t in zip(frames, frame_t, strict=True) if t < duration_s + clip_tail_s
    ]
    imu_t = np.array([seconds(s) for s, _, _ in imu])
    mag_t = np.array([seconds(s) for s, _ in mag])
    keep_imu, keep_mag = imu_t < duration_s, mag_t < duration_s
    truth_t = np.array([seconds(s) for s, _, _ in truth])
    trajectory = ps.Trajectory(
        truth_t, np.array([p for _, p, _ in truth]), np.array([q for _, _, q in truth])
    )
    world = load_sim_world(db)
    gnss = ps.simulate_gnss(
        trajectory,
        np.random.default_rng(seed),
        pyproj.CRS.from_epsg(world.srid),
        world.origin_crs_m,
        vertical_srid=world.vertical_srid,
    )
    fix_t = (gnss.stamp_ns - gnss.stamp_ns[0]) / _NS_PER_S + truth_t[0]
    keep_fix = fix_t < duration_s
    return SimulatedPhone(
        duration_s=duration_s,
        fps=fps,
        frames_bgr=clip,
        camera_k=np.reshape(np.array(info.k, float), (3, 3)),
        camera_d=np.array(info.d, float),
        width=int(info.width),
        height=int(info.height),
        imu_t_s=imu_t[keep_imu],
        accel_mps2=np.array([a for _, a, _ in imu])[keep_imu],
        gyro_radps=np.array([g for _, _, g in imu])[keep_imu],
        mag_t_s=mag_t[keep_mag],
        mag_ut=np.array([m for _, m in mag])[keep_mag] * 1e6,
        fix_t_s=fix_t[keep_fix],
        fix_lat_deg=gnss.lat_deg[keep_fix],
        fix_lon_deg=gnss.lon_deg[keep_fix],
        fix_alt_m=gnss.alt_m[keep_fix],
        fix_std_m=gnss.horizontal_std_m[keep_fix],
    )


# When the page's camera <video> started its fake-camera clip, epoch ms on the page's clock
# (the machine's, the test's too: the browser runs beside it). The file device's frames carry
# their time since the capture started (mediaTime) and when they were captured (captureTime,
# DOM ms), so the clip started at captureTime - mediaTime.
_CLIP_START_JS = """new Promise((resolve) => document.getElementById('video')
  .requestVideoFrameCallback((now, meta) => resolve(
    performance.timeOrigin + (meta.captureTime ?? now) - 1000 * meta.mediaTime)))"""


async def clip_start_ns(browser: Chromium, session: str) -> int:
    """When the page's fake camera started its clip (epoch ns), once the camera plays."""
    return round(float(await browser.evaluate(session, _CLIP_START_JS)) * 1e6)


@dataclass(frozen=True)
class SensorPlay:
    """What :func:`play_sensors` did, in ROS/epoch ns (the clock the bridge stamps with): when
    the clip started (the sensors' time 0), the first and the last reading set; how many reading
    sets and fixes it sent."""

    clip_start_ns: int
    first_ns: int
    end_ns: int
    ticks: int
    fixes: int

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.first_ns) * 1e-9


async def play_sensors(
    browser: Chromium, session: str, phone: SimulatedPhone, hz: float = 50.0
) -> SensorPlay:
    """Be the simulated phone until ``phone.duration_s`` into its recording: its IMU as
    virtual sensor readings at ``hz``, its magnetometer at :data:`MAGNETOMETER_HZ`, each fix as
    the geolocation when its time comes. The recording's time is the page camera's clip time
    (:func:`clip_start_ns`), so the frames and the sensors run together; call it once the
    camera plays."""
    clip_ns = await clip_start_ns(browser, session)
    start = time.monotonic() - (time.time_ns() - clip_ns) * 1e-9
    first_ns = time.time_ns()
    ticks, fixes = 0, 0
    previous_s = mag_previous_s = time.monotonic() - start
    while (elapsed_s := time.monotonic() - start) < phone.duration_s:
        readings = phone.readings(previous_s, elapsed_s, VIRTUAL_SENSORS[:2])
        if np.floor(elapsed_s * MAGNETOMETER_HZ) > np.floor(mag_previous_s * MAGNETOMETER_HZ):
            readings |= phone.readings(mag_previous_s, elapsed_s, ("magnetometer",))
            mag_previous_s = elapsed_s
        calls = [
            browser.call(
                "Emulation.setSensorOverrideReadings",
                {"type": sensor, "reading": reading},
                session=session,
            )
            for sensor, reading in readings.items()
        ]
        while fixes < len(phone.fix_t_s) and phone.fix_t_s[fixes] <= elapsed_s:
            calls.append(
                browser.call(
                    "Emulation.setGeolocationOverride", phone.fix_override(fixes), session=session
                )
            )
            fixes += 1
        # Sent together (the browser takes them in order): one round trip per tick, not four.
        await asyncio.gather(*calls)
        previous_s = elapsed_s
        ticks += 1
        next_s = (np.floor(elapsed_s * hz) + 1) / hz
        await asyncio.sleep(max(0.0, start + next_s - time.monotonic()))
    return SensorPlay(clip_ns, first_ns, time.time_ns(), ticks, fixes)
