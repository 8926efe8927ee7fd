"""Timers on the wall clock, whatever time the node runs on.

``node.create_timer`` ticks on the node's ROS clock: with ``use_sim_time`` that is `/clock`, which
stands still before a bag player starts, between its passes and after its end, and runs at its
``--rate``. A timer that is about the process rather than the data (re-checking the publishers
after discovery, flushing samples that stalled, catching up a backlog, releasing frames that
waited too long) must keep ticking then: these run on the steady clock.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def create_wall_timer(node: Any, period_s: float, callback: Callable[[], None]) -> Any:
    """``node.create_timer(period_s, callback)`` on the steady (monotonic) clock; period in s."""
    from rclpy.clock import Clock, ClockType

    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))
