"""A minimal rclpy subscriber on its own context for benchmarks."""

from __future__ import annotations

import threading

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy


class BenchListener:
    def __init__(self, domain_id: int, topic: str, cls: type, callback) -> None:
        self._ctx = Context()
        rclpy.init(context=self._ctx, domain_id=domain_id)
        self._node = rclpy.create_node("bench_listener", context=self._ctx)
        self._node.create_subscription(
            cls, topic, callback, QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
        )
        self._executor = SingleThreadedExecutor(context=self._ctx)
        self._executor.add_node(self._node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._executor.spin_once(timeout_sec=0.05)

    def __enter__(self) -> BenchListener:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self._executor.shutdown()
        self._node.destroy_node()
        rclpy.try_shutdown(context=self._ctx)
