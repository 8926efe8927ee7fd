"""Image transport latency between two processes over FastDDS: the project's profile (16 MB SHM
segment) against FastDDS's defaults, 640×480 and 1280×720 rgb8 at 30 Hz. Prints a table."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
from rclpy.clock import Clock
from sensor_msgs.msg import Image

from cityar_ros.ros_env import node_env
from cityar_testing.ros_listener import Listener


def _measure(width: int, height: int, profile: bool, domain_id: int) -> tuple[np.ndarray, int]:
    env = node_env(domain_id=domain_id, localhost_only=True)
    if not profile:
        env.pop("FASTRTPS_DEFAULT_PROFILES_FILE")
        env.pop("FASTDDS_DEFAULT_PROFILES_FILE")
    saved = dict(os.environ)
    os.environ.clear()
    os.environ.update(env)
    clock = Clock()
    latencies: list[float] = []

    def on_image(_topic: str, msg: Image) -> None:
        sent = msg.header.stamp.sec * 1e9 + msg.header.stamp.nanosec
        latencies.append((clock.now().nanoseconds - sent) / 1e6)

    try:
        with Listener(env, {"/probe/image_raw": Image}, on_message=on_image):
            probe = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "cityar_tracker.graph.image_latency_probe",
                    "--ros-args",
                    "-p",
                    f"width:={width}",
                    "-p",
                    f"height:={height}",
                    "-p",
                    "count:=150",
                ],
                env=env,
            )
            probe.wait(timeout=60)
            time.sleep(0.3)
    finally:
        os.environ.clear()
        os.environ.update(saved)
    return np.array(latencies[10:]), len(latencies)


def test_image_latency_table() -> None:
    rows = []
    domain = 90
    for width, height in ((640, 480), (1280, 720)):
        for profile in (True, False):
            lat, n = _measure(width, height, profile, domain)
            domain += 1
            rows.append(
                (
                    f"{width}x{height}",
                    "cityar (16 MB SHM)" if profile else "FastDDS default",
                    n,
                    float(np.mean(lat)),
                    float(np.percentile(lat, 50)),
                    float(np.percentile(lat, 95)),
                )
            )
    print("\nImage latency publisher → subscriber (separate processes, 30 Hz, 150 frames)")
    print(f"{'size':>10} {'profile':>20} {'recv':>5} {'mean ms':>8} {'p50 ms':>7} {'p95 ms':>7}")
    for size, prof, n, mean, p50, p95 in rows:
        print(f"{size:>10} {prof:>20} {n:>5} {mean:8.2f} {p50:7.2f} {p95:7.2f}")
