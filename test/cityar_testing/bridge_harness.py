"""Test harness for the phone bridge: the bridge process, a ROS probe, and headless Chromium.

Shared by the bridge's unit, graph and bench tests (imported by path, test folders are no
packages). Everything is real: the bridge runs as its own process, the probe is an rclpy node on
the test's own ROS domain, the browser is Debian's chromium driven over the DevTools protocol.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

from cityar_testing.y4m_video import write_y4m

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
_URL_LINE = re.compile(r"cityar bridge: open (https://\S+?):(\d+)/\?token=(\S+)")


PHONE_TOPICS = (
    "/phone/imu/data_raw",
    "/phone/imu/mag",
    "/phone/imu/orientation",
    "/phone/fix",
    "/phone/camera/image_raw/compressed",
    "/phone/camera/camera_info",
)
_prefixes = itertools.count()


def unique_prefix() -> str:
    """A topic prefix no other test run uses: ROS domains are shared by concurrent runs (the
    conftest's ids repeat across processes), so each bridge publishes under its own prefix."""
    return f"/bridge_test_{os.getpid()}_{next(_prefixes)}"


def remap_args(prefix: str) -> list[str]:
    """ROS remapping of every ``/phone/*`` topic under ``prefix`` (standard ``-r`` rules)."""
    rules = [f"{topic}:={prefix}{topic}" for topic in PHONE_TOPICS]
    return ["--ros-args", *(arg for rule in rules for arg in ("-r", rule))]


class BridgeProcess:
    """``python -m cityar_tracker.bridge.bridge_command`` on loopback, started and stopped by the test.

    With ``prefix`` its topics are remapped under it (see :func:`unique_prefix`).
    """

    def __init__(
        self, env: dict[str, str], config_home: Path, *extra: str, prefix: str = ""
    ) -> None:
        self.token = "pairing-token-for-tests"
        env = dict(env, XDG_CONFIG_HOME=str(config_home))
        extra = (*extra, *(remap_args(prefix) if prefix else ()))
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "cityar_tracker.bridge.bridge_command",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--token",
                self.token,
                "--no-qr",
                *extra,
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        self.port = self._wait_for_url(timeout_s=30.0)
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()

    def _wait_for_url(self, timeout_s: float) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            self.lines.append(line)
            match = _URL_LINE.search(line)
            if match:
                return int(match.group(2))
        self.stop()
        raise RuntimeError("bridge did not print its URL:\n" + "".join(self.lines))

    def _drain(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)

    @property
    def base_url(self) -> str:
        return f"https://127.0.0.1:{self.port}"

    def url(self, path: str = "/", token: str | None = None) -> str:
        sep = "&" if "?" in path else "?"
        return f"{self.base_url}{path}{sep}token={self.token if token is None else token}"

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGINT, then SIGKILL if it does not stop in time; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


PROBE_ENV_KEYS = (
    "ROS_AUTOMATIC_DISCOVERY_RANGE",
    "FASTRTPS_DEFAULT_PROFILES_FILE",
    "FASTDDS_DEFAULT_PROFILES_FILE",
    "RMW_IMPLEMENTATION",
)


class RosProbe:
    """An rclpy node in the test process, on the test's domain, recording the ``/phone/*`` topics.

    ``received[topic]`` is a list of (receive time ns, message), keyed by the ``/phone/*`` name
    also when it listens under a ``prefix``. The caller puts the discovery
    variables of ``env`` into this process's environment first (see :data:`PROBE_ENV_KEYS`).
    """

    def __init__(self, env: dict[str, str], prefix: str = "") -> None:
        import rclpy
        from geometry_msgs.msg import QuaternionStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import (
            CameraInfo,
            CompressedImage,
            Imu,
            MagneticField,
            NavSatFix,
        )

        self._context = rclpy.Context()
        rclpy.init(context=self._context, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("bridge_probe", context=self._context)
        self.received: dict[str, list] = defaultdict(list)
        self._lock = threading.Lock()
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        topics = {
            "/phone/imu/data_raw": Imu,
            "/phone/imu/mag": MagneticField,
            "/phone/imu/orientation": QuaternionStamped,
            "/phone/fix": NavSatFix,
            "/phone/camera/image_raw/compressed": CompressedImage,
            "/phone/camera/camera_info": CameraInfo,
        }
        for topic, msg_type in topics.items():
            self.node.create_subscription(msg_type, prefix + topic, self._callback(topic), qos)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _callback(self, topic: str):
        def record(msg) -> None:
            with self._lock:
                self.received[topic].append((time.time_ns(), msg))

        return record

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        while self._context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except ExternalShutdownException:
                return

    def clear(self) -> None:
        with self._lock:
            self.received.clear()

    def snapshot(self, topic: str) -> list:
        with self._lock:
            return list(self.received[topic])

    def wait_for(self, topic: str, count: int, timeout_s: float) -> list:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            got = self.snapshot(topic)
            if len(got) >= count:
                return got
            time.sleep(0.02)
        return self.snapshot(topic)

    def connected(self, topic: str, timeout_s: float = 10.0) -> bool:
        """True once a publisher of ``topic`` is matched (discovery done)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.node.count_publishers(topic) > 0:
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        import rclpy

        if self._context.ok():
            self._context.shutdown()
        self._thread.join(timeout=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self._context)


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def write_door_clip(path: Path, width: int = 640, height: int = 480, frames: int = 20) -> None:
    """A short Y4M clip of a drawn door on a facade, the door sliding a little per frame."""

    def drawn(i: int) -> np.ndarray:
        image = np.full((height, width, 3), (170, 190, 205), np.uint8)  # plaster, BGR
        x0 = width // 2 - width // 10 + 2 * i
        y0 = height // 4
        cv2.rectangle(image, (x0, y0), (x0 + width // 5, height - 10), (40, 60, 110), -1)
        cv2.rectangle(image, (x0, y0), (x0 + width // 5, height - 10), (20, 20, 20), 4)
        cv2.circle(image, (x0 + width // 5 - 15, (y0 + height) // 2), 6, (30, 200, 230), -1)
        return image

    write_y4m(path, (drawn(i) for i in range(frames)), fps=15.0)


class Chromium:
    """Headless Debian chromium driven through the DevTools protocol (aiohttp WebSocket)."""

    def __init__(self, user_data_dir: Path, fake_video: Path) -> None:
        self.user_data_dir = user_data_dir
        self.proc = subprocess.Popen(
            [
                CHROMIUM,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                f"--user-data-dir={user_data_dir}",
                "--ignore-certificate-errors",
                "--use-fake-ui-for-media-stream",
                "--use-fake-device-for-media-stream",
                f"--use-file-for-fake-video-capture={fake_video}",
                # Magnetometer is one of Chromium's "extra" generic sensor classes.
                "--enable-blink-features=SensorExtraClasses",
                "--enable-features=GenericSensorExtraClasses",
                "--remote-debugging-port=0",
                "about:blank",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        self._ids = itertools.count(1)
        self._pending: dict[int, asyncio.Future] = {}
        self.events: list[dict] = []
        self._ws = None
        self._session = None
        self._reader_task = None

    async def connect(self, timeout_s: float = 30.0) -> None:
        import aiohttp

        port_file = self.user_data_dir / "DevToolsActivePort"
        deadline = time.monotonic() + timeout_s
        while not port_file.is_file() or len(port_file.read_text().splitlines()) < 2:
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError("chromium did not open its DevTools port")
            await asyncio.sleep(0.1)
        port, path = port_file.read_text().splitlines()[:2]
        self._session = aiohttp.ClientSession()
        self._ws = await self._session.ws_connect(f"ws://127.0.0.1:{port}{path}", max_msg_size=0)
        self._reader_task = asyncio.create_task(self._read())

    async def _read(self) -> None:
        async for msg in self._ws:
            data = json.loads(msg.data)
            future = self._pending.pop(data.get("id"), None)
            if future is not None and not future.done():
                future.set_result(data)
            elif "method" in data:
                self.events.append(data)

    async def call(self, method: str, params: dict | None = None, session: str | None = None):
        """One DevTools command; raises on a protocol error."""
        call_id = next(self._ids)
        future = asyncio.get_running_loop().create_future()
        self._pending[call_id] = future
        message = {"id": call_id, "method": method, "params": params or {}}
        if session is not None:
            message["sessionId"] = session
        await self._ws.send_str(json.dumps(message))
        reply = await asyncio.wait_for(future, 30.0)
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply["result"]

    async def new_page(self) -> str:
        """A new tab, attached; returns its flat session id."""
        target = await self.call("Target.createTarget", {"url": "about:blank"})
        attached = await self.call(
            "Target.attachToTarget", {"targetId": target["targetId"], "flatten": True}
        )
        session = attached["sessionId"]
        await self.call("Page.enable", session=session)
        await self.call("Runtime.enable", session=session)
        return session

    async def evaluate(self, session: str, expression: str, user_gesture: bool = False):
        result = await self.call(
            "Runtime.evaluate",
            {
                "expression": expression,
                "returnByValue": True,
                "awaitPromise": True,
                "userGesture": user_gesture,
            },
            session=session,
        )
        if "exceptionDetails" in result:
            raise RuntimeError(f"page exception: {result['exceptionDetails']}")
        return result["result"].get("value")

    async def close(self) -> None:
        if self._ws is not None:
            with contextlib.suppress(RuntimeError, ConnectionError, TimeoutError):
                await self.call("Browser.close")
            await self._ws.close()
        if self._reader_task is not None:
            self._reader_task.cancel()
        if self._session is not None:
            await self._session.close()
        self.stop()

    def stop(self) -> None:
        """Make sure the browser process is gone (after :meth:`close`, or instead of it)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


SENSOR_TYPES = (
    "accelerometer",
    "linear-acceleration",
    "gravity",
    "gyroscope",
    "magnetometer",
    "absolute-orientation",
    "relative-orientation",
)


async def override_sensors(browser: Chromium, session: str, readings: dict[str, dict]) -> None:
    """Virtual sensors for every type, then the given readings ({type: {"xyz"|"quaternion": …}})."""
    for sensor in SENSOR_TYPES:
        await browser.call(
            "Emulation.setSensorOverrideEnabled",
            {"enabled": True, "type": sensor, "metadata": {"available": True}},
            session=session,
        )
    await set_readings(browser, session, readings)


async def set_readings(browser: Chromium, session: str, readings: dict[str, dict]) -> None:
    for sensor, reading in readings.items():
        await browser.call(
            "Emulation.setSensorOverrideReadings",
            {"type": sensor, "reading": reading},
            session=session,
        )


def client_ssl(config_home: Path):
    """A client TLS context that trusts exactly the bridge's kept self-signed certificate."""
    import ssl

    return ssl.create_default_context(cafile=str(config_home / "cityar" / "bridge" / "cert.pem"))


async def warm_up(ws, probe: RosProbe, timeout_s: float = 20.0) -> None:
    """Send a marker magnetometer sample until the probe has one: discovery is then done."""
    topic = "/phone/imu/mag"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        await ws.send_str(json.dumps({"type": "mag", "t": time.time() * 1e3, "v": [99, 0, 0]}))
        await asyncio.sleep(0.1)
        if probe.snapshot(topic):
            await asyncio.sleep(0.2)
            probe.clear()
            return
    raise RuntimeError("no magnetometer sample reached the probe: bridge and probe not matched")
