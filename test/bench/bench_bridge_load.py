"""Bench: the bridge under several phones at once, each 60 Hz IMU + 10 fps 640×480 JPEG, through
the bridge process into ROS (an rclpy probe in this process times each arrival).

Run: ``.venv/bin/pytest test/bench/bench_bridge_load.py -s -o addopts=""``; the phone counts from
``CITYAR_BENCH_PHONES`` (default ``1,4,8``), seconds of load per count from
``CITYAR_BENCH_LOAD_S`` (default 10). The phones are one separate process
(``cityar_testing.phone_load``, real WebSocket clients over TLS speaking the page's protocol), a
fresh bridge process per phone count. Prints per count: delivered share (arrived at the probe /
sent), latency sender → probe (p50, p95, max; the same machine's clock at both ends; the probe keeps the
serialized messages and decodes them after the run, :class:`RawProbe`), the share
of IMU samples the bridge published (its /stats) with its drops, the bridge's CPU (% of one core
over the load process's life) and peak RSS, and the load process's CPU. Asserts only that the
phones ran and the bridge survived.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import threading
import time

import aiohttp
import numpy as np
import psutil
import pytest

from cityar_testing.bridge_harness import (
    PROBE_ENV_KEYS,
    BridgeProcess,
    RosProbe,
    client_ssl,
    unique_prefix,
    warm_up,
)
from cityar_testing.phone_load import image_tag, imu_tag

IMU = "/phone/imu/data_raw"
IMAGE = "/phone/camera/image_raw/compressed"
PHONES = [int(n) for n in os.environ.get("CITYAR_BENCH_PHONES", "1,4,8").split(",")]
LOAD_S = float(os.environ.get("CITYAR_BENCH_LOAD_S", "10"))


class RawProbe:
    """The IMU and image topics, kept serialized with their arrival times and deserialized after
    the run: a callback that only appends lets one Python process take the arrivals of many
    phones (RosProbe deserializes every message of six topics in its callback)."""

    def __init__(self, env: dict[str, str], prefix: str) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CompressedImage, Imu

        self._types = {IMU: Imu, IMAGE: CompressedImage}
        self._context = rclpy.Context()
        rclpy.init(context=self._context, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("bridge_load_probe", context=self._context)
        self.raw: dict[str, list[tuple[int, bytes]]] = {IMU: [], IMAGE: []}
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, msg_type in self._types.items():
            store = self.raw[topic].append
            self.node.create_subscription(
                msg_type,
                prefix + topic,
                lambda data, store=store: store((time.time_ns(), data)),
                qos,
                raw=True,
            )
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        while self._context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except ExternalShutdownException:
                return

    def matched(self, prefix: str) -> bool:
        """True once the bridge's publishers of both topics are discovered."""
        return all(self.node.count_publishers(prefix + topic) > 0 for topic in self._types)

    def messages(self, topic: str) -> list:
        """(arrival ns, message) of ``topic`` so far."""
        from rclpy.serialization import deserialize_message

        return [(t, deserialize_message(d, self._types[topic])) for t, d in list(self.raw[topic])]

    def close(self) -> None:
        import rclpy

        if self._context.ok():
            self._context.shutdown()
        self._thread.join(timeout=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self._context)


def _latencies_ms(sent: list, arrivals: dict[tuple[int, int], int]) -> tuple[float, np.ndarray]:
    """(delivered share, latencies ms of the delivered) of a send log against arrival times."""
    latencies = [
        (arrivals[(phone, seq)] - send_ns) * 1e-6
        for phone, seq, send_ns in sent
        if (phone, seq) in arrivals
    ]
    return len(latencies) / max(1, len(sent)), np.asarray(latencies)


def _cells(share: float, latencies_ms: np.ndarray) -> str:
    if latencies_ms.size == 0:
        return f"{100 * share:6.1f}% |       – |       – |       –"
    p50, p95 = np.percentile(latencies_ms, [50, 95])
    return f"{100 * share:6.1f}% | {p50:7.1f} | {p95:7.1f} | {latencies_ms.max():7.1f}"


def _run_count(ros_env, tmp_path, monkeypatch, phones: int) -> str:
    prefix = unique_prefix()
    for key in PROBE_ENV_KEYS:
        monkeypatch.setenv(key, ros_env[key])
    config = tmp_path / f"config{phones}"
    bridge = BridgeProcess(ros_env, config, prefix=prefix)
    probe = RosProbe(ros_env, prefix)
    raw_probe = RawProbe(ros_env, prefix)
    out = tmp_path / f"sent{phones}.json"
    try:
        ssl_ctx = client_ssl(config)

        async def discover() -> None:
            async with aiohttp.ClientSession() as http:
                ws = await http.ws_connect(bridge.url("/ws"), ssl=ssl_ctx)
                await warm_up(ws, probe)
                await ws.close()

        async def bridge_stats() -> dict:
            async with (
                aiohttp.ClientSession() as http,
                http.get(bridge.url("/stats"), ssl=ssl_ctx) as response,
            ):
                return await response.json()

        asyncio.run(discover())
        # Discovery done; the load is timed by the raw probe alone.
        probe.close()
        probe = None
        deadline = time.monotonic() + 20.0
        while not raw_probe.matched(prefix) and time.monotonic() < deadline:
            time.sleep(0.05)
        bridge_ps = psutil.Process(bridge.proc.pid)
        cpu_before = bridge_ps.cpu_times()
        started = time.monotonic()
        load = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "cityar_testing.phone_load",
                "--port",
                str(bridge.port),
                "--token",
                bridge.token,
                "--cafile",
                str(config / "cityar" / "bridge" / "cert.pem"),
                "--phones",
                str(phones),
                "--seconds",
                str(LOAD_S),
                "--out",
                str(out),
            ]
        )
        load_ps = psutil.Process(load.pid)
        rss_peak = 0
        load_cpu_s = 0.0
        while load.poll() is None:
            rss_peak = max(rss_peak, bridge_ps.memory_info().rss)
            try:
                times = load_ps.cpu_times()
                load_cpu_s = times.user + times.system
            except psutil.NoSuchProcess:
                break
            time.sleep(0.2)
        load.wait(60)
        time.sleep(1.0)  # the last messages' way through DDS
        cpu_after = bridge_ps.cpu_times()
        wall_s = time.monotonic() - started
        stats = asyncio.run(bridge_stats())
        assert load.returncode == 0, "the load phones failed (see their errors in the log)"
        assert bridge.proc.poll() is None, "the bridge died under load"
        sent = json.loads(out.read_text())
        imu_arrivals = {}
        for t_ns, msg in raw_probe.messages(IMU):
            a, w = msg.linear_acceleration, msg.angular_velocity
            imu_arrivals.setdefault(imu_tag(a.x, a.y, w.x), t_ns)
        image_arrivals = {}
        for t_ns, msg in raw_probe.messages(IMAGE):
            tag = image_tag(bytes(msg.data[:64]))
            if tag is not None:
                image_arrivals.setdefault(tag, t_ns)
    finally:
        if probe is not None:
            probe.close()
        raw_probe.close()
        bridge.stop()
    cpu_s = cpu_after.user + cpu_after.system - cpu_before.user - cpu_before.system
    imu_share, imu_ms = _latencies_ms(sent["imu"], imu_arrivals)
    image_share, image_ms = _latencies_ms(sent["image"], image_arrivals)
    # What the bridge took in and published (the discovery client's one marker aside): where a
    # delivered share is short of it, the loss is past the bridge (DDS, the probe).
    load_clients = [c for c in stats["clients"].values() if c["samples"].get("ImuSample")]
    published = sum(c["samples"].get("ImuSample", 0) for c in load_clients)
    dropped: dict[str, int] = {}
    for c in load_clients:
        for reason, n in c["dropped"].items():
            dropped[reason] = dropped.get(reason, 0) + n
    closed_early = sum(1 for c in load_clients if c["samples"].get("ImuSample", 0) < LOAD_S * 50)
    if closed_early:
        dropped["phones cut short"] = closed_early
    bridge_cell = f"{100 * published / max(1, len(sent['imu'])):6.1f}% {dropped or ''}"
    return (
        f"| {phones:>6} | {len(sent['imu']):>5} | {_cells(imu_share, imu_ms)} "
        f"| {len(sent['image']):>5} | {_cells(image_share, image_ms)} "
        f"| {bridge_cell} | {100 * cpu_s / wall_s:>5.0f} | {rss_peak / 2**20:>5.0f} "
        f"| {100 * load_cpu_s / wall_s:>5.0f} |"
    )


@pytest.mark.timeout(len(PHONES) * (LOAD_S + 60) + 60)
@pytest.mark.parametrize("phones", [PHONES])
def test_bench_bridge_load(ros_env, tmp_path, monkeypatch, phones):
    rows = [_run_count(ros_env, tmp_path, monkeypatch, n) for n in phones]
    print()
    print(
        f"phone bridge load: N phones × (60 Hz IMU + 10 fps 640x480 JPEG), {LOAD_S:.0f} s each, "
        "WSS → bridge → FastDDS → rclpy probe (latency: send → probe callback)"
    )
    print(
        "| phones | IMU n | IMU del | p50 ms | p95 ms | max ms | img n | img del | p50 ms "
        "| p95 ms | max ms | bridge published IMU | CPU % | RSS MiB | load CPU % |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        print(row)
