"""End to end in a real browser: Debian's headless chromium streams into the ROS graph.

Chromium opens the bridge's page over HTTPS with a fake camera (a drawn door clip), its sensors
and position overridden through the DevTools protocol (virtual Accelerometer, Gyroscope,
Magnetometer, AbsoluteOrientationSensor; geolocation override). The test's rclpy probe checks
that the injected values arrive in SI units and phone_imu axes, at the rates the browser
produces them, first through the Generic Sensor API and then through DeviceMotion.
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from cityar_testing.bridge_harness import (
    CHROMIUM,
    PROBE_ENV_KEYS,
    BridgeProcess,
    Chromium,
    RosProbe,
    override_sensors,
    set_readings,
    stamp_ns,
    unique_prefix,
    write_door_clip,
)

pytestmark = [
    pytest.mark.graph,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="chromium not installed"),
]

IMU = "/phone/imu/data_raw"
MAG = "/phone/imu/mag"
FIX = "/phone/fix"
IMAGE = "/phone/camera/image_raw/compressed"
INFO = "/phone/camera/camera_info"
ORIENTATION = "/phone/imu/orientation"

ACCEL = (0.5, -1.0, 9.6)  # m/s², specific force of a phone tilted a little, face up
GYRO = (0.1, -0.2, 0.3)  # rad/s
MAG_UT = (20.0, -5.0, -40.0)
YAW = math.radians(30.0)
QUAT = {"x": 0.0, "y": 0.0, "z": math.sin(YAW / 2), "w": math.cos(YAW / 2)}
FIX_IN = {"latitude": 48.137, "longitude": 11.575, "accuracy": 5.0, "altitude": 520.0}
# Chromium rounds motion readings for privacy: 0.1 m/s², 0.1 deg/s, 0.1 µT.
ACCEL_TOL, GYRO_TOL, MAG_TOL = 0.051, math.radians(0.051), 0.051e-6


def _xyz(v) -> dict:
    return {"xyz": {"x": v[0], "y": v[1], "z": v[2]}}


def _vec(v) -> tuple[float, float, float]:
    return (v.x, v.y, v.z)


async def _wait_page(browser: Chromium, session: str, expression: str, timeout_s: float = 20):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if await browser.evaluate(session, expression):
            return
        await asyncio.sleep(0.1)
    state = await browser.evaluate(session, "JSON.stringify(window.cityarBridge || null)")
    raise AssertionError(f"page never satisfied {expression!r}; page state: {state}")


async def _drive(browser, session, seconds: float, accel, gyro, hz: float = 50.0) -> int:
    """Be the phone: fresh readings at ``hz`` (a constant reading fires no events), the fix at
    1 Hz. The jitter alternates below Chromium's rounding step, so values stay as injected."""
    start = time.monotonic()
    ticks = 0
    while time.monotonic() - start < seconds:
        j = 0.01 * (ticks % 2)
        await set_readings(
            browser,
            session,
            {
                "accelerometer": _xyz((accel[0] + j, accel[1], accel[2])),
                "gyroscope": _xyz((gyro[0], gyro[1] + j / 100, gyro[2])),
                "magnetometer": _xyz((MAG_UT[0] + j, MAG_UT[1], MAG_UT[2])),
            },
        )
        if ticks % int(hz) == 0:
            fix = dict(FIX_IN, latitude=FIX_IN["latitude"] + 1e-7 * (ticks // int(hz) % 2))
            await browser.call("Emulation.setGeolocationOverride", fix, session=session)
        ticks += 1
        await asyncio.sleep(max(0.0, start + ticks / hz - time.monotonic()))
    return ticks


def _rate(samples: list, t0_ns: int, t1_ns: int) -> float:
    inside = [s for s in samples if t0_ns <= s[0] <= t1_ns]
    return len(inside) / ((t1_ns - t0_ns) * 1e-9)


PREFIX = unique_prefix()


@pytest.fixture
def probe(ros_env, monkeypatch):
    for key in PROBE_ENV_KEYS:
        monkeypatch.setenv(key, ros_env[key])
    ros_probe = RosProbe(ros_env, PREFIX)
    yield ros_probe
    ros_probe.close()


def test_browser_streams_imu_mag_fix_and_camera_into_the_graph(ros_env, probe, tmp_path):
    clip = tmp_path / "door.y4m"
    write_door_clip(clip, 640, 480)
    bridge = BridgeProcess(ros_env, tmp_path / "config", prefix=PREFIX)
    browser = Chromium(tmp_path / "chromium", clip)
    measured: dict = {}

    async def scenario() -> None:
        try:
            await asyncio.wait_for(streams(), 90)
        finally:
            await browser.close()

    async def streams() -> None:
        await browser.connect()
        page = await browser.new_page()
        await browser.call(
            "Browser.grantPermissions",
            {"origin": bridge.base_url, "permissions": ["sensors", "geolocation", "videoCapture"]},
        )
        await override_sensors(
            browser,
            page,
            {
                "accelerometer": _xyz(ACCEL),
                "linear-acceleration": _xyz((0.0, 0.0, 0.0)),
                "gravity": _xyz(ACCEL),
                "gyroscope": _xyz(GYRO),
                "magnetometer": _xyz(MAG_UT),
                "absolute-orientation": {"quaternion": QUAT},
                "relative-orientation": {"quaternion": QUAT},
            },
        )
        await browser.call("Emulation.setGeolocationOverride", FIX_IN, session=page)

        # Phase 1: the Generic Sensor API (Accelerometer + Gyroscope → Imu), camera at 10 fps.
        url = bridge.url("/") + "&size=640x480&fps=10&hz=60"
        await browser.call("Page.navigate", {"url": url}, session=page)
        await _wait_page(browser, page, "document.readyState === 'complete'")
        await browser.evaluate(page, "document.getElementById('start').click()", user_gesture=True)
        await _wait_page(browser, page, "window.cityarBridge.state === 'open'")
        # Warm-up until the probe is matched (DDS discovery) and the camera streams.
        deadline = time.monotonic() + 20
        while not (probe.snapshot(IMU) and probe.snapshot(IMAGE)) and time.monotonic() < deadline:
            await _drive(browser, page, 0.5, ACCEL, GYRO)
        # Quiet (no new readings, nothing in flight), so the window counts only its own sends.
        await asyncio.sleep(0.5)
        sent_before = await browser.evaluate(page, "window.cityarBridge.sent.accel")
        t0_ns = time.time_ns()
        measured["ticks"] = await _drive(browser, page, 2.5, ACCEL, GYRO)
        measured["window"] = (t0_ns, time.time_ns())
        await asyncio.sleep(0.5)  # no new readings: what the page sent has arrived
        measured["phase1_end"] = time.time_ns()
        sent_after = await browser.evaluate(page, "window.cityarBridge.sent.accel")
        measured["sent_accel"] = sent_after - sent_before
        measured["page"] = await browser.evaluate(
            page,
            "({state: document.getElementById('state').textContent,"
            " rows: document.getElementById('rates').rows.length,"
            " status: window.cityarBridge})",
        )

        # Phase 2: DeviceMotion only (what iOS and older Androids give), other values.
        await set_readings(browser, page, {"accelerometer": _xyz((-0.3, 0.4, 9.7))})
        await browser.call("Page.navigate", {"url": url + "&api=motion"}, session=page)
        await _wait_page(browser, page, "document.readyState === 'complete'")
        await browser.evaluate(page, "document.getElementById('start').click()", user_gesture=True)
        await _wait_page(browser, page, "window.cityarBridge.state === 'open'")
        await _drive(browser, page, 0.5, (-0.3, 0.4, 9.7), (0.05, 0.15, -0.25))
        t2_ns = time.time_ns()
        await _drive(browser, page, 1.5, (-0.3, 0.4, 9.7), (0.05, 0.15, -0.25))
        measured["motion_window"] = (t2_ns, time.time_ns())

    try:
        asyncio.run(scenario())
    finally:
        browser.stop()
        assert bridge.stop() == 0

    t0_ns, t1_ns = measured["window"]
    drive_hz = measured["ticks"] / ((t1_ns - t0_ns) * 1e-9)
    page = measured["page"]
    assert page["state"] == "open" and page["rows"] >= 5, page
    assert "Magnetometer" in page["status"]["sources"], page["status"]["notes"]

    imus = [s for s in probe.snapshot(IMU) if t0_ns <= s[0] <= t1_ns]
    rates = {topic: _rate(probe.snapshot(topic), t0_ns, t1_ns) for topic in (IMU, MAG, IMAGE)}
    print(f"driven at {drive_hz:.1f} Hz; received rates (Hz): {rates}")
    # Every accelerometer reading the page sent in the window became one Imu.
    arrived = [s for s in probe.snapshot(IMU) if t0_ns <= s[0] <= measured["phase1_end"]]
    assert abs(len(arrived) - measured["sent_accel"]) <= 2
    sent = page["status"]["sent"]
    assert sent.get("motion", 0) < 10, "DeviceMotion kept streaming beside the Accelerometer"
    # The browser delivers readings at about the rate they are set (it coalesces when late).
    assert 0.6 * drive_hz <= rates[IMU] <= 1.1 * drive_hz
    for received_ns, imu in imus:
        assert imu.header.frame_id == "phone_imu"
        assert imu.orientation_covariance[0] == -1.0
        assert _vec(imu.linear_acceleration) == pytest.approx(ACCEL, abs=ACCEL_TOL)
        assert _vec(imu.angular_velocity) == pytest.approx(GYRO, abs=GYRO_TOL)
        assert abs(stamp_ns(imu) - received_ns) < 500_000_000  # phone clock → ROS time

    # Chromium samples its Magnetometer at 10 Hz at most.
    assert 7.0 <= rates[MAG] <= 11.0
    for _, mag in probe.snapshot(MAG):
        assert _vec(mag.magnetic_field) == pytest.approx(
            tuple(v * 1e-6 for v in MAG_UT), abs=MAG_TOL
        )

    fixes = [m for _, m in probe.snapshot(FIX)]
    assert len(fixes) >= 2
    for fix in fixes:
        assert fix.latitude == pytest.approx(FIX_IN["latitude"], abs=2e-7)
        assert (fix.longitude, fix.altitude) == (FIX_IN["longitude"], FIX_IN["altitude"])
        assert fix.position_covariance[0] == pytest.approx(FIX_IN["accuracy"] ** 2)

    (_, orientation) = probe.snapshot(ORIENTATION)[0]
    q = orientation.quaternion
    assert (q.x, q.y, q.z, q.w) == pytest.approx((QUAT["x"], QUAT["y"], QUAT["z"], QUAT["w"]))

    assert 7.0 <= rates[IMAGE] <= 11.0  # the page asked for 10 fps
    images = probe.snapshot(IMAGE)
    infos = {stamp_ns(m): m for _, m in probe.snapshot(INFO)}
    _, image = images[-1]
    assert image.format == "jpeg" and image.header.frame_id == "camera_optical"
    frame = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
    assert frame.shape == (480, 640, 3)
    door, facade = frame[200:400, 300:340].mean(), frame[200:400, 20:100].mean()
    assert door < facade - 50, "the drawn door is not in the streamed frame"
    info = infos[stamp_ns(image)]
    assert (info.width, info.height, info.distortion_model) == (640, 480, "plumb_bob")

    # Phase 2: DeviceMotion's deg/s rotationRate (alpha x, beta y, gamma z) → rad/s.
    t2_ns, t3_ns = measured["motion_window"]
    motion = [m for t, m in probe.snapshot(IMU) if t2_ns <= t <= t3_ns]
    motion_hz = len(motion) / ((t3_ns - t2_ns) * 1e-9)
    print(f"DeviceMotion Imu rate {motion_hz:.1f} Hz")
    # Chromium fires devicemotion at 60 Hz; a headless browser on two busy cores drops some of
    # its frames (39.99 Hz measured under load), so the bound checks a stream, not its rate.
    assert 30.0 <= motion_hz <= 70.0
    for imu in motion:
        assert _vec(imu.linear_acceleration) == pytest.approx((-0.3, 0.4, 9.7), abs=ACCEL_TOL)
        assert _vec(imu.angular_velocity) == pytest.approx((0.05, 0.15, -0.25), abs=GYRO_TOL)
