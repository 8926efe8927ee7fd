"""Which reliability a sensor input subscribes with, from its publishers' QoS."""

from __future__ import annotations

from rclpy.qos import ReliabilityPolicy

from cityar_ros.adaptive_subscription import reliability_for

RELIABLE, BEST_EFFORT = ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT


def test_reliable_publishers_only_keep_the_input_reliable():
    assert reliability_for([RELIABLE]) == RELIABLE
    assert reliability_for([RELIABLE, RELIABLE]) == RELIABLE


def test_one_best_effort_publisher_makes_the_input_best_effort():
    assert reliability_for([BEST_EFFORT]) == BEST_EFFORT
    assert reliability_for([RELIABLE, BEST_EFFORT]) == BEST_EFFORT


def test_no_publisher_keeps_what_is_there():
    assert reliability_for([]) is None
