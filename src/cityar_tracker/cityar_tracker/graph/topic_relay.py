"""A relay node: republishes every message of one topic on another, as raw bytes (like
topic_tools relay). Parameters: ``input``, ``output``, ``type`` (e.g. ``sensor_msgs/msg/Imu``)."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from cityar_ros.errors import RosError
    from cityar_ros.ros_env import apply_to_current_process, spin_until_shutdown
    from cityar_ros.ros_types import message_class

    apply_to_current_process()
    rclpy.init(args=sys.argv if argv is None else argv)
    node = rclpy.create_node("topic_relay")
    src = node.declare_parameter("input", "/relay/in").value
    dst = node.declare_parameter("output", "/relay/out").value
    try:
        cls = message_class(node.declare_parameter("type", "std_msgs/msg/String").value)
    except RosError as err:
        node.get_logger().fatal(str(err))
        node.destroy_node()
        rclpy.try_shutdown()
        return 2
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(cls, dst, qos)
    node.create_subscription(cls, src, pub.publish, qos, raw=True)
    node.get_logger().info(f"relaying {src} -> {dst}")
    spin_until_shutdown(node)
    return 0


if __name__ == "__main__":
    sys.exit(main())
