"""A node's input counts on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, the ROS
convention): one DiagnosticStatus named after the node, about once a second, WARN when inputs
were dropped in the last period or the node says its output is degraded
(``input_validation.diagnostic_status`` decides the content). Each period also hands the node's
clock to the guard (its clock check)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cityar_ros import topics
from cityar_ros.input_validation import InputGuard, diagnostic_status
from cityar_ros.wall_timer import create_wall_timer

DIAGNOSTICS_PERIOD_S = 1.0


class DiagnosticsPublisher:
    """Publishes ``guard``'s status for ``node`` every ``period_s``; ``degraded`` (optional)
    returns why the output is degraded ("" when it is not), ``extra`` more key/values."""

    def __init__(
        self,
        node: Any,
        guard: InputGuard,
        degraded: Callable[[], str] | None = None,
        extra: Callable[[], dict[str, str]] | None = None,
        period_s: float = DIAGNOSTICS_PERIOD_S,
    ) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self._node = node
        self._guard = guard
        self._degraded = degraded
        self._extra = extra
        self._name = node.get_fully_qualified_name().lstrip("/")
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self._pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos)
        # About the process, not the data: ticks also while a replay's /clock stands still.
        create_wall_timer(node, period_s, self.publish)

    def publish(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        now = self._node.get_clock().now()
        self._guard.clock_ns = now.nanoseconds
        status = diagnostic_status(
            self._guard,
            self._degraded() if self._degraded is not None else "",
            self._extra() if self._extra is not None else None,
        )
        msg = DiagnosticArray()
        msg.header.stamp = now.to_msg()
        msg.status = [
            DiagnosticStatus(
                level=bytes([int(status.level)]),
                name=self._name,
                message=status.message,
                hardware_id="cityar",
                values=[KeyValue(key=k, value=v) for k, v in status.values],
            )
        ]
        self._pub.publish(msg)
