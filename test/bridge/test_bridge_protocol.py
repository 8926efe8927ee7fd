"""The bridge's pure core: units, axes, clock offset, limits, and hostile input."""

from __future__ import annotations

import base64
import json
import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cityar_tracker.bridge.bridge_protocol import (
    JPEG_MAGIC,
    BrowserSession,
    ClockOffsetFilter,
    FixSample,
    ImageRefusedError,
    ImageSample,
    ImuSample,
    MagSample,
    MotionConvention,
    OrientationSample,
    SensorLoggerSession,
    TokenBucket,
    default_calibration,
    device_orientation_to_quaternion_wxyz,
    load_calibration_yaml,
    parse_sensorlogger_body,
)
from cityar_tracker.errors import TrackerError

T0_MS = 1_765_000_000_000.0  # a phone epoch time in ms
RECV_NS = int(T0_MS * 1e6) + 3_000_000  # received 3 ms later on the bridge clock


def _jpeg(width: int = 64, height: int = 48) -> bytes:
    ok, data = cv2.imencode(".jpg", np.full((height, width, 3), 128, np.uint8))
    assert ok
    return data.tobytes()


def _session(convention: MotionConvention | None = None) -> BrowserSession:
    session = BrowserSession(convention=convention)
    session.handle_text(json.dumps({"type": "hello", "v": 1, "ua": "Test"}), RECV_NS)
    return session


def test_devicemotion_face_up_is_plus_g_and_deg_per_s_becomes_rad_per_s():
    session = _session()
    text = json.dumps(
        {"type": "motion", "t": T0_MS, "acc": [0.1, -0.2, 9.81], "rot": [90, -45, 180]}
    )
    (imu,) = session.handle_text(text, RECV_NS)
    assert isinstance(imu, ImuSample)
    assert imu.accel_mps2 == pytest.approx((0.1, -0.2, 9.81))
    # alpha about x, beta about y, gamma about z (current spec, Chromium and WebKit).
    assert imu.gyro_radps == pytest.approx((math.pi / 2, -math.pi / 4, math.pi))


def test_ios_user_agent_inverts_devicemotion_acceleration():
    ios = "Mozilla/5.0 (iPhone; CPU iPhone OS 17_0 like Mac OS X) AppleWebKit/605.1.15"
    assert MotionConvention.for_user_agent(ios) is MotionConvention.INVERTED
    android = "Mozilla/5.0 (Linux; Android 14; Pixel 8) AppleWebKit/537.36 Chrome/120 Mobile"
    assert MotionConvention.for_user_agent(android) is MotionConvention.W3C
    session = BrowserSession()
    session.handle_text(json.dumps({"type": "hello", "v": 1, "ua": ios}), RECV_NS)
    text = json.dumps({"type": "motion", "t": T0_MS, "acc": [0.0, 0.0, -9.81], "rot": [0, 0, 0]})
    (imu,) = session.handle_text(text, RECV_NS)
    assert imu.accel_mps2 == pytest.approx((0.0, 0.0, 9.81))


def test_explicit_convention_overrides_the_user_agent():
    session = _session(MotionConvention.INVERTED)
    text = json.dumps({"type": "motion", "t": T0_MS, "acc": [1.0, 2.0, 3.0], "rot": [0, 0, 0]})
    (imu,) = session.handle_text(text, RECV_NS)
    assert imu.accel_mps2 == (-1.0, -2.0, -3.0)


def test_generic_sensors_pair_accel_with_latest_gyro_and_suppress_devicemotion():
    session = _session()
    assert (
        session.handle_text(json.dumps({"type": "accel", "t": T0_MS, "v": [0, 0, 9.8]}), RECV_NS)
        == []
    )
    session.handle_text(json.dumps({"type": "gyro", "t": T0_MS, "v": [0.1, 0.2, 0.3]}), RECV_NS)
    (imu,) = session.handle_text(
        json.dumps({"type": "accel", "t": T0_MS + 10, "v": [0.5, -1.0, 9.6]}), RECV_NS + 10**7
    )
    assert imu.accel_mps2 == (0.5, -1.0, 9.6)
    assert imu.gyro_radps == (0.1, 0.2, 0.3)
    motion = json.dumps({"type": "motion", "t": T0_MS + 20, "acc": [0, 0, 9.8], "rot": [0, 0, 0]})
    assert session.handle_text(motion, RECV_NS + 2 * 10**7) == []
    # Once the generic accelerometer has been silent for a while, DeviceMotion takes over.
    assert len(session.handle_text(motion, RECV_NS + 2 * 10**9)) == 1


def test_magnetometer_microtesla_becomes_tesla():
    session = _session()
    (mag,) = session.handle_text(
        json.dumps({"type": "mag", "t": T0_MS, "v": [20, -5, -40]}), RECV_NS
    )
    assert isinstance(mag, MagSample)
    assert mag.field_t == pytest.approx((20e-6, -5e-6, -40e-6))


def test_fix_keeps_degrees_and_marks_missing_altitude_nan():
    session = _session()
    text = json.dumps(
        {
            "type": "fix",
            "t": T0_MS,
            "lat": 48.1,
            "lon": 11.5,
            "alt": None,
            "acc": 4.0,
            "alt_acc": None,
        }
    )
    (fix,) = session.handle_text(text, RECV_NS)
    assert isinstance(fix, FixSample)
    assert (fix.latitude_deg, fix.longitude_deg, fix.horizontal_accuracy_m) == (48.1, 11.5, 4.0)
    assert math.isnan(fix.altitude_m) and math.isnan(fix.vertical_accuracy_m)


def test_orientation_quaternion_and_device_orientation_agree():
    session = _session()
    half = math.radians(30) / 2
    (q1,) = session.handle_text(
        json.dumps({"type": "quat", "t": T0_MS, "q": [0, 0, math.sin(half), math.cos(half)]}),
        RECV_NS,
    )
    (q2,) = session.handle_text(
        json.dumps({"type": "orient", "t": T0_MS, "abs": True, "a": 30, "b": 0, "g": 0}), RECV_NS
    )
    assert isinstance(q1, OrientationSample)
    assert q1.q_enu_from_imu_wxyz == pytest.approx(q2.q_enu_from_imu_wxyz)
    # Relative DeviceOrientation has an arbitrary yaw and is not published.
    relative = json.dumps({"type": "orient", "t": T0_MS, "abs": False, "a": 30, "b": 0, "g": 0})
    assert session.handle_text(relative, RECV_NS) == []


def test_device_orientation_is_z_then_x_then_y():
    # beta = 90: device stood upright, its y axis (top of the screen) now points up (ENU z).
    w, x, y, z = device_orientation_to_quaternion_wxyz(0.0, 90.0, 0.0)
    rotation = cv2.Rodrigues(np.array([x, y, z]) / math.sin(math.acos(w)) * 2 * math.acos(w))[0]
    assert rotation @ np.array([0, 1, 0]) == pytest.approx([0, 0, 1], abs=1e-9)


def test_binary_frame_gives_the_image_and_its_size():
    session = _session()
    frame = JPEG_MAGIC + np.array([T0_MS], "<f8").tobytes() + _jpeg(64, 48)
    (image,) = session.handle_binary(frame, RECV_NS)
    assert isinstance(image, ImageSample)
    assert (image.width_px, image.height_px) == (64, 48)
    assert image.jpeg.startswith(b"\xff\xd8")


def test_stamps_are_phone_time_plus_the_minimum_delay_offset():
    session = _session()
    delays_ns = [40_000_000, 12_000_000, 25_000_000, 3_000_000, 30_000_000]
    stamps = []
    for i, delay_ns in enumerate(delays_ns):
        t_ms = T0_MS + 100 * i
        phone_ns = round(t_ms * 1e6)
        text = json.dumps({"type": "mag", "t": t_ms, "v": [1, 2, 3]})
        (mag,) = session.handle_text(text, phone_ns + delay_ns)
        stamps.append(mag.stamp_ns - phone_ns)
    # Each stamp is its phone time plus the smallest delay seen so far.
    assert stamps == [40_000_000, 12_000_000, 12_000_000, 3_000_000, 3_000_000]
    assert session.clock.offset_ns == 3_000_000


def test_clock_filter_window_follows_drift():
    clock = ClockOffsetFilter(window_s=1.0)
    assert clock.update(0, 5_000_000) == 5_000_000
    assert clock.update(100_000_000, 102_000_000) == 2_000_000
    # 2 s later the 2 ms observation has left the window.
    assert clock.update(2_000_000_000, 2_010_000_000) == 10_000_000
    with pytest.raises(TrackerError):
        clock.update(0, 3 * 86_400 * 10**9)


def test_token_bucket_sustained_rate_and_burst():
    bucket = TokenBucket(rate_hz=100.0, burst=10.0)
    allowed = sum(bucket.allow(0) for _ in range(50))
    assert allowed == 10
    # One second later: 100 new tokens, capped at the burst.
    assert sum(bucket.allow(10**9) for _ in range(50)) == 10
    steady = sum(bucket.allow(10**9 + i * 5_000_000) for i in range(1, 201))  # 200 Hz for 1 s
    assert 95 <= steady <= 110


@pytest.mark.parametrize(
    "text",
    [
        "not json",
        "[1, 2]",
        '{"type": "warp"}',
        '{"type": "mag", "t": 1, "v": [1, 2]}',
        '{"type": "mag", "t": "now", "v": [1, 2, 3]}',
        '{"type": "accel", "t": 1, "v": [1e9, 0, 0]}',
        '{"type": "accel", "t": 1, "v": [NaN, 0, 0]}',
        '{"type": "fix", "t": 1, "lat": 91, "lon": 0, "acc": 1}',
        '{"type": "quat", "t": 1, "q": [0, 0, 0, 0]}',
        '{"type": "hello", "v": 99, "ua": "x"}',
        '{"type": "motion", "t": true, "acc": null, "rot": null}',
        "[" * 100_000,
    ],
)
def test_malformed_text_raises_the_package_error(text: str):
    with pytest.raises(TrackerError):
        _session().handle_text(text, RECV_NS)


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"CJPG",
        b"XXXX" + bytes(20),
        JPEG_MAGIC + np.array([T0_MS], "<f8").tobytes() + b"\x89PNG\r\n\x1a\n" + bytes(30),
        JPEG_MAGIC + np.array([T0_MS], "<f8").tobytes() + b"\xff\xd8\xff" + bytes(30),
        JPEG_MAGIC + np.array([np.nan], "<f8").tobytes() + _jpeg(),
    ],
)
def test_malformed_binary_raises_the_package_error(data: bytes):
    with pytest.raises(TrackerError):
        _session().handle_binary(data, RECV_NS)


@settings(max_examples=300, deadline=None)
@given(
    st.recursive(
        st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=8),
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner),
        max_leaves=12,
    ),
    st.sampled_from(["motion", "accel", "gyro", "mag", "quat", "orient", "fix", "hello"]),
)
def test_fuzzed_messages_give_samples_or_the_package_error(payload, kind):
    message = {"type": kind, "t": T0_MS}
    if isinstance(payload, dict):
        message.update(payload)
    else:
        message["v"] = payload
    try:
        samples = _session().handle_text(json.dumps(message), RECV_NS)
    except TrackerError:
        return
    for sample in samples:
        assert all(math.isfinite(v) for v in getattr(sample, "accel_mps2", ()))


def _push(entries: list[dict], device: str = "phone-1") -> bytes:
    return json.dumps(
        {"messageId": 1, "sessionId": "s", "deviceId": device, "payload": entries}
    ).encode()


def test_sensorlogger_push_android_total_acceleration():
    t = int(T0_MS * 1e6)
    body = _push(
        [
            {"name": "totalacceleration", "time": t + 2, "values": {"x": 0.1, "y": 0.2, "z": 9.8}},
            {"name": "gyroscope", "time": t + 1, "values": {"x": 0.01, "y": 0.02, "z": 0.03}},
            {"name": "magnetometer", "time": t + 3, "values": {"x": 22.0, "y": 0.0, "z": -41.0}},
            {
                "name": "location",
                "time": t + 4,
                "values": {
                    "latitude": 48.1,
                    "longitude": 11.5,
                    "altitude": 560.0,
                    "horizontalAccuracy": 3.0,
                    "verticalAccuracy": 5.0,
                },
            },
            {
                "name": "camera",
                "time": t + 5,
                "values": {"image": base64.b64encode(_jpeg()).decode()},
            },
            {"name": "battery", "time": t + 6, "values": {"batteryLevel": 0.5}},
            {"name": "gyroscope", "time": "late", "values": {}},
        ]
    )
    device, payload = parse_sensorlogger_body(body)
    assert device == "phone-1"
    session = SensorLoggerSession()
    samples = session.handle_payload(payload, RECV_NS + 10**7)
    kinds = [type(s).__name__ for s in samples]
    assert kinds == ["ImuSample", "MagSample", "FixSample", "ImageSample"]
    imu, mag, fix, _image = samples
    assert imu.accel_mps2 == (0.1, 0.2, 9.8) and imu.gyro_radps == (0.01, 0.02, 0.03)
    assert mag.field_t == pytest.approx((22e-6, 0.0, -41e-6))
    assert (fix.altitude_m, fix.vertical_accuracy_m) == (560.0, 5.0)
    assert session.counters.dropped == {"malformed": 1}


def test_sensorlogger_ios_user_acceleration_plus_gravity_is_negated():
    t = int(T0_MS * 1e6)
    _device, payload = parse_sensorlogger_body(
        _push(
            [
                {"name": "gyroscope", "time": t, "values": {"x": 0, "y": 0, "z": 0}},
                {"name": "gravity", "time": t + 1, "values": {"x": 0, "y": 0, "z": -9.8}},
                {"name": "accelerometer", "time": t + 2, "values": {"x": 0.5, "y": 0, "z": 0}},
            ]
        )
    )
    (imu,) = SensorLoggerSession(ios=True).handle_payload(payload, RECV_NS)
    assert imu.accel_mps2 == pytest.approx((-0.5, 0.0, 9.8))


@pytest.mark.parametrize("body", [b"{", b"[]", b'{"payload": 3}', b"\xff\xfe"])
def test_sensorlogger_bad_body_raises(body: bytes):
    with pytest.raises(TrackerError):
        parse_sensorlogger_body(body)


CALIBRATION_YAML = """\
image_width: 1280
image_height: 720
camera_name: phone
camera_matrix: {rows: 3, cols: 3, data: [1000.0, 0.0, 640.0, 0.0, 1002.0, 360.0, 0.0, 0.0, 1.0]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [0.1, -0.2, 0.001, 0.002, 0.0]}
rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}
projection_matrix: {rows: 3, cols: 4, data: [1000, 0, 640, 0, 0, 1002, 360, 0, 0, 0, 1, 0]}
"""


def test_calibration_yaml_is_read_and_scaled_to_the_stream_size():
    calibration = load_calibration_yaml(CALIBRATION_YAML)
    assert calibration.k[0] == 1000.0 and calibration.d[0] == 0.1
    half = calibration.for_size(640, 360)
    assert half.k == pytest.approx((500.0, 0.0, 320.0, 0.0, 501.0, 180.0, 0.0, 0.0, 1.0))
    assert half.p[0] == 500.0 and half.d == calibration.d


@pytest.mark.parametrize(
    "text",
    ["image_width: 10", "{", "image_width: 1\nimage_height: 1\ncamera_matrix: {data: [1, 2]}\n"],
)
def test_bad_calibration_yaml_says_so(text: str):
    with pytest.raises(TrackerError, match="calibration"):
        load_calibration_yaml(text, "bad.yaml")


def test_default_calibration_centres_the_principal_point():
    calibration = default_calibration(640, 480)
    fx, _, cx, _, fy, cy = calibration.k[:6]
    assert (cx, cy) == (319.5, 239.5) and fx == fy
    assert 2 * math.degrees(math.atan(320 / fx)) == pytest.approx(66.0)


def _with_size(jpeg: bytes, width: int, height: int) -> bytes:
    sof = jpeg.index(b"\xff\xc0")
    return jpeg[: sof + 5] + np.array([height, width], ">u2").tobytes() + jpeg[sof + 9 :]


@pytest.mark.parametrize(
    ("jpeg", "reason"),
    [
        (_with_size(_jpeg(8, 8), 65000, 65000), "pixel_budget"),
        (_with_size(_jpeg(8, 8), 7680, 4320), "pixel_budget"),
        (_jpeg()[:-40], "truncated_image"),
        (_with_size(_jpeg(8, 8), 8, 0), "empty_image"),
        (b"\xff\xd8" + bytes(40), "undecodable"),
    ],
)
def test_refused_images_name_their_reason_from_the_header(jpeg: bytes, reason: str):
    session = _session()
    frame = JPEG_MAGIC + np.array([T0_MS], "<f8").tobytes() + jpeg
    with pytest.raises(ImageRefusedError) as refused:
        session.handle_binary(frame, RECV_NS)
    assert refused.value.reason == reason
    session.counters.drop_error(refused.value)
    assert session.counters.dropped == {f"image {reason}": 1}


def test_the_bridge_pixel_budget_is_a_session_setting():
    frame = JPEG_MAGIC + np.array([T0_MS], "<f8").tobytes() + _with_size(_jpeg(8, 8), 7680, 4320)
    (image,) = BrowserSession(pixel_budget=40_000_000).handle_binary(frame, RECV_NS)
    assert (image.width_px, image.height_px) == (7680, 4320)


def test_sensorlogger_counts_a_refused_camera_image_by_reason():
    t = int(T0_MS * 1e6)
    bomb = base64.b64encode(_with_size(_jpeg(8, 8), 65000, 65000)).decode()
    _device, payload = parse_sensorlogger_body(
        _push([{"name": "camera", "time": t, "values": {"image": bomb}}])
    )
    session = SensorLoggerSession()
    assert session.handle_payload(payload, RECV_NS) == []
    assert session.counters.dropped == {"image pixel_budget": 1}


@pytest.mark.parametrize(
    "text",
    [
        # Found by the fuzz bench: json.loads raises ValueError past 4300 digits, and float()
        # OverflowError for an integer beyond its range; both escaped as other errors.
        '{"type": "mag", "t": ' + "9" * 5000 + ', "v": [1, 2, 3]}',
        "1" * 5000,
        '{"type": "mag", "t": 1765000000000, "v": [' + "1" * 400 + ", 0, 0]}",
        '{"type": "fix", "t": ' + "1" * 400 + ', "lat": 1, "lon": 2, "acc": 3}',
    ],
)
def test_huge_integers_are_malformed_not_a_crash(text: str):
    with pytest.raises(TrackerError):
        _session().handle_text(text, RECV_NS)


def test_a_push_with_a_huge_integer_is_malformed_not_a_crash():
    with pytest.raises(TrackerError, match="not JSON"):
        parse_sensorlogger_body(b'{"payload": [], "n": ' + b"7" * 5000 + b"}")
    t = int(T0_MS * 1e6)
    entry = {"name": "magnetometer", "time": t, "values": {"x": 10**400, "y": 0, "z": 0}}
    session = SensorLoggerSession()
    assert session.handle_payload([entry], RECV_NS) == []
    assert session.counters.dropped == {"malformed": 1}
