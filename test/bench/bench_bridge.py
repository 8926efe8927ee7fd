"""Bench: browser sample → ROS message latency through the phone bridge, in headless chromium.

Run: ``.venv/bin/pytest test/bench/bench_bridge.py -s -o addopts=""``. Prints a table; asserts
nothing about time. Three measures:

- injected → ROS: a new Accelerometer reading set through the DevTools protocol until the probe
  has the Imu carrying it (includes Chromium's sensor pipeline and the CDP round trip);
- event → ROS: the browser's own event timestamp (phone clock = this machine's clock) until the
  probe has the Imu, over a 60 Hz stream;
- frame → ROS: a camera frame's capture time in the page (before JPEG encoding) until the probe
  has the CompressedImage.
"""

from __future__ import annotations

import asyncio
import time

import aiohttp
import numpy as np
import psutil
import pytest

from cityar_testing.bridge_harness import (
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

IMU = "/phone/imu/data_raw"
IMAGE = "/phone/camera/image_raw/compressed"
INJECTIONS = 200


def _xyz(x: float, y: float, z: float) -> dict:
    return {"xyz": {"x": x, "y": y, "z": z}}


PREFIX = unique_prefix()


@pytest.fixture
def probe(ros_env, monkeypatch):
    for key in PROBE_ENV_KEYS:
        monkeypatch.setenv(key, ros_env[key])
    ros_probe = RosProbe(ros_env, PREFIX)
    yield ros_probe
    ros_probe.close()


def _row(name: str, latencies_ms: list[float]) -> str:
    a = np.asarray(latencies_ms)
    return (
        f"| {name:<28} | {len(a):>5} | {np.percentile(a, 50):>8.2f} | {np.percentile(a, 95):>8.2f}"
        f" | {a.max():>8.2f} |"
    )


def test_bench_browser_to_ros_latency(ros_env, probe, tmp_path):
    clip = tmp_path / "door.y4m"
    write_door_clip(clip, 640, 480)
    bridge = BridgeProcess(ros_env, tmp_path / "config", prefix=PREFIX)
    bridge_ps = psutil.Process(bridge.proc.pid)
    browser = Chromium(tmp_path / "chromium", clip)
    injected_ms: list[float] = []
    result: dict = {}

    async def measure() -> None:
        try:
            await asyncio.wait_for(stream(), 240)
        finally:
            await browser.close()

    async def stream() -> None:
        await browser.connect()
        page = await browser.new_page()
        await browser.call(
            "Browser.grantPermissions",
            {"origin": bridge.base_url, "permissions": ["sensors", "geolocation", "videoCapture"]},
        )
        await override_sensors(
            browser,
            page,
            {"accelerometer": _xyz(0, 0, 9.8), "gyroscope": _xyz(0, 0, 0)},
        )
        url = bridge.url("/") + "&size=640x480&fps=15&hz=60"
        await browser.call("Page.navigate", {"url": url}, session=page)
        while not await browser.evaluate(page, "document.readyState === 'complete'"):
            await asyncio.sleep(0.05)
        await browser.evaluate(page, "document.getElementById('start').click()", user_gesture=True)
        while not probe.snapshot(IMU):
            await set_readings(
                browser, page, {"accelerometer": _xyz(0, 0, 9.7 + time.time() % 0.2)}
            )
            await asyncio.sleep(0.05)
        await asyncio.sleep(1.0)

        # Injected → ROS, one reading at a time; Chromium rounds to 0.1 m/s², so steps of 0.1.
        for k in range(INJECTIONS):
            x = 0.1 * (k % 40)
            seen = len(probe.snapshot(IMU))
            sent_ns = time.time_ns()
            await set_readings(browser, page, {"accelerometer": _xyz(x, 0.0, 9.8)})
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                hit = next(
                    (
                        t
                        for t, m in probe.snapshot(IMU)[seen:]
                        if abs(m.linear_acceleration.x - x) < 0.01
                    ),
                    None,
                )
                if hit is not None:
                    injected_ms.append((hit - sent_ns) * 1e-6)
                    break
                await asyncio.sleep(0.0005)
            await asyncio.sleep(0.02)

        # Event → ROS over a 60 Hz stream, with the camera running at 15 fps.
        probe.clear()
        cpu_before = bridge_ps.cpu_times()
        t0 = time.monotonic()
        ticks = 0
        while time.monotonic() - t0 < 5.0:
            await set_readings(browser, page, {"accelerometer": _xyz(0.05 * (ticks % 2), 0, 9.8)})
            ticks += 1
            await asyncio.sleep(max(0.0, t0 + ticks / 60 - time.monotonic()))
        cpu_after = bridge_ps.cpu_times()
        result["cpu_percent"] = (
            100
            * (cpu_after.user + cpu_after.system - cpu_before.user - cpu_before.system)
            / (time.monotonic() - t0)
        )
        result["rss_mib"] = bridge_ps.memory_info().rss / 2**20
        async with (
            aiohttp.ClientSession() as http,
            http.get(bridge.url("/stats"), ssl=False) as response,
        ):
            stats = await response.json()
        result["offset_ns"] = next(
            c["clock_offset_ns"] for c in stats["clients"].values() if c["open"]
        )

    try:
        asyncio.run(measure())
    finally:
        browser.stop()
        bridge.stop()

    offset_ns = result["offset_ns"]
    event_ms = [(t - (stamp_ns(m) - offset_ns)) * 1e-6 for t, m in probe.snapshot(IMU)]
    frame_ms = [(t - (stamp_ns(m) - offset_ns)) * 1e-6 for t, m in probe.snapshot(IMAGE)]
    print()
    print("phone bridge latency, headless chromium → bridge (WSS) → FastDDS → rclpy probe")
    print("| measure                      |     n |  p50 ms |  p95 ms |  max ms |")
    print("|------------------------------|-------|---------|---------|---------|")
    print(_row("injected reading → Imu", injected_ms))
    print(_row("event timestamp → Imu", event_ms))
    print(_row("frame capture → Compressed", frame_ms))
    print(
        f"bridge process: {result['rss_mib']:.0f} MiB RSS, {result['cpu_percent']:.0f}% of one core"
        f" at 60 Hz IMU + 15 fps 640x480 JPEG; clock offset estimate {offset_ns / 1e6:+.2f} ms"
    )
