"""The phone bridge's wire protocol: browser and Sensor Logger messages → SI samples in ROS axes.

Pure core (no rclpy, no aiohttp). A session turns each received message into typed samples whose
units follow REP-145 (m/s², rad/s, Tesla, degrees only for latitude/longitude) and whose axes are
the Android device axes ``phone_imu`` (x right, y to the top of the screen, z out of the screen).
Stamps are ROS time in integer nanoseconds: the phone's clock plus an offset estimated from the
arrival times (:class:`ClockOffsetFilter`).

Browser protocol (the page in ``web/``), version 1:

- text frames, one JSON object each, ``t`` = phone epoch time in milliseconds (float):
  ``{"type": "hello", "v": 1, "ua": str}`` (first message; picks the motion convention),
  ``{"type": "motion", "t", "acc": [x, y, z] | null, "rot": [alpha, beta, gamma] | null}``
  (DeviceMotion: accelerationIncludingGravity m/s², rotationRate deg/s),
  ``{"type": "accel" | "gyro" | "mag", "t", "v": [x, y, z]}`` (Generic Sensor API: m/s², rad/s, µT),
  ``{"type": "quat", "t", "q": [x, y, z, w]}`` (AbsoluteOrientationSensor, device → ENU),
  ``{"type": "orient", "t", "abs": bool, "a", "b", "g"}`` (DeviceOrientation, degrees),
  ``{"type": "fix", "t", "lat", "lon", "alt" | null, "acc", "alt_acc" | null}`` (Geolocation).
- binary frames: ``b"CJPG"`` + float64 little-endian phone epoch ms + a JPEG image.

Axis conventions, made explicit:

- W3C DeviceMotion (current spec, Chrome/Android): accelerationIncludingGravity is the specific
  force in device axes, ≈ (0, 0, +9.81) lying face-up — already the Android/REP-145 sign.
  iOS Safari historically reports the negated vector (:attr:`MotionConvention.INVERTED`).
- rotationRate: deg/s → rad/s, ``alpha`` about x, ``beta`` about y, ``gamma`` about z. This is
  the current spec and what Chromium and WebKit do; the first spec drafts (and older MDN) said
  alpha about z, beta about x, gamma about y. The browser end-to-end test pins it.
- Generic Sensor Accelerometer/Gyroscope/Magnetometer: device axes, m/s² (+g at rest), rad/s, µT.
- Sensor Logger: ns epoch ``time``; gyroscope rad/s, magnetometer µT; ``totalacceleration``
  (with gravity, Android sign) or ``accelerometer`` + ``gravity`` (iOS: all negated).
"""

from __future__ import annotations

import base64
import enum
import json
import math
import re
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import yaml

from cityar_ros.input_validation import DropReason, compressed_image_problem, image_header
from cityar_ros.quaternion import multiply_wxyz
from cityar_tracker.errors import TrackerError

PROTOCOL_VERSION = 1
JPEG_MAGIC = b"CJPG"
_BINARY_HEADER_BYTES = 12
_DEG = math.pi / 180.0
_MICROTESLA = 1e-6
# A phone stamp outside ±1 day of the receiving clock is garbage, not a clock offset.
_MAX_CLOCK_OFFSET_NS = 86_400 * 10**9
# Physical plausibility bounds; a value past them is a broken or hostile message.
_MAX_ACCEL_MPS2 = 50 * 9.81
_MAX_GYRO_RADPS = 100.0
_MAX_MAG_T = 5e-3


class MotionConvention(enum.Enum):
    """Sign of DeviceMotion accelerationIncludingGravity relative to the W3C/Android convention."""

    W3C = "w3c"
    INVERTED = "inverted"

    @classmethod
    def for_user_agent(cls, user_agent: str) -> MotionConvention:
        """iOS/iPadOS WebKit negates the vector; every other engine follows the W3C spec."""
        return cls.INVERTED if re.search(r"iPhone|iPad|iPod", user_agent) else cls.W3C


@dataclass(frozen=True)
class ImuSample:
    """Specific force (m/s², +g at rest) and angular rate (rad/s), both in ``phone_imu`` axes."""

    stamp_ns: int
    accel_mps2: tuple[float, float, float]
    gyro_radps: tuple[float, float, float]


@dataclass(frozen=True)
class MagSample:
    """Magnetic flux density in ``phone_imu`` axes, Tesla."""

    stamp_ns: int
    field_t: tuple[float, float, float]


@dataclass(frozen=True)
class OrientationSample:
    """Orientation of ``phone_imu`` in the ENU world, quaternion (w, x, y, z)."""

    stamp_ns: int
    q_enu_from_imu_wxyz: tuple[float, float, float, float]


@dataclass(frozen=True)
class FixSample:
    """WGS84 fix: degrees, altitude above the ellipsoid in m (NaN if unknown), 1-σ accuracies m."""

    stamp_ns: int
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    horizontal_accuracy_m: float
    vertical_accuracy_m: float


@dataclass(frozen=True)
class ImageSample:
    """One JPEG frame and its size in pixels."""

    stamp_ns: int
    jpeg: bytes
    width_px: int
    height_px: int


Sample = ImuSample | MagSample | OrientationSample | FixSample | ImageSample


class ClockOffsetFilter:
    """Phone clock → ROS clock offset by the minimum-delay filter.

    Each message gives ``recv_ns - phone_ns`` = true offset + transport delay (≥ 0). The minimum
    over a sliding window is the sample that travelled fastest, so it bounds the offset tightest;
    the window lets the estimate follow clock drift.
    """

    def __init__(self, window_s: float = 30.0) -> None:
        self._window_ns = int(window_s * 1e9)
        self._candidates: deque[tuple[int, int]] = deque()  # (recv_ns, offset_ns), increasing

    def update(self, phone_ns: int, recv_ns: int) -> int:
        """Add one observation; return the current offset estimate (ns)."""
        offset_ns = recv_ns - phone_ns
        if abs(offset_ns) > _MAX_CLOCK_OFFSET_NS:
            raise TrackerError(f"phone clock {phone_ns} ns is more than a day off the receiver")
        while self._candidates and self._candidates[-1][1] >= offset_ns:
            self._candidates.pop()
        self._candidates.append((recv_ns, offset_ns))
        while self._candidates[0][0] < recv_ns - self._window_ns:
            self._candidates.popleft()
        return self._candidates[0][1]

    @property
    def offset_ns(self) -> int | None:
        """The current estimate, None before the first observation."""
        return self._candidates[0][1] if self._candidates else None


class TokenBucket:
    """Per-client message rate limit: ``rate_hz`` sustained, ``burst`` at once."""

    def __init__(self, rate_hz: float, burst: float) -> None:
        self.rate_hz = rate_hz
        self.burst = burst
        self._tokens = burst
        self._last_ns: int | None = None

    def allow(self, now_ns: int) -> bool:
        """Take one token if there is one."""
        if self._last_ns is not None:
            elapsed_s = max(0, now_ns - self._last_ns) * 1e-9
            self._tokens = min(self.burst, self._tokens + elapsed_s * self.rate_hz)
        self._last_ns = now_ns
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


def _number(obj: dict, key: str) -> float:
    value = obj.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TrackerError(f"field {key!r} must be a finite number, got {value!r:.40}")
    try:
        number = float(value)
    except OverflowError:  # a JSON integer beyond float's range
        number = math.inf
    if not math.isfinite(number):
        raise TrackerError(f"field {key!r} must be a finite number, got {value!r:.40}")
    return number


def _optional_number(obj: dict, key: str) -> float | None:
    return None if obj.get(key) is None else _number(obj, key)


def _vector3(value: object, name: str, bound: float) -> tuple[float, float, float]:
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise TrackerError(f"field {name!r} must be a list of 3 numbers, got {value!r}")
    x, y, z = (_number({name: v}, name) for v in value)
    vec = (x, y, z)
    if max(abs(v) for v in vec) > bound:
        raise TrackerError(f"field {name!r} out of physical range: {vec}")
    return vec


def _xyz(values: dict, name: str, bound: float) -> tuple[float, float, float]:
    if not isinstance(values, dict):
        raise TrackerError(f"{name}: 'values' must be an object")
    return _vector3([values.get("x"), values.get("y"), values.get("z")], name, bound)


def _unit_quaternion_wxyz(w: float, x: float, y: float, z: float) -> tuple[float, ...]:
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not 0.5 < norm < 2.0:
        raise TrackerError(f"quaternion norm {norm:.3f} is not near 1")
    q = np.array([w, x, y, z]) / norm
    return tuple(float(c) for c in (q if q[0] >= 0 else -q))


def device_orientation_to_quaternion_wxyz(
    alpha_deg: float, beta_deg: float, gamma_deg: float
) -> tuple[float, float, float, float]:
    """W3C DeviceOrientation angles → quaternion (w, x, y, z) of the device in the earth frame.

    The spec composes intrinsic rotations Z(alpha) · X'(beta) · Y''(gamma); the earth frame is
    ENU when the event is absolute (alpha = 0 with the device's y axis to north).
    """
    a, b, g = alpha_deg * _DEG / 2, beta_deg * _DEG / 2, gamma_deg * _DEG / 2
    qz = np.array([math.cos(a), 0.0, 0.0, math.sin(a)])
    qx = np.array([math.cos(b), math.sin(b), 0.0, 0.0])
    qy = np.array([math.cos(g), 0.0, math.sin(g), 0.0])
    q = multiply_wxyz(multiply_wxyz(qz, qx), qy)
    return _unit_quaternion_wxyz(*q)


# Largest frame the bridge passes on (4K UHD): every camera node decodes each frame, so one phone
# must not make them decode the validation layer's 50 Mpx at its message rate.
BRIDGE_PIXEL_BUDGET = 3840 * 2160
# A whole JPEG ends with EOI; encoders may pad a few bytes after it.
_JPEG_EOI = b"\xff\xd9"
_JPEG_TAIL_BYTES = 16


class ImageRefusedError(TrackerError):
    """A JPEG whose header says it must not be passed on: ``reason`` is the validation layer's
    (``pixel_budget``, ``truncated_image``, ``empty_image``, ``undecodable``)."""

    def __init__(self, reason: DropReason) -> None:
        super().__init__(f"image refused: {reason}")
        self.reason = reason


def jpeg_size(jpeg: bytes, pixel_budget: int = BRIDGE_PIXEL_BUDGET) -> tuple[int, int]:
    """(width, height) in pixels of a JPEG, read from its header only by the nodes' validation
    layer (``cityar_ros.input_validation``), never decoded. A payload that is no JPEG at all
    raises TrackerError; a JPEG that is empty, cut off (its header, or no end-of-image marker) or
    over ``pixel_budget`` (px; a decompression bomb) raises :class:`ImageRefusedError`."""
    problem = compressed_image_problem("jpeg", jpeg, pixel_budget)
    if problem is DropReason.UNKNOWN_ENCODING or not jpeg.startswith(b"\xff\xd8"):
        raise TrackerError("image payload is not a JPEG")
    if problem is not None:
        raise ImageRefusedError(problem)
    if _JPEG_EOI not in jpeg[-_JPEG_TAIL_BYTES:]:
        raise ImageRefusedError(DropReason.TRUNCATED_IMAGE)
    head = image_header(jpeg)
    if head is None:
        raise ImageRefusedError(DropReason.UNDECODABLE)
    return head.width, head.height


@dataclass
class _ImuAssembler:
    """Pairs separate accelerometer and gyroscope streams into Imu samples.

    One sample per accelerometer reading, with the latest angular rate held (zero-order hold);
    nothing until both have been seen, so no Imu carries an invented zero rate.
    """

    gyro_radps: tuple[float, float, float] | None = None
    gravity_mps2: tuple[float, float, float] | None = None

    def accel(self, stamp_ns: int, accel_mps2: tuple[float, float, float]) -> list[Sample]:
        if self.gyro_radps is None:
            return []
        return [ImuSample(stamp_ns, accel_mps2, self.gyro_radps)]


@dataclass
class SessionCounters:
    """What one client sent: accepted samples by kind, dropped messages by reason."""

    samples: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)

    def count_samples(self, samples: list[Sample]) -> None:
        for sample in samples:
            kind = type(sample).__name__
            self.samples[kind] = self.samples.get(kind, 0) + 1

    def drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def drop_error(self, error: TrackerError) -> None:
        """Count a message the protocol refused: an image by its reason, else ``malformed``."""
        self.drop(f"image {error.reason}" if isinstance(error, ImageRefusedError) else "malformed")


class BrowserSession:
    """State of one page connection: clock offset, motion convention, sensor pairing.

    When the Generic Sensor API streams an accelerometer, DeviceMotion duplicates it at another
    rate: the session then drops DeviceMotion for ``generic_hold_s`` after each generic sample.
    Camera frames over ``pixel_budget`` (px) are refused (:func:`jpeg_size`).
    """

    def __init__(
        self,
        convention: MotionConvention | None = None,
        clock: ClockOffsetFilter | None = None,
        generic_hold_s: float = 1.0,
        pixel_budget: int = BRIDGE_PIXEL_BUDGET,
    ) -> None:
        self.pixel_budget = pixel_budget
        self.convention_override = convention
        self.convention = convention or MotionConvention.W3C
        self.clock = clock or ClockOffsetFilter()
        self.user_agent = ""
        self._imu = _ImuAssembler()
        self._generic_hold_ns = int(generic_hold_s * 1e9)
        self._last_generic_accel_recv_ns: int | None = None
        self.counters = SessionCounters()

    def _stamp(self, phone_ms: float, recv_ns: int) -> int:
        phone_ns = round(phone_ms * 1e6)
        return phone_ns + self.clock.update(phone_ns, recv_ns)

    def handle_text(self, text: str, recv_ns: int) -> list[Sample]:
        """Samples of one JSON text frame; raises TrackerError for a malformed one."""
        try:
            msg = json.loads(text)
        except (ValueError, RecursionError):
            # ValueError: JSONDecodeError, and an integer past Python's 4300-digit limit.
            raise TrackerError("not JSON") from None
        if not isinstance(msg, dict):
            raise TrackerError("message must be a JSON object")
        kind = msg.get("type")
        handler = self._HANDLERS.get(kind) if isinstance(kind, str) else None
        if handler is None:
            raise TrackerError(f"unknown message type {kind!r}")
        return handler(self, msg, recv_ns)

    def handle_binary(self, data: bytes, recv_ns: int) -> list[Sample]:
        """The image of one binary frame; raises TrackerError for a malformed one."""
        if len(data) <= _BINARY_HEADER_BYTES or not data.startswith(JPEG_MAGIC):
            raise TrackerError("binary frame without the CJPG header")
        (phone_ms,) = np.frombuffer(data, "<f8", count=1, offset=4)
        if not math.isfinite(phone_ms):
            raise TrackerError("binary frame with a non-finite time")
        jpeg = bytes(data[_BINARY_HEADER_BYTES:])
        width_px, height_px = jpeg_size(jpeg, self.pixel_budget)
        return [ImageSample(self._stamp(float(phone_ms), recv_ns), jpeg, width_px, height_px)]

    def _hello(self, msg: dict, recv_ns: int) -> list[Sample]:
        if msg.get("v") != PROTOCOL_VERSION:
            raise TrackerError(
                f"protocol version {msg.get('v')!r}, bridge speaks {PROTOCOL_VERSION}"
            )
        user_agent = msg.get("ua", "")
        if not isinstance(user_agent, str):
            raise TrackerError("'ua' must be a string")
        self.user_agent = user_agent[:512]
        if self.convention_override is None:
            self.convention = MotionConvention.for_user_agent(self.user_agent)
        return []

    def _motion(self, msg: dict, recv_ns: int) -> list[Sample]:
        stamp_ns = self._stamp(_number(msg, "t"), recv_ns)
        if msg.get("acc") is None or msg.get("rot") is None:
            return []
        accel = _vector3(msg["acc"], "acc", _MAX_ACCEL_MPS2)
        rate_dps = _vector3(msg["rot"], "rot", _MAX_GYRO_RADPS / _DEG)
        if (
            self._last_generic_accel_recv_ns is not None
            and recv_ns - self._last_generic_accel_recv_ns < self._generic_hold_ns
        ):
            return []
        if self.convention is MotionConvention.INVERTED:
            accel = (-accel[0], -accel[1], -accel[2])
        gyro = (rate_dps[0] * _DEG, rate_dps[1] * _DEG, rate_dps[2] * _DEG)
        return [ImuSample(stamp_ns, accel, gyro)]

    def _accel(self, msg: dict, recv_ns: int) -> list[Sample]:
        stamp_ns = self._stamp(_number(msg, "t"), recv_ns)
        accel = _vector3(msg.get("v"), "v", _MAX_ACCEL_MPS2)
        self._last_generic_accel_recv_ns = recv_ns
        return self._imu.accel(stamp_ns, accel)

    def _gyro(self, msg: dict, recv_ns: int) -> list[Sample]:
        self._stamp(_number(msg, "t"), recv_ns)
        self._imu.gyro_radps = _vector3(msg.get("v"), "v", _MAX_GYRO_RADPS)
        return []

    def _mag(self, msg: dict, recv_ns: int) -> list[Sample]:
        stamp_ns = self._stamp(_number(msg, "t"), recv_ns)
        field_ut = _vector3(msg.get("v"), "v", _MAX_MAG_T / _MICROTESLA)
        return [MagSample(stamp_ns, tuple(v * _MICROTESLA for v in field_ut))]

    def _quat(self, msg: dict, recv_ns: int) -> list[Sample]:
        stamp_ns = self._stamp(_number(msg, "t"), recv_ns)
        q = msg.get("q")
        if not isinstance(q, list) or len(q) != 4:
            raise TrackerError("'q' must be a list [x, y, z, w]")
        x, y, z, w = (_number({"q": c}, "q") for c in q)
        return [OrientationSample(stamp_ns, _unit_quaternion_wxyz(w, x, y, z))]

    def _orient(self, msg: dict, recv_ns: int) -> list[Sample]:
        stamp_ns = self._stamp(_number(msg, "t"), recv_ns)
        if msg.get("abs") is not True or msg.get("a") is None:
            return []  # relative DeviceOrientation has an arbitrary yaw: nothing to publish
        q = device_orientation_to_quaternion_wxyz(
            _number(msg, "a"), _number(msg, "b"), _number(msg, "g")
        )
        return [OrientationSample(stamp_ns, q)]

    def _fix(self, msg: dict, recv_ns: int) -> list[Sample]:
        stamp_ns = self._stamp(_number(msg, "t"), recv_ns)
        return [
            fix_sample(
                stamp_ns,
                _number(msg, "lat"),
                _number(msg, "lon"),
                _optional_number(msg, "alt"),
                _number(msg, "acc"),
                _optional_number(msg, "alt_acc"),
            )
        ]

    _HANDLERS = {  # noqa: RUF012 - a fixed dispatch table, never mutated
        "hello": _hello,
        "motion": _motion,
        "accel": _accel,
        "gyro": _gyro,
        "mag": _mag,
        "quat": _quat,
        "orient": _orient,
        "fix": _fix,
    }


def fix_sample(
    stamp_ns: int,
    latitude_deg: float,
    longitude_deg: float,
    altitude_m: float | None,
    horizontal_accuracy_m: float,
    vertical_accuracy_m: float | None,
) -> FixSample:
    """A validated fix; a missing altitude or vertical accuracy is NaN (NavSatFix's 'unknown')."""
    if not (-90.0 <= latitude_deg <= 90.0 and -180.0 <= longitude_deg <= 180.0):
        raise TrackerError(f"latitude/longitude out of range: {latitude_deg}, {longitude_deg}")
    if horizontal_accuracy_m < 0:
        raise TrackerError(f"negative accuracy {horizontal_accuracy_m}")
    valid_vertical = vertical_accuracy_m is not None and vertical_accuracy_m >= 0
    return FixSample(
        stamp_ns,
        latitude_deg,
        longitude_deg,
        math.nan if altitude_m is None else altitude_m,
        horizontal_accuracy_m,
        vertical_accuracy_m if valid_vertical else math.nan,
    )


def parse_sensorlogger_body(body: bytes) -> tuple[str, list]:
    """(deviceId, payload entries) of one Sensor Logger HTTP push; raises for a malformed body."""
    try:
        batch = json.loads(body)
    except (ValueError, RecursionError):
        # ValueError: JSONDecodeError, UnicodeDecodeError, an integer past 4300 digits.
        raise TrackerError("Sensor Logger body is not JSON") from None
    payload = batch.get("payload") if isinstance(batch, dict) else None
    if not isinstance(payload, list):
        raise TrackerError("Sensor Logger body has no 'payload' list")
    device_id = batch.get("deviceId")
    return (device_id if isinstance(device_id, str) else "")[:128], payload


class SensorLoggerSession:
    """State of one Sensor Logger device pushing HTTP JSON batches.

    ``ios`` says the app runs on iOS without "Standardise Units & Frames": its accelerometer and
    gravity are then negated relative to Android (awesome-sensor-logger COORDINATES.md).
    """

    def __init__(
        self,
        ios: bool = False,
        clock: ClockOffsetFilter | None = None,
        pixel_budget: int = BRIDGE_PIXEL_BUDGET,
    ) -> None:
        self.ios = ios
        self.pixel_budget = pixel_budget
        self.clock = clock or ClockOffsetFilter()
        self._imu = _ImuAssembler()
        self._user_accel: tuple[int, tuple[float, float, float]] | None = None
        self.counters = SessionCounters()

    def handle_payload(self, payload: list, recv_ns: int) -> list[Sample]:
        """Samples of one pushed batch's entries; bad entries are dropped and counted."""
        entries = sorted(
            (e for e in payload if isinstance(e, dict) and isinstance(e.get("time"), int)),
            key=lambda e: e["time"],
        )
        for _ in range(len(payload) - len(entries)):
            self.counters.drop("malformed")
        samples: list[Sample] = []
        for entry in entries:
            try:
                samples += self._entry(entry, recv_ns)
            except TrackerError as err:
                self.counters.drop_error(err)
        self.counters.count_samples(samples)
        return samples

    def _entry(self, entry: dict, recv_ns: int) -> list[Sample]:
        name = entry.get("name")
        values = entry.get("values")
        phone_ns = int(entry["time"])
        stamp_ns = phone_ns + self.clock.update(phone_ns, recv_ns)
        sign = -1.0 if self.ios else 1.0
        if name == "gyroscope":
            self._imu.gyro_radps = _xyz(values, name, _MAX_GYRO_RADPS)
            return []
        if name == "totalacceleration":
            accel = _xyz(values, name, _MAX_ACCEL_MPS2)
            return self._imu.accel(stamp_ns, tuple(sign * a for a in accel))
        if name == "gravity":
            self._imu.gravity_mps2 = _xyz(values, name, _MAX_ACCEL_MPS2)
            return []
        if name == "accelerometer":
            user = _xyz(values, name, _MAX_ACCEL_MPS2)
            if self._imu.gravity_mps2 is None:
                return []
            total = tuple(sign * (u + g) for u, g in zip(user, self._imu.gravity_mps2, strict=True))
            return self._imu.accel(stamp_ns, total)
        if name == "magnetometer":
            field_ut = _xyz(values, name, _MAX_MAG_T / _MICROTESLA)
            return [MagSample(stamp_ns, tuple(v * _MICROTESLA for v in field_ut))]
        if name == "location":
            if not isinstance(values, dict):
                raise TrackerError("location: 'values' must be an object")
            return [
                fix_sample(
                    stamp_ns,
                    _number(values, "latitude"),
                    _number(values, "longitude"),
                    _optional_number(values, "altitude"),
                    _number(values, "horizontalAccuracy"),
                    _optional_number(values, "verticalAccuracy"),
                )
            ]
        if name == "camera":
            if not isinstance(values, dict) or not isinstance(values.get("image"), str):
                raise TrackerError("camera: 'values.image' must be a base64 string")
            try:
                jpeg = base64.b64decode(values["image"], validate=True)
            except ValueError:
                raise TrackerError("camera: image is not base64") from None
            width_px, height_px = jpeg_size(jpeg, self.pixel_budget)
            return [ImageSample(stamp_ns, jpeg, width_px, height_px)]
        # Not used: battery, barometer, ... and "orientation", whose reference frame is
        # x-north (not ENU) with yaw conventions that differ between iOS and Android.
        return []


@dataclass(frozen=True)
class CameraCalibration:
    """Pinhole intrinsics (pixels) and plumb_bob distortion for one image size."""

    width_px: int
    height_px: int
    k: tuple[float, ...]  # 3×3 row-major
    d: tuple[float, ...]
    r: tuple[float, ...]  # 3×3 row-major
    p: tuple[float, ...]  # 3×4 row-major
    distortion_model: str = "plumb_bob"

    def for_size(self, width_px: int, height_px: int) -> CameraCalibration:
        """The calibration scaled to another resolution of the same sensor (pure resize)."""
        if (width_px, height_px) == (self.width_px, self.height_px):
            return self
        sx, sy = width_px / self.width_px, height_px / self.height_px
        scale_k = np.diag([sx, sy, 1.0])
        k = scale_k @ np.reshape(self.k, (3, 3))
        p = scale_k @ np.reshape(self.p, (3, 4))
        return CameraCalibration(
            width_px,
            height_px,
            tuple(k.ravel().tolist()),
            self.d,
            self.r,
            tuple(p.ravel().tolist()),
            self.distortion_model,
        )


DEFAULT_HORIZONTAL_FOV_DEG = 66.0  # typical phone main camera along its long side


def default_calibration(width_px: int, height_px: int) -> CameraCalibration:
    """Square pixels, principal point at the centre, the typical phone field of view."""
    f = 0.5 * max(width_px, height_px) / math.tan(math.radians(DEFAULT_HORIZONTAL_FOV_DEG / 2))
    cx, cy = (width_px - 1) / 2.0, (height_px - 1) / 2.0
    return CameraCalibration(
        width_px,
        height_px,
        (f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0),
        (0.0, 0.0, 0.0, 0.0, 0.0),
        (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        (f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0),
    )


def load_calibration_yaml(text: str, source: str = "<yaml>") -> CameraCalibration:
    """A ROS camera-calibration YAML (camera_calibration / camera_info_manager format)."""
    try:
        doc = yaml.safe_load(text)
        width_px, height_px = int(doc["image_width"]), int(doc["image_height"])

        def matrix(key: str, rows: int, cols: int) -> tuple[float, ...]:
            data = [float(v) for v in doc[key]["data"]]
            if len(data) != rows * cols:
                raise ValueError(f"{key} has {len(data)} values, expected {rows * cols}")
            return tuple(data)

        k = matrix("camera_matrix", 3, 3)
        d = tuple(float(v) for v in doc["distortion_coefficients"]["data"])
        r = matrix("rectification_matrix", 3, 3) if "rectification_matrix" in doc else None
        p = matrix("projection_matrix", 3, 4) if "projection_matrix" in doc else None
        model = str(doc.get("distortion_model", "plumb_bob"))
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as err:
        raise TrackerError(f"{source}: not a ROS camera calibration YAML: {err}") from None
    if model != "plumb_bob" or len(d) != 5:
        raise TrackerError(f"{source}: need plumb_bob with 5 coefficients, got {model} ({len(d)})")
    identity = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    p = p or (k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0)
    return CameraCalibration(width_px, height_px, k, d, r or identity, p, model)
