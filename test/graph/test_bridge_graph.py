"""The bridge process in a real ROS graph: security at the door, limits, Sensor Logger, stop.

The bridge runs as its own process on the test's ROS domain; an rclpy probe in the test process
checks what reaches the topics; clients are aiohttp over TLS that trusts the bridge's own
self-signed certificate.
"""

from __future__ import annotations

import asyncio
import base64
import json
import signal
import subprocess
import sys
import threading
import time

import aiohttp
import cv2
import numpy as np
import pytest

from cityar_testing.bridge_harness import (
    PROBE_ENV_KEYS,
    BridgeProcess,
    RosProbe,
    client_ssl,
    stamp_ns,
    unique_prefix,
    warm_up,
)

pytestmark = pytest.mark.graph
MAG = "/phone/imu/mag"


@pytest.fixture
def prefix() -> str:
    return unique_prefix()


@pytest.fixture
def probe(ros_env, monkeypatch, prefix):
    for key in PROBE_ENV_KEYS:
        monkeypatch.setenv(key, ros_env[key])
    ros_probe = RosProbe(ros_env, prefix)
    yield ros_probe
    ros_probe.close()


@pytest.fixture
def start_bridge(ros_env, tmp_path, prefix):
    started: list[BridgeProcess] = []

    def start(*extra: str) -> BridgeProcess:
        bridge = BridgeProcess(ros_env, tmp_path / "config", *extra, prefix=prefix)
        started.append(bridge)
        return bridge

    yield start
    for bridge in started:
        bridge.stop()


def _mag(x_ut: float) -> str:
    return json.dumps({"type": "mag", "t": time.time() * 1e3, "v": [x_ut, 0.0, -40.0]})


async def _stats(http: aiohttp.ClientSession, bridge: BridgeProcess, ssl_ctx) -> dict:
    async with http.get(bridge.url("/stats"), ssl=ssl_ctx) as response:
        return await response.json()


def test_missing_wrong_token_foreign_origin_and_excess_are_refused_before_upgrade(
    start_bridge, tmp_path
):
    bridge = start_bridge("--max-connections", "2")
    ssl_ctx = client_ssl(tmp_path / "config")

    async def scenario() -> dict:
        async with aiohttp.ClientSession() as http:
            statuses = {}
            held = [await http.ws_connect(bridge.url("/ws"), ssl=ssl_ctx) for _ in range(2)]
            with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
                await http.ws_connect(bridge.url("/ws"), ssl=ssl_ctx)
            statuses["third"] = refused.value.status
            for ws in held:
                await ws.close()
            await asyncio.sleep(0.2)
            for name, url, headers in [
                ("missing", f"{bridge.base_url}/ws", {}),
                ("wrong", bridge.url("/ws", token="guess"), {}),
                ("origin", bridge.url("/ws"), {"Origin": "https://evil.example"}),
            ]:
                with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
                    await http.ws_connect(url, ssl=ssl_ctx, headers=headers)
                statuses[name] = refused.value.status
            for name, url in [
                ("push missing", f"{bridge.base_url}/sensorlogger"),
                ("push wrong", bridge.url("/sensorlogger", token="guess")),
                ("stats wrong", bridge.url("/stats", token="guess")),
            ]:
                method = http.get if name.startswith("stats") else http.post
                async with method(url, ssl=ssl_ctx, data=b"{}") as response:
                    statuses[name] = response.status
            # The right token with the bridge's own origin upgrades.
            ws = await http.ws_connect(
                bridge.url("/ws"), ssl=ssl_ctx, headers={"Origin": bridge.base_url}
            )
            await ws.close()
            statuses["stats"] = await _stats(http, bridge, ssl_ctx)
            return statuses

    statuses = asyncio.run(scenario())
    assert statuses["third"] == 503
    assert statuses["missing"] == 401
    assert statuses["wrong"] == 403
    assert statuses["origin"] == 403
    assert statuses["push missing"] == 401
    assert statuses["push wrong"] == 403
    assert statuses["stats wrong"] == 403
    assert statuses["stats"]["refused"] == {
        "missing token": 2,
        "wrong token": 3,
        "foreign origin": 1,
        "too many connections": 1,
    }


def test_oversize_message_closes_that_client_only(start_bridge, probe, tmp_path):
    bridge = start_bridge("--max-message-kib", "64", "--max-push-kib", "64")
    ssl_ctx = client_ssl(tmp_path / "config")

    async def scenario():
        async with aiohttp.ClientSession() as http:
            good = await http.ws_connect(bridge.url("/ws"), ssl=ssl_ctx)
            await warm_up(good, probe)
            big = await http.ws_connect(bridge.url("/ws"), ssl=ssl_ctx)
            await big.send_str(json.dumps({"type": "mag", "pad": "x" * 70_000}))
            closing = await big.receive(timeout=10)
            for _ in range(5):
                await good.send_str(_mag(5.0))
            await good.close()
            body = json.dumps({"deviceId": "d", "payload": [], "pad": "x" * 70_000})
            async with http.post(bridge.url("/sensorlogger"), data=body, ssl=ssl_ctx) as r:
                push_status = r.status
            return closing, push_status, await _stats(http, bridge, ssl_ctx)

    closing, push_status, stats = asyncio.run(scenario())
    assert push_status == 413
    assert stats["refused"] == {"oversize push": 1}
    assert closing.type is aiohttp.WSMsgType.CLOSE
    assert closing.data == aiohttp.WSCloseCode.MESSAGE_TOO_BIG
    assert len(probe.wait_for(MAG, 5, timeout_s=10)) == 5
    dropped = [c["dropped"] for c in stats["clients"].values()]
    assert {"oversize": 1} in dropped
    assert bridge.proc.poll() is None


def test_flooding_client_is_limited_without_starving_another(start_bridge, probe, tmp_path):
    rate_hz = 200.0
    bridge = start_bridge("--rate-limit-hz", str(rate_hz))
    ssl_ctx = client_ssl(tmp_path / "config")
    duration_s = 2.0
    flood_sent = [0]

    def flood(stop: threading.Event) -> None:
        async def run() -> None:
            async with aiohttp.ClientSession() as http:
                ws = await http.ws_connect(bridge.url("/ws"), ssl=ssl_ctx)
                message = _mag(2.0)
                while not stop.is_set():
                    for _ in range(100):
                        await ws.send_str(message)
                    flood_sent[0] += 100
                    await asyncio.sleep(0)
                await ws.close()

        asyncio.run(run())

    async def honest() -> dict:
        async with aiohttp.ClientSession() as http:
            ws = await http.ws_connect(bridge.url("/ws"), ssl=ssl_ctx)
            await warm_up(ws, probe)
            stop = threading.Event()
            flooder = threading.Thread(target=flood, args=(stop,))
            flooder.start()
            start = time.monotonic()
            for i in range(100):  # 50 Hz for 2 s
                await asyncio.sleep(max(0.0, start + i * duration_s / 100 - time.monotonic()))
                await ws.send_str(_mag(1.0))
            stop.set()
            flooder.join()
            await asyncio.sleep(1.0)
            await ws.close()
            return await _stats(http, bridge, ssl_ctx)

    stats = asyncio.run(honest())
    received = probe.snapshot(MAG)
    honest_n = sum(1 for _, m in received if m.magnetic_field.x == pytest.approx(1e-6))
    flood_n = sum(1 for _, m in received if m.magnetic_field.x == pytest.approx(2e-6))
    print(f"flooder sent {flood_sent[0]}, published {flood_n}; honest published {honest_n}/100")
    assert flood_sent[0] > 4 * rate_hz * duration_s, "the flooder did not flood"
    assert honest_n == 100
    # At most the sustained rate over the flood plus one burst (rate / 2) gets through.
    assert flood_n <= rate_hz * (duration_s + 1.0) + rate_hz / 2
    assert any(c["dropped"].get("rate limit", 0) > 0 for c in stats["clients"].values())
    assert bridge.proc.poll() is None


def test_malformed_messages_are_dropped_and_counted(start_bridge, probe, tmp_path):
    bridge = start_bridge()
    ssl_ctx = client_ssl(tmp_path / "config")
    junk_text = ["{", "[]", '{"type": "mag", "v": "x"}', "[" * 50_000, '{"type": 3}']
    junk_binary = [b"\x00" * 10, b"CJPG" + bytes(8) + b"not a jpeg", b"\xff\xd8\xff"]

    async def scenario() -> dict:
        async with aiohttp.ClientSession() as http:
            ws = await http.ws_connect(bridge.url("/ws"), ssl=ssl_ctx)
            await warm_up(ws, probe)
            for text in junk_text:
                await ws.send_str(text)
            for data in junk_binary:
                await ws.send_bytes(data)
            await ws.send_str(_mag(3.0))
            await asyncio.sleep(1.0)
            await ws.close()
            return await _stats(http, bridge, ssl_ctx)

    stats = asyncio.run(scenario())
    assert [m.magnetic_field.x for _, m in probe.wait_for(MAG, 1, 10)] == [pytest.approx(3e-6)]
    (client,) = stats["clients"].values()
    assert client["dropped"] == {"malformed": len(junk_text) + len(junk_binary)}
    assert bridge.proc.poll() is None


CALIBRATION = """\
image_width: 128
image_height: 96
camera_name: phone
camera_matrix: {rows: 3, cols: 3, data: [100.0, 0.0, 64.0, 0.0, 101.0, 48.0, 0.0, 0.0, 1.0]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [0.1, -0.05, 0.0, 0.0, 0.0]}
"""


def test_sensorlogger_push_reaches_the_same_topics(start_bridge, probe, tmp_path):
    calibration = tmp_path / "phone.yaml"
    calibration.write_text(CALIBRATION)
    bridge = start_bridge("--camera-info", str(calibration))
    ssl_ctx = client_ssl(tmp_path / "config")
    ok, jpeg = cv2.imencode(".jpg", np.zeros((48, 64, 3), np.uint8))
    assert ok

    def batch(t_ns: int) -> dict:
        return {
            "messageId": 1,
            "sessionId": "s",
            "deviceId": "pixel",
            "payload": [
                {"name": "gyroscope", "time": t_ns, "values": {"x": 0.1, "y": 0.2, "z": 0.3}},
                {
                    "name": "totalacceleration",
                    "time": t_ns + 1,
                    "values": {"x": 0, "y": 9.8, "z": 0.5},
                },
                {"name": "magnetometer", "time": t_ns + 2, "values": {"x": 21, "y": 0, "z": -43}},
                {
                    "name": "location",
                    "time": t_ns + 3,
                    "values": {
                        "latitude": 48.14,
                        "longitude": 11.58,
                        "altitude": 560.5,
                        "horizontalAccuracy": 4.0,
                        "verticalAccuracy": 6.0,
                    },
                },
                {
                    "name": "camera",
                    "time": t_ns + 4,
                    "values": {"image": base64.b64encode(jpeg).decode()},
                },
            ],
        }

    async def scenario() -> list[int]:
        async with aiohttp.ClientSession() as http:
            ws = await http.ws_connect(bridge.url("/ws"), ssl=ssl_ctx)
            await warm_up(ws, probe)
            await ws.close()
            codes = []
            for i in range(3):
                body = json.dumps(batch(time.time_ns() - 50_000_000 + i))
                async with http.post(bridge.url("/sensorlogger"), data=body, ssl=ssl_ctx) as r:
                    codes.append(r.status)
            async with http.post(bridge.url("/sensorlogger"), data=b"{oops", ssl=ssl_ctx) as r:
                codes.append(r.status)
            return codes

    assert asyncio.run(scenario()) == [200, 200, 200, 400]
    imu = probe.wait_for("/phone/imu/data_raw", 3, 10)[-1][1]
    assert (imu.linear_acceleration.y, imu.angular_velocity.z) == (9.8, 0.3)
    assert imu.orientation_covariance[0] == -1.0
    mag = probe.wait_for(MAG, 3, 10)[-1][1]
    assert mag.magnetic_field.z == pytest.approx(-43e-6)
    fix = probe.wait_for("/phone/fix", 3, 10)[-1][1]
    assert (fix.latitude, fix.longitude, fix.altitude) == (48.14, 11.58, 560.5)
    assert fix.position_covariance[0] == 16.0 and fix.position_covariance[8] == 36.0
    image = probe.wait_for("/phone/camera/image_raw/compressed", 3, 10)[-1][1]
    info = probe.wait_for("/phone/camera/camera_info", 3, 10)[-1][1]
    assert image.format == "jpeg" and bytes(image.data) == jpeg.tobytes()
    assert stamp_ns(info) == stamp_ns(image)
    # The 128×96 calibration scaled to the 64×48 stream.
    assert (info.width, info.height) == (64, 48)
    assert list(info.k[:3]) == [50.0, 0.0, 32.0] and info.d[0] == 0.1
    # Stamps are the phone's clock mapped onto ROS time: within the push's delay of now.
    assert abs(stamp_ns(imu) - time.time_ns()) < 5 * 10**9


def test_bridge_stops_cleanly_on_sigterm(start_bridge):
    bridge = start_bridge()
    started = time.monotonic()
    bridge.proc.send_signal(signal.SIGTERM)
    assert bridge.proc.wait(10) == 0
    assert time.monotonic() - started < 5.0
    assert any("stopping" in line for line in bridge.lines)


def test_cityar_record_of_a_bridge_session_gives_a_replayable_bag(
    start_bridge, ros_env, tmp_path, prefix
):
    from rosbags.highlevel import AnyReader

    bridge = start_bridge()
    ssl_ctx = client_ssl(tmp_path / "config")
    bag = tmp_path / "session"
    topics = [
        prefix + topic
        for topic in (
            "/phone/imu/data_raw",
            "/phone/imu/mag",
            "/phone/fix",
            "/phone/camera/image_raw/compressed",
            "/phone/camera/camera_info",
        )
    ]
    recorder = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cityar_tracker.cli",
            "record",
            str(bag),
            "--topics",
            *topics,
        ],
        env=ros_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    subscribed: set[str] = set()
    deadline = time.monotonic() + 30
    while subscribed != set(topics) and time.monotonic() < deadline:
        line = recorder.stdout.readline()
        subscribed |= {t for t in topics if f"recording {t} " in line}
    assert subscribed == set(topics), "cityar record never subscribed to the bridge's topics"
    threading.Thread(target=recorder.stdout.read, daemon=True).start()
    time.sleep(1.0)  # the subscriptions' DDS matching
    ok, jpeg = cv2.imencode(".jpg", np.zeros((48, 64, 3), np.uint8))
    assert ok

    def push(t_ns: int, i: int) -> str:
        entries = [
            ("gyroscope", {"x": 0.0, "y": 0.0, "z": 0.1}),
            ("totalacceleration", {"x": 0.0, "y": 0.0, "z": 9.8}),
            ("magnetometer", {"x": 20.0, "y": 0.0, "z": -40.0}),
            ("location", {"latitude": 48.1, "longitude": 11.5, "horizontalAccuracy": 3.0}),
            ("camera", {"image": base64.b64encode(jpeg).decode()}),
        ]
        payload = [
            {"name": name, "time": t_ns + k, "values": values}
            for k, (name, values) in enumerate(entries)
        ]
        return json.dumps({"messageId": i, "deviceId": "pixel", "payload": payload})

    async def session() -> None:
        async with aiohttp.ClientSession() as http:
            for i in range(40):
                body = push(time.time_ns(), i)
                async with http.post(bridge.url("/sensorlogger"), data=body, ssl=ssl_ctx) as r:
                    assert r.status == 200
                await asyncio.sleep(0.02)

    try:
        asyncio.run(session())
        time.sleep(0.5)
    finally:
        recorder.send_signal(signal.SIGINT)
        assert recorder.wait(20) == 0
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        imu = next(
            reader.deserialize(raw, c.msgtype)
            for c, _, raw in reader.messages()
            if c.topic == prefix + "/phone/imu/data_raw"
        )
    assert set(counts) == set(topics)
    assert counts == dict.fromkeys(topics, 40)
    assert imu.linear_acceleration.z == 9.8 and imu.orientation_covariance[0] == -1.0
