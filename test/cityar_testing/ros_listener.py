"""An in-test rclpy subscriber on the test's own ROS domain (real DDS, separate from the nodes);
used by the graph tests and the benchmarks."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy


class Listener:
    """Counts (and keeps) messages on topics; use as a context manager inside a test."""

    def __init__(
        self,
        env: dict[str, str],
        topics: dict[str, type],
        raw: bool = False,
        on_message: Callable[[str, object], None] | None = None,
        use_sim_time: bool = False,
        qos: QoSProfile | None = None,
    ) -> None:
        """``use_sim_time``: the node's ROS clock follows /clock; ``qos``: the subscriptions'
        (default reliable, depth 1000, volatile)."""
        for key in (
            "ROS_DOMAIN_ID",
            "ROS_AUTOMATIC_DISCOVERY_RANGE",
            "FASTRTPS_DEFAULT_PROFILES_FILE",
        ):
            if key in env:
                os.environ[key] = env[key]
            else:
                os.environ.pop(key, None)
        self._on_message = on_message
        self._ctx = Context()
        rclpy.init(context=self._ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node(
            "test_listener",
            context=self._ctx,
            parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)],
        )
        self._executor = SingleThreadedExecutor(context=self._ctx)
        self._executor.add_node(self.node)
        self.messages: dict[str, list] = {t: [] for t in topics}
        self.arrivals: dict[str, list[float]] = {t: [] for t in topics}
        self._lock = threading.Lock()
        qos = qos or QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, cls in topics.items():
            self.node.create_subscription(cls, topic, self._callback(topic), qos, raw=raw)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)

    def _callback(self, topic: str) -> Callable:
        def take(msg) -> None:
            if self._on_message is not None:
                self._on_message(topic, msg)
            with self._lock:
                self.messages[topic].append(msg)
                self.arrivals[topic].append(time.monotonic())

        return take

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._executor.spin_once(timeout_sec=0.05)

    def count(self, topic: str) -> int:
        with self._lock:
            return len(self.messages[topic])

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.05)
        return predicate()

    def __enter__(self) -> Listener:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self._executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self._ctx)
