"""A subscription whose reliability follows the topic's publishers, so that a sensor input
takes best-effort drivers and phone apps (the sensor-data QoS most of them use) as well as
reliable ones, and stays reliable where every publisher is.

A RELIABLE subscription never matches a BEST_EFFORT publisher; a BEST_EFFORT one matches both
but makes a reliable publisher's stream best-effort too (samples lost under load: every IMU
sample counts for the orientation). ROS 2's BEST_AVAILABLE policy decides this once, when the
subscription is made — before a bag player or bridge started later is discovered. Here the
publishers are looked at again every ``check_period_s`` and the subscription is made anew when
the reliability they need changes (as rosbag2's recorder adapts to its publishers).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from cityar_ros.wall_timer import create_wall_timer


def reliability_for(publishers: Iterable[ReliabilityPolicy]) -> ReliabilityPolicy | None:
    """RELIABLE when every publisher is reliable, BEST_EFFORT when any is not; None when there
    is none (keep what is there)."""
    policies = list(publishers)
    if not policies:
        return None
    if all(p == ReliabilityPolicy.RELIABLE for p in policies):
        return ReliabilityPolicy.RELIABLE
    return ReliabilityPolicy.BEST_EFFORT


def qos_matching(publishers_info: Iterable[Any], depth: int) -> QoSProfile:
    """A reader's QoS that matches every one of a topic's publishers (rclpy's
    ``get_publishers_info_by_topic``, at least one): best effort when any writes best effort (a
    reliable reader matches no best-effort writer), transient local when all are latched
    (``/tf_static``, the model markers: a reader started later still gets what was sent; a
    transient-local reader matches no volatile writer), ``depth`` messages kept."""
    infos = list(publishers_info)
    latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(
        depth=depth,
        reliability=reliability_for(i.qos_profile.reliability for i in infos)
        or ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class AdaptiveSubscription:
    """``node.create_subscription(msg_type, topic, callback, …)`` with the reliability of
    :func:`reliability_for` the publishers, checked every ``check_period_s`` (s). ``depth``:
    the history kept (messages); other keyword arguments go to ``create_subscription``."""

    def __init__(
        self,
        node: Any,
        msg_type: type,
        topic: str,
        callback: Callable[..., None],
        depth: int,
        check_period_s: float = 0.5,
        **kwargs: Any,
    ) -> None:
        self._node = node
        self._args = (msg_type, topic, callback)
        self._depth = depth
        self._kwargs = kwargs
        self.reliability = ReliabilityPolicy.RELIABLE
        self._subscription = self._create()
        # Discovery goes on in wall time: a node on sim time re-checks before /clock runs.
        create_wall_timer(node, check_period_s, self._check)

    @property
    def topic_name(self) -> str:
        """The resolved topic (after remapping)."""
        return self._subscription.topic_name

    def _create(self) -> Any:
        msg_type, topic, callback = self._args
        qos = QoSProfile(depth=self._depth, reliability=self.reliability)
        return self._node.create_subscription(msg_type, topic, callback, qos, **self._kwargs)

    def _check(self) -> None:
        infos = self._node.get_publishers_info_by_topic(self.topic_name)
        wanted = reliability_for(info.qos_profile.reliability for info in infos)
        if wanted is None or wanted == self.reliability:
            return
        self._node.get_logger().info(
            f"{self.topic_name}: publishers are {wanted.name.lower().replace('_', '-')}: "
            "subscribing so"
        )
        self._node.destroy_subscription(self._subscription)
        self.reliability = wanted
        self._subscription = self._create()
