"""Orientation filter speed: the offline batch (`cityar orient`'s core), the online update, and the
node's latency from an IMU message to its orientation message over DDS. Prints a table.

Run: ``.venv/bin/pytest test/bench/bench_orientation.py -s -o addopts=""``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import tracemalloc

import numpy as np
import psutil

from cityar_ros.ros_env import node_env
from cityar_testing.motions import horizontal_turns
from cityar_testing.sensor_data import aachen_config, record
from cityar_tracker.orientation.orientation_filter import OrientationFilter, estimate_orientation

LATENCY_SAMPLES = 2000  # 10 s at 200 Hz


def _offline_rows(rec) -> list[tuple[str, str, str]]:
    rows = []
    for mode in ("6d", "9d"):
        config = aachen_config(mode)
        estimate_orientation(rec.stamp_ns[:1000], rec.gyro_radps[:1000], rec.accel_mps2[:1000],
                             rec.mag_t[:1000], config)  # fmt: skip
        # Wall time (best of 3) and this process's CPU time: on a shared machine the CPU figure
        # is the one that does not depend on what else runs.
        best = best_cpu = np.inf
        for _ in range(3):
            t0, c0 = time.perf_counter(), time.process_time()
            estimate_orientation(rec.stamp_ns, rec.gyro_radps, rec.accel_mps2, rec.mag_t, config)
            best = min(best, time.perf_counter() - t0)
            best_cpu = min(best_cpu, time.process_time() - c0)
        tracemalloc.start()
        estimate_orientation(rec.stamp_ns, rec.gyro_radps, rec.accel_mps2, rec.mag_t, config)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        rows.append(
            (
                f"offline batch {mode}",
                f"{rec.stamp_ns.size / best:,.0f} samples/s wall, "
                f"{rec.stamp_ns.size / best_cpu:,.0f} per CPU-s",
                f"peak {peak / 2**20:.1f} MiB for {rec.stamp_ns.size} samples",
            )
        )
        filt = OrientationFilter(config)
        times = np.empty(rec.stamp_ns.size)
        for k in range(rec.stamp_ns.size):
            mag = None if np.isnan(rec.mag_t[k, 0]) else rec.mag_t[k]
            t0 = time.perf_counter()
            filt.update(int(rec.stamp_ns[k]), rec.gyro_radps[k], rec.accel_mps2[k], mag)
            times[k] = time.perf_counter() - t0
        rows.append(
            (
                f"online update {mode}",
                f"p50 {np.percentile(times, 50) * 1e6:.1f} us, p95 "
                f"{np.percentile(times, 95) * 1e6:.1f} us",
                f"{1.0 / times.mean():,.0f} samples/s",
            )
        )
    return rows


ORIENTATION_NODE = [
    "cityar_tracker.orientation.orientation_node",
    "--ros-args",
    "-p",
    "use_mag:=false",
]
# The same two hops with no work between: a raw-bytes relay, the floor under the node's figure.
RELAY_NODE = [
    "cityar_tracker.graph.topic_relay", "--ros-args", "-p", "input:=/phone/imu/data_raw",
    "-p", "output:=/cityar/imu/data", "-p", "type:=sensor_msgs/msg/Imu",
]  # fmt: skip


def _node_latency(rec, domain_id: int, node_cmd: list[str]) -> tuple[np.ndarray, int, float]:
    """Publish the recording's IMU samples at 200 Hz, stamped with the send time; measure when
    the node's orientation for each comes back. Returns latencies (ms), count, node RSS (MiB)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu

    env = node_env(domain_id=domain_id, localhost_only=True)
    node_proc = subprocess.Popen(
        [sys.executable, "-m", *node_cmd],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    saved = dict(os.environ)
    os.environ.update(env)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node("bench_imu", context=ctx)
    qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Imu, "/phone/imu/data_raw", qos)
    clock = node.get_clock()
    latencies: list[float] = []

    def on_out(msg: Imu) -> None:
        sent = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        latencies.append((clock.now().nanoseconds - sent) / 1e6)

    node.create_subscription(Imu, "/cityar/imu/data", on_out, qos)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    stop = threading.Event()
    spinner = threading.Thread(
        target=lambda: [executor.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)],
        daemon=True,
    )
    spinner.start()
    rss_mib = float("nan")
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (
            pub.get_subscription_count() == 0 or node.count_publishers("/cityar/imu/data") == 0
        ):
            time.sleep(0.05)
        time.sleep(1.0)
        period = 1.0 / 200.0
        next_t = time.perf_counter()
        for k in range(LATENCY_SAMPLES):
            msg = Imu()
            msg.header.frame_id = "phone_imu"
            msg.header.stamp = clock.now().to_msg()
            msg.orientation_covariance[0] = -1.0
            g, a = rec.gyro_radps[k], rec.accel_mps2[k]
            msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = map(float, g)
            msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = map(
                float, a
            )
            pub.publish(msg)
            next_t += period
            time.sleep(max(0.0, next_t - time.perf_counter()))
        time.sleep(0.5)
        rss_mib = psutil.Process(node_proc.pid).memory_info().rss / 2**20
    finally:
        stop.set()
        spinner.join(timeout=2)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        os.environ.clear()
        os.environ.update(saved)
        node_proc.terminate()
        try:
            node_proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            node_proc.kill()
    lat = np.array(latencies)
    return lat[50:], len(latencies), rss_mib


def test_orientation_speed_table() -> None:
    traj, _ = horizontal_turns(n_turns=6)
    rec = record(traj, seed=1)
    rows = _offline_rows(rec)
    for name, cmd, domain in (
        ("node IMU -> orientation", ORIENTATION_NODE, 97),
        ("relay (DDS floor)", RELAY_NODE, 98),
    ):
        lat, n, rss = _node_latency(rec, domain, cmd)
        rows.append(
            (
                name,
                f"p50 {np.percentile(lat, 50):.2f} ms, p95 {np.percentile(lat, 95):.2f} ms, "
                f"max {lat.max():.2f} ms",
                f"{n}/{LATENCY_SAMPLES} back at 200 Hz, RSS {rss:.0f} MiB",
            )
        )
        assert n > 0.9 * LATENCY_SAMPLES
    load = os.getloadavg()[0]
    print("\nOrientation filter (target: offline >= 50,000 samples/s; node p95 <= 2 ms)")
    print(
        "node latency = publisher -> node -> subscriber, two DDS hops, separate processes; "
        f"{os.cpu_count()} cores, load average {load:.1f}"
    )
    for what, speed, memory in rows:
        print(f"{what:>26} | {speed:<44} | {memory}")
